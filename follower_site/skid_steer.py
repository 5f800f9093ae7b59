"""The follower: a skid-steering mobile robot slipping on changing terrain, (2)-(6), Tables 3-4.

    (2)  q̇ = A(q) v_s + B(q) v_y,   q = [x, y, φ], v_s = [v, ω]
    (3)  A = [[cos φ, 0], [sin φ, 0], [0, 1]],   B = [−sin φ, cos φ, 0]ᵀ
    (4)  M_s v̇_s + N(v_s, v_y, θ) = u_s + f_e,   M_s = diag(m, J)
    (5)  N = P v_y + F(v_s, v_y) + g_s(θ),       P = [−m ω, 0]ᵀ
    (6)  m (v̇_y + v ω) = −F_y + f_ey

| signal | unit        | meaning                                    |
|--------|-------------|--------------------------------------------|
| x, y   | m           | position in the world frame                |
| φ      | rad         | heading                                    |
| v, ω   | m/s, rad/s  | body forward speed, yaw rate               |
| v_y    | m/s         | body lateral (slip) velocity               |
| u_s    | N, N m      | body force and yaw moment from the control |
| f_e    | N, N m      | environment force and moment               |
| f_ey   | N           | environment lateral force                  |

Friction (SPEC §2, after Kozłowski & Pazderski 2004): four wheels at (±a, ±b) with equal normal
loads N_i = m g cos θ / 4, s(x) = tanh(x/ε):
    v_xi = v − y_i ω,  v_yi = v_y + x_i ω
    F_xi = μ_r N_i s(v_xi) + μ_v v_xi,   F_yi = κ_F μ_c N_i s(v_yi) + μ_v v_yi
    F = [Σ F_xi, Σ (x_i F_yi − y_i F_xi)],   F_y = Σ F_yi
The terrain (μ_c, μ_v) switches at t_terrain_s (Table 4: 0.7, 0.6 then 0.4, 0.3 at 50 s).
"""

from typing import NamedTuple

import numpy as np

from teleop.kernels.jit import kernel
from teleop.kernels.signals import smooth_sign

# Pose and body velocities inside the follower state vector.
X, Y, PHI, V, OMEGA, V_Y = 0, 1, 2, 3, 4, 5


class SkidSteerParams(NamedTuple):
    m: float  # kg      mass (Table 3)
    J: float  # kg m²   yaw inertia (Table 3)
    a: float  # m       wheel x offset (c/2, SPEC §2)
    b: float  # m       wheel y offset (c/2)
    g: float  # m/s²
    slope_rad: float  # rad     slope θ along the heading
    mu_r: float  # -       rolling resistance
    kappa_F: float  # -       scale of the Coulomb lateral part (SPEC §2)
    eps_m_s: float  # m/s     sgn(v) ≈ tanh(v/ε)
    f_ey: float  # N       lateral environment force
    t_terrain_s: float  # s       terrain change (Table 4)
    mu_c_before: float  # -       Coulomb coefficient, t < t_terrain_s
    mu_c_after: float  # -       Coulomb coefficient, t ≥ t_terrain_s
    mu_v_before: float  # N s/m   viscous coefficient per wheel
    mu_v_after: float  # N s/m   viscous coefficient, t ≥ t_terrain_s


@kernel(inline="always")
def terrain(p, t):
    """Table 4: (μ_c, μ_v) in force at time t."""
    if t < p.t_terrain_s:
        return p.mu_c_before, p.mu_v_before
    return p.mu_c_after, p.mu_v_after


@kernel(inline="always")
def ground_forces(p, v, omega, v_y, mu_c, mu_v):
    """Wheel-ground friction F = [F_x, M_z, F_y] (resistive), and the diagonal D of
    ∂F/∂[v, ω, v_y] for the linearly implicit step; returned as the triples (F, D)."""
    n_i = p.m * p.g * np.cos(p.slope_rad) / 4.0
    F0 = F1 = F2 = 0.0
    D0 = D1 = D2 = 0.0
    for k in range(4):
        x_i = p.a if k < 2 else -p.a
        y_i = p.b if k % 2 == 0 else -p.b
        v_xi = v - y_i * omega
        v_yi = v_y + x_i * omega
        sx = smooth_sign(v_xi, p.eps_m_s)
        sy = smooth_sign(v_yi, p.eps_m_s)
        f_xi = p.mu_r * n_i * sx + mu_v * v_xi
        f_yi = p.kappa_F * mu_c * n_i * sy + mu_v * v_yi
        F0 += f_xi
        F1 += x_i * f_yi - y_i * f_xi
        F2 += f_yi
        dfx = p.mu_r * n_i * (1.0 - sx * sx) / p.eps_m_s + mu_v   # d tanh(x/ε)/dx = (1 − tanh²)/ε
        dfy = p.kappa_F * mu_c * n_i * (1.0 - sy * sy) / p.eps_m_s + mu_v
        D0 += dfx
        D1 += x_i * x_i * dfy + y_i * y_i * dfx
        D2 += dfy
    return (F0, F1, F2), (D0, D1, D2)


@kernel(inline="always")
def body_forces(p, s, u, f_e, mu_c, mu_v):
    """(4)-(6): the generalised forces on the body [m v̇, J ω̇, m v̇_y] and the friction slopes
    (see ground_forces), returned as the triples (acc, D). f_e: the environment's triple
    (f_e1, f_e2, f_ey) [N, N m, N], its force and moment of (4) and lateral force of (6)."""
    v = s[V]
    omega = s[OMEGA]
    v_y = s[V_Y]
    F, D = ground_forces(p, v, omega, v_y, mu_c, mu_v)
    grav = p.m * p.g * np.sin(p.slope_rad)            # g_s(θ) = [m g sin θ, 0]
    acc = (u[0] + f_e[0] + p.m * omega * v_y - F[0] - grav,   # (4)-(5), −P v_y = +m ω v_y
           u[1] + f_e[1] - F[1],
           -F[2] + f_e[2] - p.m * v * omega)                  # (6)
    return acc, D


@kernel(inline="always")
def pose_step(s, h):
    """(2)-(3): integrate the pose over h with the (new) body velocities."""
    c = np.cos(s[PHI])
    sn = np.sin(s[PHI])
    s[X] += h * (c * s[V] - sn * s[V_Y])
    s[Y] += h * (sn * s[V] + c * s[V_Y])
    s[PHI] += h * s[OMEGA]


@kernel
def kinetic_energy(p, s):
    """½ m (v² + v_y²) + ½ J ω² [J]."""
    return 0.5 * p.m * (s[V] * s[V] + s[V_Y] * s[V_Y]) + 0.5 * p.J * s[OMEGA] * s[OMEGA]
