"""Delay profiles: evaluation, Assumption 3 validation, seeded determinism, traces."""

import numpy as np
import pytest

from netem import profiles
from netem import impair
from netem.profiles import ProfileError


def test_sine_default_shape_values():
    p = profiles.sine(0.75, 0.25, 5.0, 1.3)
    for t in (0.0, 1.234, 77.7):
        assert p.at(t) == pytest.approx(0.75 + 0.25 * np.sin(2 * np.pi * 0.2 * t + 1.3), abs=1e-15)


def test_piecewise_interpolates_and_holds():
    p = profiles.piecewise([0.0, 1.0, 3.0], [0.1, 0.3, 0.2], "test")
    assert p.at(-1.0) == 0.1
    assert p.at(0.5) == pytest.approx(0.2)
    assert p.at(2.0) == pytest.approx(0.25)
    assert p.at(10.0) == 0.2


@pytest.mark.parametrize("prof, message", [
    (profiles.constant(0.5), "d2: delay 0.5 s at t = 0 s exceeds the bound T2 = 0.4 s"),
    (profiles.constant(-0.1), "d2: delay -0.1 s at t = 0 s is negative"),
    (profiles.sine(0.2, 0.1, 0.1, 0.0), "d2: delay rate |ḋ| = 6.28"),
    (profiles.piecewise([0, 1, 1.1], [0.1, 0.1, 0.3], "x"), "d2: delay rate |ḋ| = 2 at t = 1 s exceeds μ = 0.9"),
    (profiles.piecewise([0, 5, 6], [0.1, 0.1, 0.9], "x"), "exceeds the bound T2 = 0.4 s"),
])
def test_validation_names_direction_time_and_bound(prof, message):
    with pytest.raises(ProfileError, match=message.replace("|", r"\|").replace(".", r"\.")):
        prof.validate("d2", 0.4, 0.9, 10.0)


def test_validation_ignores_what_lies_beyond_the_horizon():
    profiles.piecewise([0, 5, 6], [0.1, 0.1, 0.9], "x").validate("d1", 0.4, 0.9, 4.0)


def test_rate_bound_must_be_below_one():
    with pytest.raises(ProfileError, match="μ = 1"):
        profiles.constant(0.1).validate("d1", 1.0, 1.0, 1.0)


def test_random_profile_is_seeded_bounded_and_rate_limited():
    a = profiles.random_bounded(0.1, 0.5, seed=7, duration_s=60)
    b = profiles.random_bounded(0.1, 0.5, seed=7, duration_s=60)
    c = profiles.random_bounded(0.1, 0.5, seed=8, duration_s=60)
    assert np.array_equal(a.knots_d, b.knots_d)
    assert not np.array_equal(a.knots_d, c.knots_d)
    a.validate("d1", 0.5, 0.5, 60)
    assert a.knots_d.min() >= 0.1 and a.knots_d.max() <= 0.5


def test_inline_specs_parse():
    assert profiles.parse("constant:0.2", "d1", 10).at(3.0) == 0.2
    s = profiles.parse("sine:mean=0.6,amp=0.2,period=5", "d1", 10)
    assert s.at(1.25) == pytest.approx(0.8)
    for bad, msg in [("constant:x", "constant needs a delay"), ("sine:mean=1", "sine needs amp, period"),
                     ("sine:mean=1,amp=0,period=1,foo=2", "unknown option 'foo=2'"), ("gauss:1", "unknown kind 'gauss'"),
                     ("trace:/nonexistent.csv", "cannot read")]:
        with pytest.raises(ProfileError, match=msg):
            profiles.parse(bad, "d1", 10)


def test_trace_file(tmp_path):
    f = tmp_path / "tr.csv"
    f.write_text("t_s,d1_s,d2_s\n0,0.1,0.2\n10,0.3,0.2\n")
    d1, d2 = profiles.read_trace(f)
    assert d1.at(5.0) == pytest.approx(0.2) and d2.at(5.0) == 0.2
    f.write_text("t_s,d1_s,d2_s\n0,0.1,0.2\n1,0.3,x\n")
    with pytest.raises(ProfileError, match=r"tr.csv:3:7: column 'd2_s': not a number: 'x'"):
        profiles.read_trace(f)
    f.write_text("time,a,b\n")
    with pytest.raises(ProfileError, match="no data rows"):
        profiles.read_trace(f)
    f.write_text("0,0.1,0.2\n1,0.3,0.2\n")
    with pytest.raises(ProfileError, match="tr.csv:1:1: the first line must be a header"):
        profiles.read_trace(f)


def test_release_is_fifo_and_in_integer_ns():
    # A delay falling faster than time (|ḋ| = 0.5 s/s here is not, 2 s/s below is): FIFO holds them.
    for knots in ([0.5, 0.0], [2.0, 0.0]):
        code, params, kt, kd = profiles.piecewise([0.0, 1.0], knots, "down").compiled()
        ist, fst = impair.new_state()
        out = np.empty(5, np.int64)
        ip = impair.Impairments().compiled()
        prev = -1
        for k in range(0, 1000):
            impair.schedule(k, k * 1_000_000, 100, False, 1, 1, code, params, kt, kd, ip, ist, fst, out)
            rel = int(out[0])
            assert rel >= prev and rel >= k * 1_000_000
            expected = k * 1_000_000 + np.interp(k * 1e-3, [0.0, 1.0], knots) * 1e9   # s + d(s)
            assert abs(rel - max(prev, expected)) <= 1   # rounded to the ns, never before the one before
            prev = rel
