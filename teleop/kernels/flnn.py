"""Functional-link neural network (FLNN), shared by both sites: (7).

    f(x) = Wᵀ σ(Vᵀ x̄) + ε,   σ = tanh ∈ R^L

V ∈ R^{b×L} is fixed, drawn once from U[-1, 1] with an explicit seed; only the output weights
Ŵ ∈ R^{L×2} adapt, by (29) at the leader and (30) at the follower.
"""

import numpy as np

from teleop.kernels.elementary import tanh
from teleop.kernels.jit import kernel

LEADER_INPUTS = 9     # x̄_m = [1, ż_s(t-d1), q̇_m, q_m, r_m]
FOLLOWER_INPUTS = 11  # x̄_s = [1, q̇_m(t-d2), ż_s, z_s, r_s, v_y, θ]


def input_weights(seed: int, n_inputs: int, n_hidden: int) -> np.ndarray:
    """Fixed input weights V (n_inputs × n_hidden) from U[-1, 1], numpy default_rng(seed)."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n_inputs, n_hidden))


def site_seeds(seed: int) -> tuple[int, int]:
    """The V seeds of the leader and the follower derived from one run seed (distinct streams)."""
    ss = np.random.SeedSequence(seed).spawn(2)
    return int(ss[0].generate_state(1)[0]), int(ss[1].generate_state(1)[0])


# A network's state is one flat vector c = [Ŵ (L × 2, row-major), σ (L,)], the law's own state:
# Ŵ_kj = c[2k + j], σ_k = c[2L + k]. The functions below index it in place (a kernel that made Ŵ
# and σ views of c at every fine step would pay two reference counts per view).
def state_size(n_hidden: int) -> int:
    """Length of a network's state [Ŵ, σ]."""
    return 3 * n_hidden


@kernel(inline="always")
def hidden_layer(V, xbar, c):
    """σ = tanh(Vᵀ x̄), written into the σ part of c; x̄ is a tuple (its length is known when
    compiling, so the inner loop unrolls), and the loop over the neurons compiles to vector
    instructions (tanh is arithmetic: teleop/kernels/elementary.py)."""
    n_hidden = V.shape[1]
    for k in range(n_hidden):
        acc = 0.0
        for i in range(len(xbar)):
            acc += V[i, k] * xbar[i]
        c[2 * n_hidden + k] = tanh(acc)


@kernel(inline="always")
def output_layer(c, n_hidden):
    """Ŵᵀ σ, returned as a pair."""
    acc0 = 0.0
    acc1 = 0.0
    for k in range(n_hidden):
        sigma = c[2 * n_hidden + k]
        acc0 += c[2 * k] * sigma
        acc1 += c[2 * k + 1] * sigma
    return acc0, acc1


@kernel(inline="always")
def adapt_weights(c, n_hidden, r, gain, eta, h):
    """One explicit step of Ŵ̇ = gain·(σ rᵀ − η ‖r‖ Ŵ): (29) with gain = k_g Γ_m, (30) with Γ_s."""
    r_norm = np.sqrt(r[0] * r[0] + r[1] * r[1])
    for k in range(n_hidden):
        sigma = c[2 * n_hidden + k]
        for j in range(2):
            c[2 * k + j] += h * gain * (sigma * r[j] - eta * r_norm * c[2 * k + j])


@kernel(inline="always")
def frobenius(c, n_hidden):
    """‖Ŵ‖_F, the scalar the paper's Figure 7 follows."""
    acc = 0.0
    for i in range(2 * n_hidden):
        acc += c[i] * c[i]
    return np.sqrt(acc)
