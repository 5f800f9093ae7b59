"""A plain P controller as a teleop control scheme (an example of a third-party scheme).

    leader:   τ_m = K_m (z_s(t − d1) − k_g q_m)        the coordination error (8), no damping
    follower: u_s = K_s (k_g q_m(t − d2) − z_s)        the coordination error (9), no damping

Parameters from the scenario table [schemes.p]:

    [schemes.p]
    K_m = 1.8    # N m per (m/s): the paper's K_pm (Table 5)
    K_s = 30.0   # N per (m/s): the paper's K_ps (Table 5)

Nothing here touches teleop's code: the laws are Numba kernels with the sites' contracts
(leader_site/site.py `leader_tick`, follower_site/site.py `follower_tick`; `remote` as
teleop/kernels/body.py lays it out) and `SCHEME` is what the entry point `teleop.schemes: p`
names.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from teleop.kernels.jit import kernel
from teleop.schemes import Scheme, SchemeSetup, SiteLaw


@dataclass(frozen=True)
class PParams:
    K_m: float   # N m/(m/s)  leader gain on e_m
    K_s: float   # N/(m/s)    follower gain on e_s


class LawParams(NamedTuple):
    K: float
    k_g: float


@kernel(inline="always")
def leader_law(p, c, q, qd, remote, t, h, adapt, signals, first):
    e0, e1 = remote[0] - p.k_g * q[0], remote[1] - p.k_g * q[1]    # (8)
    if first:
        signals[0], signals[1] = e0, e1
    # τ_m does not depend on q̇_m: no implicit damping. The channel's force at this port is the
    # follower's as it arrives (remote[6:8], teleop/kernels/body.py FORCE); no wave.
    return (p.K * e0, p.K * e1), (0.0, 0.0), (remote[6], remote[7]), (0.0, 0.0)


@kernel(inline="always")
def follower_law(p, c, pp, s, z_s, zd_s, remote, t, h, adapt, signals, first):
    e0, e1 = p.k_g * remote[0] - z_s[0], p.k_g * remote[1] - z_s[1]  # (9)
    if first:
        signals[0], signals[1] = e0, e1
    u = (p.K * e0, p.K * e1)
    # z_s moves with v_s only through (12): ∂u/∂v_s = 0 now. Port: the command it tracks, u.
    return u, (0.0, 0.0), (p.k_g * remote[0], p.k_g * remote[1]), u, (0.0, 0.0)


def build(rs, params: PParams) -> SchemeSetup:
    k_g = rs.scenario.coupling.k_g
    return SchemeSetup(LawParams(params.K_m, k_g), LawParams(params.K_s, k_g), np.zeros(0), np.zeros(0))


SCHEME = Scheme("p", "plain P at each site (examples/p_scheme, a third-party package)",
                SiteLaw(leader_law, (("e_m", 2),)), SiteLaw(follower_law, (("e_s", 2),)), build,
                params=PParams, table="p", reference="examples/p_scheme")
