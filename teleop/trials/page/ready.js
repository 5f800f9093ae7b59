// A trial's ready screen: it shows the runner's state (GET /state), says Ready (POST /ready), and
// opens the condition's console with next= this page, which the console returns to when its run
// ends (teleop/trials/ready.py).
"use strict";

const params = new URLSearchParams(location.search);
const token = params.get("token") || "";
const query = `?token=${encodeURIComponent(token)}`;
const $ = (id) => document.getElementById(id);
const SECTIONS = ["ready", "running", "done", "stopped"];
// The condition this tab said Ready to (its console opens here once it serves), and the one whose
// console sent it back (ran=: that run has ended, its console is gone).
let asked = null;
const ran = Number(params.get("ran")) || null;
let state = null;

function section(id) { for (const s of SECTIONS) $(s).hidden = s !== id; }
function title(s) { return `Condition ${s.position} of ${s.total}: ${s.condition}`; }
function consoleHref(s) {
  const back = new URL(location.href);
  back.searchParams.set("ran", s.position);
  return `${s.console}${s.console.includes("?") ? "&" : "?"}next=${encodeURIComponent(back.href)}`;
}
function failures(list) {
  return list.map((f) => `condition ${f.position} (${f.condition})`).join(", ");
}

function render(s) {
  const changed = !state || state.version !== s.version;
  state = s;
  $("who").textContent = `Participant ${s.participant}, trial ${s.trial}`;
  if (s.phase === "ready") {
    section("ready");
    if (changed) {
      $("ready-title").textContent = title(s);
      const dl = $("shown");
      dl.replaceChildren();
      for (const [key, value] of s.shown) {
        const dt = document.createElement("dt"), dd = document.createElement("dd");
        dt.textContent = key.replace("_s", "").replace("_", " ");
        dd.textContent = value;
        dl.append(dt, dd);
      }
      const last = s.last;
      $("failed").hidden = !(last && last.error);
      if (last && last.error) {
        $("failed").textContent = `Condition ${last.position} (${last.condition}) could not finish: ${last.error}. ` +
          "The trial goes on with the next one.";
      }
      $("go").disabled = asked === s.position;
      $("go").focus();
    }
  } else if (s.phase === "running") {
    section("running");
    $("running-title").textContent = title(s);
    const mine = asked === s.position, over = ran === s.position;
    $("running-text").textContent = over ? "This condition has ended: saving it…"
      : s.console || !mine ? "This condition is running." : "Starting…";
    $("console").hidden = !s.console || over;
    if (s.console && !over) {
      $("console").href = consoleHref(s);
      if (mine) location.assign(consoleHref(s));
    }
  } else if (s.phase === "done") {
    section("done");
    $("done-text").textContent = `All ${s.total} conditions are over.` +
      (s.failed.length ? ` (${failures(s.failed)} could not finish: the experimenter knows.)` : "");
  } else if (s.phase === "stopped") {
    section("stopped");
  }
}

async function poll() {
  try {
    const r = await fetch(`/state${query}`, { cache: "no-store" });
    if (!r.ok) throw new Error(`status ${r.status}`);
    render(await r.json());
    $("offline").hidden = true;
  } catch (err) {
    $("offline").hidden = false;
  }
  if (!state || (state.phase !== "done" && state.phase !== "stopped")) setTimeout(poll, 250);
}

async function ready() {
  if (!state || state.phase !== "ready" || asked === state.position) return;
  asked = state.position;
  $("go").disabled = true;
  try {
    const r = await fetch(`/ready${query}`, { method: "POST", headers: { "Content-Type": "application/json" },
                                              body: JSON.stringify({ position: asked }) });
    if (!r.ok) throw new Error(`status ${r.status}`);
  } catch (err) {
    asked = null; $("go").disabled = false;   // not taken: the participant may press again
  }
}
$("go").addEventListener("click", ready);
addEventListener("keydown", (e) => {
  if (e.code === "Enter" && e.target === document.body) { e.preventDefault(); ready(); }
});
poll();
