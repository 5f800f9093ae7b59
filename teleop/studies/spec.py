"""Study files: a base scenario, the axes to vary, the metrics to collect.

    [study]
    scenario = "scenarios/test_b.toml"   # relative to the study file, else to the current directory
    duration_s = 5                       # optional: the scenario's [run] duration_s otherwise
    metrics = ["rms_e_w", "rms_qdot_m", "path_length_m"]
    name = "my_study"                    # optional: the file's stem
    perturb_initial = false              # optional: Test C's seeded initial conditions
    dropout = {direction = "d2", start_s = 2.0}   # where the dropout_s axis puts its dropout
    [study.set]                          # optional: overrides of every run (as --set)
    "supervision.stop_after_s" = 0.5

    [axes]                               # the full product of the axes is run, the last fastest
    case = ["s1", "s2"]
    "link.loss_d2" = ["none", "bernoulli:p=0.05"]
    seed = {from = 1, to = 4, step = 1}

Axis keys: any scenario key `table.key` (applied as `--set table.key=value`), and the special
axes `case`, `scheme` (a control scheme's name; `setting`, its old name, is read as `scheme`), `seed`,
`delay_bound` (T [s]: a case with T1 = T2 = T) and `dropout_s` (the length [s] of one dropout at
[study] dropout's direction and start, added to the scenario's).
Axis values: a list; a range `{from, to, num}` (inclusive, evenly spaced; `log = true` for
geometric spacing) or `{from, to, step}` (inclusive); a seeded random sample
`{random = "uniform" | "loguniform" | "integers", low, high, n, seed}` (integers: low..high inclusive).

Every run is resolved (its scenario loaded with its overrides, its RunSpec and link built) before
any starts: a mistake raises StudyError naming the file, the axis and the value. A run's id is a
hash of its resolved scenario, case, scheme, seed, duration and initial-condition mode.
"""

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from netem.profiles import ProfileError
from teleop import schemes
from teleop.config import scenario, system
from teleop.config.scenario import Scenario, ScenarioError
from teleop.errors import UserError
from teleop.link.supervision import STATES
from teleop.results.metrics import FIGURE8_KEYS, STOPPING_KEYS

SPECIAL_AXES = ("case", "scheme", "seed", "delay_bound", "dropout_s")
AXIS_ALIASES = {"setting": "scheme"}   # old axis names, read as the new: the table's column is the new
SITES = ("leader", "follower")
_SUPERVISION_KEYS = ("safe_stops", "longest_bridge_s", "bridge_rmse", "hold_rmse", "bridge_rmse_rate",
                     "hold_rmse_rate")
# Metrics a study can collect: metrics.json's scalars (nested ones by their dotted path), and two
# the study computes from the trajectory (teleop.results.metrics.stopping).
METRICS = (FIGURE8_KEYS + ("path_length_m", "final_distance_m", "task_time_s")
           + ("channel_energy_min_J", "channel_energy_final_J", "observed_energy_min_J.leader",
              "observed_energy_min_J.follower")
           + tuple(f"supervision.{site}.time_in_state_s.{state}" for site in SITES for state in STATES)
           + tuple(f"supervision.{site}.{key}" for site in SITES for key in _SUPERVISION_KEYS)
           + STOPPING_KEYS)


class StudyError(UserError):
    """A study that cannot run; the message names the file, the axis and the value."""


@dataclass(frozen=True)
class Axis:
    key: str
    values: tuple


@dataclass(frozen=True)
class Study:
    name: str
    source: str                        # the study file ("" for a study built in code)
    scenario: Path                     # the base scenario file
    overrides: tuple[str, ...]         # `table.key=value` of every run
    duration_s: float | None           # None: the scenario's
    metrics: tuple[str, ...]
    axes: tuple[Axis, ...]
    perturb_initial: bool = False
    dropout: tuple[str, float] | None = None   # (direction, start_s) of the dropout_s axis

    def describe(self) -> dict:
        """What identifies the study (DIR/study.json; --resume refuses another one)."""
        return {"name": self.name, "scenario": str(self.scenario), "overrides": list(self.overrides),
                "duration_s": self.duration_s, "metrics": list(self.metrics),
                "axes": {a.key: list(a.values) for a in self.axes}, "perturb_initial": self.perturb_initial,
                "dropout": list(self.dropout) if self.dropout else None}

    @property
    def size(self) -> int:
        return math.prod(len(a.values) for a in self.axes)


@dataclass(frozen=True)
class Run:
    index: int                          # position in the product (the table's order)
    point: tuple[tuple[str, Any], ...]  # (axis key, value) per axis
    spec: system.RunSpec
    run_id: str
    network: bytes                      # runs with the same one share the link's decisions (networks.network_key)


def _where(source: str, what: str) -> str:
    return f"{source}: {what}" if source else what


def _number(value, where: str) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise StudyError(f"{where}: expected a finite number, got {value!r}")
    return value


def _range(spec: dict, where: str) -> tuple:
    """An axis given as a table: a range or a seeded random sample."""
    if "random" in spec:
        known = {"random", "low", "high", "n", "seed"}
        unknown = set(spec) - known
        if unknown or not known - {"random"} <= set(spec):
            raise StudyError(f"{where}: a random sample needs exactly random, low, high, n, seed "
                             f"({'unknown ' + sorted(unknown)[0] if unknown else 'missing ' + sorted(known - set(spec))[0]})")
        low, high = _number(spec["low"], f"{where} low"), _number(spec["high"], f"{where} high")
        n, seed = spec["n"], spec["seed"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise StudyError(f"{where}: n must be an integer ≥ 1, got {n!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise StudyError(f"{where}: seed must be an integer ≥ 0, got {seed!r}")
        if not low < high:
            raise StudyError(f"{where}: needs low < high, got {low!r} and {high!r}")
        rng = np.random.default_rng(seed)
        kind = spec["random"]
        if kind == "uniform":
            return tuple(float(v) for v in rng.uniform(low, high, n))
        if kind == "loguniform":
            if low <= 0:
                raise StudyError(f"{where}: loguniform needs low > 0, got {low!r}")
            return tuple(float(v) for v in np.exp(rng.uniform(math.log(low), math.log(high), n)))
        if kind == "integers":
            if not (isinstance(low, int) and isinstance(high, int)):
                raise StudyError(f"{where}: integers needs integer low and high")
            return tuple(int(v) for v in rng.integers(low, high, n, endpoint=True))
        raise StudyError(f"{where}: random = {kind!r} is not one of uniform, loguniform, integers")
    unknown = set(spec) - {"from", "to", "num", "step", "log"}
    if unknown:
        raise StudyError(f"{where}: unknown key '{sorted(unknown)[0]}' (a range: from, to, num or step, log; "
                         f"a sample: random, low, high, n, seed)")
    if "from" not in spec or "to" not in spec or ("num" in spec) == ("step" in spec):
        raise StudyError(f"{where}: a range needs from, to and one of num, step")
    lo, hi = _number(spec["from"], f"{where} from"), _number(spec["to"], f"{where} to")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise StudyError(f"{where}: log must be true or false")
    if "num" in spec:
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise StudyError(f"{where}: num must be an integer ≥ 1, got {num!r}")
        if log:
            if lo <= 0 or hi <= 0:
                raise StudyError(f"{where}: a log range needs from > 0 and to > 0")
            return tuple(float(v) for v in np.geomspace(lo, hi, num))
        return tuple(float(v) for v in np.linspace(lo, hi, num))
    step = _number(spec["step"], f"{where} step")
    if log or step <= 0 or hi < lo:
        raise StudyError(f"{where}: a stepped range needs step > 0, to ≥ from and no log")
    count = int(math.floor((hi - lo) / step + 1e-9)) + 1
    if all(isinstance(v, int) for v in (lo, hi, step)):
        return tuple(lo + k * step for k in range(count))
    return tuple(float(lo + k * step) for k in range(count))


def _axis(key: str, raw, where: str) -> Axis:
    if isinstance(raw, dict):
        values = _range(raw, where)
    elif isinstance(raw, list):
        values = tuple(raw)
    else:
        raise StudyError(f"{where}: expected a list of values or a range table, got {raw!r}")
    if not values:
        raise StudyError(f"{where}: the axis is empty")
    seen = set()
    for v in values:
        marker = json.dumps(v)
        if marker in seen:
            raise StudyError(f"{where}: value {v!r} appears twice")
        seen.add(marker)
    if key not in SPECIAL_AXES:
        table, dot, name = key.partition(".")
        if not dot or not name:
            raise StudyError(f"{where}: unknown axis (a scenario key table.key, or one of {', '.join(SPECIAL_AXES)})")
    return Axis(key, values)


def load(path: str | Path) -> Study:
    """Read and check a study file (its runs are resolved by `resolve`)."""
    path = Path(path)
    data = scenario.read_toml(path, "study file", StudyError)
    src = str(path)
    unknown = set(data) - {"study", "axes"}
    if unknown:
        raise StudyError(f"{src}: unknown table [{sorted(unknown)[0]}] (study, axes)")
    head, axes = data.get("study"), data.get("axes")
    if not isinstance(head, dict):
        raise StudyError(f"{src}: missing table [study]")
    if not isinstance(axes, dict) or not axes:
        raise StudyError(f"{src}: missing table [axes] (at least one axis)")
    known = {"scenario", "duration_s", "metrics", "name", "perturb_initial", "dropout", "set"}
    unknown = set(head) - known
    if unknown:
        raise StudyError(f"{src}: unknown key [study] {sorted(unknown)[0]} ({', '.join(sorted(known))})")
    if not isinstance(head.get("scenario"), str):
        raise StudyError(f"{src}: [study] scenario must name the base scenario file")
    rel = Path(head["scenario"])
    base = rel if rel.is_absolute() else path.parent / rel
    if not base.is_file() and not rel.is_absolute() and rel.is_file():
        base = rel
    if not base.is_file():
        raise StudyError(f"{src}: [study] scenario {head['scenario']!r}: no such file (beside the study file "
                         f"or in the current directory)")
    duration = head.get("duration_s")
    if duration is not None and (_number(duration, f"{src}: [study] duration_s") <= 0):
        raise StudyError(f"{src}: [study] duration_s must be positive, got {duration!r}")
    metrics = head.get("metrics")
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        raise StudyError(f"{src}: [study] metrics must be a non-empty list of metric names")
    perturb = head.get("perturb_initial", False)
    if not isinstance(perturb, bool):
        raise StudyError(f"{src}: [study] perturb_initial must be true or false")
    dropout = head.get("dropout")
    if dropout is not None:
        if (not isinstance(dropout, dict) or set(dropout) != {"direction", "start_s"}
                or dropout["direction"] not in ("d1", "d2", "both")):
            raise StudyError(f"{src}: [study] dropout must be {{direction = \"d1\"|\"d2\"|\"both\", start_s = S}}")
        if _number(dropout["start_s"], f"{src}: [study] dropout start_s") < 0:
            raise StudyError(f"{src}: [study] dropout start_s must be ≥ 0")
        dropout = (dropout["direction"], float(dropout["start_s"]))
    sets = head.get("set", {})
    if not isinstance(sets, dict):
        raise StudyError(f"{src}: [study.set] must be a table of \"table.key\" = value")
    overrides = tuple(f"{k}={toml_value(v)}" for k, v in sets.items())
    for old, new in AXIS_ALIASES.items():
        if old in axes and new in axes:
            raise StudyError(f"{src}: axes '{old}' and '{new}' are one axis ('{old}' is its old name): keep '{new}'")
    study = Study(name=head.get("name", path.stem), source=src, scenario=base, overrides=overrides,
                  duration_s=None if duration is None else float(duration), metrics=tuple(metrics),
                  axes=tuple(_axis(AXIS_ALIASES.get(k, k), v, f"{src}: axis '{k}'") for k, v in axes.items()),
                  perturb_initial=perturb, dropout=dropout)
    check(study)
    return study


def check(study: Study) -> None:
    """What can be checked without resolving runs: metric names, the dropout axis's placement."""
    for m in study.metrics:
        if m not in METRICS:
            raise StudyError(_where(study.source, f"[study] metrics: unknown metric '{m}' (known: {', '.join(METRICS)})"))
    keys = [a.key for a in study.axes]
    if "dropout_s" in keys and study.dropout is None:
        raise StudyError(_where(study.source, "axis 'dropout_s' needs [study] dropout = {direction = ..., start_s = ...}"))
    if "delay_bound" in keys and "case" in keys:
        raise StudyError(_where(study.source, "axes 'delay_bound' and 'case' both choose the delay case: keep one"))


def toml_value(v) -> str:
    """v written as a TOML value (the right-hand side of --set)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise StudyError(f"cannot write {v!r} as a scenario value")


def run_id(rs: system.RunSpec) -> str:
    """Hash of the resolved run: every scenario value (not the file it came from), case, scheme,
    seed, duration and initial-condition mode."""
    sc = {k: v for k, v in dataclasses.asdict(rs.scenario).items() if k != "source"}
    what = {"scenario": sc, "case": rs.case, "scheme": rs.scheme, "seed": rs.seed,
            "duration_s": rs.duration_s, "perturb_initial": rs.perturb_initial}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:20]


def _delay_case(T) -> str:
    """The case a delay_bound axis adds: "T0.25" has T1 = T2 = 0.25 s."""
    return f"T{T:g}"


class _Resolver:
    """Resolves points of a study to RunSpecs, loading each distinct scenario once."""

    def __init__(self, study: Study):
        self.study = study
        self._scenarios: dict[tuple[str, ...], Scenario] = {}
        self._base = self._load(study.overrides)

    def _load(self, overrides: tuple[str, ...]) -> Scenario:
        if overrides not in self._scenarios:
            self._scenarios[overrides] = scenario.load(self.study.scenario, list(overrides))
        return self._scenarios[overrides]

    def spec(self, point: dict) -> tuple[system.RunSpec, system.LinkSetup]:
        st = self.study
        overrides = list(st.overrides)
        case = point.get("case")
        for key, value in point.items():
            if key not in SPECIAL_AXES:
                overrides.append(f"{key}={toml_value(value)}")
        if "delay_bound" in point:
            T = _number(point["delay_bound"], "delay bound")
            if T < 0:
                raise ScenarioError(f"a delay bound must be ≥ 0, got {T!r}")
            case = _delay_case(T)
            overrides.append(f"cases.{case}=[{T!r}, {T!r}]")
        if "dropout_s" in point:
            length = _number(point["dropout_s"], "dropout length")
            if length <= 0:
                raise ScenarioError(f"a dropout length must be > 0, got {length!r}")
            base = self._load(tuple(overrides))
            drops = [list(d) for d in base.link.dropouts] + [[st.dropout[0], st.dropout[1], float(length)]]
            overrides.append(f"link.dropouts={toml_value(drops)}")
        sc = self._load(tuple(overrides))
        seed = point.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ScenarioError(f"a seed must be an integer, got {seed!r}")
        scheme = point.get("scheme")
        if scheme is not None:
            schemes.get(scheme)   # the name of a control scheme
        if case is not None and not isinstance(case, str):
            raise ScenarioError(f"a case is named by a string, got {case!r}")
        rs = system.spec(sc, case, scheme, seed, st.duration_s, perturb_initial=st.perturb_initial)
        return rs, system.link(rs)  # the delay profiles against the bounds, the loss models


def _refused(study: Study, what: str, exc: Exception) -> StudyError:
    return StudyError(_where(study.source, f"{what}: {exc}"))


def resolve(study: Study) -> list[Run]:
    """Every run of the study, in product order (the last axis fastest), resolved and validated."""
    from teleop.runners.inprocess import SIMULATE_RUN_ID
    from teleop.runners.networks import network_key

    check(study)
    resolver = _Resolver(study)
    # Each value alone first (the other axes at their first value), so that a refused value is
    # named by its own axis; then the product, where a refusal names the whole point.
    first = {a.key: a.values[0] for a in study.axes}
    for axis in study.axes:
        for value in axis.values:
            try:
                resolver.spec({**first, axis.key: value})
            except (ScenarioError, ProfileError) as exc:
                raise _refused(study, f"axis '{axis.key}' = {value!r}", exc) from None
    runs, seen = [], {}
    keys = [a.key for a in study.axes]
    for index, values in enumerate(itertools.product(*(a.values for a in study.axes))):
        point = dict(zip(keys, values))
        try:
            rs, link = resolver.spec(point)
        except (ScenarioError, ProfileError) as exc:
            raise _refused(study, "run " + ", ".join(f"{k} = {v!r}" for k, v in point.items()), exc) from None
        rid = run_id(rs)
        if rid in seen:
            raise StudyError(_where(study.source, f"runs {seen[rid]} and {point} are the same run"))
        seen[rid] = point
        # The network a worker keeps for it: tasks.run_task simulates it with SIMULATE_RUN_ID.
        runs.append(Run(index, tuple(point.items()), rs, rid, network_key(rs, link, SIMULATE_RUN_ID)))
    return runs
