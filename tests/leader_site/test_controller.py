"""The leader controller (8), (10), (14), (29) against hand-computed values and its sign conventions.

The parameters differ per axis and k_g, Λ_m ≠ 1, so a swapped index, a lost k_g or a Λ where Λ⁻¹
belongs changes the numbers.
"""

import numpy as np
import pytest

from leader_site import controller as ctl

EPS = 1e-3


def _params(**changes) -> ctl.LeaderControlParams:
    p = ctl.LeaderControlParams(
        K_m=np.array([1.8, 2.5]), Lambda_m=np.array([2.0, 0.5]), delta_m=np.array([0.002, 0.004]),
        Gamma_m=0.1, eta_m=5.5, alpha_m=0.25, beta_m=0.05, k_g=2.0, eps_sgn=EPS, nn_on=1.0,
        V_m=np.zeros((9, 10)))
    return p._replace(**changes)


def _torque(p, nn, r_m, qd_m):
    """τ_m, the sum of (14)'s parts."""
    return tuple(sum(part[i] for part in ctl.control_law(p, nn, r_m, qd_m)) for i in range(2))


def test_coordination_and_filtered_error_by_hand():
    p = _params()
    e_m = ctl.coordination_error(p, (0.5, 1.0), (0.1, 0.3))       # (8) z_s(t − d1) − k_g q_m
    assert e_m == pytest.approx((0.5 - 2 * 0.1, 1.0 - 2 * 0.3), rel=1e-15)
    r_m = ctl.filtered_error(p, (0.3, 0.4), (0.4, -0.3))          # (10) Λ_m e_m − α_m q̇_m
    assert r_m == pytest.approx((2.0 * 0.3 - 0.25 * 0.4, 0.5 * 0.4 + 0.25 * 0.3), rel=1e-15)


def test_control_law_14_by_hand():
    """z_s(t − d1) = (0.5, 1), q_m = (0.1, 0.3), q̇_m = (0.4, −0.3) (‖q̇_m‖ = 0.5), NN output (0.01, −0.02):
        e_m = (0.3, 0.4),  r_m = (2·0.3 − 0.25·0.4, 0.5·0.4 + 0.25·0.3) = (0.5, 0.275)
        K_m r_m = (0.9, 0.6875);  δ_m sgn(r_m) = (0.002, 0.004)  (r/ε = 500, 275: saturated)
        β_m ‖q̇_m‖ r_m − Λ_m⁻¹ q̇_m = (0.0125 − 0.2, 0.006875 + 0.6) = (−0.1875, 0.606875)
        τ_m = (0.7245, 1.278375)
    """
    p = _params()
    qd = (0.4, -0.3)
    r_m = ctl.filtered_error(p, ctl.coordination_error(p, (0.5, 1.0), (0.1, 0.3)), qd)
    assert r_m == pytest.approx((0.5, 0.275), rel=1e-14)
    K_r, NN, d_sgn, damp = ctl.control_law(p, (0.01, -0.02), r_m, qd)
    assert K_r == pytest.approx((0.9, 0.6875), rel=1e-14)
    assert NN == (0.01, -0.02)
    assert d_sgn == pytest.approx((0.002, 0.004), rel=1e-14)
    assert damp == pytest.approx((-0.1875, 0.606875), rel=1e-14)
    assert _torque(p, (0.01, -0.02), r_m, qd) == pytest.approx((0.7245, 1.278375), rel=1e-14)


def test_robust_term_is_smoothed_sign_of_r():
    """δ_m sgn(r_m) with sgn = tanh(r/ε): zero at r = 0, δ tanh(1) at r = ε, odd."""
    p = _params()
    _, _, d_sgn, _ = ctl.control_law(p, (0.0, 0.0), (0.0, EPS), (0.0, 0.0))
    assert d_sgn == pytest.approx((0.0, 0.004 * np.tanh(1.0)), abs=1e-18)
    _, _, d_neg, _ = ctl.control_law(p, (0.0, 0.0), (-0.0, -EPS), (0.0, 0.0))
    assert d_neg[1] == -d_sgn[1]


def test_sign_conventions():
    """The follower ahead of the scaled leader (e_m > 0) pulls the device forward; at zero error the
    torque opposes the device's velocity (the damping dissipates), whatever the direction."""
    p = _params(nn_on=0.0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = tuple(rng.uniform(-1, 1, 2))
        ahead = tuple(2.0 * q[i] + rng.uniform(0.01, 1.0) for i in range(2))
        r_m = ctl.filtered_error(p, ctl.coordination_error(p, ahead, q), (0.0, 0.0))
        assert all(t > 0 for t in _torque(p, (0.0, 0.0), r_m, (0.0, 0.0)))
        qd = tuple(rng.uniform(-3, 3, 2))
        r_m = ctl.filtered_error(p, (0.0, 0.0), qd)
        tau = _torque(p, (0.0, 0.0), r_m, qd)
        assert all(tau[i] * qd[i] < 0 for i in range(2)), (qd, tau)


def test_without_nn_delta_beta_it_is_the_pd_baseline():
    """SPEC §8: τ_m = K_m Λ_m e_m − B_m q̇_m with B_m = K_m α_m + Λ_m⁻¹."""
    p = _params(nn_on=0.0, delta_m=np.zeros(2), beta_m=0.0)
    e_m, qd = (0.3, -0.7), (1.1, 0.4)
    tau = _torque(p, (5.0, 5.0), ctl.filtered_error(p, e_m, qd), qd)   # the NN output is ignored
    B = p.K_m * p.alpha_m + 1.0 / p.Lambda_m
    np.testing.assert_allclose(tau, p.K_m * p.Lambda_m * np.array(e_m) - B * np.array(qd), rtol=1e-14)


def test_nn_input_order():
    """x̄_m = [1, ż_s(t − d1), q̇_m, q_m, r_m] ∈ R⁹."""
    x = ctl.nn_input((2.0, 3.0), (4.0, 5.0), (6.0, 7.0), (8.0, 9.0))
    assert x == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0)


def test_adaptation_gain_is_k_g_Gamma_m():
    """(29) carries k_g in front of Γ_m (the follower's (30) does not)."""
    assert ctl.adaptation_gain(_params()) == 2.0 * 0.1


@pytest.mark.parametrize("state", [
    ((0.3, -0.2), (0.8, -1.1)),                  # r far from 0: the δ slopes vanish
    ((0.0002, -0.0001), (0.0004, 0.0003)),       # r within ε of 0: the δ slopes dominate
])
def test_damping_diagonal_against_a_finite_difference(state):
    """damping_diagonal = −∂τ_m/∂q̇_m on the diagonal, the NN output held (the implicit step treats
    the network explicitly). β_m ‖q̇_m‖ r_m also has a radial part −β_m q̇_i r_i/‖q̇_m‖, of
    either sign, that the diagonal leaves out (explicit); it is added back here by name."""
    p = _params()
    e_m, qd = state
    nn = (0.03, -0.01)

    def tau(qd_):
        return np.array(_torque(p, nn, ctl.filtered_error(p, e_m, qd_), qd_))

    step = 1e-8
    fd = np.empty(2)
    for i in range(2):
        up, dn = list(qd), list(qd)
        up[i] += step
        dn[i] -= step
        fd[i] = -(tau(tuple(up))[i] - tau(tuple(dn))[i]) / (2 * step)
    r_m = ctl.filtered_error(p, e_m, qd)
    radial = -p.beta_m * np.array(qd) * np.array(r_m) / np.hypot(*qd)
    diag = np.array(ctl.damping_diagonal(p, r_m, qd))
    np.testing.assert_allclose(diag + radial, fd, rtol=1e-6)
    assert np.all(diag >= p.K_m * p.alpha_m + 1.0 / p.Lambda_m)   # the linear damping B_m of SPEC §7
