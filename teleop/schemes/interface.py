"""The scheme interface: what a control scheme is (teleop/schemes/__init__.py finds them by name)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from teleop.config.scenario import Scenario, ScenarioError, coerce

@dataclass(frozen=True)
class SiteLaw:
    """One site's half of a scheme."""

    law: Any                                 # the kernel (@kernel(inline="always")), the site's contract
    signals: tuple[tuple[str, int], ...]     # (name, width) it writes to `signals` each tick, in order

    @property
    def width(self) -> int:
        return sum(w for _, w in self.signals)


@dataclass(frozen=True)
class SchemeSetup:
    """What `build` makes for a run: each law's parameters (a NamedTuple of floats and float
    arrays, as Numba takes it) and its initial controller state (1-D float64)."""

    leader_params: Any
    follower_params: Any
    leader_state: np.ndarray
    follower_state: np.ndarray


@dataclass(frozen=True)
class Scheme:
    """A control scheme. build(rs, params) -> SchemeSetup, where params is the `params` dataclass
    filled from the scenario's `[schemes.<table>]` (None when `table` is None: the scheme reads the
    scenario's own tables)."""

    name: str
    summary: str                             # one line, for `teleop schemes`
    leader: SiteLaw
    follower: SiteLaw
    build: Callable[[Any, Any], SchemeSetup]
    params: type | None = None               # frozen dataclass of its parameters (units in its doc)
    table: str | None = None                 # its scenario table is [schemes.<table>]
    reference: str = ""                      # where the laws come from

    def parameters(self, sc: Scenario) -> Any:
        """The params dataclass from the scenario's [schemes.<table>]; ScenarioError naming what
        is missing, unknown or mistyped."""
        if self.params is None:
            return None
        where = f"{sc.source}: [schemes.{self.table}]"
        values = sc.schemes.get(self.table)
        if values is None:
            raise ScenarioError(f"{where}: missing table (scheme '{self.name}' reads its parameters there)")
        types = {f.name: f.type for f in dataclasses.fields(self.params)}
        unknown = sorted(set(values) - set(types))
        if unknown:
            raise ScenarioError(f"{where}: unknown key {unknown[0]}")
        missing = [k for k in types if k not in values]
        if missing:
            raise ScenarioError(f"{where}: missing key {missing[0]} (scheme '{self.name}')")
        hints = _hints(self.params)
        return self.params(**{k: coerce(values[k], hints[k], f"{where} {k}") for k in types})

    def setup(self, rs) -> SchemeSetup:
        return self.build(rs, self.parameters(rs.scenario))


def _hints(cls) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(cls)


