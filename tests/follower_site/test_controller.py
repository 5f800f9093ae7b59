"""The follower controller: observer (12)-(13), (9), (11), law (15) against hand-computed values and
its sign conventions. Per-axis parameters differ and k_g, Λ_s ≠ 1, so a swapped index, a lost k_g or
Λ for Λ⁻¹ changes the numbers.
"""

import numpy as np
import pytest

from follower_site import controller as ctl

EPS = 1e-3


def _params(**changes) -> ctl.FollowerControlParams:
    p = ctl.FollowerControlParams(
        gamma_s=0.1, K_s=np.array([30.0, 20.0]), Lambda_s=np.array([2.0, 0.5]),
        delta_s=np.array([0.001, 0.003]), Gamma_s=5.0, eta_s=0.5, alpha_s=0.125, k_g=2.0,
        eps_sgn=EPS, nn_on=1.0, V_s=np.zeros((11, 10)))
    return p._replace(**changes)


def _force(p, nn, r_s, zd_s):
    """u_s, the sum of (15)'s parts."""
    return tuple(sum(part[i] for part in ctl.control_law(p, nn, r_s, zd_s)) for i in range(2))


def test_observer_12_by_hand():
    """ż_s = (v_s − z_s)/γ: v_s = (1, 0.5), z_s = (0.8, 0.6), γ = 0.1 → (2, −1)."""
    assert ctl.observer_rate(_params(), (1.0, 0.5), (0.8, 0.6)) == pytest.approx((2.0, -1.0), rel=1e-14)


def test_observer_is_a_first_order_low_pass_and_13_is_its_derivative():
    """Stepping (12) with v_s held: z_s relaxes to v_s as (1 − h/γ)^k, the discrete exp(−t/γ); along any
    trajectory the change of ż_s is (13), z̈_s = (v̇_s − ż_s)/γ (exactly, for an explicit step)."""
    p = _params()
    h, v, z = 1e-3, (1.0, -2.0), (0.0, 0.0)
    for _ in range(300):  # 3 γ
        zd = ctl.observer_rate(p, v, z)
        z = (z[0] + h * zd[0], z[1] + h * zd[1])
    np.testing.assert_allclose(z, np.array(v) * (1 - (1 - h / p.gamma_s) ** 300), rtol=1e-12)
    assert abs(z[0] - v[0] * (1 - np.exp(-3.0))) < 0.01   # ≈ 95 % of the way after 3 γ

    rng = np.random.default_rng(5)
    for _ in range(50):
        v0, z0, vdot = (tuple(rng.uniform(-1, 1, 2)) for _ in range(3))
        zd0 = ctl.observer_rate(p, v0, z0)
        v1 = tuple(v0[i] + h * vdot[i] for i in range(2))
        z1 = tuple(z0[i] + h * zd0[i] for i in range(2))
        zd1 = ctl.observer_rate(p, v1, z1)
        zdd = [(zd1[i] - zd0[i]) / h for i in range(2)]
        np.testing.assert_allclose(zdd, [(vdot[i] - zd0[i]) / p.gamma_s for i in range(2)], rtol=1e-8, atol=1e-8)


def test_control_law_15_by_hand():
    """v_s = (1, 0.5), z_s = (0.8, 0.6), q_m(t − d2) = (0.5, 0.2), NN output (0.1, −0.05):
        ż_s = (2, −1),  e_s = 2·(0.5, 0.2) − z_s = (0.2, −0.2)
        r_s = (2·0.2 − 0.125·2, 0.5·(−0.2) + 0.125·1) = (0.15, 0.025)
        K_s r_s = (4.5, 0.5);  δ_s sgn(r_s) = (0.001, 0.003)  (r/ε = 150, 25: saturated)
        −Λ_s⁻¹ ż_s = (−1, 2);  u_s = (3.601, 2.453)
    """
    p = _params()
    zd = ctl.observer_rate(p, (1.0, 0.5), (0.8, 0.6))
    e_s = ctl.coordination_error(p, (0.5, 0.2), (0.8, 0.6))
    assert e_s == pytest.approx((0.2, -0.2), rel=1e-14)
    r_s = ctl.filtered_error(p, e_s, zd)
    assert r_s == pytest.approx((0.15, 0.025), rel=1e-12)
    K_r, NN, d_sgn, damp = ctl.control_law(p, (0.1, -0.05), r_s, zd)
    assert K_r == pytest.approx((4.5, 0.5), rel=1e-12)
    assert NN == (0.1, -0.05)
    assert d_sgn == pytest.approx((0.001, 0.003), rel=1e-14)
    assert damp == pytest.approx((-1.0, 2.0), rel=1e-14)
    assert _force(p, (0.1, -0.05), r_s, zd) == pytest.approx((3.601, 2.453), rel=1e-12)


def test_sign_conventions():
    """The scaled leader ahead of z_s (e_s > 0) drives the robot forward; at zero error the force
    opposes the filtered acceleration ż_s (the damping dissipates)."""
    p = _params(nn_on=0.0)
    rng = np.random.default_rng(4)
    for _ in range(200):
        z = tuple(rng.uniform(-1, 1, 2))
        q_ahead = tuple((z[i] + rng.uniform(0.01, 1.0)) / p.k_g for i in range(2))
        r_s = ctl.filtered_error(p, ctl.coordination_error(p, q_ahead, z), (0.0, 0.0))
        assert all(u > 0 for u in _force(p, (0.0, 0.0), r_s, (0.0, 0.0)))
        zd = tuple(rng.uniform(-3, 3, 2))
        u = _force(p, (0.0, 0.0), ctl.filtered_error(p, (0.0, 0.0), zd), zd)
        assert all(u[i] * zd[i] < 0 for i in range(2)), (zd, u)


def test_without_nn_and_delta_it_is_the_pd_baseline():
    """SPEC §8: u_s = K_s Λ_s e_s − B_s ż_s with B_s = K_s α_s + Λ_s⁻¹."""
    p = _params(nn_on=0.0, delta_s=np.zeros(2))
    e_s, zd = (0.3, -0.7), (1.1, 0.4)
    u = _force(p, (5.0, 5.0), ctl.filtered_error(p, e_s, zd), zd)
    B = p.K_s * p.alpha_s + 1.0 / p.Lambda_s
    np.testing.assert_allclose(u, p.K_s * p.Lambda_s * np.array(e_s) - B * np.array(zd), rtol=1e-14)


def test_nn_input_order():
    """x̄_s = [1, q̇_m(t − d2), ż_s, z_s, r_s, v_y, θ] ∈ R¹¹."""
    x = ctl.nn_input((2.0, 3.0), (4.0, 5.0), (6.0, 7.0), (8.0, 9.0), 10.0, 11.0)
    assert x == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0)


@pytest.mark.parametrize("v_s, z_s, e_s", [
    ((1.0, 0.5), (0.8, 0.6), (0.2, -0.2)),             # r far from 0
    ((0.5, 0.3), (0.5, 0.3), (0.0003, -0.0002)),       # r within ε of 0: the δ slopes count
])
def test_damping_diagonal_against_a_finite_difference(v_s, z_s, e_s):
    """damping_diagonal = −∂u_s/∂v_s on the diagonal (through ż_s = (v_s − z_s)/γ), NN output held."""
    p = _params()
    nn = (0.2, -0.1)

    def u(v):
        zd = ctl.observer_rate(p, v, z_s)
        return np.array(_force(p, nn, ctl.filtered_error(p, e_s, zd), zd))

    step = 1e-9
    fd = np.empty(2)
    for i in range(2):
        up, dn = list(v_s), list(v_s)
        up[i] += step
        dn[i] -= step
        fd[i] = -(u(tuple(up))[i] - u(tuple(dn))[i]) / (2 * step)
    r_s = ctl.filtered_error(p, e_s, ctl.observer_rate(p, v_s, z_s))
    diag = np.array(ctl.damping_diagonal(p, r_s))
    np.testing.assert_allclose(diag, fd, rtol=1e-6)
    assert np.all(diag >= (p.K_s * p.alpha_s + 1.0 / p.Lambda_s) / p.gamma_s)
