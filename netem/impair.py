"""Impairments beside delay and loss, per direction: jitter, reorder, duplicate, corrupt, rate, slot.

What Linux `tc netem` offers that matters for a state stream, without root, seeded, and the same
in the proxy and the in-process runner: both call `schedule` for every message of a direction in
sequence order, and every random draw is counter-based (netem.draws.uniform of seed, direction,
seq and draw), so the decisions depend on nothing but the seed and the message.

A message sent at s (integer ns of simulation time), of `size` bytes on the wire, goes through:
1. loss (netem/loss.py; decided before, passed in): a lost message is not forwarded; its release
   (for the lockstep drop notice) is s + d(s), FIFO;
2. jitter: j added to the profile's delay d(s), the total clamped to >= 0. The uniform draw u of
   each message is correlated with the previous one as netem does it, u' = (1 - C) u + C u'_prev,
   then mapped through the distribution (so, as in netem, a correlation narrows the spread):
       normal        j = sigma Φ⁻¹(u')
       pareto        j = sigma ((1 - u')^(-1/alpha) - 1)       >= 0, mean sigma/(alpha - 1)
       paretonormal  j = sigma (0.25 Φ⁻¹(u') + 0.75 ((1 - u')^(-1/alpha) - 1))   (netem's mix)
       uniform       j = sigma (2 u' - 1)                      (netem's default: ± sigma)
3. rate: a serialising link of `rate` bit/s at the sender with a tail-drop queue of `queue`
   messages (those not yet fully sent): transmission starts when the link is free and takes
   8 size / rate; a message finding `queue` messages in the system is dropped (a queue drop).
   The propagation delay d(s) + j follows the transmission;
4. FIFO (the default): released no earlier than the previous message of the direction; with
   reorder=true each message is released at its own time and may overtake earlier ones;
5. slot: releases wait for the next slot boundary; boundaries are spaced by uniform draws in
   [slot_min, slot_max] (Wi-Fi / LTE aggregation: messages leave in bursts).
6. duplicate=P: the message is forwarded twice; the copy follows it through the rate link (when
   there is one) and is otherwise released with it. corrupt=P: one bit of the forwarded payload is
   flipped (its CRC-32 no longer matches: the receiver's decoder rejects it as "checksum"); a
   copy of a corrupted message is corrupted alike.

Inline syntax, `;`-separated suffixes of a link string (netem/loss.parse_link):
    jitter=normal:sigma=S[,corr=C]   jitter=pareto:sigma=S[,alpha=A,corr=C]
    jitter=paretonormal:sigma=S[,alpha=A,corr=C]   jitter=uniform:sigma=S[,corr=C]
    reorder=true   duplicate=P   corrupt=P   rate=KBIT[,queue=N]   slot=MIN_MS,MAX_MS
Times in seconds except slot's milliseconds and rate's kbit/s (1 kbit = 1000 bit).
"""

import math
from dataclasses import dataclass

import numpy as np

from netem.draws import uniform
from netem.profiles import ProfileError, delay_at
from teleop.kernels.jit import NO_RUNTIME, kernel

JITTERS = {"none": 0, "normal": 1, "pareto": 2, "paretonormal": 3, "uniform": 4}
NO_JITTER, NORMAL, PARETO, PARETONORMAL, UNIFORM = range(5)
# Fates of a message (schedule's out[1]).
DELIVERED, LOST, QUEUE_DROP = 0, 1, 2
# The draws of a message (draws 0 and 1 are the loss model's).
DRAW_JITTER, DRAW_DUPLICATE, DRAW_CORRUPT, DRAW_BIT = 2, 3, 4, 5
SLOT_STREAM = 16          # slot k's gap is drawn at (seed, SLOT_STREAM + direction's stream, k)
MAX_QUEUE = 4096          # messages; the rate link's queue bound
DEFAULT_QUEUE = 1000      # tc netem's default limit
SLOT_RING = 256           # slot boundaries remembered (a reordered release looks back this far)
# The int64 state of a direction: scalars, then the finish times of the last MAX_QUEUE accepted
# messages (a ring), then the last SLOT_RING slot boundaries (a ring).
S_PREV, S_BUSY, S_HEAD, S_COUNT, S_SLOT_K, S_SLOT_B = range(6)
SCALARS = 8
STATE_WIDTH = SCALARS + MAX_QUEUE + SLOT_RING
# params (float64): jitter kind, sigma [s], corr, alpha, reorder, duplicate, corrupt, rate [bit/s],
# queue, slot min [s], slot max [s]
P_KIND, P_SIGMA, P_CORR, P_ALPHA, P_REORDER, P_DUP, P_CORRUPT, P_RATE, P_QUEUE, P_SLOT_MIN, P_SLOT_MAX = range(11)
PARAMS_WIDTH = 11


@kernel
def ndtri(p):
    """Φ⁻¹(p), the standard normal quantile (Acklam's rational approximation, |rel. error| < 1.2e-9)."""
    a0, a1, a2, a3, a4, a5 = -3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, \
        1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00
    b0, b1, b2, b3, b4 = -5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, \
        6.680131188771972e+01, -1.328068155288572e+01
    c0, c1, c2, c3, c4, c5 = -7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, \
        -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00
    d0, d1, d2, d3 = 7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00
    p = min(max(p, 1e-15), 1.0 - 1e-15)
    if p < 0.02425:
        q = math.sqrt(-2.0 * math.log(p))
        return (((((c0 * q + c1) * q + c2) * q + c3) * q + c4) * q + c5) / ((((d0 * q + d1) * q + d2) * q + d3) * q + 1.0)
    if p > 1.0 - 0.02425:
        q = math.sqrt(-2.0 * math.log(1.0 - p))
        return -(((((c0 * q + c1) * q + c2) * q + c3) * q + c4) * q + c5) / ((((d0 * q + d1) * q + d2) * q + d3) * q + 1.0)
    q = p - 0.5
    r = q * q
    return (((((a0 * r + a1) * r + a2) * r + a3) * r + a4) * r + a5) * q / \
        (((((b0 * r + b1) * r + b2) * r + b3) * r + b4) * r + 1.0)


@kernel
def jitter_s(seed, stream, seq, ip, fst):
    """The jitter [s] of message seq; fst (2,) float64 = [previous correlated draw, have one]."""
    kind = int(ip[P_KIND])
    if kind == NO_JITTER:
        return 0.0
    u = uniform(seed, stream, seq, DRAW_JITTER)
    c = ip[P_CORR]
    if fst[1] > 0.0:
        u = (1.0 - c) * u + c * fst[0]   # netem's get_crandom
    fst[0] = u
    fst[1] = 1.0
    sigma = ip[P_SIGMA]
    if kind == UNIFORM:
        return sigma * (2.0 * u - 1.0)
    if kind == NORMAL:
        return sigma * ndtri(u)
    tail = (1.0 - u) ** (-1.0 / ip[P_ALPHA]) - 1.0
    if kind == PARETO:
        return sigma * tail
    return sigma * (0.25 * ndtri(u) + 0.75 * tail)


@kernel
def _slot(rel, seed, stream, ip, ist):
    """The first slot boundary at or after rel [ns]; boundaries advance as releases need them."""
    lo, hi = ip[P_SLOT_MIN], ip[P_SLOT_MAX]
    ring = SCALARS + MAX_QUEUE
    while ist[S_SLOT_B] < rel:
        k = ist[S_SLOT_K]
        gap = lo + uniform(seed, SLOT_STREAM + stream, k, 0) * (hi - lo)
        ist[S_SLOT_B] += max(np.int64(1), np.int64(round(gap * 1e9)))
        ist[S_SLOT_K] = k + 1
        ist[ring + (k + 1) % SLOT_RING] = ist[S_SLOT_B]
    b = ist[S_SLOT_B]
    k = ist[S_SLOT_K]
    m = 1
    while m < SLOT_RING and k - m >= 0 and ist[ring + (k - m) % SLOT_RING] >= rel:
        b = ist[ring + (k - m) % SLOT_RING]   # a reordered release: an earlier boundary serves it
        m += 1
    return b


@kernel
def _transmit(send_ns, size_bytes, ip, ist):
    """The rate link: when the message is fully sent [ns], or -1 if the queue is full (tail drop)."""
    n = int(ip[P_QUEUE])
    head, count = ist[S_HEAD], ist[S_COUNT]
    if count >= n and ist[SCALARS + (head - n) % MAX_QUEUE] > send_ns:
        return np.int64(-1)   # the n messages before it are all still in the system
    start = send_ns if send_ns > ist[S_BUSY] else ist[S_BUSY]
    finish = start + np.int64(round(size_bytes * 8.0 / ip[P_RATE] * 1e9))
    ist[S_BUSY] = finish
    ist[SCALARS + head % MAX_QUEUE] = finish
    ist[S_HEAD] = head + 1
    ist[S_COUNT] = min(count + 1, MAX_QUEUE)
    return finish


@kernel
def _release(sent_ns, extra_ns, seed, stream, ip, ist):
    """FIFO (unless reorder), then the slot boundary."""
    rel = sent_ns + extra_ns
    if ip[P_REORDER] == 0.0:
        if rel < ist[S_PREV]:
            rel = ist[S_PREV]
        ist[S_PREV] = rel
    if ip[P_SLOT_MAX] > 0.0:
        rel = _slot(rel, seed, stream, ip, ist)
    return rel


@kernel
def schedule(seq, send_ns, size_bytes, lost, seed, stream, dcode, dparams, dkt, dkd, ip, ist, fst, out):
    """The fate of message seq sent at send_ns [ns], size_bytes on the wire, lost or not (the loss
    model's decision). ist, fst: the direction's state (new_state), advanced. out (5,) int64:
    [release ns, fate (DELIVERED, LOST, QUEUE_DROP), copy's release ns (-1: no copy), corrupt 0|1,
    copy's fate]."""
    d = delay_at(dcode, dparams, dkt, dkd, send_ns * 1e-9)
    out[2], out[3], out[4] = -1, 0, DELIVERED
    if lost:
        rel = send_ns + np.int64(round(d * 1e9))
        if ip[P_REORDER] == 0.0 and rel < ist[S_PREV]:
            rel = ist[S_PREV]
        if ip[P_REORDER] == 0.0:
            ist[S_PREV] = rel
        out[0], out[1] = rel, LOST
        return
    total = d + jitter_s(seed, stream, seq, ip, fst)
    extra = np.int64(round(total * 1e9)) if total > 0.0 else np.int64(0)
    sent = send_ns
    if ip[P_RATE] > 0.0:
        sent = _transmit(send_ns, size_bytes, ip, ist)
        if sent < 0:
            rel = send_ns + np.int64(round(d * 1e9))
            out[0], out[1] = rel if rel > ist[S_PREV] else ist[S_PREV], QUEUE_DROP
            return
    out[0] = _release(sent, extra, seed, stream, ip, ist)
    out[1] = DELIVERED
    out[3] = 1 if uniform(seed, stream, seq, DRAW_CORRUPT) < ip[P_CORRUPT] else 0
    if uniform(seed, stream, seq, DRAW_DUPLICATE) < ip[P_DUP]:
        if ip[P_RATE] > 0.0:
            sent2 = _transmit(send_ns, size_bytes, ip, ist)
            if sent2 < 0:
                out[2], out[4] = out[0], QUEUE_DROP
                return
            out[2] = _release(sent2, extra, seed, stream, ip, ist)
        else:
            out[2] = out[0]


def new_state() -> tuple[np.ndarray, np.ndarray]:
    """A direction's schedule state (ist, fst) before its first message."""
    return np.zeros(STATE_WIDTH, np.int64), np.zeros(2, np.float64)


def schedule_all(sizes, lost, period_ns, seed, stream, dcode, dparams, dkt, dkd, ip) -> np.ndarray:
    """schedule for messages 0..n−1 sent every period: what the in-process runner imposes.
    Returns (n, 5) int64 rows of schedule's out, column-major: each of the five is a contiguous
    array (the runner keeps its release, fate and copy columns as they are, not copied)."""
    out = np.empty((sizes.shape[0], 5), np.int64, order="F")
    _schedule_all(sizes, lost, period_ns, seed, stream, dcode, dparams, dkt, dkd, ip,
                  np.zeros(STATE_WIDTH, np.int64), np.zeros(2, np.float64), out)
    return out


@kernel(**NO_RUNTIME, nogil=True)   # a run's two directions are decided at once (teleop/runners/inprocess.py)
def _schedule_all(sizes, lost, period_ns, seed, stream, dcode, dparams, dkt, dkd, ip, ist, fst, out):
    for j in range(sizes.shape[0]):
        schedule(j, j * period_ns, sizes[j], lost[j], seed, stream, dcode, dparams, dkt, dkd, ip, ist, fst, out[j])


@dataclass(frozen=True)
class Impairments:
    """One direction's impairments (module doc); the defaults impair nothing."""

    jitter: str = "none"          # none | normal | pareto | paretonormal | uniform
    sigma_s: float = 0.0
    corr: float = 0.0
    alpha: float = 3.0
    reorder: bool = False
    duplicate: float = 0.0
    corrupt: float = 0.0
    rate_kbit: float = 0.0        # 0: no rate limit
    queue: int = DEFAULT_QUEUE
    slot_ms: tuple[float, float] = (0.0, 0.0)   # (0, 0): no slots

    def compiled(self) -> np.ndarray:
        return np.array([JITTERS[self.jitter], self.sigma_s, self.corr, self.alpha, float(self.reorder),
                         self.duplicate, self.corrupt, self.rate_kbit * 1e3, float(self.queue),
                         self.slot_ms[0] * 1e-3, self.slot_ms[1] * 1e-3], dtype=np.float64)

    def max_extra_s(self, size_bytes: int) -> float:
        """A bound on the delay the impairments add to a message of at most size_bytes [s]: jitter
        to its 1e-9 tail quantile, a full rate queue, the longest slot."""
        tail = 1e-9
        jitter = {"none": 0.0, "uniform": 1.0, "normal": -ndtri(tail),
                  "pareto": tail ** (-1.0 / self.alpha) - 1.0,
                  "paretonormal": 0.25 * -ndtri(tail) + 0.75 * (tail ** (-1.0 / self.alpha) - 1.0)}[self.jitter]
        queue = (self.queue + 1) * size_bytes * 8.0 / (self.rate_kbit * 1e3) if self.rate_kbit else 0.0
        return self.sigma_s * jitter + queue + self.slot_ms[1] * 1e-3

    @property
    def any(self) -> bool:
        return self != Impairments()

    def describe(self) -> str:
        """The inline suffixes that rebuild it ('' when it impairs nothing)."""
        parts = []
        if self.jitter != "none":
            extra = f",alpha={self.alpha:g}" if self.jitter in ("pareto", "paretonormal") else ""
            parts.append(f"jitter={self.jitter}:sigma={self.sigma_s:g}{extra}" + (f",corr={self.corr:g}" if self.corr else ""))
        if self.reorder:
            parts.append("reorder=true")
        if self.duplicate:
            parts.append(f"duplicate={self.duplicate:g}")
        if self.corrupt:
            parts.append(f"corrupt={self.corrupt:g}")
        if self.rate_kbit:
            parts.append(f"rate={self.rate_kbit:g},queue={self.queue}")
        if self.slot_ms[1]:
            parts.append(f"slot={self.slot_ms[0]:g},{self.slot_ms[1]:g}")
        return ";".join(parts)


SUFFIXES = ("jitter", "reorder", "duplicate", "corrupt", "rate", "slot")


def _number(spec: str, what: str, value: str, lo: float = 0.0, hi: float = math.inf) -> float:
    try:
        x = float(value)
    except ValueError:
        raise ProfileError(f"profile '{spec}': {what} needs a number, got '{value}'") from None
    if not (lo <= x <= hi) or not math.isfinite(x):
        raise ProfileError(f"profile '{spec}': {what} = {value} is outside [{lo:g}, {hi:g}]")
    return x


def parse_suffix(spec: str, key: str, value: str, into: dict) -> None:
    """One impairment suffix KEY=VALUE of a link string into the fields of Impairments."""
    value = value.strip()
    if key == "jitter":
        kind, _, body = value.partition(":")
        if kind not in JITTERS:
            raise ProfileError(f"profile '{spec}': unknown jitter '{kind}' ({', '.join(JITTERS)})")
        opts = {}
        for item in filter(None, (s.strip() for s in body.split(","))):
            k, sep, v = item.partition("=")
            allowed = {"sigma", "corr"} | ({"alpha"} if kind in ("pareto", "paretonormal") else set())
            if not sep or k not in allowed:
                raise ProfileError(f"profile '{spec}': jitter option '{item}' (allowed: {', '.join(sorted(allowed))})")
            opts[k] = v
        if kind != "none" and "sigma" not in opts:
            raise ProfileError(f"profile '{spec}': jitter={kind} needs sigma (seconds), e.g. jitter={kind}:sigma=0.01")
        into.update(jitter=kind, sigma_s=_number(spec, "jitter sigma", opts.get("sigma", "0")),
                    corr=_number(spec, "jitter corr", opts.get("corr", "0"), 0.0, 1.0),
                    alpha=_number(spec, "jitter alpha", opts.get("alpha", "3"), 1e-3))
    elif key == "reorder":
        if value not in ("true", "false"):
            raise ProfileError(f"profile '{spec}': reorder must be true or false, got '{value}'")
        into["reorder"] = value == "true"
    elif key in ("duplicate", "corrupt"):
        into[key] = _number(spec, key, value, 0.0, 1.0)
    elif key == "rate":
        rate, *rest = [s.strip() for s in value.split(",")]
        into["rate_kbit"] = _number(spec, "rate (kbit/s)", rate, 0.0)
        for item in rest:
            k, sep, v = item.partition("=")
            if not sep or k != "queue":
                raise ProfileError(f"profile '{spec}': rate option '{item}' (allowed: queue)")
            into["queue"] = int(_number(spec, "queue (messages)", v, 1, MAX_QUEUE))
    elif key == "slot":
        parts = [s.strip() for s in value.split(",")]
        if len(parts) != 2:
            raise ProfileError(f"profile '{spec}': slot needs MIN_MS,MAX_MS, e.g. slot=2,10")
        lo, hi = (_number(spec, "slot (ms)", p) for p in parts)
        if not 0 < hi or lo > hi:
            raise ProfileError(f"profile '{spec}': slot needs 0 ≤ MIN_MS ≤ MAX_MS and MAX_MS > 0, got {value}")
        into["slot_ms"] = (lo, hi)
    else:
        raise ProfileError(f"profile '{spec}': unknown impairment '{key}' ({', '.join(SUFFIXES)})")


def parse_impairments(spec: str) -> Impairments:
    """A string of impairment suffixes alone ('jitter=normal:sigma=0.01;reorder=true'; '' = none)."""
    fields: dict = {}
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        key, sep, value = part.partition("=")
        if not sep:
            raise ProfileError(f"impairments '{spec}': expected KEY=VALUE, got '{part}'")
        parse_suffix(spec, key.strip(), value, fields)
    return Impairments(**fields)
