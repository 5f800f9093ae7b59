"""Operator sources: where τ_h comes from, named like a scheme in `[operator] source` or by
`--operator SOURCE` (`teleop operators` lists them):

    script           the scenario's τ_h windows (the paper's §4.2; the default)
    course           a scripted person driving the scenario's course ([task]) by what reaches the
                     leader (teleop/operator/pilot.py): q_d from the delivered follower state
    replay:RUN_DIR   the operator stream recorded by an earlier run (teleop/operator/stream.py):
                     the same q_d over the same ticks, through the same arm model
    console          the web console in the operator's browser (teleop/operator/console.py),
    console:PORT     on a free port or PORT (of 127.0.0.1, or of the launch's --console-bind)
    device:auto      a Linux joystick or gamepad through evdev (teleop/operator/device.py), the
    device:PATH      first one found or /dev/input/eventN

and those of installed packages, declared in the entry-point group `teleop.operators` naming a
`SourceKind` whose `open(arg, scenario, run_dir)` makes a live source:

    [project.entry-points."teleop.operators"]
    mypad = "mypad:SOURCE"

A live source is read by the leader's loop once per tick (`LiveSource.poll`) and turned into q_d
by the safety rules and the mapping (teleop/operator/live.py); it runs on the wall clock, so a run
with one is a real-time launch. script, course and replay need no person: `teleop simulate` takes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from importlib.metadata import entry_points
from typing import Any, Callable, Protocol

from teleop.operator import OperatorError
from teleop.operator.safety import Sample

ENTRY_POINT_GROUP = "teleop.operators"


class LiveSource(Protocol):
    """A person's input, read at the leader's ticks."""

    def start(self, clock: Callable[[], float]) -> None:
        """Begin reading; clock() is the leader's time [s], on which samples are stamped."""

    def poll(self) -> Sample | None:
        """The newest sample since the last poll (None: nothing new). Never blocks."""

    def show(self, status: dict) -> None:
        """What the person should see or feel this tick (link state, feedback torque); may drop it."""

    def close(self) -> None:
        """Stop reading and release the device or the port (called also when start was not)."""


@dataclass(frozen=True)
class SourceKind:
    """A kind of source: the part of a source string before ':'."""

    name: str
    summary: str        # one line for `teleop operators`
    live: bool          # a person at the controls (a real-time launch only)
    # A live kind: its source for the argument after ':', the run's Scenario (its [operator]) and
    # the leader's run directory (where it may leave what the person needs: the console's URL).
    open: Callable[..., LiveSource] | None = None
    serves: bool = False   # a built-in that serves a page: open takes a console.Serving as well


def builtin() -> dict[str, SourceKind]:
    from teleop.operator import console, device   # here: they import sources' types

    return {k.name: k for k in (
        SourceKind("script", "the scenario's tau_h windows, [operator] windows (the paper's operator)", False),
        SourceKind("course", "the scenario's course ([task]) driven by pure pursuit of its centre line, from the "
                   "follower's state as it reaches the leader", False),
        SourceKind("replay", "replay:RUN_DIR, the operator stream an earlier run recorded, the same q_d tick by tick",
                   False),
        SourceKind("console", "console or console:PORT, the web console: keyboard, pointer stick, gamepad (a "
                   "browser on this machine, or elsewhere with launch --console-bind)", True, console.open_source,
                   serves=True),
        SourceKind("device", "device:auto or device:/dev/input/eventN, a Linux joystick or gamepad (evdev)", True,
                   device.open_source),
    )}


def available() -> dict[str, SourceKind]:
    """Every kind by name: the built-in ones, then the entry points of `teleop.operators` (a
    broken one, or one named like a built-in, is an OperatorError naming it)."""
    found = builtin()
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            kind = ep.load()
        except Exception as exc:  # a broken plug-in is the user's to fix: name it
            raise OperatorError(f"operator entry point '{ep.name}' ({ep.value}) fails to load: {exc}") from None
        if not isinstance(kind, SourceKind) or not kind.live or kind.open is None:
            raise OperatorError(f"operator entry point '{ep.name}' ({ep.value}) is not a live "
                                "teleop.operator.sources.SourceKind with an open")
        if kind.name != ep.name or ep.name in found:
            raise OperatorError(f"operator entry point '{ep.name}' ({ep.value}) names '{kind.name}' or clashes "
                                "with a built-in source")
        found[ep.name] = kind
    return found


def kind_of(source: str, where: str) -> tuple[SourceKind, str]:
    """(its kind, the argument after ':') of a source string; OperatorError naming `where` and
    the known kinds if there is no such kind or the argument is missing or extra."""
    name, colon, arg = source.partition(":")
    known = available()
    if name not in known:
        raise OperatorError(f"{where}: unknown operator source '{source}' (known: {', '.join(known)}; "
                            "`teleop operators` lists them)")
    if name in ("script", "course") and colon:
        raise OperatorError(f"{where}: the source '{name}' takes no argument, got '{source}'")
    if name == "replay" and not arg:
        raise OperatorError(f"{where}: replay needs the run directory, replay:RUN_DIR")
    if name == "device" and not arg:
        raise OperatorError(f"{where}: device needs a device, device:auto or device:/dev/input/eventN")
    return known[name], arg
