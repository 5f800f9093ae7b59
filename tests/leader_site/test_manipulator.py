"""Properties the manipulator model (36)-(38) must have."""

import numpy as np

from leader_site import manipulator as m


def _M(p, q):
    M11, M12, M22 = m.inertia_matrix(p, q)
    return np.array([[M11, M12], [M12, M22]])


def _C(p, q, qd):
    return np.array(m.coriolis_matrix(p, q, qd))


def test_inertia_symmetric_positive_definite(test_b):
    rng = np.random.default_rng(0)
    for _ in range(500):
        M = _M(test_b.leader, rng.uniform(-np.pi, np.pi, 2))
        assert np.array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0


def test_mdot_minus_2c_is_skew_symmetric(test_b):
    p = test_b.leader
    rng = np.random.default_rng(1)
    for _ in range(200):
        q, qd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)
        eps = 1e-6
        M_dot = (_M(p, q + eps * qd) - _M(p, q - eps * qd)) / (2 * eps)
        S = M_dot - 2 * _C(p, q, qd)
        np.testing.assert_allclose(S, -S.T, atol=1e-9)


def _energy(p, x):
    return m.kinetic_energy(p, x[:2], x[2:]) + m.potential_energy(p, x[:2])


def test_frictionless_unforced_leader_conserves_energy(test_b):
    """RK4 on (1) with τ = 0 and no friction: a wrong Christoffel term or gravity sign drifts the energy."""
    p = test_b.leader._replace(f_v1=0.0, f_v2=0.0, f_c1=0.0, f_c2=0.0)

    def f(x):
        q, qd = x[:2], x[2:]
        g = np.array(m.gravity_torque(p, q))
        return np.concatenate([qd, np.linalg.solve(_M(p, q), -_C(p, q, qd) @ qd - g)])

    x = np.array([0.3, 1.2, 2.0, -1.5])
    e0 = _energy(p, x)
    h = 1e-4
    for _ in range(20000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert abs(_energy(p, x) - e0) < 1e-9 * max(1.0, abs(e0))
    assert abs(x[3]) > 0  # it did move


def test_friction_dissipates(test_b):
    for qd in np.random.default_rng(2).uniform(-2, 2, (100, 2)):
        f, d = map(np.array, m.friction_torque(test_b.leader, qd))
        assert qd @ f >= 0
        assert np.all(d > 0)
