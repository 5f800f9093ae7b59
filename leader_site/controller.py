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
from numba import njit

from teleop.signals import smooth_sign, smooth_sign_slope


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


@njit(cache=True, inline='always')
def coordination_error(p, z_s_delayed, q_m):
    """(8) e_m = z_s(t − d1) − k_g q_m, returned as a pair."""
    return z_s_delayed[0] - p.k_g * q_m[0], z_s_delayed[1] - p.k_g * q_m[1]


@njit(cache=True, inline='always')
def filtered_error(p, e_m, qd_m):
    """(10) r_m = Λ_m e_m − α_m q̇_m, returned as a pair."""
    return (p.Lambda_m[0] * e_m[0] - p.alpha_m * qd_m[0],
            p.Lambda_m[1] * e_m[1] - p.alpha_m * qd_m[1])


@njit(cache=True, inline='always')
def nn_input(zd_s_delayed, qd_m, q_m, r_m):
    """x̄_m = [1, ż_s(t − d1), q̇_m, q_m, r_m] ∈ R⁹, returned as a tuple."""
    return (1.0, zd_s_delayed[0], zd_s_delayed[1], qd_m[0], qd_m[1], q_m[0], q_m[1], r_m[0], r_m[1])


@njit(cache=True, inline='always')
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


@njit(cache=True, inline='always')
def damping_diagonal(p, r_m, qd_m):
    """Diagonal of −∂τ_m/∂q̇_m (through r_m's −α_m q̇_m and the damping row), for the implicit step."""
    qd_norm = np.sqrt(qd_m[0] * qd_m[0] + qd_m[1] * qd_m[1])
    return (p.K_m[0] * p.alpha_m
            + p.alpha_m * p.delta_m[0] * smooth_sign_slope(r_m[0], p.eps_sgn)
            + p.beta_m * qd_norm * p.alpha_m
            + 1.0 / p.Lambda_m[0],
            p.K_m[1] * p.alpha_m
            + p.alpha_m * p.delta_m[1] * smooth_sign_slope(r_m[1], p.eps_sgn)
            + p.beta_m * qd_norm * p.alpha_m
            + 1.0 / p.Lambda_m[1])


@njit(cache=True, inline='always')
def adaptation_gain(p):
    """The scalar k_g Γ_m in front of (29)."""
    return p.k_g * p.Gamma_m

