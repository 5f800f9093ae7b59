"""Delay profiles d_k(t), one per direction, shared by the in-process runner and the proxy.

Kinds (each checked against Assumption 3, 0 ≤ d ≤ T_k and |ḋ| ≤ μ < 1: reported per direction by
`assumption3`, refused by `validate` under delay.strict; a negative delay is refused always):
- constant: d = c
- sine:     d = mean + amp sin(2π t / period + phase)   (SPEC §5 default: mean 0.75 T, amp 0.25 T,
            period 5 s, phase 0 for d1 and 1.3 rad for d2)
- random:   bounded, seeded, rate-limited random walk between knots every `knot_s`, linear between
            knots (continuous, slope ≤ rate·μ)
- trace:    piecewise linear through the rows of a per-sample log, held after the last (or looped):
            a header line, then rows separated by commas, tabs or runs of spaces (detected from
            the header); columns by header name or 0-based index (TraceSpec); `t_s,d1_s,d2_s`
            files need no options

Every profile compiles to (code, params, knots_t, knots_d) for the numba kernels; `delay_at`
is the one evaluator used everywhere. Inline specs, as the CLI takes them:
    constant:0.2   sine:mean=0.6,amp=0.2,period=5[,phase=1.3]
    random:lo=0.1,hi=0.5[,rate=0.5,knot=0.1,seed=7]
    trace:FILE[,time=COL][,delay=COL][,d2=COL][,unit=s|ms|us][,time_unit=..][,scale=X][,offset=S][,loop=true]
"""

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop.errors import UserError
from teleop.kernels.jit import kernel

CONSTANT, SINE, PIECEWISE = 0, 1, 2


class ProfileError(UserError):
    """A profile that cannot be built or breaks Assumption 3; the message names what and where."""


@kernel
def delay_at(code, params, knots_t, knots_d, t):
    """d(t) in seconds for a compiled profile; params = [mean, amp, freq_hz, phase_rad]."""
    if code == CONSTANT:
        return params[0]
    if code == SINE:
        return params[0] + params[1] * math.sin(2.0 * math.pi * params[2] * t + params[3])
    n = knots_t.shape[0]
    if t <= knots_t[0]:
        return knots_d[0]
    if t >= knots_t[n - 1]:
        return knots_d[n - 1]
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if knots_t[mid] <= t:
            lo = mid
        else:
            hi = mid
    w = (t - knots_t[lo]) / (knots_t[hi] - knots_t[lo])
    return knots_d[lo] + w * (knots_d[hi] - knots_d[lo])


_EMPTY = np.zeros(1)


@dataclass(frozen=True)
class DelayProfile:
    """One direction's delay profile. Build with the constructors below, not directly."""

    code: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    knots_t: np.ndarray = field(default_factory=lambda: _EMPTY, compare=False)
    knots_d: np.ndarray = field(default_factory=lambda: _EMPTY, compare=False)
    spec: str = ""

    def compiled(self):
        """(code, params, knots_t, knots_d), the form the kernels take."""
        return (self.code, np.array(self.params, dtype=np.float64),
                np.ascontiguousarray(self.knots_t, dtype=np.float64),
                np.ascontiguousarray(self.knots_d, dtype=np.float64))

    def at(self, t: float) -> float:
        code, params, kt, kd = self.compiled()
        return float(delay_at(code, params, kt, kd, float(t)))

    def _samples(self, horizon_s: float, since_s: float = 0.0):
        """(times, delays, rate times, rates) over [since_s, horizon_s]: the knots of a piecewise
        profile (its slopes between them), a dense sampling of a sine (within 0.1 % of every
        extremum)."""
        if self.code == PIECEWISE:
            t, d = self.knots_t, self.knots_d
            values_t = np.concatenate([[since_s], t[(t > since_s) & (t < horizon_s)], [horizon_s]])
            values_d = np.interp(values_t, t, d)  # holds at both ends, as delay_at does
            seg = (t[:-1] < horizon_s) & (t[1:] > since_s)
            rates = (np.diff(d) / np.diff(t))[seg]
            rate_t = np.maximum(t[:-1][seg], since_s)
            return values_t, values_d, rate_t, rates
        mean, amp, freq, phase = self.params
        if _sine_n(freq, horizon_s) > SINE_SAMPLES_KEPT:
            values = _sine_samples.__wrapped__(mean, amp, freq, phase, float(horizon_s))
        else:
            values = _sine_samples(mean, amp, freq, phase, float(horizon_s))
        if since_s <= 0.0:
            return values
        values_t, values_d, _, rates = values   # a sine's rates are sampled where its values are
        inside = values_t > since_s
        values_t = np.concatenate([[since_s], values_t[inside]])
        rates = np.concatenate([[amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * since_s + phase)], rates[inside]])
        return values_t, np.concatenate([[self.at(since_s)], values_d[inside]]), values_t, rates

    def check_causal(self, direction: str, horizon_s: float) -> None:
        """A negative delay (a message arriving before it is sent) is refused in every mode."""
        values_t, values_d, _, _ = self._samples(horizon_s)
        if np.any(values_d < -1e-12):
            i = int(np.argmin(values_d))
            raise ProfileError(f"{direction}: delay {values_d[i]:.6g} s at t = {values_t[i]:.6g} s is negative")

    def assumption3(self, bound_s: float, mu: float, horizon_s: float, since_s: float = 0.0) -> dict:
        """Where and how much the profile breaks Assumption 3 (0 ≤ d ≤ T, |ḋ| ≤ μ) over
        [since_s, horizon_s]: {holds, max_delay_s, max_rate, first_violation_t_s (None when it holds)}."""
        values_t, values_d, rate_t, rates = self._samples(horizon_s, since_s)
        tol = 1e-12
        bad_t = list(values_t[(values_d > bound_s + tol) | (values_d < -tol)][:1])
        if len(rates):
            bad_t += list(rate_t[np.abs(rates) > mu + tol][:1])
        if self.code == PIECEWISE and len(bad_t):
            # A piecewise profile crosses T between knots: where, exactly.
            t, d = self.knots_t, self.knots_d
            over = np.nonzero(np.interp(values_t, t, d) > bound_s + tol)[0]
            if len(over) and over[0] > 0:
                k = over[0]
                t0, t1, d0, d1 = values_t[k - 1], values_t[k], np.interp(values_t[k - 1], t, d), values_d[k]
                bad_t.append(t0 + (bound_s - d0) / (d1 - d0) * (t1 - t0))
        return {"holds": not bad_t, "max_delay_s": float(np.max(values_d)),
                "max_rate": float(np.max(np.abs(rates))) if len(rates) else 0.0,
                "first_violation_t_s": float(min(bad_t)) if bad_t else None}

    def validate(self, direction: str, bound_s: float, mu: float, horizon_s: float) -> None:
        """Check Assumption 3 over [0, horizon_s]; raise ProfileError naming direction, time, bound."""
        if not 0.0 <= mu < 1.0:
            raise ProfileError(f"{direction}: the rate bound μ = {mu} must satisfy 0 ≤ μ < 1")
        name = f"T{direction[-1]}" if direction in ("d1", "d2") else "T"
        values_t, values_d, rate_t, rates = self._samples(horizon_s)
        tol = 1e-12
        self.check_causal(direction, horizon_s)
        if np.any(values_d > bound_s + tol):
            i = int(np.argmax(values_d))
            raise ProfileError(f"{direction}: delay {values_d[i]:.6g} s at t = {values_t[i]:.6g} s "
                               f"exceeds the bound {name} = {bound_s:.6g} s")
        if len(rates) and np.any(np.abs(rates) > mu + tol):
            i = int(np.argmax(np.abs(rates)))
            raise ProfileError(f"{direction}: delay rate |ḋ| = {abs(rates[i]):.6g} at t = {rate_t[i]:.6g} s "
                               f"exceeds μ = {mu:.6g}")


SINE_SAMPLES_KEPT = 1_000_000   # a sampling of more points than this (24 MB) is made each time, not kept


def _sine_n(freq: float, horizon_s: float) -> int:
    return max(2, int(horizon_s * max(freq, 1e-9) * 2000) + 2)


@functools.lru_cache(maxsize=4)
def _sine_samples(mean: float, amp: float, freq: float, phase: float, horizon_s: float):
    """DelayProfile._samples of a sine, read-only: a run checks its profiles more than once, and a
    study's runs share them, so each sampling is made once per process."""
    n = _sine_n(freq, horizon_s)
    values_t = np.linspace(0.0, horizon_s, n)
    values_d = mean + amp * np.sin(2 * np.pi * freq * values_t + phase)
    rates = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * values_t + phase)
    for a in (values_t, values_d, rates):
        a.flags.writeable = False
    return values_t, values_d, values_t, rates


def constant(delay_s: float) -> DelayProfile:
    return DelayProfile(CONSTANT, (float(delay_s), 0.0, 0.0, 0.0), spec=f"constant:{delay_s:g}")


def sine(mean_s: float, amp_s: float, period_s: float, phase_rad: float = 0.0) -> DelayProfile:
    if period_s <= 0:
        raise ProfileError(f"sine: period must be positive, got {period_s}")
    return DelayProfile(SINE, (float(mean_s), float(amp_s), 1.0 / period_s, float(phase_rad)),
                        spec=f"sine:mean={mean_s:g},amp={amp_s:g},period={period_s:g},phase={phase_rad:g}")


def piecewise(knots_t, knots_d, spec: str) -> DelayProfile:
    t = np.asarray(knots_t, dtype=np.float64)
    d = np.asarray(knots_d, dtype=np.float64)
    if t.ndim != 1 or t.shape != d.shape or len(t) < 1:
        raise ProfileError(f"{spec}: needs matching 1-D knot times and delays")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(d))):
        raise ProfileError(f"{spec}: knot times and delays must be finite numbers")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise ProfileError(f"{spec}: knot times must increase strictly (row {i + 1}, t = {t[i]:g} s)")
    return DelayProfile(PIECEWISE, knots_t=t, knots_d=d, spec=spec)


def random_bounded(lo_s: float, hi_s: float, seed: int, duration_s: float, rate: float = 0.5,
                   knot_s: float = 0.1) -> DelayProfile:
    """Seeded random walk in [lo_s, hi_s]: each knot moves by U(−1, 1)·rate·knot_s, reflected at the bounds."""
    if not 0 <= lo_s <= hi_s:
        raise ProfileError(f"random: need 0 ≤ lo ≤ hi, got lo={lo_s}, hi={hi_s}")
    if knot_s <= 0 or rate < 0:
        raise ProfileError(f"random: knot must be positive and rate non-negative, got knot={knot_s}, rate={rate}")
    rng = np.random.default_rng(seed)
    n = int(math.ceil(duration_s / knot_s)) + 2
    t = np.arange(n) * knot_s
    d = np.empty(n)
    d[0] = rng.uniform(lo_s, hi_s)
    for k in range(1, n):
        nxt = d[k - 1] + rng.uniform(-1.0, 1.0) * rate * knot_s
        if nxt > hi_s:
            nxt = 2 * hi_s - nxt
        if nxt < lo_s:
            nxt = 2 * lo_s - nxt
        d[k] = min(max(nxt, lo_s), hi_s)
    return piecewise(t, d, f"random:lo={lo_s:g},hi={hi_s:g},rate={rate:g},knot={knot_s:g},seed={seed}")


TRACE_OPTIONS = ("time", "delay", "d2", "unit", "time_unit", "scale", "offset", "loop")
UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


@dataclass(frozen=True)
class TraceSpec:
    """How to read a per-sample delay log: `trace:PATH[,time=COL][,delay=COL][,d2=COL][,unit=s|ms|us]
    [,time_unit=..][,scale=X][,offset=S][,loop=true]`. Columns by header name or 0-based index."""

    path: Path
    time: str | None = None       # default: t_s if the header has it, else column 0
    delay: str | None = None      # d1's column (and d2's without d2=); default: d1_s, else column 1
    d2: str | None = None         # default: d2_s if the header has it, else the delay column
    unit: str = "s"
    time_unit: str | None = None  # default: unit
    scale: float = 1.0            # on the delays, after the unit (0.5: round trip to one way)
    offset_s: float = 0.0         # skip the first offset_s of the trace
    loop: bool = False            # repeat a trace shorter than the run


def _trace_spec(spec: str, body: str) -> TraceSpec:
    path, *items = body.split(",")
    if not path:
        raise ProfileError(f"profile '{spec}': trace needs a file, e.g. trace:delays.csv")
    o: dict = {}
    for item in (i.strip() for i in items):
        key, sep, value = item.partition("=")
        if not sep or key not in TRACE_OPTIONS:
            raise ProfileError(f"profile '{spec}': unknown trace option '{item}' (allowed: {', '.join(TRACE_OPTIONS)})")
        if key in ("unit", "time_unit") and value not in UNITS:
            raise ProfileError(f"profile '{spec}': {key} must be s, ms or us, got '{value}'")
        if key == "loop" and value not in ("true", "false"):
            raise ProfileError(f"profile '{spec}': loop must be true or false, got '{value}'")
        if key in ("scale", "offset"):
            try:
                number = float(value)
            except ValueError:
                raise ProfileError(f"profile '{spec}': {key} needs a number, got '{value}'") from None
            if not math.isfinite(number) or (key == "scale" and number <= 0) or (key == "offset" and number < 0):
                raise ProfileError(f"profile '{spec}': {key} = {value} must be {'positive' if key == 'scale' else '≥ 0'}")
            o["offset_s" if key == "offset" else key] = number
        else:
            o[key] = value == "true" if key == "loop" else value
    return TraceSpec(Path(path), **o)


def _split(line: str, sep: str | None) -> list[tuple[int, str]]:
    """The cells of a line with the 1-based character column where each starts."""
    if sep is None:
        return [(m.start() + 1, m.group()) for m in re.finditer(r"\S+", line)]
    cells, col = [], 1
    for cell in line.split(sep):
        stripped = cell.strip()
        cells.append((col + (len(cell) - len(cell.lstrip())), stripped))
        col += len(cell) + len(sep)
    return cells


def _column(ts: TraceSpec, header: list[str], chosen: str | None, default_name: str, default_index: int,
            what: str) -> int:
    if chosen is None:
        return header.index(default_name) if default_name in header else default_index
    if chosen in header:
        return header.index(chosen)
    if chosen.isdigit() and int(chosen) < len(header):
        return int(chosen)
    raise ProfileError(f"{ts.path}:1: {what} column '{chosen}' is not in the header ({', '.join(header)}) "
                       f"nor an index below {len(header)}")


def read_trace_spec(ts: TraceSpec, duration_s: float) -> tuple[DelayProfile, DelayProfile]:
    """The two directions of a per-sample delay log (TraceSpec). Errors name file:line:column."""
    try:
        text = ts.path.read_text(errors="strict")
    except OSError as exc:
        raise ProfileError(f"trace {ts.path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ProfileError(f"trace {ts.path}: not a text file ({exc.reason} at byte {exc.start})") from None
    lines = [(n, ln.rstrip("\r")) for n, ln in enumerate(text.split("\n"), start=1)
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ProfileError(f"trace {ts.path}: empty (a header line and data rows expected)")
    head_no, head = lines[0]
    sep = "\t" if "\t" in head else "," if "," in head else None   # else runs of spaces
    header = [c for _, c in _split(head, sep)]
    if all(re.fullmatch(r"[-+0-9.eE]+", c) for c in header):
        raise ProfileError(f"{ts.path}:{head_no}:1: the first line must be a header naming the columns, got '{head}'")
    cols = {"time": _column(ts, header, ts.time, "t_s", 0, "time"),
            "delay": _column(ts, header, ts.delay, "d1_s", 1 if len(header) > 1 else 0, "delay")}
    cols["d2"] = _column(ts, header, ts.d2, "d2_s", cols["delay"], "d2") if ts.d2 or "d2_s" in header else cols["delay"]
    rows = []
    for line_no, line in lines[1:]:
        cells = _split(line, sep)
        row = []
        for key in ("time", "delay", "d2"):
            k = cols[key]
            if k >= len(cells):
                raise ProfileError(f"{ts.path}:{line_no}:{len(line) + 1}: no column {k} ('{header[k]}'): "
                                   f"the row has {len(cells)} cells")
            col, cell = cells[k]
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ProfileError(f"{ts.path}:{line_no}:{col}: column '{header[k]}': not a number: '{cell}'")
            row.append(value)
        if rows and row[0] <= rows[-1][0]:
            raise ProfileError(f"{ts.path}:{line_no}:{cells[cols['time']][0]}: time {row[0]:g} does not increase "
                               f"(the row before has {rows[-1][0]:g})")
        rows.append(row)
    if not rows:
        raise ProfileError(f"trace {ts.path}: no data rows after the header")
    a = np.array(rows)
    t = (a[:, 0] - a[0, 0]) * UNITS[ts.time_unit or ts.unit]
    d1, d2 = (a[:, 1] * UNITS[ts.unit] * ts.scale, a[:, 2] * UNITS[ts.unit] * ts.scale)
    if ts.offset_s:
        if ts.offset_s >= t[-1]:
            raise ProfileError(f"trace {ts.path}: offset {ts.offset_s:g} s is past its end ({t[-1]:g} s)")
        keep = t > ts.offset_s
        d1 = np.concatenate([[np.interp(ts.offset_s, t, d1)], d1[keep]])
        d2 = np.concatenate([[np.interp(ts.offset_s, t, d2)], d2[keep]])
        t = np.concatenate([[0.0], t[keep] - ts.offset_s])
    if ts.loop and len(t) > 1 and t[-1] < duration_s:
        period = t[-1] + (t[-1] - t[-2])   # the last sample lasts as long as the one before it
        reps = int(math.ceil(duration_s / period)) + 1
        t = np.concatenate([t + k * period for k in range(reps)])
        d1, d2 = np.tile(d1, reps), np.tile(d2, reps)
    name = f"trace:{ts.path}"
    return piecewise(t, d1, f"{name}#d1"), piecewise(t, d2, f"{name}#d2")


def read_trace(path: Path) -> tuple[DelayProfile, DelayProfile]:
    """The two directions of a CSV trace with header `t_s,d1_s,d2_s` (read_trace_spec's defaults)."""
    return read_trace_spec(TraceSpec(Path(path)), 0.0)


def _options(spec: str, body: str, allowed: set[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in body.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in allowed:
            raise ProfileError(f"profile '{spec}': unknown option '{item}' (allowed: {', '.join(sorted(allowed))})")
        try:
            out[key] = float(value)
        except ValueError:
            raise ProfileError(f"profile '{spec}': option {key} needs a number, got '{value}'") from None
    return out


def parse(spec: str, direction: str, duration_s: float) -> DelayProfile:
    """An inline profile spec for one direction ('d1' or 'd2')."""
    kind, _, body = spec.partition(":")
    if kind == "constant":
        try:
            return constant(float(body))
        except ValueError:
            raise ProfileError(f"profile '{spec}': constant needs a delay in seconds, e.g. constant:0.2") from None
    if kind == "sine":
        o = _options(spec, body, {"mean", "amp", "period", "phase"})
        missing = {"mean", "amp", "period"} - o.keys()
        if missing:
            raise ProfileError(f"profile '{spec}': sine needs {', '.join(sorted(missing))}")
        return sine(o["mean"], o["amp"], o["period"], o.get("phase", 0.0))
    if kind == "random":
        o = _options(spec, body, {"lo", "hi", "rate", "knot", "seed"})
        if not {"lo", "hi"} <= o.keys():
            raise ProfileError(f"profile '{spec}': random needs lo and hi")
        return random_bounded(o["lo"], o["hi"], int(o.get("seed", 0)), duration_s,
                              o.get("rate", 0.5), o.get("knot", 0.1))
    if kind == "trace":
        d1, d2 = read_trace_spec(_trace_spec(spec, body), duration_s)
        prof = d1 if direction == "d1" else d2
        return DelayProfile(prof.code, prof.params, prof.knots_t, prof.knots_d, spec=spec)
    raise ProfileError(f"profile '{spec}': unknown kind '{kind}' (constant, sine, random, trace)")
