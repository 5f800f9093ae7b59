"""The teleoperation system assembled from a scenario: both sites' parameters, initial states and
the two directions' delay profiles. The in-process runner and the networked sites build their
sites here, so both start from the same numbers.
"""

from dataclasses import dataclass

import numpy as np

from functools import cached_property
from typing import Any

from follower_site.contact import ContactParams
from follower_site.site import FollowerSiteParams
from follower_site.skid_steer import SkidSteerParams
from leader_site.manipulator import ManipulatorParams
from leader_site.site import LeaderSiteParams
from netem import profiles
from netem.impair import Impairments, parse_impairments
from netem.loss import LossModel, parse_link, parse_loss
from netem.profiles import DelayProfile, ProfileError
from teleop import schemes
from teleop.config.scenario import Scenario, ScenarioError
from teleop.link.supervision import SupervisionParams
from teleop.operator import stream
from teleop.operator.pilot import STATE_WIDTH as PILOT_STATE_WIDTH
from teleop.operator.pilot import PilotParams


@dataclass(frozen=True)
class RunSpec:
    """What a run is: scenario, delay case, control scheme (by name), seed, duration."""

    scenario: Scenario
    case: str
    scheme: str           # the scheme's name (teleop/schemes): A, B, pd, wave, tdpa or a plug-in's
    seed: int
    duration_s: float
    perturb_initial: bool = False  # Test C: draw the initial conditions from the seed

    @property
    def laws(self) -> schemes.Scheme:
        """The scheme called `scheme`: its two laws, their parameters and set-up (teleop.schemes)."""
        return schemes.get(self.scheme)

    @cached_property
    def control(self) -> schemes.SchemeSetup:
        """The scheme's law parameters and initial controller states for this run."""
        return self.laws.setup(self)

    @property
    def bounds(self) -> tuple[float, float]:
        return self.scenario.bounds(self.case)

    @property
    def n_ticks(self) -> int:
        return int(round(self.duration_s * self.scenario.run.exchange_hz))

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.scenario.run.exchange_hz))


def spec(sc: Scenario, case: str | None = None, scheme: str | None = None, seed: int | None = None,
         duration_s: float | None = None, perturb_initial: bool = False) -> RunSpec:
    """A RunSpec with the scenario's defaults for whatever is not given, validated."""
    case = sc.run.case if case is None else case
    scheme = sc.control.scheme if scheme is None else scheme
    sc.bounds(case)
    duration = sc.run.duration_s if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ScenarioError(f"duration must be positive, got {duration}")
    rs = RunSpec(sc, case, scheme, sc.run.seed if seed is None else int(seed), duration, perturb_initial)
    rs.control  # the scheme exists and its parameters are complete (ScenarioError naming what is not)
    return rs


@dataclass(frozen=True)
class LeaderSetup:
    plant: ManipulatorParams
    site: LeaderSiteParams
    control: Any          # the scheme's leader law parameters
    c0: np.ndarray        # the law's initial state
    x0: np.ndarray        # (4,) [q_m, q̇_m]
    operator_rows: np.ndarray   # (n, 4) the script's τ_h windows, or q_d rows of a live source or a replay (leader_site/site.py)


@dataclass(frozen=True)
class FollowerSetup:
    plant: SkidSteerParams
    site: FollowerSiteParams
    control: Any          # the scheme's follower law parameters
    c0: np.ndarray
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
    impair1: Impairments = Impairments()   # d1's jitter, reorder, duplicate, corrupt, rate, slot
    impair2: Impairments = Impairments()

    def impair(self, direction: str) -> Impairments:
        return self.impair1 if direction == "d1" else self.impair2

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


def hands_on_device(sc) -> bool:
    """Whether a person's hands hold the leader's device (a live source, the replay of one's
    stream, the course source's scripted person): τ_h comes from the arm model pulling toward q_d,
    not from the script's windows."""
    return sc.operator.source.partition(":")[0] != "script"


def operator_rows(rs: RunSpec) -> tuple[np.ndarray, bool]:
    """The leader's operator input rows and whether they are q_d for the arm model
    (leader_site/site.py): the script's τ_h windows; a replay's recorded q_d, a row per tick; or
    a live source's one row, neutral until the site's loop rewrites it each tick (the course
    pilot's too, which leaves it so: its q_d is the tick's own)."""
    sc = rs.scenario
    kind, _, arg = sc.operator.source.partition(":")
    if kind == "script":
        return sc.windows("operator"), False
    if kind == "replay":
        period_s = 1.0 / sc.run.exchange_hz
        return stream.replay_rows(stream.find(arg), period_s, period_s / sc.run.substeps), True
    return np.array([[-np.inf, np.inf, 0.0, 0.0]]), True


def pilot(rs: RunSpec) -> PilotParams:
    """The course source's pilot (teleop/operator/pilot.py), with a fresh state: the scenario's
    centre line (a course: teleop/config/task.py checked it has one), [operator] course keys; it
    stops within half the goal's radius of its centre."""
    sc = rs.scenario
    op = sc.operator
    return PilotParams(path=sc.task.centre_line(), speed_mps=op.course_speed_mps, lookahead_m=op.course_lookahead_m,
                       stop_m=0.5 * sc.task.goal[2], lead_s=op.course_lead_s, correction_s=op.course_correction_s,
                       gamma_s=sc.follower_control.gamma_s, v_max=op.v_max,
                       k_g=sc.coupling.k_g, state=np.zeros(PILOT_STATE_WIDTH))


def leader(rs: RunSpec) -> LeaderSetup:
    sc, ctl = rs.scenario, rs.control
    q_m, _, _ = _initial(rs)
    x0 = np.concatenate([q_m, np.array(sc.initial.qd_m)])
    rows, live = operator_rows(rs)
    site = LeaderSiteParams(k_g=sc.coupling.k_g, hand=sc.hand(), hand_live=live)
    if sc.operator.source == "course":
        site = site._replace(piloted=True, pilot=pilot(rs))
    return LeaderSetup(sc.leader, site, ctl.leader_params, ctl.leader_state.copy(), x0, rows)


def contact(sc: Scenario) -> ContactParams:
    """The follower's contact with [task]'s obstacles (follower_site/contact.py)."""
    t = sc.task
    return ContactParams(t.obstacles(), t.robot_radius_m, t.contact_stiffness_N_m, t.contact_damping_N_s_m,
                         t.contact_friction)


def follower(rs: RunSpec) -> FollowerSetup:
    sc, ctl = rs.scenario, rs.control
    _, z_s, v_s = _initial(rs)
    s0 = np.array([0.0, 0.0, 0.0, v_s[0], v_s[1], 0.0, z_s[0], z_s[1]])
    site = FollowerSiteParams(gamma_s=sc.follower_control.gamma_s, k_g=sc.coupling.k_g, contact=contact(sc))
    return FollowerSetup(sc.follower, site, ctl.follower_params, ctl.follower_state.copy(), s0,
                         sc.windows("environment"))


def _inline(rs: RunSpec, direction: str):
    """(delay, loss, impairments) of the direction's inline link string, None where it says nothing."""
    d = rs.scenario.delay
    inline = d.d1 if direction == "d1" else d.d2
    if not inline:
        return None, None, None
    return parse_link(inline, direction, rs.duration_s)


def delay_profile(rs: RunSpec, direction: str) -> DelayProfile:
    """The scenario's profile for 'd1' or 'd2'. Checked against Assumption 3 at the case bounds
    under delay.strict (else reported: assumption3); a negative delay is refused always."""
    d = rs.scenario.delay
    T = rs.bounds[0] if direction == "d1" else rs.bounds[1]
    prof = _inline(rs, direction)[0]
    if prof is None and (d.shape == "constant" or T == 0.0):
        prof = profiles.constant(T)
    elif prof is None:
        phase = d.phase_d1_rad if direction == "d1" else d.phase_d2_rad
        prof = profiles.sine(d.mean_fraction * T, d.amp_fraction * T, d.period_s, phase)
    if d.strict:
        prof.validate(direction, T, d.mu, rs.duration_s)
    else:
        if not 0.0 <= d.mu < 1.0:
            raise ProfileError(f"{direction}: the rate bound μ = {d.mu} must satisfy 0 ≤ μ < 1")
        prof.check_causal(direction, rs.duration_s)
    return prof


def loss_model(rs: RunSpec, direction: str) -> LossModel:
    """The scenario's loss model for 'd1' or 'd2' with its dropout windows: [link] loss_d*, or the
    inline link string's loss= when it has one."""
    lk = rs.scenario.link
    spec = lk.loss_d1 if direction == "d1" else lk.loss_d2
    inline = _inline(rs, direction)[1]
    try:
        model = inline if inline is not None else parse_loss(spec)
    except ProfileError as exc:
        raise ScenarioError(f"{rs.scenario.source}: [link] loss_{direction}: {exc}") from None
    return model.with_dropouts((s, d) for which, s, d in lk.dropouts if which in (direction, "both"))


def impairments(rs: RunSpec, direction: str) -> Impairments:
    """The direction's impairments: the inline link string's when it names any, else [link] impair_d*."""
    inline = _inline(rs, direction)[2]
    if inline is not None:
        return inline
    lk = rs.scenario.link
    spec = lk.impair_d1 if direction == "d1" else lk.impair_d2
    try:
        return parse_impairments(spec)
    except ProfileError as exc:
        raise ScenarioError(f"{rs.scenario.source}: [link] impair_{direction}: {exc}") from None


def link(rs: RunSpec) -> LinkSetup:
    return LinkSetup(delay_profile(rs, "d1"), delay_profile(rs, "d2"), rs.scenario.delay.history == "initial",
                     loss_model(rs, "d1"), loss_model(rs, "d2"), rs.seed,
                     impairments(rs, "d1"), impairments(rs, "d2"))


def longest_delay_s(rs: RunSpec, ls: LinkSetup, direction: str, message_bytes: int) -> float:
    """The longest delay the direction's link may impose on a message of at most message_bytes [s]:
    its bound T or its profile's maximum, whichever is larger, plus what the impairments add
    (jitter to a 1e-9 tail, a full rate queue, the longest slot). What a receiver and the proxy
    accept as plausible (teleop/net/security.py)."""
    T = rs.bounds[0] if direction == "d1" else rs.bounds[1]
    peak = ls.delay(direction).assumption3(T, rs.scenario.delay.mu, rs.duration_s)["max_delay_s"]
    return max(T, peak) + ls.impair(direction).max_extra_s(message_bytes)


def assumption3(rs: RunSpec, ls: LinkSetup | None = None) -> dict[str, dict]:
    """Per direction, where and how much its delay profile breaks Assumption 3 at the case bounds
    (DelayProfile.assumption3). Jitter is not in it: a random delay has no rate bound."""
    ls = ls or link(rs)
    return {d: ls.delay(d).assumption3(T, rs.scenario.delay.mu, rs.duration_s)
            for d, T in zip(("d1", "d2"), rs.bounds)}


def assumption3_over_epochs(rs: RunSpec, direction: str, epochs: list[tuple[float, int, DelayProfile]]) -> dict:
    """Assumption 3 of a direction whose link changed while the run went on (`teleop netem set`).
    epochs: (from [s], epoch, profile) in the order they took effect, the first from t = 0. Each
    profile is judged over the time it was in force, and each change by its jump: the delay moves
    by jump_s = d_new − d_old within one period, a rate of |jump_s| / period. The keys of
    assumption3 over the whole run, and `changes`: per change {epoch, from_t_s, profile, jump_s,
    holds, max_delay_s, over_bound_s (how far it went above T), max_rate, first_violation_t_s}."""
    T = rs.bounds[0] if direction == "d1" else rs.bounds[1]
    mu, period_s, end_s = rs.scenario.delay.mu, rs.period_ns * 1e-9, rs.duration_s
    parts = []
    for k, (since, epoch, prof) in enumerate(epochs):
        until = epochs[k + 1][0] if k + 1 < len(epochs) else end_s
        a3 = prof.assumption3(T, mu, max(until, since), since)
        jump = prof.at(since) - epochs[k - 1][2].at(since) if k else 0.0
        if abs(jump) > mu * period_s + 1e-12:
            a3 = {**a3, "holds": False, "max_rate": max(a3["max_rate"], abs(jump) / period_s),
                  "first_violation_t_s": since}
        parts.append({"epoch": epoch, "from_t_s": since, "profile": prof.spec, "jump_s": jump, **a3,
                      "over_bound_s": max(0.0, a3["max_delay_s"] - T)})
    firsts = [p["first_violation_t_s"] for p in parts if p["first_violation_t_s"] is not None]
    return {"holds": all(p["holds"] for p in parts), "max_delay_s": max(p["max_delay_s"] for p in parts),
            "max_rate": max(p["max_rate"] for p in parts), "first_violation_t_s": min(firsts) if firsts else None,
            "changes": parts[1:]}


def supervision(rs: RunSpec, site: str) -> SupervisionParams:
    """The link supervisor of 'leader' (watching d1) or 'follower' (watching d2)."""
    sv, k_g = rs.scenario.supervision, rs.scenario.coupling.k_g
    T1, T2 = rs.bounds
    decel = np.array([sv.decel_v_mps2, sv.decel_w_radps2])
    leader_site = site == "leader"
    return SupervisionParams(
        bridge_after=sv.bridge_after_s, stop_after=sv.stop_after_s, resume_after=sv.resume_after_s,
        recover_after=sv.recover_after_s,
        # The leader's remote is z_s (velocity units); the follower's is q_m, scaled by k_g.
        rate=decel if leader_site else decel / k_g,
        # The leader holds its picture of the robot through a stop, unless a person's hands are on
        # the device (live or replayed): then it stops with the robot (teleop/link/supervision.py).
        stop_to_zero=1.0 if not leader_site or hands_on_device(rs.scenario) else 0.0,
        stop_from_own=0.0 if leader_site else 1.0,
        hold_damping=sv.hold_damping_Nms if leader_site else 0.0,
        brake_gain=0.0 if leader_site else sv.brake_gain_per_s,
        jerk=sv.kf_jerk_follower if leader_site else sv.kf_jerk_leader,
        sigma_pos=sv.kf_sigma_pos, sigma_vel=sv.kf_sigma_vel,
        period=rs.period_ns * 1e-9, first_due=T1 if leader_site else T2)
