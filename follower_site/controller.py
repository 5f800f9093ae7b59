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

from teleop.flnn import output_layer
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


@njit(cache=True)
def observer_rate(p, v_s, z_s, zd_s):
    """(12) ż_s = (v_s − z_s)/γ."""
    for i in range(2):
        zd_s[i] = (v_s[i] - z_s[i]) / p.gamma_s


@njit(cache=True)
def coordination_error(p, q_m_delayed, z_s, e_s):
    """(9) e_s = k_g q_m(t − d2) − z_s."""
    for i in range(2):
        e_s[i] = p.k_g * q_m_delayed[i] - z_s[i]


@njit(cache=True)
def filtered_error(p, e_s, zd_s, r_s):
    """(11) r_s = Λ_s e_s − α_s ż_s."""
    for i in range(2):
        r_s[i] = p.Lambda_s[i] * e_s[i] - p.alpha_s * zd_s[i]


@njit(cache=True)
def nn_input(qd_m_delayed, zd_s, z_s, r_s, v_y, slope, xbar):
    """x̄_s = [1, q̇_m(t − d2), ż_s, z_s, r_s, v_y, θ] ∈ R¹¹."""
    xbar[0] = 1.0
    xbar[1:3] = qd_m_delayed
    xbar[3:5] = zd_s
    xbar[5:7] = z_s
    xbar[7:9] = r_s
    xbar[9] = v_y
    xbar[10] = slope


@njit(cache=True)
def control_law(p, W_s, sigma, r_s, zd_s, parts):
    """(15) follower force and moment by parts: parts (4, 2) rows K r, NN, δ sgn, −Λ⁻¹ ż_s."""
    nn = np.empty(2)
    output_layer(W_s, sigma, nn)
    for i in range(2):
        parts[0, i] = p.K_s[i] * r_s[i]
        parts[1, i] = p.nn_on * nn[i]
        parts[2, i] = p.delta_s[i] * smooth_sign(r_s[i], p.eps_sgn)
        parts[3, i] = -zd_s[i] / p.Lambda_s[i]


@njit(cache=True)
def damping_diagonal(p, r_s, d):
    """Diagonal of −∂u_s/∂v_s through ż_s = (v_s − z_s)/γ, for the implicit step."""
    for i in range(2):
        d[i] = (p.K_s[i] * p.alpha_s
                + p.alpha_s * p.delta_s[i] * smooth_sign_slope(r_s[i], p.eps_sgn)
                + 1.0 / p.Lambda_s[i]) / p.gamma_s
