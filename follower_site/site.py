"""The follower site step: plant (2)-(6), observer (12), control (15) and adaptation (30) over
one exchange period.

The in-process runner and the networked follower process both call `follower_tick`.

State s = [x, y, φ, v, ω, v_y, z_s1, z_s2]; Ŵ_s (L, 2). The remote sample is what the follower
holds of the leader: [q_m, q̇_m](t − d2), zero before the first sample arrives.

Integration: linearly implicit Euler at the fine step h. Through ż_s = (v_s − z_s)/γ the
control damping is (K_s α_s + Λ_s⁻¹)/γ, about 4700 N s/m in Test B at s6, a yaw pole near
−7000 1/s; each body velocity therefore solves (M + h D) Δv = h · force with D the diagonal of
the control and friction slopes. Pose and observer use explicit steps (their poles are slow).
"""

import numpy as np
from numba import njit

from follower_site import controller as ctl
from follower_site import skid_steer as plant
from teleop.flnn import adapt_weights, frobenius, hidden_layer
from teleop.signals import window_value

STATE_WIDTH = 8
LOG_FIELDS = (
    ("u_s", 2), ("u_K", 2), ("u_nn", 2), ("u_delta", 2), ("u_damp", 2),
    ("f_e", 2), ("e_s", 2), ("r_s", 2), ("zdot_s", 2), ("mu_c", 1), ("mu_v", 1), ("W_s_norm", 1),
)
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


@njit(cache=True)
def follower_tick(s, W_s, remote, t0, h, n_sub, pp, pc, f_e_windows, adapt, brake, log):
    """Advance the follower by n_sub fine steps of h seconds from time t0.

    s (8,) and W_s (L, 2) are updated in place; remote (4,) = [q_m, q̇_m](t − d2);
    adapt: False freezes (30); log (LOG_WIDTH,) receives the signals at t0.
    brake [1/s]: 0 normally; during a safe stop (teleop/supervision.py) the gain of the braking
    law that replaces (15): the body velocities track the stop ramp k_g·remote,
        u = M (k_g q̇_ref + brake (k_g q_ref − v_s)),   M = diag(m, J),
    so the robot decelerates as the ramp does, whatever the teleoperation gains.
    """
    n_hidden = W_s.shape[0]
    zd = np.empty(2)
    e_s = np.empty(2)
    r_s = np.empty(2)
    xbar = np.empty(11)
    sigma = np.empty(n_hidden)
    parts = np.empty((4, 2))
    u = np.empty(2)
    f_e = np.empty(2)
    acc = np.empty(3)
    dc = np.empty(2)
    dg = np.empty(3)
    for step in range(n_sub):
        t = t0 + step * h
        v_s = s[3:5]
        z = s[6:8]
        ctl.observer_rate(pc, v_s, z, zd)                  # (12)
        ctl.coordination_error(pc, remote[0:2], z, e_s)    # (9)
        ctl.filtered_error(pc, e_s, zd, r_s)               # (11)
        ctl.nn_input(remote[2:4], zd, z, r_s, s[plant.V_Y], pp.slope_rad, xbar)
        hidden_layer(pc.V_s, xbar, sigma)                  # σ(V_sᵀ x̄_s), (7)
        ctl.control_law(pc, W_s, sigma, r_s, zd, parts)    # (15)
        if brake > 0.0:
            for i in range(2):
                mass = pp.m if i == 0 else pp.J
                parts[0, i] = mass * (pc.k_g * remote[2 + i] + brake * (pc.k_g * remote[i] - v_s[i]))
                parts[1, i] = parts[2, i] = parts[3, i] = 0.0
        for i in range(2):
            u[i] = parts[0, i] + parts[1, i] + parts[2, i] + parts[3, i]
        window_value(f_e_windows, t, f_e)
        mu_c, mu_v = plant.terrain(pp, t)                  # Table 4
        plant.body_rhs(pp, s, u, f_e, mu_c, mu_v, acc, dg)  # (4)-(6)
        if step == 0:
            _log(log, u, parts, f_e, e_s, r_s, zd, mu_c, mu_v, W_s)
        if brake > 0.0:
            dc[0], dc[1] = brake * pp.m, brake * pp.J
        else:
            ctl.damping_diagonal(pc, r_s, dc)
        dv = h * acc[0] / (pp.m + h * (dc[0] + dg[0]))
        dw = h * acc[1] / (pp.J + h * (dc[1] + dg[1]))
        dvy = h * acc[2] / (pp.m + h * dg[2])
        if adapt:
            adapt_weights(W_s, sigma, r_s, pc.Gamma_s, pc.eta_s, h)  # (30)
        s[6] += h * zd[0]
        s[7] += h * zd[1]
        s[plant.V] += dv
        s[plant.OMEGA] += dw
        s[plant.V_Y] += dvy
        plant.pose_step(s, h)                              # (2)-(3)


@njit(cache=True)
def _log(log, u, parts, f_e, e_s, r_s, zd, mu_c, mu_v, W_s):
    for i in range(2):
        log[i] = u[i]
        log[2 + i] = parts[0, i]
        log[4 + i] = parts[1, i]
        log[6 + i] = parts[2, i]
        log[8 + i] = parts[3, i]
        log[10 + i] = f_e[i]
        log[12 + i] = e_s[i]
        log[14 + i] = r_s[i]
        log[16 + i] = zd[i]
    log[18] = mu_c
    log[19] = mu_v
    log[20] = frobenius(W_s)


@njit(cache=True)
def outgoing(s, pc, out):
    """The follower's state message body: [z_s, ż_s] (4,), ż_s by (12)."""
    out[0:2] = s[6:8]
    ctl.observer_rate(pc, s[3:5], s[6:8], out[2:4])


@njit(cache=True)
def own_motion(s, pc):
    """What the robot does, in the units of its remote signal q_m: v_s / k_g. A safe stop ramps
    the reference down from here (teleop/supervision.py)."""
    return s[3:5] / pc.k_g
