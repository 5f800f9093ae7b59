"""Properties of the skid-steer model (2)-(6) and its friction."""

import numpy as np

from follower_site import skid_steer as ss


def _power(p, s, mu_c, mu_v):
    acc, _ = ss.body_forces(p, s, np.zeros(2), np.zeros(3), mu_c, mu_v)
    # acc = [m v̇, J ω̇, m v̇_y]: power = v m v̇ + ω J ω̇ + v_y m v̇_y
    return s[ss.V] * acc[0] + s[ss.OMEGA] * acc[1] + s[ss.V_Y] * acc[2]


def test_rotating_frame_coupling_does_no_work(test_b):
    """(5)'s P v_y and (6)'s m v ω exchange energy between v and v_y and create none."""
    p = test_b.follower._replace(kappa_F=0.0, mu_r=0.0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = np.zeros(8)
        s[ss.V], s[ss.OMEGA], s[ss.V_Y] = rng.uniform(-2, 2, 3)
        assert abs(_power(p, s, mu_c=0.0, mu_v=0.0)) < 1e-12


def test_ground_friction_is_dissipative(test_b):
    p = test_b.follower._replace(mu_r=0.05)
    rng = np.random.default_rng(1)
    for _ in range(200):
        s = np.zeros(8)
        s[ss.V], s[ss.OMEGA], s[ss.V_Y] = rng.uniform(-2, 2, 3)
        assert _power(p, s, 0.7, 0.6) < 0


def test_terrain_changes_at_50_s(test_b):
    assert ss.terrain(test_b.follower, 49.999) == (0.7, 0.6)
    assert ss.terrain(test_b.follower, 50.0) == (0.4, 0.3)


def test_pose_follows_heading_and_slip():
    s = np.zeros(8)
    s[ss.PHI] = np.pi / 2
    s[ss.V], s[ss.V_Y] = 1.0, 0.5
    ss.pose_step(s, 0.1)
    np.testing.assert_allclose(s[:2], [-0.05, 0.1], atol=1e-15)
