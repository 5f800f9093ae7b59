"""Axes → q_d: centre at rest, the stop at v_max, and each shaping step's properties."""

import math

import pytest
from hypothesis import given, strategies as st

from teleop.config import scenario
from teleop.operator import OperatorError
from teleop.operator.mapping import AxisShape, with_profile

SCENARIOS = scenario.Path(__file__).resolve().parents[3] / "scenarios"
shapes = st.builds(AxisShape, st.just(0), st.booleans(), st.floats(0.0, 0.95), st.floats(0.0, 1.0),
                   st.floats(0.01, 1.0))
reading = st.floats(-1.0, 1.0)


@pytest.fixture(scope="module")
def paper():
    return scenario.load(SCENARIOS / "paper.toml")


def test_centred_is_at_rest_and_full_deflection_is_v_max(paper):
    m = paper.operator_mapping()
    assert m.q_d([0.0, 0.0]) == (0.0, 0.0)
    assert m.q_d([0.05, -0.07]) == (0.0, 0.0)                            # inside the deadzone
    # A standard pad: forward reads −1 on axis 1, right reads +1 on axis 0 (a right turn: −ω).
    assert m.q_d([0.0, -1.0]) == (1.0, 0.0)
    assert m.q_d([1.0, 0.0]) == (0.0, -math.pi / 2)
    # k_g turns the velocity command into the device position that asks for it.
    k2 = scenario.load(SCENARIOS / "paper.toml", ["coupling.k_g=2"]).operator_mapping()
    assert k2.q_d([0.0, -1.0]) == (0.5, 0.0)


def test_a_missing_axis_or_nan_reads_as_centred(paper):
    m = paper.operator_mapping()
    assert m.q_d([0.7]) == (0.0, m.q_d([0.7, 0.0])[1])
    assert m.q_d([math.nan, math.nan]) == (0.0, 0.0)
    assert m.enabled([False] * 5 + [True]) and not m.enabled([True] * 5)


@given(shapes, reading)
def test_each_channel_is_odd_and_bounded_by_its_scale(s, a):
    assert s.shape(-a) == -s.shape(a)
    assert abs(s.shape(a)) <= s.scale


@given(shapes, reading, reading)
def test_each_channel_is_monotone(s, a, b):
    lo, hi = sorted((a, b))
    sign = -1.0 if s.invert else 1.0
    assert sign * s.shape(lo) <= sign * s.shape(hi)


@given(shapes)
def test_the_deadzone_edge_is_zero_and_the_stop_is_the_scale(s):
    """Continuous where the deadzone ends (no jump of the command), and the stop reaches s exactly."""
    edge = s.shape(min(1.0, s.deadzone + 1e-9))
    assert abs(edge) <= 1e-8 / (1.0 - s.deadzone)
    assert s.shape(1.0) == pytest.approx(-s.scale if s.invert else s.scale, rel=1e-12)


def test_the_scenario_s_keys_are_the_paper_s_and_a_bad_one_names_the_table(paper):
    keys = paper.operator_mapping().keys
    assert (keys.forward, keys.back, keys.left, keys.right) == (("KeyW", "ArrowUp"), ("KeyS", "ArrowDown"),
                                                                ("KeyA", "ArrowLeft"), ("KeyD", "ArrowRight"))
    with pytest.raises(OperatorError, match=r"\[operator\]: keys: ArrowUp is bound to both forward and left"):
        scenario.load(SCENARIOS / "paper.toml", ['operator.keys=[["ArrowUp"], ["KeyS"], ["ArrowUp"], ["KeyD"]]'])


def test_bad_settings_name_the_key(paper, tmp_path):
    with pytest.raises(OperatorError, match=r"\[operator\] drive: deadzone must be in \[0, 1\), got 1.0"):
        scenario.load(SCENARIOS / "paper.toml", ["operator.deadzone=[1.0, 0.1]"])
    with pytest.raises(OperatorError, match=r"\[operator\] turn: expo must be in \[0, 1\], got 2.0"):
        scenario.load(SCENARIOS / "paper.toml", ["operator.expo=[0.0, 2.0]"])
    with pytest.raises(OperatorError, match=r"no such device profile"):
        scenario.load(SCENARIOS / "paper.toml", [f"operator.profile={tmp_path / 'none.toml'}"])


def test_a_profile_replaces_the_keys_it_names(paper, tmp_path):
    profile = tmp_path / "pad.toml"
    profile.write_text('axes = [3, 2]\ninvert = [false, true]\nenable_button = 7\n'
                       'keys = [["KeyI"], ["KeyK"], ["KeyJ", "Numpad4"], ["KeyL"]]\n')
    m = with_profile(paper.operator_mapping(), profile)
    assert (m.drive.axis, m.turn.axis, m.drive.invert, m.enable_button) == (3, 2, False, 7)
    assert m.keys.as_dict() == {"forward": ["KeyI"], "back": ["KeyK"], "left": ["KeyJ", "Numpad4"], "right": ["KeyL"]}
    assert m.drive.deadzone == paper.operator.deadzone[0]                # not named: kept
    # Relative to the scenario file that names it.
    scenario_file = tmp_path / "mine.toml"
    scenario_file.write_text(f'extends = "{SCENARIOS / "paper.toml"}"\n[operator]\nprofile = "pad.toml"\n')
    assert scenario.load(scenario_file).operator_mapping() == m


@pytest.mark.parametrize("text, message", [
    ("axes = [1]\n", r"pad.toml: axes must be a pair \[drive, turn\] of integers, got \[1\]"),
    ("deadzone = [0.1, true]\n", r"pad.toml: deadzone must be a pair \[drive, turn\] of numbers"),
    ("rumble = 1\n", r"pad.toml: unknown key 'rumble'"),
    ("scale = [0.0, 1.0]\n", r"pad.toml drive: scale must be in \(0, 1\], got 0.0"),
    ("axes = [", r"pad.toml: not valid TOML"),
    ('keys = [["KeyW"], ["KeyS"], ["KeyA"]]\n', r"pad.toml: keys must be four lists of keys \[forward, back, left, right\]"),
    ('keys = [["KeyW"], ["KeyW"], ["KeyA"], ["KeyD"]]\n', r"pad.toml: keys: KeyW is bound to both forward and back"),
    ('keys = [["KeyW"], [], ["KeyA"], ["KeyD"]]\n', r"pad.toml: keys: no key for back"),
    ('keys = [["KeyW"], ["Tab"], ["KeyA"], ["KeyD"]]\n', r"pad.toml: keys: 'Tab' \(back\) is not a key's KeyboardEvent.code"),
    ('keys = [["KeyW"], ["w s"], ["KeyA"], ["KeyD"]]\n', r"pad.toml: keys: 'w s' \(back\) is not a key's"),
])
def test_a_bad_profile_is_one_line_naming_the_file_and_key(paper, tmp_path, text, message):
    (tmp_path / "pad.toml").write_text(text)
    with pytest.raises(OperatorError, match=message):
        with_profile(paper.operator_mapping(), tmp_path / "pad.toml")
