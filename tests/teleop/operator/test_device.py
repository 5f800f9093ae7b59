"""evdev input events through PadState and the mapping, on event streams recorded in tests/data
(a line per event: [time_s, type, code, value], after a first line with the device's ranges)."""

import json
import math
from pathlib import Path

import pytest

from teleop.config import scenario
from teleop.operator import OperatorError, sources
from teleop.operator.device import PadState
from teleop.operator.safety import Safety, command

ROOT = Path(__file__).resolve().parents[3]
DATA = ROOT / "tests" / "data" / "operator"
MAPPING = scenario.load(ROOT / "scenarios" / "paper.toml").operator_mapping()


def samples(name):
    lines = (DATA / name).read_text().splitlines()
    ranges = {int(code): tuple(r) for code, r in json.loads(lines[0])["ranges"].items()}
    pad = PadState(ranges, MAPPING.enable_button)
    return [s for s in (pad.apply(*json.loads(line)) for line in lines[1:]) if s is not None]


def test_an_xbox_pad_driven_forward_then_let_go():
    got = samples("xpad_forward.jsonl")
    assert len(got) == 10                                   # one sample per SYN_REPORT
    rest, pushed, released = got[1], got[6], got[8]
    assert MAPPING.q_d(rest.axes) == (0.0, 0.0) and not rest.enable          # noise inside the deadzone
    assert pushed.enable and MAPPING.q_d(pushed.axes)[0] == 1.0               # full forward: v_max / k_g
    assert MAPPING.q_d(pushed.axes)[1] < 0.0                                  # pushed right: a right turn
    assert not got[7].enable and MAPPING.q_d(got[7].axes)[0] == 1.0           # TR released, stick forward
    assert released.axes[:2] == pytest.approx((0.0, 0.0), abs=1e-4) and not released.enable   # 0 of -32768..32767
    last = got[-1]
    assert last.buttons[0] and last.buttons[14] and not last.enable           # A and d-pad left: not the enable
    # Through the safety rules, a tick per sample: it drives only between press and release.
    safety, drove = Safety(0.1), []
    for s in got:
        safety.offer(s)
        hands = safety.step(s.t_s, False)
        drove.append(command(hands, MAPPING)[0] > 0)
    assert drove == [False, False, False, True, True, True, True, False, False, False]


def test_an_8_bit_pad_turns_full_left_and_right_and_a_repeat_is_still_held():
    got = samples("hid8_turn.jsonl")
    centre, left, right, repeat = got[0], got[2], got[3], got[4]
    assert centre.axes[0] == pytest.approx(2 * 128 / 255 - 1) and MAPPING.q_d(centre.axes) == (0.0, 0.0)
    assert MAPPING.q_d(left.axes)[1] == pytest.approx(math.pi / 2)           # full left: +ω at v_max
    assert MAPPING.q_d(right.axes)[1] == pytest.approx(-math.pi / 2)
    assert left.enable and repeat.enable


def test_a_device_source_needs_a_device():
    with pytest.raises(OperatorError, match="device needs a device"):
        sources.kind_of("device", "--operator")
    kind, arg = sources.kind_of("device:/dev/input/event99", "--operator")
    with pytest.raises(OperatorError, match=r"device:/dev/input/event99: cannot open /dev/input/event99"):
        kind.open(arg, scenario.load(ROOT / "scenarios" / "paper.toml"), ROOT)
