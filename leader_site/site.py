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
from teleop.flnn import adapt_weights, frobenius, hidden_layer
from teleop.signals import window_value

# Signals logged at the start of each tick, in this order (name, width).
LOG_FIELDS = (
    ("tau_m", 2), ("tau_K", 2), ("tau_nn", 2), ("tau_delta", 2), ("tau_damp", 2),
    ("tau_h", 2), ("e_m", 2), ("r_m", 2), ("W_m_norm", 1),
)
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


@njit(cache=True)
def leader_tick(x, W_m, remote, t0, h, n_sub, pp, pc, tau_h_windows, adapt, hold_damping, log):
    """Advance the leader by n_sub fine steps of h seconds from time t0.

    x (4,) and W_m (L, 2) are updated in place; remote (4,) = [z_s, ż_s](t − d1);
    adapt: False freezes (29) (no learning from predicted data); hold_damping [N m s/rad]: extra
    damping −b q̇_m on the device while the link is down (0 otherwise; teleop/supervision.py);
    log (LOG_WIDTH,) receives the signals at t0.
    """
    n_hidden = W_m.shape[0]
    M = np.empty((2, 2))
    C = np.empty((2, 2))
    g = np.empty(2)
    f = np.empty(2)
    df = np.empty(2)
    dc = np.empty(2)
    e_m = np.empty(2)
    r_m = np.empty(2)
    xbar = np.empty(9)
    sigma = np.empty(n_hidden)
    parts = np.empty((4, 2))
    tau_h = np.empty(2)
    rhs = np.empty(2)
    gain = ctl.adaptation_gain(pc)
    for step in range(n_sub):
        t = t0 + step * h
        q = x[0:2]
        qd = x[2:4]
        ctl.coordination_error(pc, remote[0:2], q, e_m)   # (8)
        ctl.filtered_error(pc, e_m, qd, r_m)               # (10)
        ctl.nn_input(remote[2:4], qd, q, r_m, xbar)
        hidden_layer(pc.V_m, xbar, sigma)                  # σ(V_mᵀ x̄_m), (7)
        ctl.control_law(pc, W_m, sigma, r_m, qd, parts)    # (14)
        parts[3, 0] -= hold_damping * qd[0]
        parts[3, 1] -= hold_damping * qd[1]
        window_value(tau_h_windows, t, tau_h)
        plant.inertia(pp, q, M)                            # (36)
        plant.coriolis(pp, q, qd, C)                       # (37)
        plant.gravity(pp, q, g)                            # (38)
        plant.friction(pp, qd, f, df)
        for i in range(2):
            tau_i = parts[0, i] + parts[1, i] + parts[2, i] + parts[3, i]
            rhs[i] = tau_i + tau_h[i] - (C[i, 0] * qd[0] + C[i, 1] * qd[1]) - g[i] - f[i]  # (1)
        if step == 0:
            _log(log, parts, tau_h, e_m, r_m, W_m)
        ctl.damping_diagonal(pc, r_m, qd, dc)
        a00 = M[0, 0] + h * (dc[0] + df[0] + hold_damping)
        a11 = M[1, 1] + h * (dc[1] + df[1] + hold_damping)
        a01 = M[0, 1]
        det = a00 * a11 - a01 * a01
        dq0 = h * (a11 * rhs[0] - a01 * rhs[1]) / det
        dq1 = h * (a00 * rhs[1] - a01 * rhs[0]) / det
        if adapt:
            adapt_weights(W_m, sigma, r_m, gain, pc.eta_m, h)  # (29)
        x[2] += dq0
        x[3] += dq1
        x[0] += h * x[2]
        x[1] += h * x[3]


@njit(cache=True)
def _log(log, parts, tau_h, e_m, r_m, W_m):
    for i in range(2):
        log[i] = parts[0, i] + parts[1, i] + parts[2, i] + parts[3, i]
        log[2 + i] = parts[0, i]
        log[4 + i] = parts[1, i]
        log[6 + i] = parts[2, i]
        log[8 + i] = parts[3, i]
        log[10 + i] = tau_h[i]
        log[12 + i] = e_m[i]
        log[14 + i] = r_m[i]
    log[16] = frobenius(W_m)



@njit(cache=True)
def outgoing(x, out):
    """The leader's state message body: [q_m, q̇_m] (4,)."""
    out[0:4] = x[0:4]


@njit(cache=True)
def own_motion(x):
    """The leader's motion in the units of its remote signal z_s, for the link supervisor (whose
    leader-side stop holds the device where it is, so this only fills the slot): k_g-free q̇_m."""
    return x[2:4].copy()
