"""evdev input events through PadState and the mapping, on event streams recorded in tests/data
(a line per event: [time_s, type, code, value], after a first line with the device's ranges); a
pad's force feedback through a stand-in device that records what it is told."""

import json
import math
import os
import threading
import time
from pathlib import Path

import pytest
import waits

from teleop.config import scenario
from teleop.operator import OperatorError, device, sources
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


class FakePad:
    """An evdev InputDevice stand-in: a pad with sticks, the shoulder buttons and FF_RUMBLE whose
    events the test sends (`send`: readable through a pipe, as a device's fd), and which records
    what is uploaded to it and played."""

    name = "fake rumble pad"

    def __init__(self, path):
        from evdev import AbsInfo, InputEvent

        self.path, self.event = path, InputEvent
        self.fd, self._w = os.pipe()
        self.absinfo = AbsInfo(0, -32768, 32767, 16, 128, 0)
        self.queued, self.closed = [], threading.Event()
        self.uploaded, self.writes, self.erased = [], [], []

    def capabilities(self, absinfo=True):
        return {device.EV_ABS: [(code, self.absinfo) for code in device.AXES], device.EV_KEY: [device.BTN_TR],
                device.EV_FF: [device.FF_RUMBLE]}

    def send(self, *events):
        """(type, code, value) events, then a SYN_REPORT."""
        now = time.time()
        self.queued += [self.event(int(now), int(now % 1 * 1e6), t, c, v) for t, c, v in
                        (*events, (device.EV_SYN, device.SYN_REPORT, 0))]
        os.write(self._w, b"x")

    def read(self):
        if self.closed.is_set():
            os.close(self.fd)
            raise OSError("closed")
        os.read(self.fd, 64)
        events, self.queued = self.queued, []
        return iter(events)

    def upload_effect(self, effect):
        self.uploaded.append((effect.id, effect.type, effect.u.ff_rumble_effect.strong_magnitude,
                              effect.u.ff_rumble_effect.weak_magnitude, effect.ff_replay.length))
        return 3   # the kernel's id for it, kept for every later upload

    def write(self, type_, code, value):
        self.writes.append((type_, code, value))

    def erase_effect(self, effect_id):
        self.erased.append(effect_id)

    def close(self):
        if not self.closed.is_set():
            self.closed.set()
            os.close(self._w)


@pytest.fixture
def fake_pad(monkeypatch):
    import evdev

    monkeypatch.setattr(evdev, "InputDevice", FakePad)
    src = device.EvdevSource("/dev/input/event7", 5, 4.0)
    src.start(time.monotonic)
    yield src
    src.close()


def test_a_stick_held_still_is_still_held_and_an_unplugged_device_s_samples_stop(fake_pad):
    pad = fake_pad.device
    pad.send((device.EV_KEY, device.BTN_TR, 1), (device.EV_ABS, device.ABS_Y, -32768))
    first = waits.until(fake_pad.poll, 5.0, "the press")
    assert first.enable and first.axes[1] == -1.0 and abs(first.wall_ms - time.time() * 1e3) < 1000
    # No event since: the state again every REPEAT_S, fresh for the input timeout.
    later = [waits.until(fake_pad.poll, 5.0, "a repeat") for _ in range(3)]
    assert all(s.enable and s.axes == first.axes and s.t_s > first.t_s for s in later)
    assert later[-1].t_s - later[0].t_s < 10 * device.REPEAT_S + 0.5
    pad.close()                                            # unplugged: the reader ends
    fake_pad.threads[0].join(5.0)
    assert not fake_pad.threads[0].is_alive()
    fake_pad.poll()
    time.sleep(3 * device.REPEAT_S)
    assert fake_pad.poll() is None


def test_a_rumble_pad_is_rumbled_at_a_stop_at_the_return_and_by_the_torque(fake_pad):
    src, pad = fake_pad, fake_pad.device
    for t, link, tau in ((0.0, "ok", (2.0, 0.0)), (0.5, "safe_stop", (4.0, 0.0)), (2.0, "ok", (0.0, 0.0))):
        src.show({"t_s": t, "link": link, "tau_h": tau})
        n = len(pad.uploaded)
        waits.until(lambda: len(pad.uploaded) > n, 5.0, f"an effect for {link}")
    src.close()
    (first_id, kind, *half), stop, back = pad.uploaded[:3]
    assert first_id == -1 and kind == device.FF_RUMBLE and half == [32768, 32768, 120]   # a new effect, then modified
    assert stop == (3, device.FF_RUMBLE, 0xFFFF, 0xFFFF, 600) and back == (3, device.FF_RUMBLE, 0, 32768, 200)
    assert pad.writes[:3] == [(device.EV_FF, 3, 1)] * 3 and pad.erased == [3] and pad.closed.is_set()
