"""Trial files: the conditions a person (or a scripted operator) drives, the operator source, the
clock and the participants (docs/trials.md).

    [trial]
    name = "example"                  # optional: the file's stem
    operator = "console"              # every run's operator source (`teleop operators`); default console
    clock = "realtime"                # realtime (the default) or lockstep (a source that needs no person)
    duration_s = 60                   # optional: each course's [run] duration_s
    case = "s0"                       # optional: each course's [run] case (the delay bounds T1, T2)
    participants = ["P01", "P02"]     # the IDs, a participant's index its position; or a count, = 8
    metrics = ["task_completion_time_s"]   # optional: what the summary figure draws
    show = ["course", "duration_s"]   # optional: what the participant's ready page tells of a condition
    [trial.set]                       # optional: overrides of every run, as --set
    "supervision.stop_after_s" = 0.5

    [profiles]                        # named link profiles, as `teleop netem set` takes them
    near = "constant:0.05"
    lossy = "../profiles/bad_link.toml"                   # a profile file
    split = {d1 = "constant:0.1", d2 = "constant:0.3"}    # one per direction (else both)

    [courses]                         # named courses: scenario files
    b = "../test_b.toml"

    [product]                         # conditions: every profile × scheme × course, the last fastest
    profile = ["near", "lossy"]
    scheme = ["A", "B"]
    course = ["b"]

    [[condition]]                     # and conditions one by one, after the product's
    profile = "split"
    scheme = "pd"
    course = "b"
    name = "b-pd-split"               # optional: COURSE-SCHEME-PROFILE

A relative path (a course, a profile file, a replay's run directory) is taken beside the trial
file, else in the current directory. Every condition is resolved before any run starts (its course
loaded with the trial's overrides, its profile and scheme applied, its delay profiles checked
against its bounds): a mistake raises TrialError naming the file, the condition and the key.
"""

import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path

from netem.control import link_profile
from teleop.config import scenario, system
from teleop.errors import UserError
from teleop.operator import sources, stream
from teleop.studies.spec import toml_value
from teleop.trials import order, table

FACTORS = ("profile", "scheme", "course")
CLOCKS = ("realtime", "lockstep")
TABLES = ("trial", "profiles", "courses", "product", "condition")
HEAD_KEYS = ("name", "operator", "clock", "duration_s", "case", "participants", "metrics", "show", "set")
SHOWABLE = ("course", "scheme", "profile", "case", "duration_s")   # a condition's, besides its name
SHOW = ("course", "duration_s")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")   # a directory name: DIR/ID/, DIR/ID/<condition>/


class TrialError(UserError):
    """A trial that cannot run; the message names the file, the condition or table, and the key."""


@dataclass(frozen=True)
class Condition:
    name: str
    profile: str                       # its name in [profiles]
    links: tuple[tuple[str, str], ...]  # (d1 | d2, the link string the run imposes on it)
    scheme: str
    course: str                        # its name in [courses]
    course_file: Path
    overrides: tuple[str, ...]         # of its run, as --set: [trial.set], the links, the operator
    spec: system.RunSpec

    def shown(self, keys: tuple[str, ...]) -> list[tuple[str, str]]:
        """(key, value as text) of the keys (of SHOWABLE) the participant is told."""
        values = {"course": self.course, "scheme": self.scheme, "profile": self.profile, "case": self.spec.case,
                  "duration_s": f"{self.spec.duration_s:g} s"}
        return [(k, values[k]) for k in keys]

    def describe(self) -> dict:
        return {"name": self.name, "profile": self.profile, "links": dict(self.links), "scheme": self.scheme,
                "course": self.course, "course_file": str(self.course_file), "case": self.spec.case,
                "duration_s": self.spec.duration_s, "overrides": list(self.overrides)}


@dataclass(frozen=True)
class Trial:
    name: str
    source: str                        # the trial file
    operator: str                      # the source string every run takes (a replay's path absolute)
    live: bool                         # a person at the controls: a ready screen before each condition
    clock: str
    participants: tuple[str, ...] | int
    metrics: tuple[str, ...]           # the summary figure's; () for the task's, else the defaults
    conditions: tuple[Condition, ...]
    show: tuple[str, ...] = SHOW       # what the ready page tells the participant of a condition (SHOWABLE)

    @property
    def count(self) -> int:
        """Participants the trial plans for."""
        return self.participants if isinstance(self.participants, int) else len(self.participants)

    def describe(self) -> dict:
        """What the trial is (DIR/trial.json: a later call into DIR must be the same trial but for
        its name and metrics, which only the figure shows). The participants are not part of it:
        more may join a trial under way."""
        return {"name": self.name, "operator": self.operator, "clock": self.clock, "metrics": list(self.metrics),
                "conditions": [c.describe() for c in self.conditions]}

    def index_of(self, participant: str, index: int | None) -> int:
        """The participant's index in the design: --index, else the ID's position in the list."""
        if not NAME.fullmatch(participant):
            raise TrialError(f"--participant {participant!r}: an ID is letters, digits and _ . + - (a directory "
                             "name), starting with a letter or digit")
        if isinstance(self.participants, int):
            if index is None:
                raise TrialError(f"{self.source}: [trial] participants is a count ({self.participants}): give the "
                                 f"participant's --index (0 to {self.participants - 1})")
            if not 0 <= index < self.participants:
                raise TrialError(f"--index {index}: not in 0..{self.participants - 1} ([trial] participants = "
                                 f"{self.participants} in {self.source})")
            return index
        if participant not in self.participants:
            raise TrialError(f"--participant {participant}: not in [trial] participants of {self.source} "
                             f"({', '.join(self.participants)})")
        position = self.participants.index(participant)
        if index is not None and index != position:
            raise TrialError(f"--index {index}: {participant} is participant {position} in [trial] participants "
                             f"of {self.source}")
        return position

    def order(self, index: int) -> list[Condition]:
        """The conditions in the order the participant of this index takes them (teleop.trials.order)."""
        return [self.conditions[k] for k in order.order(len(self.conditions), index)]


def _beside(path: Path, name: str) -> Path:
    """A relative path beside the trial file, else in the current directory (absolute paths as they are)."""
    rel = Path(name)
    if rel.is_absolute():
        return rel
    near = path.parent / rel
    return near if near.exists() or not rel.exists() else rel


def _names(table, where: str) -> dict:
    if not isinstance(table, dict) or not table:
        raise TrialError(f"{where}: missing, or not a table of name = value")
    for name in table:
        if not NAME.fullmatch(name):
            raise TrialError(f"{where} {name!r}: a name is letters, digits and _ . + - (it names directories)")
    return table


def _head(data: dict, src: str) -> dict:
    head = data.get("trial")
    if not isinstance(head, dict):
        raise TrialError(f"{src}: missing table [trial]")
    unknown = set(head) - set(HEAD_KEYS)
    if unknown:
        raise TrialError(f"{src}: unknown key [trial] {sorted(unknown)[0]} (known: {', '.join(HEAD_KEYS)})")
    for key in ("name", "operator", "clock", "case"):
        if key in head and not isinstance(head[key], str):
            raise TrialError(f"{src}: [trial] {key} must be a string, got {head[key]!r}")
    if head.get("clock", "realtime") not in CLOCKS:
        raise TrialError(f"{src}: [trial] clock = {head['clock']!r}: one of {', '.join(CLOCKS)}")
    duration = head.get("duration_s")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration <= 0):
        raise TrialError(f"{src}: [trial] duration_s must be a positive number of seconds, got {duration!r}")
    metrics = head.get("metrics", [])
    if not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics):
        raise TrialError(f"{src}: [trial] metrics must be a list of column names of trials.parquet")
    for m in metrics:
        if m not in table.FIGURES and not m.startswith(table.TASK):
            raise TrialError(f"{src}: [trial] metrics: unknown column '{m}' (a task_* column, or one of "
                             f"{', '.join(table.FIGURES)})")
    show = head.get("show", list(SHOW))
    if not isinstance(show, list) or not all(isinstance(k, str) and k in SHOWABLE for k in show):
        raise TrialError(f"{src}: [trial] show must be a list of {', '.join(SHOWABLE)} (what the participant's "
                         f"ready page tells of a condition, besides its name), got {show!r}")
    if not isinstance(head.get("set", {}), dict):
        raise TrialError(f"{src}: [trial.set] must be a table of \"table.key\" = value")
    return head


def _participants(value, src: str) -> tuple[str, ...] | int:
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        return value
    if (isinstance(value, list) and value and all(isinstance(p, str) and NAME.fullmatch(p) for p in value)
            and len(set(value)) == len(value)):
        return tuple(value)
    raise TrialError(f"{src}: [trial] participants must be a count ≥ 1 or a list of distinct IDs (letters, digits "
                     f"and _ . + -), got {value!r}")


def _operator(head: dict, path: Path, src: str) -> tuple[str, bool]:
    """The operator source string (a replay's directory absolute: the sites resolve it too), and
    whether it is a person's (live)."""
    source, clock = head.get("operator", "console"), head.get("clock", "realtime")
    where = f"{src}: [trial] operator"
    kind, arg = sources.kind_of(source, where)
    if kind.name == "replay":
        run_dir = _beside(path, arg).resolve()
        try:
            stream.find(run_dir)
        except UserError as exc:
            raise TrialError(f"{where}: {exc}") from None
        source = f"replay:{run_dir}"
    if kind.live and clock != "realtime":
        raise TrialError(f"{src}: [trial] clock = {clock!r}: the operator {source!r} is a person, who drives on the "
                         "wall clock (clock = \"realtime\")")
    return source, kind.live


def _links(value, path: Path, where: str) -> tuple[tuple[str, str], ...]:
    """A profile's link strings per direction: an inline spec or a profile file, for both
    directions or a table {d1 = ..., d2 = ...} (where: the profile, for a TrialError)."""
    per = {"d1": value, "d2": value} if isinstance(value, str) else value
    if not isinstance(per, dict) or not per or set(per) - {"d1", "d2"} or not all(isinstance(v, str) for v in per.values()):
        raise TrialError(f"{where}: a profile is a string (an inline spec or a .toml profile file) or a table "
                         f"{{d1 = ..., d2 = ...}}, got {value!r}")
    out = []
    for d, spec in per.items():
        file = str(_beside(path, spec)) if spec.endswith(".toml") else spec
        try:
            out.append((d, link_profile(file)))
        except UserError as exc:
            raise TrialError(f"{where}: {exc}") from None
    return tuple(out)


def _listed(data: dict, src: str) -> list[tuple[dict, str]]:
    """(the condition's factors and optional name, where it is written) of the product, then the list."""
    found = []
    product = data.get("product")
    if product is not None:
        if not isinstance(product, dict):
            raise TrialError(f"{src}: [product] must be a table of {', '.join(FACTORS)} lists")
        unknown = set(product) - set(FACTORS)
        if unknown:
            raise TrialError(f"{src}: unknown key [product] {sorted(unknown)[0]} (known: {', '.join(FACTORS)})")
        for f in FACTORS:
            values = product.get(f)
            if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
                raise TrialError(f"{src}: [product] {f} must be a non-empty list of names")
        for values in itertools.product(*(product[f] for f in FACTORS)):
            found.append((dict(zip(FACTORS, values)), "[product]"))
    listed = data.get("condition", [])
    if not isinstance(listed, list) or not all(isinstance(c, dict) for c in listed):
        raise TrialError(f"{src}: [[condition]] must be tables of {', '.join(FACTORS)} (and name)")
    for k, c in enumerate(listed, 1):
        unknown = set(c) - set(FACTORS) - {"name"}
        if unknown:
            raise TrialError(f"{src}: [[condition]] {k}: unknown key {sorted(unknown)[0]} (known: "
                             f"{', '.join(FACTORS)}, name)")
        for key in (*FACTORS, "name"):
            if (key in c or key != "name") and not isinstance(c.get(key), str):
                raise TrialError(f"{src}: [[condition]] {k}: {key} must be a name (a string)")
        found.append((c, f"[[condition]] {k}"))
    if not found:
        raise TrialError(f"{src}: no conditions: give [product] or [[condition]] tables")
    return found


class _Resolver:
    """Conditions into runs (each profile file read once)."""

    def __init__(self, data: dict, head: dict, operator: str, path: Path, src: str):
        self.path, self.src, self.head = path, src, head
        self.profiles = _names(data.get("profiles"), f"{src}: [profiles]")
        self.courses = _names(data.get("courses"), f"{src}: [courses]")
        self.base = tuple(f"{k}={toml_value(v)}" for k, v in head.get("set", {}).items())
        self.base += (f"operator.source={toml_value(operator)}",)
        self._links: dict[str, tuple] = {}

    def condition(self, factors: dict, where: str) -> Condition:
        name = factors.get("name") or f"{factors['course']}-{factors['scheme']}-{factors['profile']}"
        if not NAME.fullmatch(name):
            raise TrialError(f"{self.src}: {where}: name {name!r}: letters, digits and _ . + - (it names a directory)")

        def refused(key: str, exc: Exception | str) -> TrialError:
            what = "[trial.set]" if key == "set" else f"{key} {factors.get(key, self.head.get(key))!r}"
            return TrialError(f"{self.src}: condition '{name}': {what}: {exc}")

        for key, table in (("profile", self.profiles), ("course", self.courses)):
            if factors[key] not in table:
                raise refused(key, f"not in [{key}s] ({', '.join(table)})")
        course = self.courses[factors["course"]]
        if not isinstance(course, str):
            raise refused("course", f"[courses] {factors['course']} must name a scenario file")
        course_file = _beside(self.path, course)
        if not course_file.is_file():
            raise refused("course", f"{course}: no such file (beside the trial file or in the current directory)")
        for key, overrides in (("course", []), ("set", list(self.base))):
            try:
                scenario.load(course_file, overrides)
            except UserError as exc:
                raise refused(key, exc) from None
        profile = factors["profile"]
        if profile not in self._links:
            self._links[profile] = _links(self.profiles[profile], self.path,
                                          f"{self.src}: condition '{name}': profile {profile!r}")
        links = self._links[profile]
        overrides = self.base + tuple(f"delay.{d}={toml_value(spec)}" for d, spec in links)
        try:
            sc = scenario.load(course_file, list(overrides))
        except UserError as exc:
            raise refused("profile", exc) from None
        case, duration = self.head.get("case"), self.head.get("duration_s")
        try:
            sc.bounds(case or sc.run.case)
        except UserError as exc:
            raise refused("case", exc) from None
        try:
            rs = system.spec(sc, case, factors["scheme"], None, duration)
        except UserError as exc:
            raise refused("scheme", exc) from None
        try:
            system.link(rs)   # the profiles against the case's bounds, the loss models
        except UserError as exc:
            raise refused("profile", exc) from None
        return Condition(name, profile, links, rs.scheme, factors["course"], course_file.resolve(), overrides, rs)

    def check_unused(self, profiles: set[str], courses: set[str]) -> None:
        """The entries no condition uses are refused as they would be when one does (what they
        name must exist and read)."""
        for name in self.profiles.keys() - profiles:
            _links(self.profiles[name], self.path, f"{self.src}: [profiles] {name}")
        for name in self.courses.keys() - courses:
            course = self.courses[name]
            if not isinstance(course, str) or not _beside(self.path, course).is_file():
                raise TrialError(f"{self.src}: [courses] {name} = {course!r}: no such scenario file (beside the trial "
                                 "file or in the current directory)")


def load(path: str | Path) -> Trial:
    """Read a trial file and resolve every condition (TrialError naming what is wrong and where)."""
    path = Path(path)
    src = str(path)
    data = scenario.read_toml(path, "trial file", TrialError)
    unknown = set(data) - set(TABLES)
    if unknown:
        raise TrialError(f"{src}: unknown table [{sorted(unknown)[0]}] (known: {', '.join(TABLES)})")
    head = _head(data, src)
    if "participants" not in head:
        raise TrialError(f"{src}: [trial] participants: missing (a list of IDs or a count)")
    participants = _participants(head["participants"], src)
    operator, live = _operator(head, path, src)
    resolver = _Resolver(data, head, operator, path, src)
    conditions, seen = [], {}
    for factors, where in _listed(data, src):
        c = resolver.condition(factors, where)
        key = (c.profile, c.scheme, c.course)
        for other in conditions:
            if other.name == c.name or (other.profile, other.scheme, other.course) == key:
                raise TrialError(f"{src}: {where}: condition '{c.name}' repeats condition '{other.name}' "
                                 f"({seen[other.name]})")
        seen[c.name] = where
        conditions.append(c)
    resolver.check_unused({c.profile for c in conditions}, {c.course for c in conditions})
    return Trial(name=head.get("name", path.stem), source=src, operator=operator, live=live,
                 clock=head.get("clock", "realtime"), participants=participants,
                 metrics=tuple(head.get("metrics", ())), conditions=tuple(conditions),
                 show=tuple(head.get("show", SHOW)))
