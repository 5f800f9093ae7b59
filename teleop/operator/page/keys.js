// The console's keys: which KeyboardEvent.code drives forward, back, left and right. The scenario's
// ([operator] keys, sent by the server) unless this browser stored its own for the console's
// address (rebound below, kept in localStorage); "Use the scenario's keys" forgets them.
"use strict";

const ACTIONS = ["forward", "back", "left", "right"];
const STORE = "teleop.console.keys";
const LABELS = { ArrowUp: "↑", ArrowDown: "↓", ArrowLeft: "←", ArrowRight: "→", Space: "Space" };

function keyLabel(code) {
  if (code in LABELS) return LABELS[code];
  const m = /^(Key|Digit|Numpad)(.+)$/.exec(code);
  return m ? (m[1] === "Numpad" ? `Num ${m[2]}` : m[2]) : code;
}

// A binding is {forward: [codes], back: [...], left: [...], right: [...]}, no code in two actions.
function validBinding(b) {
  if (!b || typeof b !== "object") return false;
  const seen = new Set();
  for (const a of ACTIONS) {
    if (!Array.isArray(b[a]) || !b[a].length) return false;
    for (const c of b[a]) {
      if (typeof c !== "string" || !/^[A-Za-z][A-Za-z0-9]{0,31}$/.test(c) || c === "Tab" || c === "Escape" || seen.has(c)) return false;
      seen.add(c);
    }
  }
  return true;
}

class KeyBindings {
  constructor() {
    this.scenario = null;     // the server's
    this.own = null;          // this browser's, if stored
    this.capturing = null;    // the action whose key is being rebound
    try {
      const stored = JSON.parse(localStorage.getItem(STORE) || "null");
      if (validBinding(stored)) this.own = stored;
    } catch (err) { /* storage refused or garbled: the scenario's keys */ }
    document.getElementById("keys-reset").addEventListener("click", () => {
      this.own = null;
      try { localStorage.removeItem(STORE); } catch (err) { /* nothing stored */ }
      this.render("the scenario's keys again");
    });
  }

  get active() { return this.own || this.scenario; }

  setScenario(binding) { this.scenario = binding; this.render(""); }

  // The action a key is bound to, or null.
  action(code) {
    const b = this.active;
    if (!b) return null;
    for (const a of ACTIONS) if (b[a].includes(code)) return a;
    return null;
  }

  // A keydown while rebinding: bind it (true: the event is taken), or cancel on Escape.
  capture(e) {
    if (!this.capturing) return false;
    e.preventDefault();
    const action = this.capturing;
    this.capturing = null;
    if (e.code === "Escape") { this.render("rebinding cancelled"); return true; }
    if (e.code === "Tab") { this.render("Tab moves the focus: choose another key"); return true; }
    const b = {};
    for (const a of ACTIONS) b[a] = this.active[a].filter((c) => c !== e.code);
    b[action] = [e.code];
    if (!validBinding(b)) { this.render(`${keyLabel(e.code)} would leave an action without a key`); return true; }
    this.own = b;
    try { localStorage.setItem(STORE, JSON.stringify(b)); } catch (err) { /* kept for this page only */ }
    this.render(`${action}: ${keyLabel(e.code)}`);
    return true;
  }

  render(note) {
    const b = this.active;
    if (!b) return;
    document.getElementById("keys-whose").textContent = this.own ? "(this browser's)" : "(the scenario's)";
    const rows = document.getElementById("keys-rows");
    rows.replaceChildren(...ACTIONS.map((a) => {
      const tr = document.createElement("tr");
      const name = document.createElement("th"), keys = document.createElement("td"), cell = document.createElement("td");
      name.scope = "row"; name.textContent = a;
      keys.textContent = b[a].map(keyLabel).join(", ");
      keys.id = `keys-${a}`;
      const button = document.createElement("button");
      button.type = "button"; button.id = `rebind-${a}`;
      button.textContent = this.capturing === a ? "press a key…" : "Rebind";
      button.setAttribute("aria-label", `Rebind ${a}`);
      button.addEventListener("click", () => { this.capturing = a; this.render(`press the key for ${a} (Escape cancels)`); });
      cell.append(button);
      tr.append(name, keys, cell);
      return tr;
    }));
    const help = document.getElementById("help-keys");
    const kbd = (a) => b[a].map((c) => `<kbd>${keyLabel(c).replace(/[<>&]/g, "")}</kbd>`).join(" or ");
    help.innerHTML = `${kbd("forward")} forward, ${kbd("back")} back, ${kbd("left")} left, ${kbd("right")} right`;
    document.getElementById("keys-note").textContent = note;
    if (this.capturing) document.getElementById(`rebind-${this.capturing}`).focus();
  }
}
