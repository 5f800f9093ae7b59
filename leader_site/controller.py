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

from teleop.flnn import hidden_layer, output_layer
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


@njit(cache=True)
def coordination_error(p, z_s_delayed, q_m, e_m):
    """(8) e_m = z_s(t − d1) − k_g q_m."""
    for i in range(2):
        e_m[i] = z_s_delayed[i] - p.k_g * q_m[i]


@njit(cache=True)
def filtered_error(p, e_m, qd_m, r_m):
    """(10) r_m = Λ_m e_m − α_m q̇_m."""
    for i in range(2):
        r_m[i] = p.Lambda_m[i] * e_m[i] - p.alpha_m * qd_m[i]


@njit(cache=True)
def nn_input(zd_s_delayed, qd_m, q_m, r_m, xbar):
    """x̄_m = [1, ż_s(t − d1), q̇_m, q_m, r_m] ∈ R⁹."""
    xbar[0] = 1.0
    xbar[1:3] = zd_s_delayed
    xbar[3:5] = qd_m
    xbar[5:7] = q_m
    xbar[7:9] = r_m


@njit(cache=True)
def control_law(p, W_m, sigma, r_m, qd_m, parts):
    """(14) leader torque, returned by parts: parts (4, 2) rows K r, NN, δ sgn, damping.

    The damping row is β_m ‖q̇_m‖ r_m − Λ_m⁻¹ q̇_m. τ_m is the sum of the rows.
    """
    qd_norm = np.sqrt(qd_m[0] * qd_m[0] + qd_m[1] * qd_m[1])
    nn = np.empty(2)
    output_layer(W_m, sigma, nn)
    for i in range(2):
        parts[0, i] = p.K_m[i] * r_m[i]
        parts[1, i] = p.nn_on * nn[i]
        parts[2, i] = p.delta_m[i] * smooth_sign(r_m[i], p.eps_sgn)
        parts[3, i] = p.beta_m * qd_norm * r_m[i] - qd_m[i] / p.Lambda_m[i]


@njit(cache=True)
def damping_diagonal(p, r_m, qd_m, d):
    """Diagonal of −∂τ_m/∂q̇_m (through r_m's −α_m q̇_m and the damping row), for the implicit step."""
    qd_norm = np.sqrt(qd_m[0] * qd_m[0] + qd_m[1] * qd_m[1])
    for i in range(2):
        d[i] = (p.K_m[i] * p.alpha_m
                + p.alpha_m * p.delta_m[i] * smooth_sign_slope(r_m[i], p.eps_sgn)
                + p.beta_m * qd_norm * p.alpha_m
                + 1.0 / p.Lambda_m[i])


@njit(cache=True)
def adaptation_gain(p):
    """The scalar k_g Γ_m in front of (29)."""
    return p.k_g * p.Gamma_m

