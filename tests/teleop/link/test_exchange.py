"""The one compiled call per site tick (teleop/link/exchange.py) runs without Numba's runtime: it
cannot allocate, and it pays no reference count per array it touches (the per-tick cost that
made the kernel 3x slower: docs/performance.md)."""

from pathlib import Path

import pytest

from teleop import schemes
from teleop.config import scenario, system
from teleop.site import loop, sites

TEST_B = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"


@pytest.mark.parametrize("name", schemes.builtin())
def test_the_site_tick_neither_allocates_nor_counts_references(name):
    rs = system.spec(scenario.load(TEST_B), "s2", name, duration_s=0.01)
    for site in (sites.Leader(rs), sites.Follower(rs)):
        loop._warm_up(site, rs, system.link(rs).d1.compiled())   # a networked site's calls
        # Without the runtime Numba emits no reference counts and refuses to compile an
        # allocation ("NRT required but not enabled"): that it ran is the proof.
        assert site._exchange.targetoptions["_nrt"] is False
