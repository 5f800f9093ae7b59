"""The delay-based damping of Test B and the conditions (35)."""

import numpy as np
import pytest

from teleop.config import stability


@pytest.mark.parametrize("case, alpha_m, alpha_s", [
    ("s0", 0.25, 0.125),
    ("s1", 1.1 * (0.8 + 0.1 / 4), 1.1 * (0.1 + 0.8 / 4)),
    ("s2", 1.1 * (0.4 + 0.8 / 4), 1.1 * (0.8 + 0.4 / 4)),
])
def test_test_b_damping_table_6(test_b, case, alpha_m, alpha_s):
    T1, T2 = test_b.bounds(case)
    assert stability.damping(test_b, "B", T1, T2) == pytest.approx((alpha_m, alpha_s))
    assert stability.damping(test_b, "A", T1, T2) == (0.25, 0.125)


@pytest.mark.parametrize("case, alpha_m, alpha_s", [
    ("s1", 1.1 * (0.2 + 0.25 / 4), 1.1 * (0.25 + 0.05)),
    ("s3", 1.1 * (0.5 + 0.1875), 1.1 * (0.75 + 0.125)),
    ("s6", 1.1 * (1.0 + 1.15 / 4), 1.1 * (1.15 + 0.25)),
])
def test_test_b_damping_table_7(test_c, case, alpha_m, alpha_s):
    assert stability.damping(test_c, "B", *test_c.bounds(case)) == pytest.approx((alpha_m, alpha_s))


def test_setting_b_meets_the_alpha_and_beta_conditions_and_a_does_not(test_c):
    for case in ("s1", "s3", "s6"):
        T1, T2 = test_c.bounds(case)
        b = {c.name.split(" >")[0]: c for c in stability.conditions(test_c, "B", T1, T2)}
        a = {c.name.split(" >")[0]: c for c in stability.conditions(test_c, "A", T1, T2)}
        assert b["alpha_m"].holds and b["alpha_s"].holds and b["beta_m"].holds
        assert not (a["alpha_m"].holds and a["alpha_s"].holds)


def test_coriolis_bound_is_about_theta3(test_b):
    assert stability.coriolis_bound(test_b) == pytest.approx(test_b.leader.theta3, rel=0.05)


def test_pd_certificate_margin_sign(test_c):
    cert = stability.conditions(test_c, "pd", *test_c.bounds("s6"))[-1]
    assert cert.name.startswith("P+d")
    assert cert.margin == pytest.approx(cert.lhs - cert.rhs)


def test_a_live_source_s_clamp_is_the_tau_h_bound_check_states(test_b):
    """The δ_m condition takes τ̄_h from the script's windows, or from the clamp of a live source."""
    from teleop.config import scenario

    script, where = stability.tau_h_bound(test_b)
    assert (script, where) == (pytest.approx(float(np.hypot(4.0, np.pi / 4))), "the largest window")
    live = scenario.load(test_b.source, ["operator.source=device:auto", "operator.tau_max_Nm=2.5"])
    assert stability.tau_h_bound(live)[0] == 2.5
    rhs = {s.name: s.rhs for s in stability.conditions(test_b, "B", 0.8, 0.4)}
    live_rhs = {s.name: s.rhs for s in stability.conditions(live, "B", 0.8, 0.4)}
    delta_m = next(n for n in rhs if n.startswith("lmin(delta_m)"))
    assert live_rhs[delta_m] - rhs[delta_m] == pytest.approx(2.5 - script)
    assert "tau_h_bar = 2.5 N m: operator source 'device:auto', the arm model's clamp" in \
        stability.format_table(live, ["s2"], ["B"])


@pytest.mark.parametrize("scheme", ["A", "B", "pd"])
def test_the_conditions_state_the_gains_the_scheme_runs_with(test_c, scheme):
    """The check's α, β_m and δ are the laws' own (teleop/schemes/paper.py): pd's β_m and δ are 0."""
    from teleop.config import system

    rs = system.spec(test_c, "s6", scheme)
    leader, follower = rs.control.leader_params, rs.control.follower_params
    lhs = {c.name.split(" >")[0]: c.lhs for c in stability.conditions(test_c, scheme, *rs.bounds)}
    assert (lhs["alpha_m"], lhs["alpha_s"]) == (leader.alpha_m, follower.alpha_s)
    assert lhs["beta_m"] == leader.beta_m
    assert (lhs["lmin(delta_m)"], lhs["lmin(delta_s)"]) == (min(leader.delta_m), min(follower.delta_s))
    if scheme == "pd":
        assert lhs["beta_m"] == lhs["lmin(delta_m)"] == lhs["lmin(delta_s)"] == 0.0 and leader.nn_on == 0.0
        assert "pd runs with β_m = 0, δ_m = δ_s = 0 and no networks" in stability.format_table(test_c, ["s6"], ["pd"])
    else:
        assert lhs["beta_m"] == test_c.leader_control.beta_m > 0 and leader.nn_on == 1.0
        assert "pd runs with" not in stability.format_table(test_c, ["s6"], [scheme])
