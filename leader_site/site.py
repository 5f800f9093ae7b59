"""The leader site step: plant (1) and controller (14), (29) integrated over one exchange period.

One call of `leader_tick` is what a leader does between two network exchanges. The in-process
runner and the networked leader process both call it, so they compute the same numbers.

State x = [q1, q2, q̇1, q̇2] (rad, rad/s); Ŵ_m (L, 2). The remote sample is what the leader
holds of the follower: [z_s, ż_s](t − d1), zero before the first sample arrives.

Integration: linearly implicit Euler at the fine step h. The controller's damping, Λ_m⁻¹ and the
friction make the joint-2 pole reach −D/θ4 ≈ −3000 1/s (SPEC §7), so the velocity update solves
    (M + h D) Δq̇ = h (τ_m + τ_h − C q̇ − g − F(q̇)),   D = −∂(τ_m − F)/∂q̇ (diagonal)
which is stable at any h and first-order accurate; positions then use the new velocity.
"""

import numpy as np
from numba import njit

from leader_site import controller as ctl
from leader_site import manipulator as plant
from teleop.flnn import adapt_weights, frobenius, hidden_layer, output_layer
from teleop.signals import window_value

# Signals logged at the start of each tick, in this order (name, width).
LOG_FIELDS = (
    ("tau_m", 2), ("tau_K", 2), ("tau_nn", 2), ("tau_delta", 2), ("tau_damp", 2),
    ("tau_h", 2), ("e_m", 2), ("r_m", 2), ("W_m_norm", 1),
)
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


@njit(cache=True, inline='always')
def leader_tick(x, W_m, remote, t0, h, n_sub, pp, pc, tau_h_windows, adapt, hold_damping, log):
    """Advance the leader by n_sub fine steps of h seconds from time t0.

    x (4,) and W_m (L, 2) are updated in place; remote (4,) = [z_s, ż_s](t − d1);
    adapt: False freezes (29) (no learning from predicted data); hold_damping [N m s/rad]: extra
    damping −b q̇_m on the device while the link is down (0 otherwise; teleop/supervision.py);
    log (LOG_WIDTH,) receives the signals at t0.
    """
    V_m = pc.V_m
    sigma = np.empty(W_m.shape[0])
    gain = ctl.adaptation_gain(pc)
    # Vectors of R² are pairs (tuples) here: no array is made, viewed or copied per fine step.
    for step in range(n_sub):
        t = t0 + step * h
        q = (x[0], x[1])
        qd = (x[2], x[3])
        z_s = (remote[0], remote[1])                       # z_s(t − d1)
        zd_s = (remote[2], remote[3])                      # ż_s(t − d1)
        e_m = ctl.coordination_error(pc, z_s, q)           # (8)
        r_m = ctl.filtered_error(pc, e_m, qd)              # (10)
        xbar = ctl.nn_input(zd_s, qd, q, r_m)              # x̄_m
        hidden_layer(V_m, xbar, sigma)                     # σ(V_mᵀ x̄_m), (7)
        nn = output_layer(W_m, sigma)
        K_r, NN, d_sgn, damp = ctl.control_law(pc, nn, r_m, qd)  # (14)
        damp = (damp[0] - hold_damping * qd[0], damp[1] - hold_damping * qd[1])
        tau_h = window_value(tau_h_windows, t)
        M11, M12, M22 = plant.inertia_matrix(pp, q)        # (36)
        C = plant.coriolis_matrix(pp, q, qd)               # (37)
        g = plant.gravity_torque(pp, q)                    # (38)
        f, df = plant.friction_torque(pp, qd)
        tau_0 = K_r[0] + NN[0] + d_sgn[0] + damp[0]
        tau_1 = K_r[1] + NN[1] + d_sgn[1] + damp[1]
        rhs0 = tau_0 + tau_h[0] - (C[0][0] * qd[0] + C[0][1] * qd[1]) - g[0] - f[0]  # (1)
        rhs1 = tau_1 + tau_h[1] - (C[1][0] * qd[0] + C[1][1] * qd[1]) - g[1] - f[1]
        if step == 0:
            _log(log, K_r, NN, d_sgn, damp, tau_h, e_m, r_m, frobenius(W_m))
        dc = ctl.damping_diagonal(pc, r_m, qd)
        a00 = M11 + h * (dc[0] + df[0] + hold_damping)
        a11 = M22 + h * (dc[1] + df[1] + hold_damping)
        a01 = M12
        det = a00 * a11 - a01 * a01
        dq0 = h * (a11 * rhs0 - a01 * rhs1) / det
        dq1 = h * (a00 * rhs1 - a01 * rhs0) / det
        if adapt:
            adapt_weights(W_m, sigma, r_m, gain, pc.eta_m, h)  # (29)
        x[2] += dq0
        x[3] += dq1
        x[0] += h * x[2]
        x[1] += h * x[3]


@njit(cache=True, inline='always')
def _log(log, K_r, NN, d_sgn, damp, tau_h, e_m, r_m, W_norm):
    log[0], log[1] = K_r[0] + NN[0] + d_sgn[0] + damp[0], K_r[1] + NN[1] + d_sgn[1] + damp[1]   # τ_m
    log[2], log[3] = K_r
    log[4], log[5] = NN
    log[6], log[7] = d_sgn
    log[8], log[9] = damp
    log[10], log[11] = tau_h
    log[12], log[13] = e_m
    log[14], log[15] = r_m
    log[16] = W_norm


@njit(cache=True)
def outgoing(x, out):
    """The leader's state message body: [q_m, q̇_m] (4,)."""
    for i in range(4):
        out[i] = x[i]


@njit(cache=True)
def own_motion(x):
    """The leader's motion in the units of its remote signal z_s, for the link supervisor (whose
    leader-side stop holds the device where it is, so this only fills the slot): k_g-free q̇_m,
    returned as a pair."""
    return x[2], x[3]
