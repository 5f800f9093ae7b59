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

from follower_site import skid_steer as plant
from teleop.kernels.flnn import adapt_weights, frobenius, hidden_layer, output_layer
from teleop.kernels.flnn import state_size as state_size_of_network
from teleop.kernels.jit import kernel
from teleop.kernels.signals import smooth_sign, smooth_sign_slope

# The paper's law records these at each tick (after the site's u_s, f_e, ż_s, μ_c, μ_v): the
# parts of (15), e_s, r_s and ‖Ŵ_s‖_F (Figure 7).
SIGNALS = (("u_K", 2), ("u_nn", 2), ("u_delta", 2), ("u_damp", 2), ("e_s", 2), ("r_s", 2), ("W_s_norm", 1))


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


@kernel(inline="always")
def observer_rate(p, v_s, z_s):
    """(12) ż_s = (v_s − z_s)/γ, returned as a pair."""
    return (v_s[0] - z_s[0]) / p.gamma_s, (v_s[1] - z_s[1]) / p.gamma_s


@kernel(inline="always")
def coordination_error(p, q_m_delayed, z_s):
    """(9) e_s = k_g q_m(t − d2) − z_s, returned as a pair."""
    return p.k_g * q_m_delayed[0] - z_s[0], p.k_g * q_m_delayed[1] - z_s[1]


@kernel(inline="always")
def filtered_error(p, e_s, zd_s):
    """(11) r_s = Λ_s e_s − α_s ż_s, returned as a pair."""
    return (p.Lambda_s[0] * e_s[0] - p.alpha_s * zd_s[0],
            p.Lambda_s[1] * e_s[1] - p.alpha_s * zd_s[1])


@kernel(inline="always")
def nn_input(qd_m_delayed, zd_s, z_s, r_s, v_y, slope):
    """x̄_s = [1, q̇_m(t − d2), ż_s, z_s, r_s, v_y, θ] ∈ R¹¹, returned as a tuple."""
    return (1.0, qd_m_delayed[0], qd_m_delayed[1], zd_s[0], zd_s[1], z_s[0], z_s[1], r_s[0], r_s[1], v_y, slope)


@kernel(inline="always")
def control_law(p, nn, r_s, zd_s):
    """(15) follower force and moment by parts, returned as the pairs (K r, NN, δ sgn, −Λ⁻¹ ż_s);
    nn is the network's output Ŵ_sᵀ σ(V_sᵀ x̄_s)."""
    K_r = (p.K_s[0] * r_s[0], p.K_s[1] * r_s[1])
    NN = (p.nn_on * nn[0], p.nn_on * nn[1])
    d_sgn = (p.delta_s[0] * smooth_sign(r_s[0], p.eps_sgn), p.delta_s[1] * smooth_sign(r_s[1], p.eps_sgn))
    damp = (-zd_s[0] / p.Lambda_s[0], -zd_s[1] / p.Lambda_s[1])
    return K_r, NN, d_sgn, damp


@kernel(inline="always")
def damping_diagonal(p, r_s):
    """Diagonal of −∂u_s/∂v_s through ż_s = (v_s − z_s)/γ, for the implicit step."""
    return ((p.K_s[0] * p.alpha_s
             + p.alpha_s * p.delta_s[0] * smooth_sign_slope(r_s[0], p.eps_sgn)
             + 1.0 / p.Lambda_s[0]) / p.gamma_s,
            (p.K_s[1] * p.alpha_s
             + p.alpha_s * p.delta_s[1] * smooth_sign_slope(r_s[1], p.eps_sgn)
             + 1.0 / p.Lambda_s[1]) / p.gamma_s)



def state_size(p) -> int:
    """Size of the law's state c: the network's [Ŵ_s (L, 2) row-major, σ (L,) scratch] (flnn)."""
    return state_size_of_network(p.V_s.shape[1])


@kernel(inline="always")
def paper_law(p, c, pp, s, z_s, zd_s, remote, t, h, adapt, signals, first):
    """The paper's follower law over one fine step (follower_site/site.py gives the contract): (9),
    (11), the FLNN (7), (15), and (30) when adapt. remote = [q_m, q̇_m](t − d2); c = [Ŵ_s, σ]."""
    L = p.V_s.shape[1]
    q_m = (remote[0], remote[1])                       # q_m(t − d2)
    qd_m = (remote[2], remote[3])                      # q̇_m(t − d2)
    e_s = coordination_error(p, q_m, z_s)              # (9)
    r_s = filtered_error(p, e_s, zd_s)                 # (11)
    xbar = nn_input(qd_m, zd_s, z_s, r_s, s[plant.V_Y], pp.slope_rad)  # x̄_s
    hidden_layer(p.V_s, xbar, c)                       # σ(V_sᵀ x̄_s), (7)
    nn = output_layer(c, L)
    K_r, NN, d_sgn, damp = control_law(p, nn, r_s, zd_s)  # (15)
    if first:
        signals[0], signals[1] = K_r
        signals[2], signals[3] = NN
        signals[4], signals[5] = d_sgn
        signals[6], signals[7] = damp
        signals[8], signals[9] = e_s
        signals[10], signals[11] = r_s
        signals[12] = frobenius(c, L)
    dc = damping_diagonal(p, r_s)
    if adapt:
        adapt_weights(c, L, r_s, p.Gamma_s, p.eta_s, h)  # (30)
    u = (K_r[0] + NN[0] + d_sgn[0] + damp[0], K_r[1] + NN[1] + d_sgn[1] + damp[1])
    # The port: the command k_g q_m(t − d2) the law tracks, and the whole u_s it exerts.
    return u, dc, (p.k_g * q_m[0], p.k_g * q_m[1]), u, (0.0, 0.0)

@kernel(inline="always")
def braking_law(p, m, J, brake, q_ref, qd_ref, v_s):
    """The safe stop's law in place of (15) (teleop/link/supervision.py): the body velocities track
    the stop ramp k_g·[q_ref, q̇_ref] with gain brake [1/s],
        u = M (k_g q̇_ref + brake (k_g q_ref − v_s)),   M = diag(m, J),
    so the robot decelerates as the ramp does, whatever the teleoperation gains. Returns u as a pair."""
    return (m * (p.k_g * qd_ref[0] + brake * (p.k_g * q_ref[0] - v_s[0])),
            J * (p.k_g * qd_ref[1] + brake * (p.k_g * q_ref[1] - v_s[1])))


@kernel(inline="always")
def braking_damping(m, J, brake):
    """Diagonal of −∂u/∂v_s of the braking law, for the implicit step."""
    return brake * m, brake * J
