"""Scenario files: every parameter of a run, from TOML, with command-line overrides.

A scenario file may name a base (`extends = "paper.toml"`, relative to itself); its tables are
merged key by key over the base. Every key must be known and every value well typed: a mistake
raises ScenarioError naming the file, the table and the key. There are no defaults in code: the
base file `scenarios/paper.toml` states every value with its reason.

One cohesive thing, a little over ~400 lines for that reason: the schema of every table, its
checks and the merge are read together (a key's type, its range and its error message side by side).

Overrides: `--set table.key=value`, the value written as in TOML (`--set follower.kappa_F=1`,
`--set delay.d1='"constant:0.2"'` or simply `--set delay.d1=constant:0.2`).
"""

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, get_args, get_origin

import numpy as np

from follower_site.skid_steer import SkidSteerParams
from leader_site.manipulator import ManipulatorParams
from teleop.config import task
from teleop.config.task import TaskConfig
from teleop.errors import UserError
from teleop.operator.hand import HandParams
from teleop.operator.mapping import Mapping, mapping, with_profile


class ScenarioError(UserError):
    """A scenario that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class RunConfig:
    duration_s: float    # s    simulated time
    exchange_hz: float   # Hz   network exchange rate (one state message per site per period)
    substeps: int        # -    fine integration steps per exchange period
    seed: int            # -    V seeds and Test C initial conditions derive from it
    case: str            # -    default delay case


@dataclass(frozen=True)
class ControlConfig:
    scheme: str          # -    default control scheme (`teleop schemes`): A, B, pd, wave, tdpa, or a plug-in's


@dataclass(frozen=True)
class LeaderControlConfig:
    K_m: tuple[float, float]
    Lambda_m: tuple[float, float]
    delta_m: tuple[float, float]
    Gamma_m: float
    eta_m: float
    beta_m: float
    eps_sgn: float
    hidden: int


@dataclass(frozen=True)
class FollowerControlConfig:
    gamma_s: float
    K_s: tuple[float, float]
    Lambda_s: tuple[float, float]
    delta_s: tuple[float, float]
    Gamma_s: float
    eta_s: float
    eps_sgn: float
    hidden: int


@dataclass(frozen=True)
class CouplingConfig:
    k_g: float           # (m/s)/rad  leader position → follower velocity reference


@dataclass(frozen=True)
class DampingConfig:
    alpha_m_A: float     # s   Test A (Table 5)
    alpha_s_A: float     # s
    margin_B: float      # -   Test B: α = max(α_A, margin_B × bound of (35))


@dataclass(frozen=True)
class DelayConfig:
    shape: str           # sine | constant: the default profile built from the case bounds
    period_s: float
    mean_fraction: float
    amp_fraction: float
    phase_d1_rad: float
    phase_d2_rad: float
    mu: float            # -   rate bound of Assumption 3, |ḋ| ≤ μ < 1
    history: str         # empty | initial: what a receiver outputs before its first sample
    d1: str              # inline link string overriding the shape for d1 ("" = use shape): a profile and suffixes
    d2: str
    strict: bool         # refuse a profile that breaks Assumption 3 (else: run it and report where it breaks it)


@dataclass(frozen=True)
class LinkConfig:
    loss_d1: str         # none | bernoulli:p=P | ge:p=P,r=R[,good=G,bad=B] (netem/loss.py)
    loss_d2: str
    impair_d1: str       # impairment suffixes (netem/impair.py): jitter=..;reorder=..;duplicate=..;corrupt=..;rate=..;slot=..
    impair_d2: str
    dropouts: tuple[tuple[str, float, float], ...]  # [direction d1|d2|both, start_s, duration_s]


@dataclass(frozen=True)
class SupervisionConfig:
    bridge_after_s: float    # s   no fresh sample for this long: bridge with the estimator
    stop_after_s: float      # s   ... for this long (or the remote process gone): safe stop
    resume_after_s: float    # s   healthy this long after a safe stop: back to ok
    recover_after_s: float   # s   healthy this long while stopped before recovering begins (hysteresis)
    decel_v_mps2: float      # m/s²    bound on the follower's commanded deceleration (safe stop, recovery)
    decel_w_radps2: float    # rad/s²
    hold_damping_Nms: float  # N m s/rad  extra leader damping while the link is down
    brake_gain_per_s: float  # 1/s   the follower's braking law: its velocity follows the stop ramp within 1/gain
    kf_jerk_leader: float    # white-jerk PSD of the Kalman model of q_m [rad²/s⁵] (follower's estimator)
    kf_jerk_follower: float  # ... of z_s [(m/s)²/s⁵] (leader's estimator)
    kf_sigma_pos: float      # measurement noise std of the position part
    kf_sigma_vel: float      # ... of the rate part


@dataclass(frozen=True)
class InputsConfig:
    windows: tuple[tuple[float, float, float, float], ...]  # [t_start, t_end, v1, v2]


@dataclass(frozen=True)
class OperatorConfig:
    """[operator]: where τ_h comes from and, for a live source, how a person's input becomes it
    (teleop/operator, docs/operator.md)."""

    source: str          # -    script (the windows) | replay:RUN_DIR | console | device:auto | device:PATH | a plug-in's
    windows: tuple[tuple[float, float, float, float], ...]  # [t_start, t_end, τ_h1, τ_h2] of the script source
    K_h: tuple[float, float]     # N m/rad    the arm's grip stiffness (teleop/operator/hand.py)
    B_h: tuple[float, float]     # N m s/rad  the arm's grip damping
    tau_max_Nm: float    # N m  ‖τ_h‖ ≤ this from a live source (the clamp)
    timeout_s: float     # s    no fresh input for this long: hands off
    v_max: tuple[float, float]   # m/s, rad/s  full deflection's velocity command
    axes: tuple[int, int]        # -  device axis of drive, of turn
    invert: tuple[bool, bool]
    deadzone: tuple[float, float]
    expo: tuple[float, float]
    scale: tuple[float, float]
    enable_button: int   # -    device button held as the enable
    keys: tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], tuple[str, ...]]  # the console's keys: forward, back, left, right
    profile: str         # -    a device profile file replacing the mapping keys it sets ("" = none)
    course_speed_mps: float     # m/s  the course source's cruise speed (teleop/operator/pilot.py)
    course_lookahead_m: float   # m    ... its look-ahead distance,
    course_lead_s: float        # s    the lead it predicts the seen pose by,
    course_correction_s: float  # s    and the time constant of its speed correction


@dataclass(frozen=True)
class InitialConfig:
    q_m: tuple[float, float]
    qd_m: tuple[float, float]
    z_s: tuple[float, float]
    v_s: tuple[float, float]


@dataclass(frozen=True)
class SweepConfig:
    seeds: int
    q_spread: float      # rad  Test C: q_m(0) += U(−q_spread, q_spread)
    v_spread: float      # m/s, rad/s  v_s(0) = z_s(0) = k_g q_m(0) + U(−v_spread, v_spread)
    cases: tuple[str, ...]
    schemes: tuple[str, ...]


@dataclass(frozen=True)
class CertificateConfig:
    W_mM: float          # bound on the ideal leader weights (Assumption 1), for the δ condition
    W_sM: float
    eps_mM: float        # approximation error bounds (Assumption 2)
    eps_sM: float


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    run: RunConfig
    control: ControlConfig
    leader: ManipulatorParams
    follower: SkidSteerParams
    leader_control: LeaderControlConfig
    follower_control: FollowerControlConfig
    coupling: CouplingConfig
    damping: DampingConfig
    delay: DelayConfig
    link: LinkConfig
    supervision: SupervisionConfig
    operator: OperatorConfig
    environment: InputsConfig
    initial: InitialConfig
    sweep: SweepConfig
    certificate: CertificateConfig
    task: TaskConfig                     # [task]: a course and obstacles (teleop/config/task.py)
    cases: dict[str, tuple[float, float]]
    schemes: dict[str, dict[str, Any]]   # [schemes.<table>]: each scheme's parameters, read by its Scheme

    def bounds(self, case: str) -> tuple[float, float]:
        """(T1, T2) of a named case."""
        if case not in self.cases:
            raise ScenarioError(f"{self.source}: unknown case '{case}' (known: {', '.join(self.cases)})")
        return self.cases[case]

    def operator_mapping(self) -> Mapping:
        """The live operator's axes → q_d mapping: [operator]'s keys, then its profile file's
        (a relative path is the scenario file's neighbour)."""
        op = self.operator
        m = mapping(op.axes, op.invert, op.deadzone, op.expo, op.scale, op.enable_button, op.v_max,
                    self.coupling.k_g, op.keys, f"{self.source}: [operator]")
        return with_profile(m, Path(self.source).parent / op.profile) if op.profile else m

    def hand(self) -> HandParams:
        """The operator's arm model (teleop/operator/hand.py) from [operator]."""
        op = self.operator
        return HandParams(op.K_h, op.B_h, op.tau_max_Nm)

    def windows(self, which: str) -> np.ndarray:
        return np.array(getattr(self, which).windows, dtype=np.float64).reshape(-1, 4)


_TABLES = {
    "run": RunConfig, "control": ControlConfig, "leader": ManipulatorParams, "follower": SkidSteerParams,
    "leader_control": LeaderControlConfig, "follower_control": FollowerControlConfig,
    "coupling": CouplingConfig, "damping": DampingConfig, "delay": DelayConfig,
    "link": LinkConfig, "supervision": SupervisionConfig, "operator": OperatorConfig, "environment": InputsConfig, "initial": InitialConfig,
    "sweep": SweepConfig, "certificate": CertificateConfig, "task": TaskConfig,
}
# Keys of earlier versions, refused with where they went (a scenario file is never silently misread).
_MOVED = {("run", "setting"): "moved to [control] scheme", ("sweep", "settings"): "renamed [sweep] schemes"}


def _field_types(cls) -> dict[str, Any]:
    if hasattr(cls, "_fields"):  # NamedTuple
        return dict(cls.__annotations__)
    return {f.name: f.type for f in fields(cls)}


def coerce(value: Any, typ: Any, where: str) -> Any:
    origin = get_origin(typ)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(typ)
        if not isinstance(value, (list, tuple)):
            raise ScenarioError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    raise TypeError(f"unsupported field type {typ} at {where}")


def read_toml(path: Path, what: str, error: type[UserError] = ScenarioError) -> dict[str, Any]:
    """A TOML file's top table, or `error` in one line naming the file where it is missing,
    unreadable or not TOML. what: the kind of file ("scenario file", "study file", ...)."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not valid TOML (not UTF-8 text)") from None


def _read(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise ScenarioError(f"{path}: 'extends' forms a cycle")
    data = read_toml(path, "scenario file")
    base = data.pop("extends", None)
    if base is None:
        return {"__files__": [str(path)], **data}
    if not isinstance(base, str):
        raise ScenarioError(f"{path}: 'extends' must be a file name")
    merged = _read(path.parent / base, seen + (path,))
    for table, values in data.items():
        if isinstance(values, dict) and isinstance(merged.get(table), dict):
            merged[table] = {**merged[table], **values}
        else:
            merged[table] = values
    merged["__files__"] = merged["__files__"] + [str(path)]
    return merged


def _parse_override(item: str) -> tuple[str, str, Any]:
    key, sep, raw = item.partition("=")
    table, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise ScenarioError(f"--set {item!r}: expected table.key=value, e.g. follower.kappa_F=1")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: take it as a string (profile specs, case names)
    return table, name.strip(), value


def load(path: str | Path, overrides: tuple[str, ...] | list[str] = ()) -> Scenario:
    """Read a scenario file (and its bases), apply `table.key=value` overrides, validate everything."""
    path = Path(path)
    data = _read(path)
    source = data.pop("__files__")[-1]
    name = data.pop("name", path.stem)
    for item in overrides:
        table, key, value = _parse_override(item)
        if table == "schemes":   # --set schemes.<table>.key=value: checked by the scheme that reads it
            sub, dot, name = key.partition(".")
            if not dot or not name:
                raise ScenarioError(f"--set {item!r}: expected schemes.TABLE.key=value")
            data.setdefault("schemes", {}).setdefault(sub, {})[name] = value
            continue
        if table != "cases" and table not in _TABLES:
            raise ScenarioError(f"--set {item!r}: unknown table '{table}' (known: {', '.join(_TABLES)}, cases, schemes)")
        if table != "cases" and key not in _field_types(_TABLES[table]):
            raise ScenarioError(f"--set {item!r}: unknown key '{key}' in [{table}]")
        data.setdefault(table, {})[key] = value
    built: dict[str, Any] = {}
    for table, cls in _TABLES.items():
        values = data.pop(table, None)
        if not isinstance(values, dict):
            raise ScenarioError(f"{source}: missing table [{table}]")
        types = _field_types(cls)
        unknown = set(values) - set(types)
        if unknown:
            key = sorted(unknown)[0]
            moved = f" ({_MOVED[table, key]})" if (table, key) in _MOVED else ""
            raise ScenarioError(f"{source}: unknown key [{table}] {key}{moved}")
        missing = [k for k in types if k not in values]
        if missing:
            raise ScenarioError(f"{source}: missing key [{table}] {missing[0]}")
        built[table] = cls(**{k: coerce(values[k], t, f"{source}: [{table}] {k}") for k, t in types.items()})
    raw_cases = data.pop("cases", None)
    if not isinstance(raw_cases, dict) or not raw_cases:
        raise ScenarioError(f"{source}: missing table [cases]")
    cases = {}
    for case, bounds in raw_cases.items():
        T1, T2 = coerce(bounds, tuple[float, float], f"{source}: [cases] {case}")
        if T1 < 0 or T2 < 0:
            raise ScenarioError(f"{source}: [cases] {case}: delay bounds must be ≥ 0, got {bounds}")
        cases[case] = (T1, T2)
    schemes = data.pop("schemes", {})
    if not isinstance(schemes, dict) or not all(isinstance(v, dict) for v in schemes.values()):
        raise ScenarioError(f"{source}: [schemes] holds one table per scheme, [schemes.<name>]")
    if data:
        raise ScenarioError(f"{source}: unknown table [{sorted(data)[0]}]")
    sc = Scenario(name=name, source=source, cases=cases, schemes=schemes, **built)
    _check(sc)
    return sc


def _check(sc: Scenario) -> None:
    r = sc.run
    if r.duration_s <= 0 or r.exchange_hz <= 0 or r.substeps < 1:
        raise ScenarioError(f"{sc.source}: [run] needs duration_s > 0, exchange_hz > 0, substeps ≥ 1")
    if round(1e9 / r.exchange_hz) * r.exchange_hz != 1e9:
        raise ScenarioError(f"{sc.source}: [run] exchange_hz = {r.exchange_hz} must divide 1 s into whole ns")
    sc.bounds(r.case)
    if sc.delay.history not in ("empty", "initial"):
        raise ScenarioError(f"{sc.source}: [delay] history must be 'empty' or 'initial', got '{sc.delay.history}'")
    if sc.delay.shape not in ("sine", "constant"):
        raise ScenarioError(f"{sc.source}: [delay] shape must be 'sine' or 'constant', got '{sc.delay.shape}'")
    for i, (which, start, duration) in enumerate(sc.link.dropouts):
        if which not in ("d1", "d2", "both") or start < 0 or duration <= 0:
            raise ScenarioError(f"{sc.source}: [link] dropouts[{i}] = {[which, start, duration]}: needs "
                                f"[\"d1\"|\"d2\"|\"both\", start_s ≥ 0, duration_s > 0]")
    sv = sc.supervision
    if not 0 < sv.bridge_after_s < sv.stop_after_s or sv.resume_after_s < 0 or not sv.recover_after_s >= 0:
        raise ScenarioError(f"{sc.source}: [supervision] needs 0 < bridge_after_s < stop_after_s, resume_after_s ≥ 0 "
                            "and recover_after_s ≥ 0")
    positive = ("brake_gain_per_s", "decel_v_mps2", "decel_w_radps2", "kf_jerk_leader", "kf_jerk_follower", "kf_sigma_pos", "kf_sigma_vel")
    for key in positive:
        if not getattr(sv, key) > 0:
            raise ScenarioError(f"{sc.source}: [supervision] {key} must be positive, got {getattr(sv, key)}")
    if sv.hold_damping_Nms < 0:
        raise ScenarioError(f"{sc.source}: [supervision] hold_damping_Nms must be ≥ 0")
    op = sc.operator
    if not (all(k > 0 for k in op.K_h) and all(b >= 0 for b in op.B_h) and op.tau_max_Nm > 0 and op.timeout_s > 0):
        raise ScenarioError(f"{sc.source}: [operator] needs K_h > 0, B_h ≥ 0, tau_max_Nm > 0 and timeout_s > 0")
    sc.operator_mapping()   # its settings and profile file checked (OperatorError naming the key)
    if not (op.course_speed_mps > 0 and op.course_lookahead_m > 0 and op.course_lead_s >= 0 and op.course_correction_s > 0):
        raise ScenarioError(f"{sc.source}: [operator] needs course_speed_mps > 0, course_lookahead_m > 0, "
                            "course_lead_s ≥ 0 and course_correction_s > 0")
    task.check(sc.task, sc.source, ScenarioError, op.source)
    for table in ("leader_control", "follower_control"):
        if getattr(sc, table).hidden < 1:
            raise ScenarioError(f"{sc.source}: [{table}] hidden must be ≥ 1")
    for case in sc.sweep.cases:
        sc.bounds(case)
