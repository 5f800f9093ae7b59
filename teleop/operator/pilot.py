"""The `course` operator: a scripted person who drives the scenario's course ([task]) through the
leader device, seeing only what reaches the leader: the follower's delivered velocity.

Each leader tick (period T), from the remote sample the leader's law uses (teleop/kernels/body.py:
z_s, ż_s of (12), delayed by d1 and held):

    v̂ = z_s + γ ż_s                      the follower's velocity (v, ω) as sent, by (12)
    x̂ += T v̂ cos φ̂,  ŷ += T v̂ sin φ̂,  φ̂ += T ω̂      dead reckoning: the pose as the leader sees it
    p  = (x̂, ŷ) + τ_lead v̂ (cos φ_p, sin φ_p),  φ_p = φ̂ + τ_lead ω̂     where the robot is by now: the
         seen pose carried on at the seen velocity for the lead time (the round trip a person allows for)
    c  = the nearest point of the centre line to p, searched from the segment reached so far on
    g  = the point L further along the centre line (its end, the goal's centre, at most)
    α  = the bearing of g from p, heading φ_p; D = its distance
    v* = V min(1, s_end / L) max(0, cos α),  ω* = 2 v* sin α / D     pure pursuit (Coulter 1992),
         slowing into turns and toward the end; |α| > π/2: turn in place at 2V/L; s_end < stop_m: stop
    I  += T ((v*, ω*) − v̂) / τ_c          a person pushing harder until the robot does what they want
    u  = clip(((v*, ω*) + I) / v_max, −1, 1),  q_d = u v_max / k_g      the mapping's last step
         (I held while u is at its stop)

q_d then drives the device through the same arm model as every other source (teleop/operator/hand.py).
The estimate ignores the lateral slip v_y, which the leader never receives; a delay that varies
holds or skips samples, which the integration counts as the ticks they were held.

| symbol    | unit  | meaning                                                          |
|-----------|-------|------------------------------------------------------------------|
| path      | m     | (n, 2) the centre line: the start, each gate's midpoint or waypoint, the goal's centre |
| V         | m/s   | cruise speed, [operator] course_speed_mps                        |
| L         | m     | look-ahead distance, [operator] course_lookahead_m               |
| stop_m    | m     | stop this far (along the line) before the end: half the goal's radius |
| τ_lead    | s     | the lead time, [operator] course_lead_s                          |
| τ_c       | s     | the correction's time constant, [operator] course_correction_s   |
| γ         | s     | the follower's observer time constant of (12)                    |
| v_max     | m/s, rad/s | full deflection's command ([operator] v_max)                |
| state     | -     | (6,) [x̂, ŷ, φ̂, k, I_v, I_ω]: the estimate, the segment reached and the correction, updated in place each tick |
"""

import math
from typing import NamedTuple

import numpy as np

from teleop.kernels.body import POS, RATE
from teleop.kernels.geometry import nearest_on_segment
from teleop.kernels.jit import kernel
from teleop.operator.mapping import device_position

X_HAT, Y_HAT, PHI_HAT, SEGMENT, I_V, I_W = 0, 1, 2, 3, 4, 5
STATE_WIDTH = 6
SEARCH = 3   # segments searched for the nearest point, from the one reached on


class PilotParams(NamedTuple):
    path: np.ndarray = np.zeros((2, 2))
    speed_mps: float = 0.0
    lookahead_m: float = 1.0
    stop_m: float = 0.0
    lead_s: float = 0.0
    correction_s: float = 1.0
    gamma_s: float = 0.0
    v_max: tuple[float, float] = (1.0, 1.0)
    k_g: float = 1.0
    state: np.ndarray = np.zeros(STATE_WIDTH)   # a fresh array per run (teleop/config/system.py: leader)


@kernel(inline="always")
def _along(path, k, cx, cy, distance):
    """The point `distance` [m] further along the path from (cx, cy) on segment k, and the path
    left after it [m]; past the end, the end and 0."""
    left = distance
    px, py = cx, cy
    n = path.shape[0]
    for j in range(k, n - 1):
        bx, by = path[j + 1, 0], path[j + 1, 1]
        seg = math.hypot(bx - px, by - py)
        if seg >= left:
            f = left / seg if seg > 0.0 else 0.0
            gx, gy = px + f * (bx - px), py + f * (by - py)
            rest = seg - left
            for i in range(j + 1, n - 1):
                rest += math.hypot(path[i + 1, 0] - path[i, 0], path[i + 1, 1] - path[i, 1])
            return gx, gy, rest
        left -= seg
        px, py = bx, by
    return path[n - 1, 0], path[n - 1, 1], 0.0


@kernel(inline="always")
def intent(pp, remote, period):
    """The pilot's q_d [rad] (a pair) for this tick, having advanced its state (pp.state) by the
    period [s] with the remote sample (z_s, ż_s)."""
    st = pp.state
    v = remote[POS] + pp.gamma_s * remote[RATE]             # (12): v_s = z_s + γ ż_s
    w = remote[POS + 1] + pp.gamma_s * remote[RATE + 1]
    phi = st[PHI_HAT]
    st[X_HAT] += period * v * math.cos(phi)
    st[Y_HAT] += period * v * math.sin(phi)
    st[PHI_HAT] = phi + period * w
    phi = st[PHI_HAT] + pp.lead_s * w
    x = st[X_HAT] + pp.lead_s * v * math.cos(phi)
    y = st[Y_HAT] + pp.lead_s * v * math.sin(phi)
    path = pp.path
    k0 = int(st[SEGMENT])
    best, k, cx, cy = math.inf, k0, x, y
    for j in range(k0, min(k0 + SEARCH, path.shape[0] - 1)):
        nx, ny, _ = nearest_on_segment(path[j, 0], path[j, 1], path[j + 1, 0], path[j + 1, 1], x, y)
        d = math.hypot(x - nx, y - ny)
        if d < best:
            best, k, cx, cy = d, j, nx, ny
    st[SEGMENT] = k
    _, _, s_end = _along(path, k, cx, cy, 0.0)
    gx, gy, _ = _along(path, k, cx, cy, pp.lookahead_m)
    dx, dy = gx - x, gy - y
    lx = math.cos(phi) * dx + math.sin(phi) * dy           # the goal point in the robot's frame
    ly = -math.sin(phi) * dx + math.cos(phi) * dy
    D = math.hypot(lx, ly)
    alpha = math.atan2(ly, lx)
    if s_end < pp.stop_m or D == 0.0:
        v_cmd, w_cmd = 0.0, 0.0
    elif abs(alpha) > 0.5 * math.pi:   # behind: turn in place at pure pursuit's rate for α = π/2
        v_cmd, w_cmd = 0.0, math.copysign(2.0 * pp.speed_mps / pp.lookahead_m, alpha)
    else:
        v_cmd = pp.speed_mps * min(1.0, s_end / pp.lookahead_m) * math.cos(alpha)
        w_cmd = 2.0 * v_cmd * math.sin(alpha) / D
    u0 = _corrected(st, I_V, v_cmd, v, pp.v_max[0], period / pp.correction_s)
    u1 = _corrected(st, I_W, w_cmd, w, pp.v_max[1], period / pp.correction_s)
    return device_position(u0, u1, pp.v_max, pp.k_g)


@kernel(inline="always")
def _corrected(st, i, wanted, seen, full, rate):
    """u ∈ [−1, 1] of one channel: (wanted + I)/full, I = st[i] moved by rate (wanted − seen)
    unless that would push u further past its stop."""
    u = (wanted + st[i]) / full
    step = rate * (wanted - seen)
    if (u < 1.0 or step < 0.0) and (u > -1.0 or step > 0.0):
        st[i] += step
    return min(1.0, max(-1.0, u))
