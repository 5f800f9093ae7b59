// The operator's console: input (keyboard, pointer stick, gamepad) to the leader over a WebSocket,
// and the leader's status drawn back. The input uses the standard gamepad's convention for every
// device: axes[0] right = +1, axes[1] forward = -1; the scenario's mapping turns them into q_d.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const socket = new WebSocket(`ws://${location.host}/ws?token=${encodeURIComponent(token)}`);
let role = "connecting", tauMax = 4, last = null, path = [], prevLink = "ok", lastRumble = 0;
let course = null, touching = false;   // the course (course.js), and whether its contact shows

// --- input -----------------------------------------------------------------
const keys = new Set();
const DRIVE = { KeyW: [0, -1], ArrowUp: [0, -1], KeyS: [0, 1], ArrowDown: [0, 1],
                KeyA: [-1, 0], ArrowLeft: [-1, 0], KeyD: [1, 0], ArrowRight: [1, 0] };
addEventListener("keydown", (e) => { if (e.code in DRIVE) { keys.add(e.code); e.preventDefault(); send(); } });
addEventListener("keyup", (e) => { if (e.code in DRIVE) { keys.delete(e.code); e.preventDefault(); send(); } });
addEventListener("blur", () => { keys.clear(); stick.held = false; send(); });

const stick = { held: false, x: 0, y: 0 };
const stickEl = $("stick"), knob = $("knob");
function moveStick(e) {
  const r = stickEl.getBoundingClientRect(), half = r.width / 2;
  let x = (e.clientX - r.left - half) / half, y = (e.clientY - r.top - half) / half;
  const n = Math.hypot(x, y);
  if (n > 1) { x /= n; y /= n; }
  stick.x = x; stick.y = y;
}
function releaseStick() { stick.held = false; stick.x = stick.y = 0; stickEl.classList.remove("held"); send(); }
stickEl.addEventListener("pointerdown", (e) => {
  stickEl.setPointerCapture(e.pointerId); stick.held = true; stickEl.classList.add("held"); moveStick(e); send();
});
stickEl.addEventListener("pointermove", (e) => { if (stick.held) { moveStick(e); send(); } });
stickEl.addEventListener("pointerup", releaseStick);
stickEl.addEventListener("pointercancel", releaseStick);   // a cancelled pointer or touch is a release
stickEl.addEventListener("lostpointercapture", () => { if (stick.held) releaseStick(); });

function gamepad() {
  for (const pad of (navigator.getGamepads ? navigator.getGamepads() : [])) {
    if (pad && pad.connected && pad.mapping === "standard") return pad;
  }
  return null;
}

// What the operator asks for now: {axes, buttons, enable}.
function intent() {
  const pad = gamepad();
  if (pad && pad.buttons[5] && pad.buttons[5].pressed) {
    return { axes: [pad.axes[0], pad.axes[1]], buttons: pad.buttons.map((b) => b.pressed), enable: true };
  }
  if (stick.held) return { axes: [stick.x, stick.y], buttons: [], enable: true };
  let x = 0, y = 0;
  for (const k of keys) { x += DRIVE[k][0]; y += DRIVE[k][1]; }
  return { axes: [Math.max(-1, Math.min(1, x)), Math.max(-1, Math.min(1, y))],
           buttons: pad ? pad.buttons.map((b) => b.pressed) : [], enable: keys.size > 0 };   // a held drive key is the enable
}

function send() {
  if (socket.readyState !== WebSocket.OPEN || role !== "control") return;
  const i = document.hidden ? { axes: [0, 0], buttons: [], enable: false } : intent();
  socket.send(JSON.stringify({ ...i, t_ms: performance.timeOrigin + performance.now() }));
}
// A hidden page lets go at once, then sends nothing: the leader's input timeout takes the hands off.
document.addEventListener("visibilitychange", () => { if (document.hidden) { keys.clear(); releaseStick(); } });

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
function rumble(strong, weak, ms) {
  const pad = gamepad();
  if (pad && pad.vibrationActuator) {
    pad.vibrationActuator.playEffect("dual-rumble", { duration: ms, strongMagnitude: strong, weakMagnitude: weak });
  }
}
function banner(link) {
  const b = $("banner");
  if (link === "safe_stop") {
    b.textContent = "SAFE STOP: the follower is out of reach. Release the enable; press it again once the link is back.";
    b.className = "stop"; b.hidden = false;
  } else if (link === "recovering") {
    b.textContent = "Link back: recovering. Release and press the enable to drive again.";
    b.className = "recover"; b.hidden = false;
  } else { b.hidden = true; }
}

socket.addEventListener("message", (ev) => {
  const m = JSON.parse(ev.data);
  if (m.kind === "role") {
    role = m.role; tauMax = m.tau_max; course = m.course;
    $("course-row").hidden = $("contact-row").hidden = !course;
    $("role").textContent = role === "control" ? "You control the robot." : "Viewer: another page controls the robot.";
    return;
  }
  last = m;
  if (m.link !== prevLink) {
    banner(m.link);
    if (m.link === "safe_stop") { beep(880, 0.4); rumble(1, 1, 600); }
    if (prevLink === "safe_stop") { beep(440, 0.2); rumble(0, 0.5, 200); }
    prevLink = m.link;
  }
  if (m.course) {   // a contact begins: one short strong rumble, then the torque's as before
    const on = m.course.contact_N > 0;
    if (on && !touching && role === "control") { rumble(1, 0.3, 250); lastRumble = performance.now() + 150; }
    touching = on;
    $("contact").textContent = on ? "touching an obstacle" : "clear";
    $("contact").className = on ? "on" : "";
    $("course").textContent = courseText(m.course, m.t_s);
  }
  const torque = Math.hypot(m.tau_h[0], m.tau_h[1]);
  const now = performance.now();
  if (role === "control" && now - lastRumble > 100) {   // the force the device would render, in proportion
    lastRumble = now;
    const k = Math.min(1, torque / tauMax);
    if (k > 0.02) rumble(k, k, 120);
  }
  $("link").textContent = m.link;
  $("hands").textContent = m.engaged ? "on: driving" : `off (${m.reason})`;
  $("speed").textContent = `${m.v[0].toFixed(2)} m/s, ${m.v[1].toFixed(2)} rad/s`;
  $("torque").textContent = `${torque.toFixed(2)} N m`;
  $("latency").textContent = m.latency_ms === null ? "-" : `${m.latency_ms.toFixed(1)} ms`;
  $("terrain").textContent = m.terrain === "before" ? "first terrain (μ_c 0.7)" : "second terrain (μ_c 0.4)";
  $("time").textContent = `${m.t_s.toFixed(1)} s`;
  const p = m.pose;
  if (!path.length || Math.hypot(p[0] - path[path.length - 1][0], p[1] - path[path.length - 1][1]) > 0.01) path.push(p);
});
socket.addEventListener("close", () => { role = "closed"; $("role").textContent = "Disconnected: hands off."; });

// --- drawing: the follower's world as delivered to the leader ---------------
const canvas = $("view"), ctx = canvas.getContext("2d");
function draw() {
  const w = canvas.width, h = canvas.height, scale = 60;   // px per m
  ctx.clearRect(0, 0, w, h);
  const p = last ? last.pose : [0, 0, 0];
  ctx.fillStyle = last && last.terrain === "after" ? "#2a2a1d" : "#1d2a1d";
  ctx.fillRect(0, 0, w, h);
  ctx.save(); ctx.translate(w / 2 - p[0] * scale, h / 2 + p[1] * scale); ctx.scale(scale, -scale);
  ctx.strokeStyle = "#355"; ctx.lineWidth = 1 / scale;
  for (let g = Math.floor(p[0] - 6); g <= p[0] + 6; g++) { ctx.beginPath(); ctx.moveTo(g, p[1] - 5); ctx.lineTo(g, p[1] + 5); ctx.stroke(); }
  for (let g = Math.floor(p[1] - 5); g <= p[1] + 5; g++) { ctx.beginPath(); ctx.moveTo(p[0] - 6, g); ctx.lineTo(p[0] + 6, g); ctx.stroke(); }
  ctx.save(); COURSE_LAYER.draw(ctx, { course, task: last && last.course, pose: p, scale }); ctx.restore();
  ctx.strokeStyle = "#8cf"; ctx.lineWidth = 2 / scale; ctx.beginPath();
  path.forEach((q, i) => (i ? ctx.lineTo(q[0], q[1]) : ctx.moveTo(q[0], q[1]))); ctx.stroke();
  ctx.translate(p[0], p[1]); ctx.rotate(p[2]);
  ctx.fillStyle = last && last.link === "safe_stop" ? "#f44" : "#eee";
  ctx.fillRect(-0.2, -0.155, 0.4, 0.31);          // the robot, 0.31 m wide
  ctx.fillStyle = "#111"; ctx.fillRect(0.1, -0.05, 0.1, 0.1);   // its front
  ctx.restore();
}

// Every frame: send the input (a held key between events too) and redraw.
function frame() { send(); draw(); requestAnimationFrame(frame); }
requestAnimationFrame(frame);
