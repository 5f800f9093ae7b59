"""The contact with the course's obstacles (follower_site/contact.py): it never pulls, it injects
no energy at any state, its body-frame projection keeps the power, and a free disc bounces off a
wall slower than it came."""

import math

import numpy as np
import pytest

from follower_site.contact import ContactParams, contact_force

WALL = np.array([[1.0, -2.0, 1.0, 2.0, 0.05]])          # a wall along y at x = 1 m, 10 cm thick
POLE = np.array([[0.0, 0.6, 0.0, 0.6, 0.05]])           # a circle
R, K, C, MU = 0.31, 5000.0, 240.0, 0.5


def _params(obstacles, damping=C, friction=MU):
    return ContactParams(obstacles, R, K, damping, friction)


def test_no_obstacle_is_exactly_zero():
    f, f_n, n = contact_force(ContactParams(), 0.3, -0.2, 0.4, 1.0, 0.5, 0.1)
    assert f == (0.0, 0.0, 0.0) and f_n == 0.0 and n == (0.0, 0.0)


def _random_contacts(obstacles, n, seed):
    """n states touching the obstacles: (x, y, φ, v, ω, v_y) each."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x, y = rng.uniform(-0.5, 1.5), rng.uniform(-0.5, 1.5)
        phi, v, w, vy = rng.uniform(-np.pi, np.pi), *rng.uniform(-1.5, 1.5, 3)
        if contact_force(_params(obstacles), x, y, phi, v, w, vy)[1] > 0.0:
            out.append((x, y, phi, v, w, vy))
    return out


@pytest.mark.parametrize("obstacles", [WALL, POLE, np.concatenate([WALL, POLE])])
def test_it_never_pulls_and_injects_no_energy_at_any_state(obstacles):
    """With U = ½ k δ² per obstacle, the power the contact delivers plus U̇ is ≤ 0 (−c δ̇² unclipped,
    k δ δ̇ ≤ 0 clipped, the friction's F_t v_t ≤ 0): at a state, U̇ = Σ k δ δ̇ from a finite
    difference of the motion. And the force always points away from each obstacle touched."""
    p = _params(obstacles)
    for x, y, phi, v, w, vy in _random_contacts(obstacles, 300, 1):
        (f1, f2, fy), f_n, (nx, ny) = contact_force(p, x, y, phi, v, w, vy)
        power = f1 * v + f2 * w + fy * vy
        c, s = math.cos(phi), math.sin(phi)
        xd, yd = c * v - s * vy, s * v + c * vy

        def spring(dt):   # ½ k δ² from the undamped normal force k δ
            total = 0.0
            for ob in obstacles:
                fn = contact_force(_params(ob[None], 0.0, 0.0), x + dt * xd, y + dt * yd, phi, 0.0, 0.0, 0.0)[1]
                total += 0.5 * fn * fn / K
            return total

        du = (spring(1e-7) - spring(-1e-7)) / 2e-7
        assert power + du <= 1e-6 * (1.0 + abs(du)), (x, y, phi, v, w, vy, power, du)
        assert f_n > 0.0
        if len(obstacles) == 1:   # the world force has no part toward the obstacle
            assert (f1 * c - fy * s) * nx + (f1 * s + fy * c) * ny <= 1e-9


def test_the_body_frame_projection_keeps_the_power():
    """f_e1 v + f_e2 ω + f_ey v_y (what (4) and (6) receive) is the world force's power on the
    centre's velocity plus the moment's: rebuild the world force from the body one."""
    p = _params(WALL)
    for x, y, phi, v, w, vy in _random_contacts(WALL, 50, 2):
        (f1, f2, fy), _, _ = contact_force(p, x, y, phi, v, w, vy)
        c, s = math.cos(phi), math.sin(phi)
        Fx, Fy = c * f1 - s * fy, s * f1 + c * fy
        assert math.isclose(Fx * (c * v - s * vy) + Fy * (s * v + c * vy) + f2 * w, f1 * v + fy * vy + f2 * w,
                            rel_tol=1e-12, abs_tol=1e-12)


def test_a_free_disc_bounces_off_a_wall_slower_than_it_came():
    """A 31 kg disc (no ground, no control) at 0.5 m/s into the wall, 45° off its normal: out of
    the contact slower, the normal speed returned by about the restitution of ζ = 0.3
    (e^(−ζπ/√(1−ζ²)) = 0.37; the clip makes it a little more), and spinning from the wall's friction."""
    m, J, h = 31.0, 0.6621, 5e-4
    p = _params(WALL)
    x, y, phi = 0.3, 0.0, math.pi / 4
    v, w, vy = 0.5, 0.0, 0.0                # heading 45°: 0.354 m/s into the wall, as much along it
    ke0 = 0.5 * m * v * v
    touched = False
    for _ in range(20000):
        (f1, f2, fy), f_n, _ = contact_force(p, x, y, phi, v, w, vy)
        touched |= f_n > 0
        if touched and f_n == 0.0:
            break
        v += h * (f1 + m * w * vy) / m     # (4)-(6) without the ground
        w += h * f2 / J
        vy += h * (fy - m * v * w) / m
        c, s = math.cos(phi), math.sin(phi)
        x += h * (c * v - s * vy)
        y += h * (s * v + c * vy)
        phi += h * w
    c, s = math.cos(phi), math.sin(phi)
    xd = c * v - s * vy
    ke1 = 0.5 * m * (v * v + vy * vy) + 0.5 * J * w * w
    assert touched and xd < 0.0 and ke1 < ke0
    assert 0.3 < -xd / (0.5 / math.sqrt(2)) < 0.6, -xd
    assert w != 0.0
