// The top view: the follower's world, drawn as an ordered list of layers over a camera that
// follows the follower as delivered. A layer is {name, draw(ctx, scene)}; it draws in world metres
// (x east, y north: y up on the screen, the robot's heading φ counter-clockwise from x), with the
// camera's transform already applied and the canvas state saved around it. A new layer (a course's
// gates and obstacles) is one more entry: view.add(layer, before) puts it under the named layer.
//
// The scene each layer gets:
//   pose     [x, y, φ] the follower as delivered to the leader (its delayed velocity integrated)
//   path     [[x, y, zone], ...] the delivered pose's path so far, zone 0 or 1 the terrain it was on
//   truth    null, or [x, y, φ] the follower's own pose (the experimenter's ghost)
//   trail    [[x, y], ...] the ghost's path since it was switched on
//   link     the leader's link state; terrain: 0 before [follower] t_terrain_s, 1 after
//   scale    px per m; view: {x0, y0, x1, y1} the world rectangle on the canvas
// and any other key the page puts in the scene (a course's geometry, say), as it is.
"use strict";

const ZONES = ["#7fc97f", "#fdc086"];          // the path's colour on each terrain (the legend's)
const GROUND = ["#1d2a1d", "#2a261d"];         // the ground under the robot now
const ROBOT = { half_length: 0.155, half_width: 0.155 };   // [follower] a, b (Table 3: c = 0.31 m)

function body(ctx, pose, fill, stroke) {
  ctx.translate(pose[0], pose[1]); ctx.rotate(pose[2]);
  const a = ROBOT.half_length, b = ROBOT.half_width;
  ctx.beginPath();
  ctx.moveTo(a, b); ctx.lineTo(-a, b); ctx.lineTo(-a, -b); ctx.lineTo(a, -b); ctx.lineTo(1.6 * a, 0); ctx.closePath();
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.stroke(); }
}

const LAYERS = [
  { name: "ground", draw(ctx, s) {
    ctx.fillStyle = GROUND[s.terrain];
    ctx.fillRect(s.view.x0, s.view.y0, s.view.x1 - s.view.x0, s.view.y1 - s.view.y0);
  } },
  { name: "grid", draw(ctx, s) {   // 1 m squares
    ctx.strokeStyle = "#355"; ctx.lineWidth = 1 / s.scale; ctx.beginPath();
    for (let g = Math.floor(s.view.x0); g <= s.view.x1; g++) { ctx.moveTo(g, s.view.y0); ctx.lineTo(g, s.view.y1); }
    for (let g = Math.floor(s.view.y0); g <= s.view.y1; g++) { ctx.moveTo(s.view.x0, g); ctx.lineTo(s.view.x1, g); }
    ctx.stroke();
  } },
  { name: "path", draw(ctx, s) {   // the delivered path, a run of segments per terrain zone
    ctx.lineWidth = 3 / s.scale; ctx.lineJoin = "round";
    for (let i = 1; i < s.path.length; i++) {
      const p = s.path[i - 1], q = s.path[i];
      ctx.strokeStyle = ZONES[q[2]];
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
    }
  } },
  { name: "ghost", draw(ctx, s) {   // the ground truth, outlined, with its own trail
    if (!s.truth) return;
    ctx.setLineDash([4 / s.scale, 4 / s.scale]); ctx.lineWidth = 1.5 / s.scale; ctx.strokeStyle = "#c9f";
    ctx.beginPath();
    s.trail.forEach((q, i) => (i ? ctx.lineTo(q[0], q[1]) : ctx.moveTo(q[0], q[1])));
    ctx.stroke();
    body(ctx, s.truth, "rgba(200, 150, 255, 0.25)", "#c9f");
  } },
  { name: "robot", draw(ctx, s) {   // the follower as delivered: red in a safe stop
    ctx.lineWidth = 1 / s.scale;
    body(ctx, s.pose, s.link === "safe_stop" ? "#f44" : s.link === "ok" ? "#eee" : "#fb3", "#111");
  } },
];

class TopView {
  constructor(canvas, scale = 60) {
    this.canvas = canvas; this.ctx = canvas.getContext("2d"); this.scale = scale;   // px per m
    this.layers = LAYERS.slice();
  }

  add(layer, before) {
    const i = this.layers.findIndex((l) => l.name === before);
    this.layers.splice(i < 0 ? this.layers.length : i, 0, layer);
  }

  draw(scene) {
    const ctx = this.ctx, w = this.canvas.width, h = this.canvas.height, k = this.scale, p = scene.pose;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, w, h);
    // The camera: the delivered robot at the centre, y up.
    ctx.setTransform(k, 0, 0, -k, w / 2 - p[0] * k, h / 2 + p[1] * k);
    const s = { ...scene, scale: k,
                view: { x0: p[0] - w / 2 / k, x1: p[0] + w / 2 / k, y0: p[1] - h / 2 / k, y1: p[1] + h / 2 / k } };
    for (const layer of this.layers) { ctx.save(); layer.draw(ctx, s); ctx.restore(); }
  }
}
