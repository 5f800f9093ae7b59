"""Control schemes: the pair of control laws a run uses, found by name.

A scheme is a leader law and a follower law (Numba kernels with the contracts of
leader_site/site.py `leader_tick` and follower_site/site.py `follower_tick`), the parameters they
need (a frozen dataclass filled from the scenario table `[schemes.<table>]`, or, for the paper's
schemes, from the paper's own tables), the per-site controller state each needs (its size and
initial value, made by `build`) and the signals each records (columns of the trajectory and of
the Rerun recording, after the site's own).

Schemes are found by name (`teleop schemes` lists them): the built-in ones (the paper's A and B,
the P+d baseline, wave variables, time-domain passivity) and those of installed packages that
declare an entry point in the group `teleop.schemes` naming a `Scheme` object:

    [project.entry-points."teleop.schemes"]
    p = "p_scheme:SCHEME"

`--scheme NAME` (or `[control] scheme = "NAME"` in a scenario) selects one. The runner, the
networked sites and lockstep call a scheme's laws exactly as they call the paper's: compiled into
the site's tick (teleop.kernels.jit.specialize), with no per-tick Python.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from teleop.config.scenario import ScenarioError
from teleop.schemes.interface import Scheme, SchemeSetup, SiteLaw

__all__ = ["ENTRY_POINT_GROUP", "Scheme", "SchemeSetup", "SiteLaw", "available", "builtin", "get"]
ENTRY_POINT_GROUP = "teleop.schemes"


def builtin() -> dict[str, Scheme]:
    from teleop.schemes import classic, paper   # here: they import the interface, the registry need not load them

    return {s.name: s for s in (paper.A, paper.B, paper.PD, classic.WAVE_SCHEME, classic.TDPA_SCHEME)}


def available() -> dict[str, Scheme]:
    """Every scheme by name: the built-in ones, then the entry points of `teleop.schemes` (a
    third-party name equal to a built-in one is refused: ScenarioError)."""
    found = builtin()
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            scheme = ep.load()
        except Exception as exc:  # a broken plug-in is the user's to fix: name it
            raise ScenarioError(f"scheme entry point '{ep.name}' ({ep.value}) fails to load: {exc}") from None
        if not isinstance(scheme, Scheme):
            raise ScenarioError(f"scheme entry point '{ep.name}' ({ep.value}) is not a teleop.schemes.Scheme")
        if scheme.name != ep.name:
            raise ScenarioError(f"scheme entry point '{ep.name}' names a scheme called '{scheme.name}'")
        if ep.name in found and found[ep.name] is not scheme:
            raise ScenarioError(f"scheme entry point '{ep.name}' ({ep.value}) clashes with a built-in scheme")
        found[ep.name] = scheme
    return found


_cache: dict[str, Scheme] = {}


def get(name: str) -> Scheme:
    """The scheme called `name`; ScenarioError listing the known ones if there is none."""
    if name not in _cache:
        known = available()
        if name not in known:
            raise ScenarioError(f"unknown scheme '{name}' (known: {', '.join(known)})")
        _cache[name] = known[name]
    return _cache[name]
