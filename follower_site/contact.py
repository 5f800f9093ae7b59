"""The follower's contact with the course's obstacles: a penalty contact, the robot a disc of
radius R, each obstacle a capsule (a segment with a radius: a circle is a segment of zero length, a
wall one with half its thickness), summed into the environment force of (4) and (6).

Per obstacle, with c the obstacle's point nearest to the robot's centre p, d = |p − c|, n̂ the
unit normal from the robot toward the obstacle, t̂ = (−n̂_y, n̂_x):

    δ   = R + ρ − d                          penetration [m] (contact while δ > 0)
    δ̇   = ṗ · n̂                              its rate (ṗ the centre's world velocity)
    F_n = max(0, k δ + c_n δ̇)                normal force [N], pushing along −n̂: it never pulls
    v_t = ṗ · t̂ + R ω                        slip of the robot's contact point p + R n̂ along t̂
    F_t = −clip(c_n v_t, −μ F_n, μ F_n)       wall friction [N] along t̂: viscous, capped by Coulomb
    F   = −F_n n̂ + F_t t̂,   M = R F_t         the world force on the robot and its yaw moment

and, in the body frame of (4)-(6), f_e += [F · e_x, M], f_ey += F · e_y (e_x = (cos φ, sin φ),
e_y = (−sin φ, cos φ)). The contact injects no energy: with U = ½ k δ², the power F·ṗ + M ω plus
U̇ is −c_n δ̇² while F_n = k δ + c_n δ̇, k δ δ̇ ≤ 0 while clipped (δ̇ < 0 then), plus F_t v_t ≤ 0
(docs/model.md, section 10). The lateral part goes into f_ey of (6): left out, a wall pushing
sideways on a slipping robot would do work that no energy stored accounts for.

Units: obstacles (n, 5) rows [x_a, y_a, x_b, y_b, ρ] in m; k N/m, c_n N s/m, μ -, R m.
"""

import math
from typing import NamedTuple

import numpy as np

from teleop.kernels.geometry import nearest_on_segment
from teleop.kernels.jit import kernel

NO_OBSTACLES = np.zeros((0, 5))


class ContactParams(NamedTuple):
    obstacles: np.ndarray = NO_OBSTACLES   # (n, 5) capsules [x_a, y_a, x_b, y_b, ρ] [m]
    radius_m: float = 0.0                  # R, the robot's disc
    stiffness_N_m: float = 0.0             # k
    damping_N_s_m: float = 0.0             # c_n (and the friction's viscous slope)
    friction: float = 0.0                  # μ


@kernel(inline="always")
def contact_force(cp, x, y, phi, v, omega, v_y):
    """The contact of the robot at pose (x, y, φ) with body velocities (v, ω, v_y):
    ((f_e1, f_e2, f_ey) body-frame force, moment, lateral force [N, N m, N]; F_n the normal
    forces' sum [N]; (n_x, n_y) the unit normal toward the obstacle of the largest F_n, (0, 0)
    without contact). Exactly zeros without obstacles, computing nothing."""
    if cp.obstacles.shape[0] == 0:
        return (0.0, 0.0, 0.0), 0.0, (0.0, 0.0)
    c = math.cos(phi)
    s = math.sin(phi)
    px_dot = c * v - s * v_y                  # (2)-(3): the centre's world velocity
    py_dot = s * v + c * v_y
    R = cp.radius_m
    fx = fy = moment = total = 0.0
    nx_max = ny_max = 0.0
    strongest = 0.0
    for i in range(cp.obstacles.shape[0]):
        ob = cp.obstacles[i]
        cx, cy, _ = nearest_on_segment(ob[0], ob[1], ob[2], ob[3], x, y)
        dx = cx - x
        dy = cy - y
        d = math.sqrt(dx * dx + dy * dy)
        depth = R + ob[4] - d
        if depth <= 0.0 or d == 0.0:   # apart; or the centre on the obstacle's core (no normal)
            continue
        nx = dx / d
        ny = dy / d
        f_n = max(0.0, cp.stiffness_N_m * depth + cp.damping_N_s_m * (px_dot * nx + py_dot * ny))
        v_t = px_dot * -ny + py_dot * nx + R * omega
        cap = cp.friction * f_n
        f_t = -min(cap, max(-cap, cp.damping_N_s_m * v_t))
        fx += -f_n * nx - f_t * ny
        fy += -f_n * ny + f_t * nx
        moment += R * f_t
        total += f_n
        if f_n > strongest:
            strongest, nx_max, ny_max = f_n, nx, ny
    return (c * fx + s * fy, moment, -s * fx + c * fy), total, (nx_max, ny_max)
