"""The teleoperation system assembled from a scenario: both sites' parameters, initial states and
the two directions' delay profiles. The in-process runner and the networked sites build their
sites here, so both start from the same numbers.
"""

from dataclasses import dataclass

import numpy as np

from follower_site.controller import FollowerControlParams
from follower_site.skid_steer import SkidSteerParams
from leader_site.controller import LeaderControlParams
from leader_site.manipulator import ManipulatorParams
from netem import profiles
from netem.loss import LossModel, parse_loss
from netem.profiles import DelayProfile, ProfileError
from teleop import flnn, stability
from teleop.supervision import SupervisionParams
from teleop.scenario import SETTINGS, Scenario, ScenarioError


@dataclass(frozen=True)
class RunSpec:
    """What a run is: scenario, delay case, damping setting, seed, duration."""

    scenario: Scenario
    case: str
    setting: str
    seed: int
    duration_s: float
    perturb_initial: bool = False  # Test C: draw the initial conditions from the seed

    @property
    def bounds(self) -> tuple[float, float]:
        return self.scenario.bounds(self.case)

    @property
    def n_ticks(self) -> int:
        return int(round(self.duration_s * self.scenario.run.exchange_hz))

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.scenario.run.exchange_hz))


def spec(sc: Scenario, case: str | None = None, setting: str | None = None, seed: int | None = None,
         duration_s: float | None = None, perturb_initial: bool = False) -> RunSpec:
    """A RunSpec with the scenario's defaults for whatever is not given, validated."""
    case = sc.run.case if case is None else case
    setting = sc.run.setting if setting is None else setting
    sc.bounds(case)
    if setting not in SETTINGS:
        raise ScenarioError(f"unknown setting '{setting}' (known: {', '.join(SETTINGS)})")
    duration = sc.run.duration_s if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ScenarioError(f"duration must be positive, got {duration}")
    return RunSpec(sc, case, setting, sc.run.seed if seed is None else int(seed), duration, perturb_initial)


@dataclass(frozen=True)
class LeaderSetup:
    plant: ManipulatorParams
    control: LeaderControlParams
    x0: np.ndarray        # (4,) [q_m, q̇_m]
    tau_h_windows: np.ndarray


@dataclass(frozen=True)
class FollowerSetup:
    plant: SkidSteerParams
    control: FollowerControlParams
    s0: np.ndarray        # (8,) [x, y, φ, v, ω, v_y, z_s]
    f_e_windows: np.ndarray


@dataclass(frozen=True)
class LinkSetup:
    d1: DelayProfile      # follower → leader
    d2: DelayProfile      # leader → follower
    hold_initial: bool    # receivers output the other site's initial state before the first sample
    loss1: LossModel      # d1's losses and dropouts
    loss2: LossModel
    seed: int             # of the loss draws

    def loss(self, direction: str) -> LossModel:
        return self.loss1 if direction == "d1" else self.loss2

    def delay(self, direction: str) -> DelayProfile:
        return self.d1 if direction == "d1" else self.d2


def _initial(rs: RunSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ini = rs.scenario.initial
    q_m = np.array(ini.q_m)
    z_s = np.array(ini.z_s)
    v_s = np.array(ini.v_s)
    if rs.perturb_initial:
        sw = rs.scenario.sweep
        rng = np.random.default_rng([rs.seed, 0x1C])
        q_m = q_m + rng.uniform(-sw.q_spread, sw.q_spread, 2)
        v_s = rs.scenario.coupling.k_g * q_m + rng.uniform(-sw.v_spread, sw.v_spread, 2)
        z_s = v_s.copy()
    return q_m, z_s, v_s


def leader(rs: RunSpec) -> LeaderSetup:
    sc, lc = rs.scenario, rs.scenario.leader_control
    T1, T2 = rs.bounds
    alpha_m, _ = stability.damping(sc, rs.setting, T1, T2)
    nn = rs.setting != "pd"
    seed_m, _ = flnn.site_seeds(rs.seed)
    control = LeaderControlParams(
        K_m=np.array(lc.K_m), Lambda_m=np.array(lc.Lambda_m),
        delta_m=np.array(lc.delta_m) if nn else np.zeros(2),
        Gamma_m=lc.Gamma_m, eta_m=lc.eta_m, alpha_m=alpha_m, beta_m=lc.beta_m if nn else 0.0,
        k_g=sc.coupling.k_g, eps_sgn=lc.eps_sgn, nn_on=1.0 if nn else 0.0,
        V_m=flnn.input_weights(seed_m, flnn.LEADER_INPUTS, lc.hidden))
    q_m, _, _ = _initial(rs)
    x0 = np.concatenate([q_m, np.array(sc.initial.qd_m)])
    return LeaderSetup(sc.leader, control, x0, sc.windows("operator"))


def follower(rs: RunSpec) -> FollowerSetup:
    sc, fc = rs.scenario, rs.scenario.follower_control
    T1, T2 = rs.bounds
    _, alpha_s = stability.damping(sc, rs.setting, T1, T2)
    nn = rs.setting != "pd"
    _, seed_s = flnn.site_seeds(rs.seed)
    control = FollowerControlParams(
        gamma_s=fc.gamma_s, K_s=np.array(fc.K_s), Lambda_s=np.array(fc.Lambda_s),
        delta_s=np.array(fc.delta_s) if nn else np.zeros(2),
        Gamma_s=fc.Gamma_s, eta_s=fc.eta_s, alpha_s=alpha_s, k_g=sc.coupling.k_g,
        eps_sgn=fc.eps_sgn, nn_on=1.0 if nn else 0.0,
        V_s=flnn.input_weights(seed_s, flnn.FOLLOWER_INPUTS, sc.leader_control.hidden))
    _, z_s, v_s = _initial(rs)
    s0 = np.array([0.0, 0.0, 0.0, v_s[0], v_s[1], 0.0, z_s[0], z_s[1]])
    return FollowerSetup(sc.follower, control, s0, sc.windows("environment"))


def weights(rs: RunSpec) -> tuple[np.ndarray, np.ndarray]:
    """Ŵ_m(0) = Ŵ_s(0) = 0 (SPEC §5)."""
    L = rs.scenario.leader_control.hidden
    return np.zeros((L, 2)), np.zeros((L, 2))


def delay_profile(rs: RunSpec, direction: str) -> DelayProfile:
    """The scenario's profile for 'd1' or 'd2', validated against Assumption 3 at the case bounds."""
    d = rs.scenario.delay
    T = rs.bounds[0] if direction == "d1" else rs.bounds[1]
    inline = d.d1 if direction == "d1" else d.d2
    if inline:
        prof = profiles.parse(inline, direction, rs.duration_s)
    elif d.shape == "constant" or T == 0.0:
        prof = profiles.constant(T)
    else:
        phase = d.phase_d1_rad if direction == "d1" else d.phase_d2_rad
        prof = profiles.sine(d.mean_fraction * T, d.amp_fraction * T, d.period_s, phase)
    prof.validate(direction, T, d.mu, rs.duration_s)
    return prof


def loss_model(rs: RunSpec, direction: str) -> LossModel:
    """The scenario's loss model for 'd1' or 'd2' with its dropout windows."""
    lk = rs.scenario.link
    spec = lk.loss_d1 if direction == "d1" else lk.loss_d2
    try:
        model = parse_loss(spec)
    except ProfileError as exc:
        raise ScenarioError(f"{rs.scenario.source}: [link] loss_{direction}: {exc}") from None
    return model.with_dropouts((s, d) for which, s, d in lk.dropouts if which in (direction, "both"))


def link(rs: RunSpec) -> LinkSetup:
    return LinkSetup(delay_profile(rs, "d1"), delay_profile(rs, "d2"), rs.scenario.delay.history == "initial",
                     loss_model(rs, "d1"), loss_model(rs, "d2"), rs.seed)


def supervision(rs: RunSpec, site: str) -> SupervisionParams:
    """The link supervisor of 'leader' (watching d1) or 'follower' (watching d2)."""
    sv, k_g = rs.scenario.supervision, rs.scenario.coupling.k_g
    T1, T2 = rs.bounds
    decel = np.array([sv.decel_v_mps2, sv.decel_w_radps2])
    leader_site = site == "leader"
    return SupervisionParams(
        bridge_after=sv.bridge_after_s, stop_after=sv.stop_after_s, resume_after=sv.resume_after_s,
        # The leader's remote is z_s (velocity units); the follower's is q_m, scaled by k_g.
        rate=decel if leader_site else decel / k_g,
        stop_to_zero=0.0 if leader_site else 1.0,
        hold_damping=sv.hold_damping_Nms if leader_site else 0.0,
        brake_gain=0.0 if leader_site else sv.brake_gain_per_s,
        jerk=sv.kf_jerk_follower if leader_site else sv.kf_jerk_leader,
        sigma_pos=sv.kf_sigma_pos, sigma_vel=sv.kf_sigma_vel,
        period=rs.period_ns * 1e-9, first_due=T1 if leader_site else T2)
