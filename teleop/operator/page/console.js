// The operator's console: input (keyboard, pointer stick, gamepad) to the leader over a WebSocket,
// and the leader's status drawn back (view.js) and felt (the gamepad's rumble, as the server
// times it: teleop/operator/feedback.py). The keyboard and the stick stand in for a stick in the
// device's layout the server sends (which axis drives and turns, and whether it is inverted);
// a standard gamepad's axes go as they are.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const socket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws?token=${encodeURIComponent(token)}`);
const bindings = new KeyBindings();
const view = new TopView($("view"));
view.add(COURSE_LAYER, "path");   // a course's gates and obstacles (course.js), under the path
const now = () => performance.timeOrigin + performance.now();   // the page's clock, epoch ms
let role = "connecting", setup = null, last = null, prevLink = "ok";
const path = [], trail = [];

function sendJSON(m) { if (socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(m)); }

// --- input -----------------------------------------------------------------
const held = new Set();   // the actions whose key is held
addEventListener("keydown", (e) => {
  if (bindings.capture(e)) return;
  const a = bindings.action(e.code);
  if (a) { held.add(a); e.preventDefault(); send(e.timeStamp); }
});
addEventListener("keyup", (e) => {
  const a = bindings.action(e.code);
  if (a) { held.delete(a); e.preventDefault(); send(e.timeStamp); }
});
addEventListener("blur", () => { held.clear(); stick.held = false; send(); });

const stick = { held: false, x: 0, y: 0 };
const stickEl = $("stick");
function moveStick(e) {
  const r = stickEl.getBoundingClientRect(), half = r.width / 2;
  let x = (e.clientX - r.left - half) / half, y = (e.clientY - r.top - half) / half;
  const n = Math.hypot(x, y);
  if (n > 1) { x /= n; y /= n; }
  stick.x = x; stick.y = y;
  $("knob").style.transform = `translate(${x * 60}px, ${y * 60}px)`;
}
function releaseStick(e) {
  stick.held = false; stick.x = stick.y = 0; stickEl.classList.remove("held");
  $("knob").style.transform = ""; send(e && e.timeStamp);
}
stickEl.addEventListener("pointerdown", (e) => {
  stickEl.setPointerCapture(e.pointerId); stick.held = true; stickEl.classList.add("held"); moveStick(e); send(e.timeStamp);
});
stickEl.addEventListener("pointermove", (e) => { if (stick.held) { moveStick(e); send(e.timeStamp); } });
stickEl.addEventListener("pointerup", releaseStick);
stickEl.addEventListener("pointercancel", releaseStick);   // a cancelled pointer or touch is a release
stickEl.addEventListener("lostpointercapture", () => { if (stick.held) releaseStick(); });

function gamepad() {
  for (const pad of (navigator.getGamepads ? navigator.getGamepads() : [])) {
    if (pad && pad.connected && pad.mapping === "standard") return pad;
  }
  return null;
}

// (forward, right) ∈ [−1, 1]² into the device's axes: forward on the drive axis, right on the turn
// axis, each in the sign the mapping reads (inverted: forward reads −1, right +1).
function asAxes(forward, right) {
  const [da, dinv] = setup.layout.drive, [ta, tinv] = setup.layout.turn;
  const axes = new Array(Math.max(da, ta) + 1).fill(0);
  axes[da] = dinv ? -forward : forward;
  axes[ta] = tinv ? right : -right;
  return axes;
}

// What the operator asks for now: {axes, buttons, enable}.
function intent() {
  const pad = gamepad(), enable = setup.enable_button;
  const buttons = pad ? pad.buttons.map((b) => b.pressed) : [];
  if (pad && pad.buttons[enable] && pad.buttons[enable].pressed) return { axes: Array.from(pad.axes), buttons, enable: true };
  if (stick.held) return { axes: asAxes(-stick.y, stick.x), buttons, enable: true };
  const f = held.has("forward") - held.has("back"), r = held.has("right") - held.has("left");
  return { axes: asAxes(f, r), buttons, enable: held.size > 0 };   // a held driving key is the enable
}

// t: the input's event time (performance.now's clock), or now.
function send(t) {
  if (role !== "control" || !setup) return;
  const i = document.hidden ? { axes: [0, 0], buttons: [], enable: false } : intent();
  sendJSON({ kind: "input", ...i, t_ms: t === undefined ? now() : performance.timeOrigin + t });
}
// A hidden page lets go at once, then sends nothing: the leader's input timeout takes the hands off.
document.addEventListener("visibilitychange", () => { if (document.hidden) { held.clear(); releaseStick(); } });

$("ghost").addEventListener("change", (e) => {
  trail.length = 0;
  sendJSON({ kind: "ghost", on: e.target.checked });
});

// --- feedback --------------------------------------------------------------
let audio = null;
function beep(freq, seconds) {
  try {
    audio = audio || new AudioContext();
    const o = audio.createOscillator(), g = audio.createGain();
    o.frequency.value = freq; g.gain.value = 0.2;
    o.connect(g).connect(audio.destination); o.start(); o.stop(audio.currentTime + seconds);
  } catch (err) { /* no audio device: the banner still shows */ }
}
function rumble([strong, weak, ms]) {
  const pad = gamepad();
  if (pad && pad.vibrationActuator) {
    pad.vibrationActuator.playEffect("dual-rumble", { duration: ms, strongMagnitude: strong, weakMagnitude: weak });
  }
}
const BANNERS = {
  safe_stop: ["stop", "SAFE STOP: the follower is out of reach. Release the enable; press it again once the link is back."],
  recovering: ["recover", "Link back: recovering. Release and press the enable to drive again."],
};
function banner(link) {
  const b = $("banner"), shown = BANNERS[link];
  b.hidden = !shown;
  // When each banner last showed, on the page's clock (epoch ms): data-safe-stop-at, data-recovering-at.
  if (shown) { [b.className, b.textContent] = shown; b.setAttribute(`data-${link.replace("_", "-")}-at`, now().toFixed(1)); }
}

const ms = (s) => (s === null ? "-" : `${(s * 1e3).toFixed(0)} ms`);
socket.addEventListener("message", (ev) => {
  const m = JSON.parse(ev.data);
  if (m.kind === "role") {
    role = m.role; setup = m;
    bindings.setScenario(m.keys);
    $("course-row").hidden = $("contact-row").hidden = !m.course;
    $("role").textContent = role === "control" ? "You control the robot." : "Viewer: another page controls the robot.";
    return;
  }
  last = m;
  if (m.link !== prevLink) {
    banner(m.link);
    if (m.link === "safe_stop") beep(880, 0.4);
    if (prevLink === "safe_stop") beep(440, 0.2);
    prevLink = m.link;
  }
  if (m.rumble && role === "control") rumble(m.rumble);
  if (m.course) {   // (a contact's rumble comes with the status, as the others do)
    const on = m.course.contact_N > 0;
    $("contact").textContent = on ? "touching an obstacle" : "clear";
    $("contact").className = on ? "on" : "";
    $("course").textContent = courseText(m.course, m.t_s);
  }
  $("link").textContent = m.link;
  $("hands").textContent = m.engaged ? "on: driving" : `off (${m.reason})`;
  $("d1").textContent = ms(m.d1);
  $("d2").textContent = ms(m.d2);
  $("speed").textContent = `${m.v[0].toFixed(2)} m/s, ${m.v[1].toFixed(2)} rad/s`;
  $("torque").textContent = `${Math.hypot(m.tau_h[0], m.tau_h[1]).toFixed(2)} N m`;
  $("latency").textContent = m.latency_ms === null ? "-" : `${m.latency_ms.toFixed(1)} ms`;
  $("terrain").textContent = m.terrain === "before" ? "first (μ_c 0.7)" : "second (μ_c 0.4)";
  $("time").textContent = `${m.t_s.toFixed(1)} s`;
  const zone = m.terrain === "before" ? 0 : 1, p = m.pose, q = path[path.length - 1];
  if (!q || q[2] !== zone || Math.hypot(p[0] - q[0], p[1] - q[1]) > 0.01) path.push([p[0], p[1], zone]);
  const t = m.truth && m.truth.pose, r = trail[trail.length - 1];
  if (t && (!r || Math.hypot(t[0] - r[0], t[1] - r[1]) > 0.01)) trail.push([t[0], t[1]]);
});
socket.addEventListener("close", () => { role = "closed"; $("role").textContent = "Disconnected: hands off."; });

// --- every frame: send the input (a held key between events too), redraw, count the redraws ----
let frames = 0, since = null, reports = 0;
function frame(t) {
  send(t);
  view.draw({ pose: last ? last.pose : [0, 0, 0], path, truth: last && last.truth ? last.truth.pose : null, trail,
              link: last ? last.link : "ok", terrain: last && last.terrain === "after" ? 1 : 0,
              course: setup && setup.course, task: last && last.course });
  frames += 1;
  if (since === null) since = t;
  if (t - since >= 1000) {
    const hz = (frames * 1000) / (t - since);
    $("redraw").textContent = `${hz.toFixed(0)} Hz`;
    if (reports++ > 0) sendJSON({ kind: "redraw", hz });   // the first second is the page's warm-up
    frames = 0; since = t;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// --- back to a trial's ready page (teleop/trials/ready.py) ------------------
// With next= a page of this machine, the tab goes there once the run has ended (its socket closed).
const next = (() => {
  try {
    const u = new URL(new URLSearchParams(location.search).get("next"));
    return u.protocol === "http:" && ["127.0.0.1", "localhost"].includes(u.hostname) ? u.href : null;
  } catch (err) { return null; }
})();
if (next) socket.addEventListener("close", () => location.assign(next));
