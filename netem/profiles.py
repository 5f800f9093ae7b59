"""Delay profiles d_k(t), one per direction, shared by the in-process runner and the proxy.

Kinds (all validated against Assumption 3: 0 ≤ d ≤ T_k and |ḋ| ≤ μ < 1):
- constant: d = c
- sine:     d = mean + amp sin(2π t / period + phase)   (SPEC §5 default: mean 0.75 T, amp 0.25 T,
            period 5 s, phase 0 for d1 and 1.3 rad for d2)
- random:   bounded, seeded, rate-limited random walk between knots every `knot_s`, linear between
            knots (continuous, slope ≤ rate·μ)
- trace:    piecewise linear through the rows of a CSV file `t_s,d1_s,d2_s`, held after the last

Every profile compiles to (code, params, knots_t, knots_d) for the numba kernels; `delay_at`
is the one evaluator used everywhere. Inline specs, as the CLI takes them:
    constant:0.2   sine:mean=0.6,amp=0.2,period=5[,phase=1.3]
    random:lo=0.1,hi=0.5[,rate=0.5,knot=0.1,seed=7]   trace:FILE.csv
"""

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

CONSTANT, SINE, PIECEWISE = 0, 1, 2


class ProfileError(ValueError):
    """A profile that cannot be built or breaks Assumption 3; the message names what and where."""


@njit(cache=True)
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

    def validate(self, direction: str, bound_s: float, mu: float, horizon_s: float) -> None:
        """Check Assumption 3 over [0, horizon_s]; raise ProfileError naming direction, time, bound."""
        if not 0.0 <= mu < 1.0:
            raise ProfileError(f"{direction}: the rate bound μ = {mu} must satisfy 0 ≤ μ < 1")
        name = f"T{direction[-1]}" if direction in ("d1", "d2") else "T"
        if self.code == PIECEWISE:
            t, d = self.knots_t, self.knots_d
            values_t = np.concatenate([[0.0], t[(t > 0) & (t < horizon_s)], [horizon_s]])
            values_d = np.interp(values_t, t, d)  # holds at both ends, as delay_at does
            seg = (t[:-1] < horizon_s) & (t[1:] > 0)
            rates = (np.diff(d) / np.diff(t))[seg]
            rate_t = t[:-1][seg]
        else:
            mean, amp, freq, phase = self.params
            # Sample densely enough to land within 0.1 % of every extremum.
            n = max(2, int(horizon_s * max(freq, 1e-9) * 2000) + 2)
            values_t = np.linspace(0.0, horizon_s, n)
            values_d = mean + amp * np.sin(2 * np.pi * freq * values_t + phase)
            rate_t = values_t
            rates = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * values_t + phase)
        tol = 1e-12
        if np.any(values_d < -tol):
            i = int(np.argmin(values_d))
            raise ProfileError(f"{direction}: delay {values_d[i]:.6g} s at t = {values_t[i]:.6g} s is negative")
        if np.any(values_d > bound_s + tol):
            i = int(np.argmax(values_d))
            raise ProfileError(f"{direction}: delay {values_d[i]:.6g} s at t = {values_t[i]:.6g} s "
                               f"exceeds the bound {name} = {bound_s:.6g} s")
        if len(rates) and np.any(np.abs(rates) > mu + tol):
            i = int(np.argmax(np.abs(rates)))
            raise ProfileError(f"{direction}: delay rate |ḋ| = {abs(rates[i]):.6g} at t = {rate_t[i]:.6g} s "
                               f"exceeds μ = {mu:.6g}")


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


def read_trace(path: Path) -> tuple[DelayProfile, DelayProfile]:
    """The two directions of a CSV trace with header `t_s,d1_s,d2_s`."""
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise ProfileError(f"trace {path}: cannot read ({exc.strerror})") from None
    if not rows or [c.strip() for c in rows[0]] != ["t_s", "d1_s", "d2_s"]:
        raise ProfileError(f"trace {path}: the first line must be the header t_s,d1_s,d2_s")
    values = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != 3:
            raise ProfileError(f"trace {path}, line {line_no}: expected 3 columns, got {len(row)}")
        try:
            values.append([float(c) for c in row])
        except ValueError:
            raise ProfileError(f"trace {path}, line {line_no}: not a number in {row}") from None
    if not values:
        raise ProfileError(f"trace {path}: no data rows")
    a = np.array(values)
    try:
        return (piecewise(a[:, 0], a[:, 1], f"trace:{path}#d1"), piecewise(a[:, 0], a[:, 2], f"trace:{path}#d2"))
    except ProfileError as exc:
        raise ProfileError(f"trace {path}: {exc}") from None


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
        if not body:
            raise ProfileError(f"profile '{spec}': trace needs a file, e.g. trace:delays.csv")
        d1, d2 = read_trace(Path(body))
        return d1 if direction == "d1" else d2
    raise ProfileError(f"profile '{spec}': unknown kind '{kind}' (constant, sine, random, trace)")
