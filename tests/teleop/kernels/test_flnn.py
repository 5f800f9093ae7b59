"""The FLNN (7) and its adaptation step (29)/(30): shapes, the seeded fixed V, one step by hand."""

import numpy as np
import pytest

from teleop.kernels import flnn


def test_input_weights_shapes_range_and_seed():
    """V ∈ R^{b×L} from numpy default_rng(seed).uniform(−1, 1) (SPEC §6): same seed, same V."""
    V_m = flnn.input_weights(7, flnn.LEADER_INPUTS, 10)
    V_s = flnn.input_weights(7, flnn.FOLLOWER_INPUTS, 10)
    assert V_m.shape == (9, 10) and V_s.shape == (11, 10)
    np.testing.assert_array_equal(V_m, flnn.input_weights(7, 9, 10))
    np.testing.assert_array_equal(V_m, np.random.default_rng(7).uniform(-1.0, 1.0, (9, 10)))
    assert not np.array_equal(V_m, flnn.input_weights(8, 9, 10))
    big = flnn.input_weights(0, 100, 100)
    assert -1.0 <= big.min() < -0.99 and 0.99 < big.max() < 1.0
    assert abs(big.mean()) < 0.02 and big.var() == pytest.approx(1 / 3, rel=0.03)   # U[−1, 1]


def test_site_seeds_are_distinct_and_reproducible():
    seeds = [flnn.site_seeds(s) for s in range(50)]
    assert seeds == [flnn.site_seeds(s) for s in range(50)]
    assert all(m != s for m, s in seeds)
    assert len({x for pair in seeds for x in pair}) == 100


def _state(W: np.ndarray, sigma) -> np.ndarray:
    """A network's state c = [Ŵ row-major, σ] (teleop/kernels/flnn.py)."""
    return np.concatenate([np.asarray(W, float).ravel(), np.asarray(sigma, float)])


def test_layers_against_numpy():
    """σ = tanh(Vᵀ x̄) ∈ R^L and the output Ŵᵀ σ ∈ R², through the flat state [Ŵ, σ]."""
    rng = np.random.default_rng(2)
    for n_in, xbar_len in ((flnn.LEADER_INPUTS, 9), (flnn.FOLLOWER_INPUTS, 11)):
        V = flnn.input_weights(3, n_in, 10)
        xbar = tuple(rng.uniform(-2, 2, xbar_len))
        W = rng.normal(size=(10, 2))
        c = _state(W, np.full(10, np.nan))
        assert c.size == flnn.state_size(10)
        flnn.hidden_layer(V, xbar, c)
        sigma = np.tanh(V.T @ np.array(xbar))
        np.testing.assert_allclose(c[20:], sigma, rtol=1e-14)
        np.testing.assert_array_equal(c[:20], W.ravel())   # the weights untouched
        np.testing.assert_allclose(flnn.output_layer(c, 10), W.T @ sigma, rtol=1e-14)


def test_one_adaptation_step_by_hand():
    """Ŵ⁺ = Ŵ + h·gain·(σ rᵀ − η ‖r‖ Ŵ) with σ = (0.5, −1), r = (3, 4) (‖r‖ = 5), η = 0.1, gain = 2,
    h = 0.01, Ŵ = [[1, 0], [0, −2]]:
        σ rᵀ = [[1.5, 2], [−3, −4]],  η‖r‖Ŵ = [[0.5, 0], [0, −1]],  difference [[1, 2], [−3, −3]]
        Ŵ⁺ = Ŵ + 0.02 · difference = [[1.02, 0.04], [−0.06, −2.06]]
    """
    c = _state([[1.0, 0.0], [0.0, -2.0]], [0.5, -1.0])
    flnn.adapt_weights(c, 2, (3.0, 4.0), 2.0, 0.1, 0.01)
    np.testing.assert_allclose(c[:4], [1.02, 0.04, -0.06, -2.06], rtol=1e-14)
    np.testing.assert_array_equal(c[4:], [0.5, -1.0])


def test_adaptation_leaks_toward_zero_without_excitation():
    """σ = 0: the σ-modification alone shrinks Ŵ by (1 − h·gain·η‖r‖); r = 0: Ŵ does not move."""
    W0 = np.random.default_rng(1).normal(size=(10, 2))
    c = _state(W0, np.zeros(10))
    flnn.adapt_weights(c, 10, (0.6, -0.8), 5.0, 0.5, 1e-3)
    np.testing.assert_allclose(c[:20], W0.ravel() * (1 - 1e-3 * 5.0 * 0.5 * 1.0), rtol=1e-14)
    c = _state(W0, np.ones(10))
    flnn.adapt_weights(c, 10, (0.0, 0.0), 5.0, 0.5, 1e-3)
    np.testing.assert_array_equal(c[:20], W0.ravel())


def test_frobenius():
    """‖Ŵ‖_F of the weights only (σ, the rest of the state, does not count)."""
    c = _state(np.arange(20.0).reshape(10, 2), np.full(10, 1e6))
    assert flnn.frobenius(c, 10) == pytest.approx(np.linalg.norm(np.arange(20.0)), rel=1e-14)
