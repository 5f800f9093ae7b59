"""leader_tick against the integration of its parts, and its implicit step's damping diagonal against
a finite difference of the control law and friction."""

import numpy as np
import pytest

from leader_site import controller as ctl
from leader_site import manipulator as plant
from leader_site import site
from teleop.config import system
from teleop.kernels.body import REMOTE_WIDTH
from teleop.kernels.signals import held_value, window_value
from teleop.link.exchange import ticks
from teleop.operator.hand import HandParams, hand_torque
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER

H = 5e-4


@pytest.fixture(scope="module")
def leader(test_b):
    """Test B s2 leader, with k_g = 1.5 so that a lost or doubled k_g shows."""
    ls = system.leader(system.spec(test_b, "s2", "B", 3, 1.0))
    return ls.plant, ls.control._replace(k_g=1.5), ls.operator_rows


FIELDS = site.LOG_FIELDS + ctl.SIGNALS   # the site's log, then the paper's law's signals


def _matrices(pp, q, qd):
    M11, M12, M22 = plant.inertia_matrix(pp, q)
    return np.array([[M11, M12], [M12, M22]]), np.array(plant.coriolis_matrix(pp, q, qd))


def _operator_torque(sp, windows, t, q, qd):
    """τ_h and its implicit-step damping: the script's windows, or the arm toward the rows' q_d."""
    if sp.hand_live:
        tau_h, dh = hand_torque(sp.hand, held_value(windows, t), q, qd)
        return np.array(tau_h), np.array(dh)
    return np.array(window_value(windows, t)), np.zeros(2)


def _parts_step(x, W, remote, t, pp, pc, windows, hold, sp):
    """One fine step's signals from the controller, FLNN and plant functions: (r_m, σ, parts, rhs, M)."""
    q, qd = (x[0], x[1]), (x[2], x[3])
    e_m = ctl.coordination_error(pc, (remote[0], remote[1]), q)            # (8)
    r_m = ctl.filtered_error(pc, e_m, qd)                                  # (10)
    sigma = np.tanh(pc.V_m.T @ np.array(ctl.nn_input((remote[2], remote[3]), qd, q, r_m)))  # (7)
    K_r, NN, d_sgn, damp = ctl.control_law(pc, tuple(W.T @ sigma), r_m, qd)                # (14)
    # The site adds the link-down hold damping to the law's torque.
    tau = np.array(K_r) + np.array(NN) + np.array(d_sgn) + np.array(damp) - hold * np.array(qd)
    tau_h, _ = _operator_torque(sp, windows, t, q, qd)
    M, C = _matrices(pp, q, qd)
    f, _ = plant.friction_torque(pp, qd)
    rhs = tau + tau_h - C @ np.array(qd) - np.array(plant.gravity_torque(pp, q)) - np.array(f)   # (1)
    signals = {"tau_m": tau, "tau_K": K_r, "tau_nn": NN, "tau_delta": d_sgn, "tau_damp": damp,
               "tau_h": tau_h, "e_m": e_m, "r_m": r_m, "W_m_norm": [np.linalg.norm(W)],
               "f_ch_m": remote[6:8], "wave_m": (0.0, 0.0)}   # the channel's force: the follower's, as sent
    return r_m, sigma, rhs, M, signals


def _integrate_parts(x, W, remote, t0, n_sub, pp, pc, windows, adapt, hold, sp):
    """The tick rebuilt from its parts: linearly implicit Euler, (M + h D) Δq̇ = h rhs, D the diagonal
    of the control and friction slopes, then q with the new q̇; (29) with the step's σ and r_m."""
    x, W = x.copy(), W.copy()
    for step in range(n_sub):
        t = t0 + step * H
        r_m, sigma, rhs, M, signals = _parts_step(x, W, remote, t, pp, pc, windows, hold, sp)
        if step == 0:
            first = signals
        qd = (x[2], x[3])
        _, df = plant.friction_torque(pp, qd)
        dh = _operator_torque(sp, windows, t, (x[0], x[1]), qd)[1]
        D = np.array(ctl.damping_diagonal(pc, r_m, qd)) + np.array(df) + hold + dh
        dqd = np.linalg.solve(M + H * np.diag(D), H * rhs)
        if adapt:
            W += H * pc.k_g * pc.Gamma_m * (np.outer(sigma, r_m) - pc.eta_m * np.linalg.norm(r_m) * W)   # (29)
        x[2:] += dqd
        x[:2] += H * x[2:]
    return x, W, first


def _tick(x, W, remote, t0, n_sub, pp, pc, windows, adapt, hold, sp):
    """The paper's leader law in the site's tick; its state c = [Ŵ_m row-major, σ]."""
    L = W.shape[0]
    x, c, log = x.copy(), np.concatenate([W.ravel(), np.zeros(L)]), np.full(sum(w for _, w in FIELDS), np.nan)
    ticks(PAPER)[0](x, c, remote, t0, H, n_sub, pp, sp, pc, windows, adapt, hold, log)
    return x, c[:2 * L].reshape(L, 2), log


STATE = np.array([0.2, 1.3, 0.7, -1.9])
REMOTE = np.zeros(REMOTE_WIDTH)   # [z_s, ż_s](t − d1), then the scheme fields (teleop/kernels/body.py)
REMOTE[:4] = [0.5, 1.8, 0.3, -0.4]
REMOTE[6:8] = [12.0, -3.0]        # the follower's channel force as it arrives


# The operator's arm toward q_d = (0.5, 1.0) over the tick at 7 s, (0, 0) before: rows as a replay's.
HAND = site.LeaderSiteParams(1.5, HandParams((4.0, 3.0), (0.2, 0.1), 4.0), True)
QD_ROWS = np.array([[6.999 - H / 2, 7.0 - H / 2, 0.0, 0.0], [7.0 - H / 2, 7.001 - H / 2, 0.5, 1.0]])


@pytest.mark.parametrize("adapt, hold, hand", [(True, 0.0, False), (False, 0.02, False), (True, 0.0, True)])
def test_one_tick_against_its_parts(leader, adapt, hold, hand):
    pp, pc, windows = leader
    sp, windows = (HAND, QD_ROWS) if hand else (site.LeaderSiteParams(pc.k_g), windows)
    W0 = np.random.default_rng(0).normal(scale=0.05, size=(pc.V_m.shape[1], 2))
    t0 = 7.0   # inside the operator's first window: τ_h = [4, π/4]
    x, W, log = _tick(STATE, W0, REMOTE, t0, 4, pp, pc, windows, adapt, hold, sp)
    x_ref, W_ref, first = _integrate_parts(STATE, W0, REMOTE, t0, 4, pp, pc, windows, adapt, hold, sp)
    np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(W, W_ref, rtol=1e-12, atol=1e-15)
    assert np.array_equal(W, W0) != adapt                # (29) ran exactly when asked
    for name, value in trajectory.split(log, FIELDS).items():
        np.testing.assert_allclose(value, first[name], rtol=1e-12, atol=1e-15, err_msg=name)
    # The script's window, or the arm's spring-damper at the tick's start (inside its clamp here).
    want = ((4.0 * (0.5 - 0.2) - 0.2 * 0.7, 3.0 * (1.0 - 1.3) - 0.1 * -1.9) if hand else (4.0, np.pi / 4))
    assert trajectory.split(log, FIELDS)["tau_h"] == pytest.approx(want)
    assert not np.allclose(x, STATE)


def test_a_tick_of_n_steps_is_n_ticks_of_one(leader):
    pp, pc, windows = leader
    W0 = np.random.default_rng(1).normal(scale=0.05, size=(pc.V_m.shape[1], 2))
    x_n, W_n, _ = _tick(STATE, W0, REMOTE, 7.0, 3, pp, pc, windows, True, 0.0, site.LeaderSiteParams(pc.k_g))
    x, W = STATE.copy(), W0.copy()
    for k in range(3):
        x, W, _ = _tick(x, W, REMOTE, 7.0 + k * H, 1, pp, pc, windows, True, 0.0, site.LeaderSiteParams(pc.k_g))
    np.testing.assert_array_equal(x_n, x)
    np.testing.assert_array_equal(W_n, W)


@pytest.mark.parametrize("qd", [(0.7, -1.9), (0.3, 0.0004)])   # the second: joint 2 in the Coulomb band
def test_implicit_damping_diagonal_against_a_finite_difference(leader, qd):
    """The tick's step solves (M + h D) Δq̇ = h rhs with D = −∂(τ_m − F(q̇))/∂q̇ on the diagonal (NN
    output held, Coriolis explicit). D comes from a central difference here, not from the code's
    slopes; β_m's radial part β_m q̇_i r_i/‖q̇‖, which the code leaves explicit, is named."""
    pp, pc, windows = leader
    hold = 0.01
    x0 = np.array([0.2, 1.3, *qd])
    # r_m near 0 on joint 2 too, so the δ_m slope counts: choose z_s from the wanted r_m.
    remote = np.zeros(REMOTE_WIDTH)
    remote[:4] = [pc.k_g * 0.2 + 0.1, pc.k_g * 1.3 + pc.alpha_m * qd[1] + 2e-4, 0.3, -0.4]
    W0 = np.random.default_rng(2).normal(scale=0.05, size=(pc.V_m.shape[1], 2))
    x1, _, _ = _tick(x0, W0, remote, 20.0, 1, pp, pc, windows, False, hold, site.LeaderSiteParams(pc.k_g))
    dqd = x1[2:] - x0[2:]

    r_m, sigma, rhs, M, _ = _parts_step(x0, W0, remote, 20.0, pp, pc, windows, hold, site.LeaderSiteParams(pc.k_g))
    nn = tuple(W0.T @ sigma)
    q = (x0[0], x0[1])
    e_m = ctl.coordination_error(pc, (remote[0], remote[1]), q)

    def force(v):   # τ_m − F(q̇) with the network's output held
        parts = ctl.control_law(pc, nn, ctl.filtered_error(pc, e_m, v), v)
        f, _ = plant.friction_torque(pp, v)
        return np.array([sum(p[i] for p in parts) - hold * v[i] - f[i] for i in range(2)])

    step = 1e-8
    D_fd = np.empty(2)
    for i in range(2):
        up, dn = list(qd), list(qd)
        up[i] += step
        dn[i] -= step
        D_fd[i] = -(force(tuple(up))[i] - force(tuple(dn))[i]) / (2 * step)
    radial = pc.beta_m * np.array(qd) * np.array(r_m) / np.hypot(*qd)
    assert abs(r_m[1]) < pc.eps_sgn
    np.testing.assert_allclose((M + H * np.diag(D_fd + radial)) @ dqd, H * rhs, rtol=1e-7, atol=1e-16)
    # and the diagonal matters: an explicit step (D = 0) is a different step
    assert not np.allclose(M @ dqd, H * rhs, rtol=1e-3)


def test_outgoing_is_the_leader_state():
    out = np.full(9, np.nan)
    site.outgoing(STATE, site.LeaderSiteParams(1.5), out)
    np.testing.assert_array_equal(out, [*STATE, 0, 0, 0, 0, 0])   # the exchange fills in wave and energy
