"""Message loss per direction: Bernoulli or Gilbert–Elliott, seeded, plus dropout windows.

Shared by the proxy and the in-process runner: both ask `is_lost` about every message of a
direction in sequence order, so a seed gives the same losses everywhere.

Randomness is counter-based (netem/draws.py): the uniform draws of message `seq` are a hash of (seed, direction,
seq, draw). The losses therefore depend on nothing but the seed and the message, not on timing,
and a profile change keeps the random stream continuous (the FIELD_NOTES lesson from tc netem).
The Gilbert–Elliott chain's state is the only memory; it moves once per message, dropouts or not.

Models, as inline specs:
    none
    bernoulli:p=0.05                     each message lost with probability p
    ge:p=0.01,r=0.3[,good=0,bad=1]       good→bad with p, bad→good with r per message; a message is
                                         lost with probability `good` in the good state and `bad`
                                         in the bad one (tc netem's gemodel p r 1-h 1-k)
Dropout windows: every message *sent* in [start, start + duration) is lost.
"""

from dataclasses import dataclass

import numpy as np

from netem.draws import uniform
from netem.impair import SUFFIXES, Impairments, parse_suffix
from netem.profiles import ProfileError, parse
from teleop.kernels.jit import NO_RUNTIME, kernel

NONE, BERNOULLI, GILBERT_ELLIOTT = 0, 1, 2
STREAMS = {"d1": 1, "d2": 2}   # keeps the two directions' draws independent


@kernel
def is_lost(code, params, seed, stream, seq, send_t, windows, chain):
    """Is message `seq` (sent at send_t s) lost? chain (1,) int64 holds the Gilbert–Elliott state
    (0 good, 1 bad) and is advanced; windows (n, 2) are [start, end) of send time."""
    lost = False
    if code == BERNOULLI:
        lost = uniform(seed, stream, seq, 0) < params[0]
    elif code == GILBERT_ELLIOTT:
        u = uniform(seed, stream, seq, 0)
        if chain[0] == 0:
            if u < params[0]:
                chain[0] = 1
        elif u < params[1]:
            chain[0] = 0
        p_loss = params[2] if chain[0] == 0 else params[3]
        lost = uniform(seed, stream, seq, 1) < p_loss
    for k in range(windows.shape[0]):
        if windows[k, 0] <= send_t < windows[k, 1]:
            lost = True
    return lost


def loss_mask(code, params, seed, stream, windows, n, period_ns) -> np.ndarray:
    """is_lost for messages 0..n−1 sent every period: what the in-process runner drops."""
    out = np.empty(n, np.bool_)
    _loss_mask(code, params, seed, stream, windows, period_ns, np.zeros(1, np.int64), out)
    return out


@kernel(**NO_RUNTIME, nogil=True)   # a run's two directions are decided at once (teleop/runners/inprocess.py)
def _loss_mask(code, params, seed, stream, windows, period_ns, chain, out):
    for j in range(out.shape[0]):
        out[j] = is_lost(code, params, seed, stream, j, (j * period_ns) * 1e-9, windows, chain)


@dataclass(frozen=True)
class LossModel:
    """One direction's loss: a model and its dropout windows [(start_s, duration_s), ...]."""

    code: int = NONE
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    dropouts: tuple[tuple[float, float], ...] = ()
    spec: str = "none"

    def compiled(self):
        windows = np.array([(s, s + d) for s, d in self.dropouts], dtype=np.float64).reshape(-1, 2)
        return self.code, np.array(self.params, dtype=np.float64), windows

    def with_dropouts(self, dropouts) -> "LossModel":
        return LossModel(self.code, self.params, tuple(self.dropouts) + tuple(dropouts), self.spec)

    def describe(self) -> str:
        drops = "".join(f";dropout={s:g}:{d:g}" for s, d in self.dropouts)
        return self.spec + drops


def _probability(spec: str, key: str, value: str) -> float:
    try:
        p = float(value)
    except ValueError:
        raise ProfileError(f"loss '{spec}': {key} needs a number, got '{value}'") from None
    if not 0.0 <= p <= 1.0:
        raise ProfileError(f"loss '{spec}': {key} = {p:g} is not a probability in [0, 1]")
    return p


def parse_loss(spec: str) -> LossModel:
    """An inline loss model: none | bernoulli:p=P | ge:p=P,r=R[,good=G,bad=B]."""
    kind, _, body = spec.strip().partition(":")
    opts = {}
    for item in filter(None, (s.strip() for s in body.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ProfileError(f"loss '{spec}': expected key=value, got '{item}'")
        opts[key.strip()] = value.strip()
    allowed = {"none": set(), "bernoulli": {"p"}, "ge": {"p", "r", "good", "bad"}}
    if kind not in allowed:
        raise ProfileError(f"loss '{spec}': unknown model '{kind}' (none, bernoulli, ge)")
    unknown = set(opts) - allowed[kind]
    if unknown:
        raise ProfileError(f"loss '{spec}': unknown option '{sorted(unknown)[0]}' for {kind} "
                           f"(allowed: {', '.join(sorted(allowed[kind])) or 'none'})")
    o = {k: _probability(spec, k, v) for k, v in opts.items()}
    if kind == "none":
        return LossModel()
    if kind == "bernoulli":
        if "p" not in o:
            raise ProfileError(f"loss '{spec}': bernoulli needs p, e.g. bernoulli:p=0.05")
        return LossModel(BERNOULLI, (o["p"], 0.0, 0.0, 0.0), spec=f"bernoulli:p={o['p']:g}")
    missing = {"p", "r"} - o.keys()
    if missing:
        raise ProfileError(f"loss '{spec}': ge needs {' and '.join(sorted(missing))}, e.g. ge:p=0.01,r=0.3")
    good, bad = o.get("good", 0.0), o.get("bad", 1.0)
    return LossModel(GILBERT_ELLIOTT, (o["p"], o["r"], good, bad),
                     spec=f"ge:p={o['p']:g},r={o['r']:g},good={good:g},bad={bad:g}")


def parse_dropout(spec: str, where: str = "dropout") -> tuple[float, float]:
    """START:DURATION in seconds of send time."""
    start, sep, duration = spec.partition(":")
    try:
        s, d = float(start), float(duration)
    except ValueError:
        raise ProfileError(f"{where} '{spec}': expected START_S:DURATION_S, e.g. 5:0.6") from None
    if not sep or not (s >= 0 and d > 0) or not np.isfinite(s + d):
        raise ProfileError(f"{where} '{spec}': needs a start ≥ 0 and a duration > 0 (seconds)")
    return s, d


def parse_link(spec: str, direction: str, duration_s: float):
    """A link string: `[DELAY][;loss=MODEL][;dropout=START:DURATION]...[;IMPAIRMENT]...`, each part
    optional (impairments: netem/impair.py, e.g. jitter=normal:sigma=0.01;duplicate=0.01).

    Returns (DelayProfile or None, LossModel or None, Impairments or None): None where the spec
    leaves a part as it is. A loss or dropout part replaces the direction's whole loss model
    (dropouts included); an impairment part replaces its whole set of impairments.
    """

    delay, loss, drops, impairs = None, None, [], None
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        key, sep, value = part.partition("=")
        key = key.strip()
        if sep and key == "loss":
            loss = parse_loss(value)
        elif sep and key == "dropout":
            drops.append(parse_dropout(value.strip()))
        elif sep and key in SUFFIXES:
            impairs = {} if impairs is None else impairs
            parse_suffix(spec, key, value, impairs)
        elif delay is None and ":" in part and "=" not in part.partition(":")[0]:
            delay = parse(part, direction, duration_s)
        else:
            raise ProfileError(f"profile '{spec}': cannot read '{part}' (expected a delay profile, "
                               f"loss=MODEL, dropout=START:DURATION or an impairment: {', '.join(SUFFIXES)})")
    if delay is None and loss is None and not drops and impairs is None:
        raise ProfileError(f"profile '{spec}': empty")
    if drops:
        loss = (loss or LossModel()).with_dropouts(drops)
    return delay, loss, None if impairs is None else Impairments(**impairs)
