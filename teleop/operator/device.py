"""A Linux joystick or gamepad as the operator's source, through evdev: `device:/dev/input/eventN`
or `device:auto` (the first input device with a stick and a right shoulder button).

`PadState` turns the kernel's input events into the standard gamepad layout the console's
Gamepad API gives too, so one [operator] mapping serves both:

    axes     0 ABS_X, 1 ABS_Y (left stick), 2 ABS_RX, 3 ABS_RY (right stick), each scaled from the
             device's [min, max] to [−1, 1] (pushed forward or left reads −1, as in the browser)
    buttons  the standard order: 0 A (BTN_SOUTH), 1 B (BTN_EAST), 2 X, 3 Y, 4 BTN_TL, 5 BTN_TR,
             6 BTN_TL2, 7 BTN_TR2, 8 BTN_SELECT, 9 BTN_START, 10 BTN_THUMBL, 11 BTN_THUMBR,
             12-15 the d-pad (up, down, left, right, from ABS_HAT0X/Y), 16 BTN_MODE

A sample is complete at each SYN_REPORT (the kernel's end of one report), stamped with the
kernel's time of the report for the input latency; after REPEAT_S without a report the state it
left is a sample again (a device reports changes only). The reader thread keeps only the newest;
an unplugged device ends the thread, so the samples stop and the input timeout takes the hands off.

A device with force feedback (EV_FF with FF_RUMBLE) rumbles the pattern of
teleop/operator/feedback.py: a long full rumble at a safe stop, a short weak one when the link
comes back, else in proportion to the arm's torque. One rumble effect is uploaded, then modified
and played again by a thread of its own every FF_PERIOD_S from the leader's newest status (the
tick only swaps a reference: no ioctl on its path); close erases it.
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from teleop.operator import OperatorError
from teleop.operator.feedback import Rumble, touching
from teleop.operator.safety import Sample

EV_SYN, EV_KEY, EV_ABS, EV_FF, SYN_REPORT, FF_RUMBLE = 0, 1, 3, 0x15, 0, 0x50
FF_PERIOD_S = 0.05
# A device reports changes only: a stick held still sends nothing. Its state is a sample again
# after this long without an event, so the input timeout ([operator] timeout_s, 0.1 s) measures
# whether the device is there and read, not whether the hand moves.
REPEAT_S = 0.02
ABS_X, ABS_Y, ABS_RX, ABS_RY, ABS_HAT0X, ABS_HAT0Y = 0, 1, 3, 4, 16, 17
AXES = (ABS_X, ABS_Y, ABS_RX, ABS_RY)
# X and Y by the codes pads emit for them (0x133 BTN_X, 0x134 BTN_Y; newer headers name them
# BTN_NORTH and BTN_WEST): the standard layout's buttons[2] and [3].
BUTTONS = {0x130: 0, 0x131: 1, 0x133: 2, 0x134: 3, 0x136: 4, 0x137: 5, 0x138: 6, 0x139: 7,
           0x13a: 8, 0x13b: 9, 0x13d: 10, 0x13e: 11, 0x13c: 16}
N_BUTTONS = 17
BTN_TR = 0x137


@dataclass
class PadState:
    """The device's axes and buttons as the events left them. ranges: ABS code -> (min, max)."""

    ranges: dict[int, tuple[int, int]]
    enable_button: int
    axes: list[float] = field(default_factory=lambda: [0.0] * len(AXES))
    buttons: list[bool] = field(default_factory=lambda: [False] * N_BUTTONS)

    def apply(self, t_s: float, type_: int, code: int, value: int, wall_ms: float = math.nan) -> Sample | None:
        """One event; at a SYN_REPORT, the sample it completes, stamped t_s (wall_ms: the
        report's time on the wall clock)."""
        if type_ == EV_ABS and code in AXES and code in self.ranges:
            lo, hi = self.ranges[code]
            self.axes[AXES.index(code)] = min(1.0, max(-1.0, 2.0 * (value - lo) / (hi - lo) - 1.0))
        elif type_ == EV_ABS and code in (ABS_HAT0X, ABS_HAT0Y):
            first = 14 if code == ABS_HAT0X else 12      # left/right, up/down
            self.buttons[first], self.buttons[first + 1] = value < 0, value > 0
        elif type_ == EV_KEY and code in BUTTONS:
            self.buttons[BUTTONS[code]] = value != 0    # 1 pressed, 2 auto-repeat, 0 released
        elif type_ == EV_SYN and code == SYN_REPORT:
            return self.sample(t_s, wall_ms)
        return None

    def sample(self, t_s: float, wall_ms: float = math.nan) -> Sample:
        """The device's state as the events left it, stamped t_s."""
        buttons = tuple(self.buttons)
        return Sample(t_s, tuple(self.axes), buttons, buttons[self.enable_button]
                      if self.enable_button < N_BUTTONS else False, wall_ms)


class EvdevSource:
    """The device at `path` ("auto": found), read on a thread of its own; rumbled on another
    if it has FF_RUMBLE. tau_max: the arm's clamp [N m], the rumble's full scale."""

    def __init__(self, path: str, enable_button: int, tau_max: float):
        try:
            import evdev   # here: the one module that speaks evdev, loaded only for a device source
        except ImportError:
            raise OperatorError(f"device:{path}: needs the evdev package (pip install 'teleop-flnn[device]')") from None

        self._evdev = evdev
        self.path = _find_pad(evdev) if path == "auto" else path
        try:
            self.device = evdev.InputDevice(self.path)
        except OSError as exc:
            raise OperatorError(f"device:{path}: cannot open {self.path} ({exc.strerror})") from None
        caps = self.device.capabilities(absinfo=True)
        ranges = {code: (info.min, info.max) for code, info in caps.get(EV_ABS, []) if code in AXES and info.max > info.min}
        if ABS_X not in ranges or ABS_Y not in ranges:
            self.device.close()
            raise OperatorError(f"device:{path}: {self.path} ({self.device.name}) has no stick (ABS_X, ABS_Y)")
        self.pad = PadState(ranges, enable_button)
        self.newest: Sample | None = None
        self.status: dict | None = None
        self.rumbles = FF_RUMBLE in caps.get(EV_FF, [])
        self.rumble = Rumble(tau_max)
        self.effect_id = -1      # the uploaded rumble effect (-1: none yet)
        self.stopping = threading.Event()
        self.threads: list[threading.Thread] = []

    def start(self, clock: Callable[[], float]) -> None:
        def read():
            try:
                while not self.stopping.is_set():
                    if not select.select([self.device.fd], [], [], REPEAT_S)[0]:
                        self.newest = self.pad.sample(clock(), time.time() * 1e3)   # nothing changed: still so
                        continue
                    for ev in self.device.read():
                        sample = self.pad.apply(clock(), ev.type, ev.code, ev.value, ev.timestamp() * 1e3)
                        if sample is not None:
                            self.newest = sample
            except (OSError, ValueError):   # unplugged, or closed by close(): no more samples
                pass

        def feel():
            try:
                while not self.stopping.wait(FF_PERIOD_S):
                    status = self.status
                    if status is not None:
                        effect = self.rumble.step(status["t_s"], status["link"], status["tau_h"], touching(status))
                        if effect is not None:
                            self._play(*effect)
            except OSError:   # unplugged: no more rumble
                pass

        self.threads = [threading.Thread(target=read, name="operator-device", daemon=True)]
        if self.rumbles:
            self.threads.append(threading.Thread(target=feel, name="operator-rumble", daemon=True))
        for t in self.threads:
            t.start()

    def _play(self, strong: float, weak: float, duration_ms: int) -> None:
        """Upload the rumble (the one effect, modified in place after the first) and play it."""
        ff = self._evdev.ff
        rumble = ff.Rumble(strong_magnitude=round(strong * 0xFFFF), weak_magnitude=round(weak * 0xFFFF))
        effect = ff.Effect(FF_RUMBLE, self.effect_id, 0, ff.Trigger(0, 0), ff.Replay(duration_ms, 0),
                           ff.EffectType(ff_rumble_effect=rumble))
        self.effect_id = self.device.upload_effect(effect)
        self.device.write(EV_FF, self.effect_id, 1)

    def poll(self) -> Sample | None:
        sample, self.newest = self.newest, None
        return sample

    def show(self, status: dict) -> None:
        self.status = status   # the rumble thread's to read

    def close(self) -> None:
        self.stopping.set()
        for t in self.threads[1:]:
            t.join(timeout=1.0)
        if self.effect_id >= 0:
            try:
                self.device.erase_effect(self.effect_id)
            except OSError:
                pass   # unplugged
        self.device.close()
        for t in self.threads[:1]:
            t.join(timeout=1.0)


def _find_pad(evdev) -> str:
    for path in evdev.list_devices():
        dev = evdev.InputDevice(path)
        try:
            caps = dev.capabilities()
            if {ABS_X, ABS_Y} <= set(caps.get(EV_ABS, [])) and BTN_TR in caps.get(EV_KEY, []):
                return path
        finally:
            dev.close()
    raise OperatorError("device:auto: no joystick or gamepad (a stick and a right shoulder button) in /dev/input")


def open_source(arg: str, sc, out_dir: Path) -> EvdevSource:
    """The source of `device:ARG` for the run's Scenario sc (its mapping's enable button, its
    arm's clamp)."""
    return EvdevSource(arg, sc.operator_mapping().enable_button, sc.operator.tau_max_Nm)
