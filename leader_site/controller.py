"""Leader control: coordination error (8), r_m (10), control law (14), adaptation law (29).

    (8)  e_m = z_s(t − d1) − k_g q_m(t)
    (10) r_m = Λ_m e_m − α_m q̇_m
    (14) τ_m = K_m r_m + Ŵ_mᵀ σ(V_mᵀ x̄_m) + δ_m sgn(r_m) + β_m ‖q̇_m‖ r_m − Λ_m⁻¹ q̇_m
    (29) Ŵ̇_m = k_g Γ_m σ_m r_mᵀ − k_g Γ_m η_m ‖r_m‖ Ŵ_m
         x̄_m = [1, ż_s(t − d1)ᵀ, q̇_mᵀ, q_mᵀ, r_mᵀ]ᵀ ∈ R⁹

K_m, Λ_m, δ_m are diagonal and stored as their diagonals; Γ_m = Γ_m I is a scalar (Table 5).
With `nn_on = 0`, δ_m = 0 and β_m = 0 this is the P+d law of SPEC §8.
"""

from typing import NamedTuple

import numpy as np

from teleop.kernels.body import FORCE
from teleop.kernels.flnn import adapt_weights, frobenius, hidden_layer, output_layer
from teleop.kernels.flnn import state_size as state_size_of_network
from teleop.kernels.jit import kernel
from teleop.kernels.signals import smooth_sign, smooth_sign_slope

# The paper's law records these at each tick (after the site's τ_m, τ_h): the parts of (14), e_m,
# r_m and ‖Ŵ_m‖_F (Figure 7).
SIGNALS = (("tau_K", 2), ("tau_nn", 2), ("tau_delta", 2), ("tau_damp", 2), ("e_m", 2), ("r_m", 2), ("W_m_norm", 1))


class LeaderControlParams(NamedTuple):
    K_m: np.ndarray       # (2,) N m       diagonal of K_m (the paper's K_pm)
    Lambda_m: np.ndarray  # (2,) 1/s·…     diagonal of Λ_m
    delta_m: np.ndarray   # (2,) N m       diagonal of δ_m
    Gamma_m: float        # adaptation gain, Γ_m = Γ_m I
    eta_m: float          # σ-modification (leakage) gain
    alpha_m: float        # s              damping coefficient α_m
    beta_m: float         # N m s²/rad²    nonlinear damping β_m
    k_g: float            # (m/s)/rad      leader position → follower velocity scale
    eps_sgn: float        # sgn(r) ≈ tanh(r/ε)
    nn_on: float          # 1: the FLNN acts; 0: P+d baseline
    V_m: np.ndarray       # (9, L) fixed FLNN input weights


@kernel(inline="always")
def coordination_error(p, z_s_delayed, q_m):
    """(8) e_m = z_s(t − d1) − k_g q_m, returned as a pair."""
    return z_s_delayed[0] - p.k_g * q_m[0], z_s_delayed[1] - p.k_g * q_m[1]


@kernel(inline="always")
def filtered_error(p, e_m, qd_m):
    """(10) r_m = Λ_m e_m − α_m q̇_m, returned as a pair."""
    return (p.Lambda_m[0] * e_m[0] - p.alpha_m * qd_m[0],
            p.Lambda_m[1] * e_m[1] - p.alpha_m * qd_m[1])


@kernel(inline="always")
def nn_input(zd_s_delayed, qd_m, q_m, r_m):
    """x̄_m = [1, ż_s(t − d1), q̇_m, q_m, r_m] ∈ R⁹, returned as a tuple."""
    return (1.0, zd_s_delayed[0], zd_s_delayed[1], qd_m[0], qd_m[1], q_m[0], q_m[1], r_m[0], r_m[1])


@kernel(inline="always")
def control_law(p, nn, r_m, qd_m):
    """(14) leader torque by parts, returned as the pairs (K r, NN, δ sgn, damping); nn is the
    network's output Ŵ_mᵀ σ(V_mᵀ x̄_m).

    The damping part is β_m ‖q̇_m‖ r_m − Λ_m⁻¹ q̇_m. τ_m is the sum of the parts.
    """
    qd_norm = np.sqrt(qd_m[0] * qd_m[0] + qd_m[1] * qd_m[1])
    K_r = (p.K_m[0] * r_m[0], p.K_m[1] * r_m[1])
    NN = (p.nn_on * nn[0], p.nn_on * nn[1])
    d_sgn = (p.delta_m[0] * smooth_sign(r_m[0], p.eps_sgn), p.delta_m[1] * smooth_sign(r_m[1], p.eps_sgn))
    damp = (p.beta_m * qd_norm * r_m[0] - qd_m[0] / p.Lambda_m[0],
            p.beta_m * qd_norm * r_m[1] - qd_m[1] / p.Lambda_m[1])
    return K_r, NN, d_sgn, damp


@kernel(inline="always")
def damping_diagonal(p, r_m, qd_m):
    """Diagonal of −∂τ_m/∂q̇_m (through r_m's −α_m q̇_m and the damping row), for the implicit step.

    The radial part of β_m ‖q̇_m‖ r_m, −β_m q̇_i r_i/‖q̇_m‖, has either sign and stays explicit, so the
    diagonal never falls below K_m α_m + Λ_m⁻¹ (tests/leader_site/test_controller.py checks the rest
    against a finite difference).
    """
    qd_norm = np.sqrt(qd_m[0] * qd_m[0] + qd_m[1] * qd_m[1])
    return (p.K_m[0] * p.alpha_m
            + p.alpha_m * p.delta_m[0] * smooth_sign_slope(r_m[0], p.eps_sgn)
            + p.beta_m * qd_norm * p.alpha_m
            + 1.0 / p.Lambda_m[0],
            p.K_m[1] * p.alpha_m
            + p.alpha_m * p.delta_m[1] * smooth_sign_slope(r_m[1], p.eps_sgn)
            + p.beta_m * qd_norm * p.alpha_m
            + 1.0 / p.Lambda_m[1])


@kernel(inline="always")
def adaptation_gain(p):
    """The scalar k_g Γ_m in front of (29)."""
    return p.k_g * p.Gamma_m



def state_size(p) -> int:
    """Size of the law's state c: the network's [Ŵ_m (L, 2) row-major, σ (L,) scratch] (flnn)."""
    return state_size_of_network(p.V_m.shape[1])


@kernel(inline="always")
def paper_law(p, c, q, qd, remote, t, h, adapt, signals, first):
    """The paper's leader law over one fine step (leader_site/site.py gives the contract): (8),
    (10), the FLNN (7), (14), and (29) when adapt. remote = [z_s, ż_s](t − d1); c = [Ŵ_m, σ]."""
    L = p.V_m.shape[1]
    z_s = (remote[0], remote[1])                       # z_s(t − d1)
    zd_s = (remote[2], remote[3])                      # ż_s(t − d1)
    e_m = coordination_error(p, z_s, q)                # (8)
    r_m = filtered_error(p, e_m, qd)                   # (10)
    xbar = nn_input(zd_s, qd, q, r_m)                  # x̄_m
    hidden_layer(p.V_m, xbar, c)                       # σ(V_mᵀ x̄_m), (7)
    nn = output_layer(c, L)
    K_r, NN, d_sgn, damp = control_law(p, nn, r_m, qd)  # (14)
    if first:
        signals[0], signals[1] = K_r
        signals[2], signals[3] = NN
        signals[4], signals[5] = d_sgn
        signals[6], signals[7] = damp
        signals[8], signals[9] = e_m
        signals[10], signals[11] = r_m
        signals[12] = frobenius(c, L)
    dc = damping_diagonal(p, r_m, qd)
    if adapt:
        adapt_weights(c, L, r_m, adaptation_gain(p), p.eta_m, h)  # (29)
    tau = (K_r[0] + NN[0] + d_sgn[0] + damp[0], K_r[1] + NN[1] + d_sgn[1] + damp[1])
    # The channel's force at this port: the follower's, as it arrives (the law does not use it).
    return tau, dc, (remote[FORCE], remote[FORCE + 1]), (0.0, 0.0)
