// The course layer of the top view: the scenario's [task] (teleop/operator/course.py), drawn in
// world metres (x east, y north: the caller's transform applied and its state saved): the centre
// line dashed, the walls and circles grey, the gates (or waypoints) green, brighter for the next
// one and dim once passed, the goal a blue ring; while the pose the leader sees overlaps an
// obstacle, a red ring round the robot. A layer {name, draw(ctx, scene)}; the scene holds
//   course   the role message's course (gates, waypoints, goal, circles, walls, line, robot_radius_m)
//   task     the newest status's "course" (contact_N, passed, marks, started_s, goal_s), or null
//   pose     [x, y, φ] the follower as delivered; scale: px per m
"use strict";

const COURSE_LAYER = { name: "course", draw(ctx, s) {
  const c = s.course;
  if (!c) return;
  const px = 1 / s.scale, passed = s.task ? s.task.passed : 0;
  ctx.lineCap = "round";
  if (c.line.length) {
    ctx.strokeStyle = "#567"; ctx.lineWidth = px; ctx.setLineDash([6 * px, 6 * px]); ctx.beginPath();
    c.line.forEach((q, i) => (i ? ctx.lineTo(q[0], q[1]) : ctx.moveTo(q[0], q[1])));
    ctx.stroke(); ctx.setLineDash([]);
  }
  ctx.strokeStyle = ctx.fillStyle = "#999";
  for (const w of c.walls) {
    ctx.lineWidth = w[4]; ctx.beginPath(); ctx.moveTo(w[0], w[1]); ctx.lineTo(w[2], w[3]); ctx.stroke();
  }
  for (const k of c.circles) { ctx.beginPath(); ctx.arc(k[0], k[1], k[2], 0, 2 * Math.PI); ctx.fill(); }
  const mark = (i) => (i < passed ? "#375" : i === passed ? "#6f8" : "#4a6");
  ctx.lineWidth = 4 * px;
  c.gates.forEach((g, i) => {
    ctx.strokeStyle = mark(i); ctx.beginPath(); ctx.moveTo(g[0], g[1]); ctx.lineTo(g[2], g[3]); ctx.stroke();
  });
  c.waypoints.forEach((w, i) => {
    ctx.strokeStyle = mark(i); ctx.beginPath(); ctx.arc(w[0], w[1], w[2], 0, 2 * Math.PI); ctx.stroke();
  });
  if (c.goal.length) {
    ctx.strokeStyle = "#48f"; ctx.beginPath(); ctx.arc(c.goal[0], c.goal[1], c.goal[2], 0, 2 * Math.PI); ctx.stroke();
  }
  if (s.task && s.task.contact_N > 0) {
    ctx.strokeStyle = "#f44"; ctx.lineWidth = 3 * px; ctx.beginPath();
    ctx.arc(s.pose[0], s.pose[1], c.robot_radius_m, 0, 2 * Math.PI); ctx.stroke();
  }
} };

// The status line of the course: the marks passed and the timer, which starts at the first mark
// and stops at the goal (t_s: the leader's time of the status).
function courseText(task, t_s) {
  const marks = `${task.passed} of ${task.marks} passed`;
  if (task.started_s === null) return `${marks}; the timer starts at the first`;
  if (task.goal_s === null) return `${marks}, ${(t_s - task.started_s).toFixed(1)} s`;
  return `goal in ${(task.goal_s - task.started_s).toFixed(1)} s, ${marks}`;
}
