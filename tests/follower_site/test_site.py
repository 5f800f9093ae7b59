"""follower_tick against the integration of its parts (observer, control, braking law, plant), and
its implicit step's damping diagonal against a finite difference of the control law and friction."""

import numpy as np
import pytest

from follower_site import controller as ctl
from follower_site import site
from follower_site import skid_steer as plant
from teleop.config import system
from teleop.kernels.body import REMOTE_WIDTH
from teleop.kernels.signals import window_value
from teleop.link.exchange import ticks
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER

H = 5e-4


@pytest.fixture(scope="module")
def follower(test_b):
    """Test B s2 follower, with k_g = 1.5 so that a lost or misplaced k_g shows."""
    fs = system.follower(system.spec(test_b, "s2", "B", 3, 1.0))
    return fs.plant, fs.control._replace(k_g=1.5), fs.f_e_windows


FIELDS = site.LOG_FIELDS + ctl.SIGNALS   # the site's log, then the paper's law's signals


def _control(s, W, remote, pp, pc, brake):
    """The step's control signals from the controller and FLNN functions: (u, r_s, ż_s, σ, parts)."""
    v_s, z = (s[plant.V], s[plant.OMEGA]), (s[6], s[7])
    q_m, qd_m = (remote[0], remote[1]), (remote[2], remote[3])
    zd = ctl.observer_rate(pc, v_s, z)                                            # (12)
    e_s = ctl.coordination_error(pc, q_m, z)                                      # (9)
    r_s = ctl.filtered_error(pc, e_s, zd)                                         # (11)
    xbar = ctl.nn_input(qd_m, zd, z, r_s, s[plant.V_Y], pp.slope_rad)
    sigma = np.tanh(pc.V_s.T @ np.array(xbar))                                    # (7)
    K_r, NN, d_sgn, damp = ctl.control_law(pc, tuple(W.T @ sigma), r_s, zd)       # (15)
    u_law = tuple(K_r[i] + NN[i] + d_sgn[i] + damp[i] for i in range(2))
    u = u_law
    if brake > 0.0:   # the braking law: v_s tracks the stop ramp k_g·remote with gain `brake`
        u = tuple(M * (pc.k_g * qd_m[i] + brake * (pc.k_g * q_m[i] - v_s[i])) for i, M in enumerate((pp.m, pp.J)))
    # The law's parts are its own (during a stop: what it would command); u_s is what acts.
    parts = {"u_s": u, "u_K": K_r, "u_nn": NN, "u_delta": d_sgn, "u_damp": damp, "e_s": e_s, "r_s": r_s,
             "zdot_s": zd, "W_s_norm": [np.linalg.norm(W)], "v_ch_s": (pc.k_g * q_m[0], pc.k_g * q_m[1]),
             "f_ch_s": u_law, "wave_s": (0.0, 0.0)}
    return u, r_s, zd, sigma, parts


def _integrate_parts(s, W, remote, t0, n_sub, pp, pc, windows, adapt, brake):
    """The tick rebuilt from its parts: each body velocity by (m + h D) Δv = h·force with D the
    control and friction slopes, z_s by an explicit step of (12), the pose by (2)-(3), (30) with Γ_s."""
    s, W = s.copy(), W.copy()
    for step in range(n_sub):
        t = t0 + step * H
        u, r_s, zd, sigma, parts = _control(s, W, remote, pp, pc, brake)
        f_e = (*window_value(windows, t), pp.f_ey)                                # no obstacles: no contact
        mu_c, mu_v = plant.terrain(pp, t)
        acc, dg = plant.body_forces(pp, s, u, f_e, mu_c, mu_v)                   # (4)-(6)
        if step == 0:
            first = {**parts, "f_e": f_e[:2], "f_ey": [f_e[2]], "mu_c": [mu_c], "mu_v": [mu_v], "f_n": [0.0],
                     "n_c": (0.0, 0.0)}
        dc = (brake * pp.m, brake * pp.J) if brake > 0.0 else ctl.damping_diagonal(pc, r_s)
        dv = [H * acc[0] / (pp.m + H * (dc[0] + dg[0])),
              H * acc[1] / (pp.J + H * (dc[1] + dg[1])),
              H * acc[2] / (pp.m + H * dg[2])]
        if adapt:
            W += H * pc.Gamma_s * (np.outer(sigma, r_s) - pc.eta_s * np.linalg.norm(r_s) * W)   # (30)
        s[6] += H * zd[0]
        s[7] += H * zd[1]
        s[plant.V] += dv[0]
        s[plant.OMEGA] += dv[1]
        s[plant.V_Y] += dv[2]
        plant.pose_step(s, H)                                                     # (2)-(3)
    return s, W, first


def _site_params(pc):
    return site.FollowerSiteParams(gamma_s=pc.gamma_s, k_g=pc.k_g)


def _tick(s, W, remote, t0, n_sub, pp, pc, windows, adapt, brake):
    """The paper's follower law in the site's tick; its state c = [Ŵ_s row-major, σ]."""
    L = W.shape[0]
    s, c, log = s.copy(), np.concatenate([W.ravel(), np.zeros(L)]), np.full(sum(w for _, w in FIELDS), np.nan)
    ticks(PAPER)[1](s, c, remote, t0, H, n_sub, pp, _site_params(pc), pc, windows, adapt, brake, log)
    return s, c[:2 * L].reshape(L, 2), log


STATE = np.array([1.0, -0.5, 0.4, 0.9, 1.2, 0.03, 0.8, 1.4])   # [x, y, φ, v, ω, v_y, z_s]
REMOTE = np.zeros(REMOTE_WIDTH)                                 # [q_m, q̇_m](t − d2), then the scheme fields
REMOTE[:4] = [0.7, 1.1, 0.2, -0.3]


@pytest.mark.parametrize("t0, adapt, brake", [
    (11.0, True, 0.0),          # inside the first environment window: f_e = [0.1, 0.2]
    (49.9995, False, 0.0),      # the terrain changes during the tick
    (11.0, True, 8.0),          # a safe stop: the braking law replaces (15)
])
def test_one_tick_against_its_parts(follower, t0, adapt, brake):
    pp, pc, windows = follower
    W0 = np.random.default_rng(0).normal(scale=0.5, size=(pc.V_s.shape[1], 2))
    s, W, log = _tick(STATE, W0, REMOTE, t0, 4, pp, pc, windows, adapt, brake)
    s_ref, W_ref, first = _integrate_parts(STATE, W0, REMOTE, t0, 4, pp, pc, windows, adapt, brake)
    np.testing.assert_allclose(s, s_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(W, W_ref, rtol=1e-12, atol=1e-15)
    assert np.array_equal(W, W0) != adapt
    for name, value in trajectory.split(log, FIELDS).items():
        np.testing.assert_allclose(value, first[name], rtol=1e-12, atol=1e-15, err_msg=name)
    assert not np.allclose(s, STATE)


def test_the_observer_state_moves_by_12_and_its_rate_by_13(follower):
    """One fine step: z_s⁺ = z_s + h ż_s, and the change of ż_s = (v_s − z_s)/γ is (13),
    (ż_s⁺ − ż_s)/h = (v̇_s − ż_s)/γ with v̇_s the step's change of the body velocities."""
    pp, pc, windows = follower
    W0 = np.zeros((pc.V_s.shape[1], 2))
    s1, _, _ = _tick(STATE, W0, REMOTE, 20.0, 1, pp, pc, windows, False, 0.0)
    zd0 = np.array(ctl.observer_rate(pc, (STATE[3], STATE[4]), (STATE[6], STATE[7])))
    np.testing.assert_allclose(s1[6:], STATE[6:] + H * zd0, rtol=1e-15)
    zd1 = np.array(ctl.observer_rate(pc, (s1[3], s1[4]), (s1[6], s1[7])))
    vdot = (s1[3:5] - STATE[3:5]) / H
    np.testing.assert_allclose((zd1 - zd0) / H, (vdot - zd0) / pc.gamma_s, rtol=1e-8)
    out = np.full(9, np.nan)
    site.outgoing(s1, _site_params(pc), out)
    np.testing.assert_array_equal(out, [s1[6], s1[7], *zd1, 0, 0, 0, 0, 0])   # the exchange fills in the rest


def test_a_tick_of_n_steps_is_n_ticks_of_one(follower):
    pp, pc, windows = follower
    W0 = np.random.default_rng(1).normal(scale=0.5, size=(pc.V_s.shape[1], 2))
    s_n, W_n, _ = _tick(STATE, W0, REMOTE, 11.0, 3, pp, pc, windows, True, 0.0)
    s, W = STATE.copy(), W0.copy()
    for k in range(3):
        s, W, _ = _tick(s, W, REMOTE, 11.0 + k * H, 1, pp, pc, windows, True, 0.0)
    np.testing.assert_array_equal(s_n, s)
    np.testing.assert_array_equal(W_n, W)


@pytest.mark.parametrize("vel", [(0.9, 1.2, 0.03), (0.4, 0.05, -0.155 * 0.05 + 0.004)])
def test_implicit_damping_diagonal_against_a_finite_difference(follower, vel):
    """The tick's step solves (m + h D_i) Δv_i = h·force_i for v, ω, v_y with D = −∂force/∂[v, ω, v_y]
    on the diagonal: control (through ż_s) and wheel friction, NN output held. D comes from a central
    difference of body_forces(u_s(v_s)) here. The second state puts the front wheels' lateral slip
    v_y + a ω inside the Coulomb band, where the friction slope is steep."""
    pp, pc, windows = follower
    s0 = STATE.copy()
    s0[plant.V], s0[plant.OMEGA], s0[plant.V_Y] = vel
    W0 = np.random.default_rng(2).normal(scale=0.5, size=(pc.V_s.shape[1], 2))
    t = 20.0
    s1, _, _ = _tick(s0, W0, REMOTE, t, 1, pp, pc, windows, False, 0.0)
    dv = s1[3:6] - s0[3:6]

    _, _, _, sigma, _ = _control(s0, W0, REMOTE, pp, pc, 0.0)
    nn = tuple(W0.T @ sigma)
    f_e, (mu_c, mu_v) = (*window_value(windows, t), pp.f_ey), plant.terrain(pp, t)
    z, q_m = (s0[6], s0[7]), (REMOTE[0], REMOTE[1])

    def force(v):
        s = s0.copy()
        s[3:6] = v
        zd = ctl.observer_rate(pc, (v[0], v[1]), z)
        parts = ctl.control_law(pc, nn, ctl.filtered_error(pc, ctl.coordination_error(pc, q_m, z), zd), zd)
        u = tuple(sum(p[i] for p in parts) for i in range(2))
        acc, _ = plant.body_forces(pp, s, u, f_e, mu_c, mu_v)
        return np.array(acc)

    step = 1e-8
    D_fd = np.empty(3)
    for i in range(3):
        up, dn = np.array(vel), np.array(vel)
        up[i] += step
        dn[i] -= step
        D_fd[i] = -(force(up)[i] - force(dn)[i]) / (2 * step)
    mass = np.array([pp.m, pp.J, pp.m])
    np.testing.assert_allclose((mass + H * D_fd) * dv, H * force(np.array(vel)), rtol=1e-6)
    assert not np.allclose(mass * dv, H * force(np.array(vel)), rtol=1e-3)   # the implicit part counts
