"""The paper's scheme (Patiño et al. 2025, (14), (15), (29), (30)) and the P+d baseline, as plug-ins.

    A   the paper's damping + FLNN with Test A's fixed damping (Table 5)
    B   the same with Test B's damping from the delay bounds (SPEC §4: max(α_A, margin × (35)))
    pd  P+d (SPEC §8, Nuño et al.): B's damping, the networks, δ and β_m off

All three read the paper's tables ([leader_control], [follower_control], [coupling], [damping]),
not a [schemes.*] table, and share one pair of laws (leader_site/controller.py, follower_site/
controller.py: paper_law), so they share their compiled code too.
"""

import numpy as np

from follower_site import controller as fctl
from follower_site.controller import FollowerControlParams
from leader_site import controller as lctl
from leader_site.controller import LeaderControlParams
from teleop.config import stability
from teleop.kernels import flnn
from teleop.schemes.interface import Scheme, SchemeSetup, SiteLaw

LEADER = SiteLaw(lctl.paper_law, lctl.SIGNALS)
FOLLOWER = SiteLaw(fctl.paper_law, fctl.SIGNALS)


def control_params(rs, scheme: str) -> tuple[LeaderControlParams, FollowerControlParams]:
    """Both laws' parameters of a scheme (A, B or pd) at the run's delay bounds and seed."""
    sc, lc, fc = rs.scenario, rs.scenario.leader_control, rs.scenario.follower_control
    g = stability.gains(sc, scheme, *rs.bounds)
    nn_on = 1.0 if g.networks else 0.0
    seed_m, seed_s = flnn.site_seeds(rs.seed)
    leader = LeaderControlParams(
        K_m=np.array(lc.K_m), Lambda_m=np.array(lc.Lambda_m), delta_m=np.array(g.delta_m),
        Gamma_m=lc.Gamma_m, eta_m=lc.eta_m, alpha_m=g.alpha_m, beta_m=g.beta_m,
        k_g=sc.coupling.k_g, eps_sgn=lc.eps_sgn, nn_on=nn_on,
        V_m=flnn.input_weights(seed_m, flnn.LEADER_INPUTS, lc.hidden))
    follower = FollowerControlParams(
        gamma_s=fc.gamma_s, K_s=np.array(fc.K_s), Lambda_s=np.array(fc.Lambda_s), delta_s=np.array(g.delta_s),
        Gamma_s=fc.Gamma_s, eta_s=fc.eta_s, alpha_s=g.alpha_s, k_g=sc.coupling.k_g,
        eps_sgn=fc.eps_sgn, nn_on=nn_on,
        V_s=flnn.input_weights(seed_s, flnn.FOLLOWER_INPUTS, fc.hidden))
    return leader, follower


def _builder(scheme: str):
    def build(rs, _params) -> SchemeSetup:
        leader, follower = control_params(rs, scheme)
        # Ŵ_m(0) = Ŵ_s(0) = 0 (SPEC §5); σ is scratch.
        return SchemeSetup(leader, follower, np.zeros(lctl.state_size(leader)), np.zeros(fctl.state_size(follower)))
    return build


REFERENCE = "Patiño et al. 2025, Mathematics 13, 2071: (14), (15), (29), (30); P+d: SPEC §8 (Nuño et al.)"
A = Scheme("A", "the paper's damping + FLNN, Test A's fixed damping (Table 5)", LEADER, FOLLOWER, _builder("A"),
           reference=REFERENCE)
B = Scheme("B", "the paper's damping + FLNN, damping from the delay bounds (35) (Test B)", LEADER, FOLLOWER,
           _builder("B"), reference=REFERENCE)
PD = Scheme("pd", "P+d baseline: B's damping, no networks, no δ, no β_m (SPEC §8)", LEADER, FOLLOWER,
            _builder("pd"), reference=REFERENCE)
