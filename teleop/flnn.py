"""Functional-link neural network (FLNN), shared by both sites: (7).

    f(x) = Wᵀ σ(Vᵀ x̄) + ε,   σ = tanh ∈ R^L

V ∈ R^{b×L} is fixed, drawn once from U[-1, 1] with an explicit seed; only the output weights
Ŵ ∈ R^{L×2} adapt, by (29) at the leader and (30) at the follower.
"""

import numpy as np
from numba import njit

LEADER_INPUTS = 9     # x̄_m = [1, ż_s(t-d1), q̇_m, q_m, r_m]
FOLLOWER_INPUTS = 11  # x̄_s = [1, q̇_m(t-d2), ż_s, z_s, r_s, v_y, θ]


def input_weights(seed: int, n_inputs: int, n_hidden: int) -> np.ndarray:
    """Fixed input weights V (n_inputs × n_hidden) from U[-1, 1], numpy default_rng(seed)."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n_inputs, n_hidden))


def site_seeds(seed: int) -> tuple[int, int]:
    """The V seeds of the leader and the follower derived from one run seed (distinct streams)."""
    ss = np.random.SeedSequence(seed).spawn(2)
    return int(ss[0].generate_state(1)[0]), int(ss[1].generate_state(1)[0])


@njit(cache=True, inline='always')
def hidden_layer(V, xbar, sigma):
    """σ = tanh(Vᵀ x̄), written into sigma (L,); x̄ is a tuple (its length is known when compiling,
    so the inner loop unrolls)."""
    n_hidden = V.shape[1]
    for k in range(n_hidden):
        acc = 0.0
        for i in range(len(xbar)):
            acc += V[i, k] * xbar[i]
        sigma[k] = np.tanh(acc)


@njit(cache=True, inline='always')
def output_layer(W, sigma):
    """Ŵᵀ σ, returned as a pair."""
    acc0 = 0.0
    acc1 = 0.0
    for k in range(sigma.shape[0]):
        acc0 += W[k, 0] * sigma[k]
        acc1 += W[k, 1] * sigma[k]
    return acc0, acc1


@njit(cache=True, inline='always')
def adapt_weights(W, sigma, r, gain, eta, h):
    """One explicit step of Ŵ̇ = gain·(σ rᵀ − η ‖r‖ Ŵ): (29) with gain = k_g Γ_m, (30) with Γ_s."""
    r_norm = np.sqrt(r[0] * r[0] + r[1] * r[1])
    for k in range(W.shape[0]):
        for j in range(2):
            W[k, j] += h * gain * (sigma[k] * r[j] - eta * r_norm * W[k, j])


@njit(cache=True, inline='always')
def frobenius(W):
    """‖Ŵ‖_F, the scalar the paper's Figure 7 follows."""
    acc = 0.0
    for k in range(W.shape[0]):
        for j in range(W.shape[1]):
            acc += W[k, j] * W[k, j]
    return np.sqrt(acc)
