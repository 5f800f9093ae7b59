"""A virtual gamepad (python-evdev's UInput) drives a real-time launch end to end: `--operator
device:/dev/input/eventN`, the right shoulder button held and the stick pushed forward, and the
follower moves; let go, it stops. Needs /dev/uinput writable (often not in a container): skipped
otherwise, with the reason, the suite's one allowed skip."""

import os
import subprocess
import sys
import time
from pathlib import Path

import host
import numpy as np
import pyarrow.parquet as pq
import pytest
import waits

from teleop.operator import stream
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER

ROOT = Path(__file__).resolve().parents[3]
UINPUT = Path("/dev/uinput")
HOLD_S, HOLD_V = 3.0, 0.4      # s, m/s: as the console's real run (test_console_run.py)

pytestmark = pytest.mark.skipif(not os.access(UINPUT, os.W_OK),
                                reason=f"{UINPUT} is absent or not writable here: no virtual gamepad can be made")


def test_a_virtual_gamepad_held_forward_drives_the_follower(tmp_path):
    from evdev import AbsInfo, UInput
    from evdev import ecodes as e

    stick = AbsInfo(0, -32768, 32767, 16, 128, 0)
    caps = {e.EV_ABS: [(e.ABS_X, stick), (e.ABS_Y, stick)], e.EV_KEY: [e.BTN_SOUTH, e.BTN_TR]}

    def attempt(k):
        out = tmp_path / f"run{k}"
        with UInput(caps, name="teleop virtual pad") as pad:
            cmd = [sys.executable, "-m", "teleop.apps.cli", "launch", str(ROOT / "scenarios" / "test_b.toml"), "--case",
                   "s0", "--duration", "12", "--operator", f"device:{pad.device.path}", "--rerun", "off",
                   "--out", str(out)]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            try:
                rows = lambda: next(iter(tmp_path.glob(f".{out.name}.partial-*/follower/rows.f64")), None)
                waits.until(lambda: rows() and waits.recorded_s(rows(), trajectory.width(PAPER, "follower")) > 1.0,
                            120.0, "the follower's first second", procs=[proc])
                pad.write(e.EV_KEY, e.BTN_TR, 1)          # released since the start: this press engages
                pad.write(e.EV_ABS, e.ABS_Y, -32768)       # full forward
                pad.syn()
                time.sleep(HOLD_S)                         # held still: the device sends nothing meanwhile
                pad.write(e.EV_KEY, e.BTN_TR, 0)
                pad.write(e.EV_ABS, e.ABS_Y, 0)
                pad.syn()
                _, err = proc.communicate(timeout=120)
            finally:
                proc.kill()
        assert proc.returncode == 0, err[-2000:]
        engaged = np.array(pq.read_table(out / "leader" / stream.FILE_NAME).column("engaged").to_numpy(zero_copy_only=False))
        drove = np.flatnonzero(engaged)
        assert drove.size and drove[-1] - drove[0] > (HOLD_S - 0.5) * 1000, "held about 3 s, no timeout meanwhile"
        v = np.load(out / "trajectory.npz")["v_s"][:, 0]
        assert v[drove[0]:drove[-1] + 1].max() > HOLD_V

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py
