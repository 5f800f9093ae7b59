"""Plane geometry shared by the follower's contact (follower_site/contact.py), the course pilot
(teleop/operator/pilot.py) and the task metrics (teleop/results/task.py): one nearest point on a
segment, so the contact, the pilot and the deviation metric measure distance the same way.

Points are pairs (x, y) [m] in the world frame; a segment is its two ends a, b.
"""

import math

from teleop.kernels.jit import kernel


@kernel(inline="always")
def nearest_on_segment(ax, ay, bx, by, px, py):
    """(cx, cy, u): the point c = a + u (b − a) of segment ab nearest to p, u ∈ [0, 1] (a
    segment of zero length is its point a, u = 0)."""
    dx = bx - ax
    dy = by - ay
    ll = dx * dx + dy * dy
    u = 0.0
    if ll > 0.0:
        u = ((px - ax) * dx + (py - ay) * dy) / ll
        u = min(1.0, max(0.0, u))
    return ax + u * dx, ay + u * dy, u


@kernel
def polyline_distances(path, points, out):
    """out[i] = the distance [m] of points[i] (n, 2) to the polyline path (k ≥ 1, 2): its nearest
    segment's nearest point (a path of one point: the distance to it)."""
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        best = math.inf
        for k in range(max(1, path.shape[0] - 1)):
            j = min(k + 1, path.shape[0] - 1)
            cx, cy, _ = nearest_on_segment(path[k, 0], path[k, 1], path[j, 0], path[j, 1], px, py)
            best = min(best, math.hypot(px - cx, py - cy))
        out[i] = best
