"""Follower control: observer (12)-(13), coordination error (9), r_s (11), law (15), adaptation (30).

    (12) ż_s = (v_s − z_s)/γ            (13) z̈_s = (v̇_s − ż_s)/γ, its derivative
    (9)  e_s = k_g q_m(t − d2) − z_s(t)
    (11) r_s = Λ_s e_s − α_s ż_s
    (15) u_s = K_s r_s + Ŵ_sᵀ σ(V_sᵀ x̄_s) + δ_s sgn(r_s) − Λ_s⁻¹ ż_s
    (30) Ŵ̇_s = Γ_s σ_s r_sᵀ − Γ_s η_s ‖r_s‖ Ŵ_s
         x̄_s = [1, q̇_m(t − d2)ᵀ, ż_sᵀ, z_sᵀ, r_sᵀ, v_y, θ]ᵀ ∈ R¹¹

z_s is a first-order low-pass of the body velocity v_s; ż_s, the "filtered acceleration", is what
receives the damping. With `nn_on = 0` and δ_s = 0 this is the P+d law of SPEC §8.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from teleop.signals import smooth_sign, smooth_sign_slope


class FollowerControlParams(NamedTuple):
    gamma_s: float        # s       observer time constant γ of (12)
    K_s: np.ndarray       # (2,)    diagonal of K_s (the paper's K_ps)
    Lambda_s: np.ndarray  # (2,)    diagonal of Λ_s
    delta_s: np.ndarray   # (2,)    diagonal of δ_s
    Gamma_s: float        # adaptation gain, Γ_s = Γ_s I
    eta_s: float          # σ-modification gain
    alpha_s: float        # s       damping coefficient α_s
    k_g: float            # (m/s)/rad
    eps_sgn: float        # sgn(r) ≈ tanh(r/ε)
    nn_on: float          # 1: the FLNN acts; 0: P+d baseline
    V_s: np.ndarray       # (11, L) fixed FLNN input weights


@njit(cache=True, inline='always')
def observer_rate(p, v_s, z_s):
    """(12) ż_s = (v_s − z_s)/γ, returned as a pair."""
    return (v_s[0] - z_s[0]) / p.gamma_s, (v_s[1] - z_s[1]) / p.gamma_s


@njit(cache=True, inline='always')
def coordination_error(p, q_m_delayed, z_s):
    """(9) e_s = k_g q_m(t − d2) − z_s, returned as a pair."""
    return p.k_g * q_m_delayed[0] - z_s[0], p.k_g * q_m_delayed[1] - z_s[1]


@njit(cache=True, inline='always')
def filtered_error(p, e_s, zd_s):
    """(11) r_s = Λ_s e_s − α_s ż_s, returned as a pair."""
    return (p.Lambda_s[0] * e_s[0] - p.alpha_s * zd_s[0],
            p.Lambda_s[1] * e_s[1] - p.alpha_s * zd_s[1])


@njit(cache=True, inline='always')
def nn_input(qd_m_delayed, zd_s, z_s, r_s, v_y, slope):
    """x̄_s = [1, q̇_m(t − d2), ż_s, z_s, r_s, v_y, θ] ∈ R¹¹, returned as a tuple."""
    return (1.0, qd_m_delayed[0], qd_m_delayed[1], zd_s[0], zd_s[1], z_s[0], z_s[1], r_s[0], r_s[1], v_y, slope)


@njit(cache=True, inline='always')
def control_law(p, nn, r_s, zd_s):
    """(15) follower force and moment by parts, returned as the pairs (K r, NN, δ sgn, −Λ⁻¹ ż_s);
    nn is the network's output Ŵ_sᵀ σ(V_sᵀ x̄_s)."""
    K_r = (p.K_s[0] * r_s[0], p.K_s[1] * r_s[1])
    NN = (p.nn_on * nn[0], p.nn_on * nn[1])
    d_sgn = (p.delta_s[0] * smooth_sign(r_s[0], p.eps_sgn), p.delta_s[1] * smooth_sign(r_s[1], p.eps_sgn))
    damp = (-zd_s[0] / p.Lambda_s[0], -zd_s[1] / p.Lambda_s[1])
    return K_r, NN, d_sgn, damp


@njit(cache=True, inline='always')
def damping_diagonal(p, r_s):
    """Diagonal of −∂u_s/∂v_s through ż_s = (v_s − z_s)/γ, for the implicit step."""
    return ((p.K_s[0] * p.alpha_s
             + p.alpha_s * p.delta_s[0] * smooth_sign_slope(r_s[0], p.eps_sgn)
             + 1.0 / p.Lambda_s[0]) / p.gamma_s,
            (p.K_s[1] * p.alpha_s
             + p.alpha_s * p.delta_s[1] * smooth_sign_slope(r_s[1], p.eps_sgn)
             + 1.0 / p.Lambda_s[1]) / p.gamma_s)
