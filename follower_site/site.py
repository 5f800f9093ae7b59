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
from teleop.flnn import adapt_weights, frobenius, hidden_layer, output_layer
from teleop.signals import window_value

STATE_WIDTH = 8
LOG_FIELDS = (
    ("u_s", 2), ("u_K", 2), ("u_nn", 2), ("u_delta", 2), ("u_damp", 2),
    ("f_e", 2), ("e_s", 2), ("r_s", 2), ("zdot_s", 2), ("mu_c", 1), ("mu_v", 1), ("W_s_norm", 1),
)
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


@njit(cache=True, inline='always')
def follower_tick(s, W_s, remote, t0, h, n_sub, pp, pc, f_e_windows, adapt, brake, log):
    """Advance the follower by n_sub fine steps of h seconds from time t0.

    s (8,) and W_s (L, 2) are updated in place; remote (4,) = [q_m, q̇_m](t − d2);
    adapt: False freezes (30); log (LOG_WIDTH,) receives the signals at t0.
    brake [1/s]: 0 normally; during a safe stop (teleop/supervision.py) the gain of the braking
    law that replaces (15): the body velocities track the stop ramp k_g·remote,
        u = M (k_g q̇_ref + brake (k_g q_ref − v_s)),   M = diag(m, J),
    so the robot decelerates as the ramp does, whatever the teleoperation gains.
    """
    V_s = pc.V_s
    sigma = np.empty(W_s.shape[0])
    # Vectors are pairs (tuples) here: no array is made, viewed or copied per fine step.
    for step in range(n_sub):
        t = t0 + step * h
        v_s = (s[plant.V], s[plant.OMEGA])
        z = (s[6], s[7])
        q_m = (remote[0], remote[1])                       # q_m(t − d2)
        qd_m = (remote[2], remote[3])                      # q̇_m(t − d2)
        zd = ctl.observer_rate(pc, v_s, z)                 # (12)
        e_s = ctl.coordination_error(pc, q_m, z)           # (9)
        r_s = ctl.filtered_error(pc, e_s, zd)              # (11)
        xbar = ctl.nn_input(qd_m, zd, z, r_s, s[plant.V_Y], pp.slope_rad)  # x̄_s
        hidden_layer(V_s, xbar, sigma)                     # σ(V_sᵀ x̄_s), (7)
        nn = output_layer(W_s, sigma)
        K_r, NN, d_sgn, damp = ctl.control_law(pc, nn, r_s, zd)  # (15)
        if brake > 0.0:
            K_r = (pp.m * (pc.k_g * qd_m[0] + brake * (pc.k_g * q_m[0] - v_s[0])),
                   pp.J * (pc.k_g * qd_m[1] + brake * (pc.k_g * q_m[1] - v_s[1])))
            NN = d_sgn = damp = (0.0, 0.0)
        u = (K_r[0] + NN[0] + d_sgn[0] + damp[0], K_r[1] + NN[1] + d_sgn[1] + damp[1])
        f_e = window_value(f_e_windows, t)
        mu_c, mu_v = plant.terrain(pp, t)                  # Table 4
        acc, dg = plant.body_forces(pp, s, u, f_e, mu_c, mu_v)  # (4)-(6)
        if step == 0:
            _log(log, u, K_r, NN, d_sgn, damp, f_e, e_s, r_s, zd, mu_c, mu_v, frobenius(W_s))
        if brake > 0.0:
            dc = (brake * pp.m, brake * pp.J)
        else:
            dc = ctl.damping_diagonal(pc, r_s)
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


@njit(cache=True, inline='always')
def _log(log, u, K_r, NN, d_sgn, damp, f_e, e_s, r_s, zd, mu_c, mu_v, W_norm):
    log[0], log[1] = u
    log[2], log[3] = K_r
    log[4], log[5] = NN
    log[6], log[7] = d_sgn
    log[8], log[9] = damp
    log[10], log[11] = f_e
    log[12], log[13] = e_s
    log[14], log[15] = r_s
    log[16], log[17] = zd
    log[18] = mu_c
    log[19] = mu_v
    log[20] = W_norm


@njit(cache=True)
def outgoing(s, pc, out):
    """The follower's state message body: [z_s, ż_s] (4,), ż_s by (12)."""
    out[0], out[1] = s[6], s[7]
    out[2], out[3] = ctl.observer_rate(pc, (s[plant.V], s[plant.OMEGA]), (s[6], s[7]))


@njit(cache=True)
def own_motion(s, pc):
    """What the robot does, in the units of its remote signal q_m: v_s / k_g. A safe stop ramps
    the reference down from here (teleop/supervision.py). Returned as a pair."""
    return s[plant.V] / pc.k_g, s[plant.OMEGA] / pc.k_g
