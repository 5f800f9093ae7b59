"""Key expressions of a run, and the names in them (run id, sites, processes).

Every key of a run lives under teleop/<run id>/; names match [A-Za-z0-9_-]{1,64}, so a name can
never smuggle a wildcard (`*`, `**`) or a separator (`/`) into a key expression.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from teleop.errors import UserError

_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
SITES = ("leader", "follower")
OPERATOR = "operator"
IDENTITIES = (*SITES, "netem", OPERATOR)  # what `teleop certs` issues by default


def check_name(kind: str, value: str) -> str:
    """`value`, or UserError naming `kind` if it is not a valid name."""
    if not isinstance(value, str) or _NAME.fullmatch(value) is None:
        raise UserError(f"{kind} {value!r} must match [A-Za-z0-9_-]{{1,64}}")
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run; names (run id, sites, processes) match [A-Za-z0-9_-]{1,64}."""

    run_id: str

    def __post_init__(self) -> None:
        check_name("run id", self.run_id)

    @property
    def root(self) -> str:
        """Prefix of every key of the run."""
        return f"teleop/{self.run_id}"

    def raw(self, site: str) -> str:
        """States published by `site` towards the proxy."""
        return f"{self.root}/{check_name('site', site)}/state"

    def delivered(self, site: str) -> str:
        """States the proxy delivers to `site`."""
        return f"{self.root}/to_{check_name('site', site)}/state"

    def status(self, name: str) -> str:
        """Status reports of process `name`."""
        return f"{self.root}/{check_name('process name', name)}/status"

    def alive(self, name: str) -> str:
        """Liveliness token of process `name`."""
        return f"{self.root}/alive/{check_name('process name', name)}"

    @property
    def alive_any(self) -> str:
        """Liveliness tokens of every process of the run."""
        return f"{self.root}/alive/*"

    @property
    def control(self) -> str:
        """Queryable of the proxy's control plane."""
        return f"{self.root}/netem/control"


def keys(run_id: str) -> Keys:
    """The key expressions of run `run_id` (ValueError if the id is not a valid name)."""
    return Keys(run_id)
