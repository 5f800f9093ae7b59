"""Wire format of the state exchange and of the control plane (the one module that speaks msgpack).

State message, one per exchange tick and direction, encoded as a msgpack array of 11 items in a
fixed order (positional: about 100 bytes, no key strings to parse, and "missing or extra field"
becomes a length check):

    idx  field       wire type        unit / meaning
    0    version     int              PROTOCOL_VERSION; checked first, so a future layout is
                                      reported as "version", not as a schema error
    1    run_id      str              run the message belongs to
    2    sender      str              "leader" | "follower" (the site that sampled the state)
    3    seq         int >= 0         sender's exchange tick index
    4    t_ns        int >= 0         simulation time of the sample [ns]
    5    wall_ns     int >= 0         sender wall clock at send, time.time_ns() [ns]
    6    pos         [float, float]   leader: q_m [rad]; follower: z_s [m/s, rad/s]
    7    vel         [float, float]   leader: qdot_m [rad/s]; follower: zdot_s [m/s^2, rad/s^2]
    8    release_ns  int >= 0 | nil   delivery time scheduled by the proxy [sim ns]; nil from a site
    9    epoch       int >= 0         proxy delay-profile epoch; 0 from a site
    10   dropped     bool             drop notice from the proxy: seq was lost, pos/vel are zeros

Strictness on the wire: integers must be msgpack ints (a bool is not an int), floats must be
msgpack floats (an int in a float field is rejected: our encoder never writes one, so it means
a foreign or buggy sender; a float32 cannot be told apart after unpacking and widens exactly, so
it passes), all floats finite, all integers in [0, 2**63). Floats are written as
float64 and round-trip bit-exactly (-0.0 and subnormals included). In Python, `StateMessage`
accepts any real number for pos/vel and stores it as float.

Control-plane objects are a msgpack array [version, map]: the map has str keys at every level
and holds only nil, bool, int, finite float, str, bin, arrays and maps.

Every rejection raises `WireError` whose `reason` is one of `REASONS`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import msgpack

PROTOCOL_VERSION = 1
MAX_PAYLOAD_BYTES = 512  # a state message with a 64-char run id is < 200 bytes
MAX_OBJ_BYTES = 8192  # control-plane objects: status reports, profile changes
MAX_OBJ_DEPTH = 8  # nesting of arrays and maps in a control-plane object
SENDERS = ("leader", "follower")

REASONS = (
    "oversize",  # payload longer than the limit (checked before unpacking)
    "malformed",  # not msgpack, truncated, or trailing bytes
    "version",  # protocol version missing or different
    "schema",  # not an array/map of the expected layout, or wrong map keys
    "type",  # a field of the wrong type
    "shape",  # pos or vel not of length 2
    "range",  # integer out of [0, 2**63)
    "nonfinite",  # NaN or infinite float
    "dropped",  # drop notice carrying a state or no release time
    "run_id",  # message of another run
    "sender",  # unknown or unexpected sender
)

_N_FIELDS = 11
_INT_LIMIT = 2**63  # integers are int64 on the wire, non-negative
_UNPACK_ERRORS = (ValueError, TypeError)  # msgpack's Format/Extra/Stack errors are ValueErrors
# One packer, reused: the same bytes as packb without building a Packer per call (its pack runs
# under the GIL, so threads cannot interleave in its buffer).
_packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack
_isfinite = math.isfinite


class WireError(ValueError):
    """A message rejected by the wire format; `reason` is one of `REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _as_int(value: Any, name: str) -> int:
    """A non-negative int64 from an int-like value (bool rejected)."""
    if type(value) is not int:  # fast path for the common case first
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise WireError("type", f"{name} must be an int, got {type(value).__name__}")
        value = int(value)
    if not 0 <= value < _INT_LIMIT:
        raise WireError("range", f"{name}={value} outside [0, 2**63)")
    return value


def _as_pair(value: Any, name: str) -> tuple[float, float]:
    """Two finite floats from a length-2 sequence of reals (bools rejected)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise WireError("type", f"{name} must be a sequence of 2 floats")
    if len(value) != 2:
        raise WireError("shape", f"{name} has length {len(value)}, expected 2")
    a, b = value
    for x in (a, b):
        if type(x) is not float and (isinstance(x, bool) or not isinstance(x, numbers.Real)):
            raise WireError("type", f"{name} items must be floats, got {type(x).__name__}")
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise WireError("nonfinite", f"{name}=({a}, {b})")
    return a, b


@dataclass(frozen=True)
class StateMessage:
    """One timestamped state sample of a site, as sent and as delivered (table in module doc).

    Construction validates every field (raising `WireError`), so an existing message always
    encodes and decodes back to an equal one.
    """

    run_id: str
    sender: str
    seq: int
    t_ns: int
    wall_ns: int
    pos: tuple[float, float]
    vel: tuple[float, float]
    release_ns: int | None = None
    epoch: int = 0
    dropped: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.run_id, str):
            raise WireError("type", "run_id must be a str")
        if not isinstance(self.sender, str):
            raise WireError("type", "sender must be a str")
        if self.sender not in SENDERS:
            raise WireError("sender", f"unknown sender {self.sender!r}")
        if not isinstance(self.dropped, bool):
            raise WireError("type", "dropped must be a bool")
        put = object.__setattr__  # frozen: normalize in place once
        put(self, "seq", _as_int(self.seq, "seq"))
        put(self, "t_ns", _as_int(self.t_ns, "t_ns"))
        put(self, "wall_ns", _as_int(self.wall_ns, "wall_ns"))
        put(self, "epoch", _as_int(self.epoch, "epoch"))
        if self.release_ns is not None:
            put(self, "release_ns", _as_int(self.release_ns, "release_ns"))
        put(self, "pos", _as_pair(self.pos, "pos"))
        put(self, "vel", _as_pair(self.vel, "vel"))
        if self.dropped and (self.release_ns is None or any(self.pos) or any(self.vel)):
            raise WireError("dropped", "a drop notice has zero pos/vel and a release time")


def encode(msg: StateMessage) -> bytes:
    """The msgpack bytes of `msg` (at most MAX_PAYLOAD_BYTES, else WireError "oversize")."""
    data = _packb(
        [
            PROTOCOL_VERSION,
            msg.run_id,
            msg.sender,
            msg.seq,
            msg.t_ns,
            msg.wall_ns,
            msg.pos,
            msg.vel,
            msg.release_ns,
            msg.epoch,
            msg.dropped,
        ],
    )
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversize", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    return data


def _unpack(data: bytes, limit: int) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(data).__name__}")
    if len(data) > limit:
        raise WireError("oversize", f"{len(data)} bytes > {limit}")
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except _UNPACK_ERRORS as exc:
        raise WireError("malformed", type(exc).__name__) from None


def _check_version(items: Any) -> None:
    if not isinstance(items, list) or not items:
        raise WireError("schema", "not a non-empty msgpack array")
    version = items[0]
    if type(version) is not int or version != PROTOCOL_VERSION:
        raise WireError("version", f"got {version!r}, expected {PROTOCOL_VERSION}")


def _wire_pair(value: Any, name: str) -> list[float]:
    if not isinstance(value, list):
        raise WireError("type", f"{name} must be an array")
    if len(value) != 2:
        raise WireError("shape", f"{name} has length {len(value)}, expected 2")
    if type(value[0]) is not float or type(value[1]) is not float:
        raise WireError("type", f"{name} items must be floats")
    return value


def encode_state(run_id: str, sender: str, seq: int, t_ns: int, wall_ns: int, pos0: float, pos1: float,
                 vel0: float, vel1: float, release_ns: int | None = None, epoch: int = 0,
                 dropped: bool = False) -> bytes:
    """encode(StateMessage(...)) of these fields without building the message: the per-tick path
    of the sites and the proxy. Python ints and finite floats of our own take the fast path;
    anything else goes through StateMessage, which normalizes or raises exactly as it does."""
    if (type(seq) is int and type(t_ns) is int and type(wall_ns) is int and type(epoch) is int
            and 0 <= seq < _INT_LIMIT and 0 <= t_ns < _INT_LIMIT and 0 <= wall_ns < _INT_LIMIT
            and 0 <= epoch < _INT_LIMIT and (release_ns is None or (type(release_ns) is int and 0 <= release_ns < _INT_LIMIT))
            and type(pos0) is float and type(pos1) is float and type(vel0) is float and type(vel1) is float
            and _isfinite(pos0) and _isfinite(pos1) and _isfinite(vel0) and _isfinite(vel1)
            and sender in SENDERS and type(run_id) is str and dropped is False):
        data = _packb([PROTOCOL_VERSION, run_id, sender, seq, t_ns, wall_ns, (pos0, pos1), (vel0, vel1),
                       release_ns, epoch, False])
        if len(data) > MAX_PAYLOAD_BYTES:
            raise WireError("oversize", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
        return data
    return encode(StateMessage(run_id, sender, seq, t_ns, wall_ns, (pos0, pos1), (vel0, vel1), release_ns, epoch,
                               dropped))


def decode(data: bytes, *, run_id: str, sender: str) -> StateMessage:
    """The state message in `data`, which must belong to `run_id` and come from `sender`.

    Raises WireError on any defect; checks run from the cheapest and most structural (size,
    msgpack, version, layout, types) to the contextual (run id, sender). A valid message of the
    expected run and sender passes one combined test; anything else is examined field by field
    for the reason.
    """
    items = _unpack(data, MAX_PAYLOAD_BYTES)
    if type(items) is list and len(items) == _N_FIELDS:
        version, msg_run, msg_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped = items
        if (type(version) is int and version == PROTOCOL_VERSION and type(msg_run) is str and msg_run == run_id
                and type(msg_sender) is str and msg_sender == sender and sender in SENDERS
                and type(seq) is int and type(t_ns) is int and type(wall_ns) is int and type(epoch) is int
                and 0 <= seq < _INT_LIMIT and 0 <= t_ns < _INT_LIMIT and 0 <= wall_ns < _INT_LIMIT
                and 0 <= epoch < _INT_LIMIT
                and (release_ns is None or (type(release_ns) is int and 0 <= release_ns < _INT_LIMIT))
                and type(pos) is list and len(pos) == 2 and type(vel) is list and len(vel) == 2
                and type(pos[0]) is float and type(pos[1]) is float and type(vel[0]) is float and type(vel[1]) is float
                and _isfinite(pos[0]) and _isfinite(pos[1]) and _isfinite(vel[0]) and _isfinite(vel[1])
                and (dropped is False or (dropped is True and release_ns is not None and not (any(pos) or any(vel))))):
            return _message(msg_run, msg_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped)
    return _decode_slowly(items, run_id, sender)


def _message(run_id, sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped) -> StateMessage:
    """A StateMessage of fields decode has checked (without StateMessage's checks a second time)."""
    msg = object.__new__(StateMessage)
    msg.__dict__.update(run_id=run_id, sender=sender, seq=seq, t_ns=t_ns, wall_ns=wall_ns, pos=(pos[0], pos[1]),
                        vel=(vel[0], vel[1]), release_ns=release_ns, epoch=epoch, dropped=dropped)
    return msg


def _decode_slowly(items, run_id: str, sender: str) -> StateMessage:
    """decode's checks one by one, in order: the first defect found is the reason raised."""
    _check_version(items)
    if len(items) != _N_FIELDS:
        raise WireError("schema", f"{len(items)} fields, expected {_N_FIELDS}")
    _, msg_run, msg_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped = items
    if type(msg_run) is not str or type(msg_sender) is not str:
        raise WireError("type", "run_id and sender must be str")
    ints = (("seq", seq), ("t_ns", t_ns), ("wall_ns", wall_ns), ("epoch", epoch))
    for name, value in ints:
        if type(value) is not int:
            raise WireError("type", f"{name} must be an int")
    if release_ns is not None and type(release_ns) is not int:
        raise WireError("type", "release_ns must be an int or nil")
    if type(dropped) is not bool:
        raise WireError("type", "dropped must be a bool")
    # The checks StateMessage makes, in its order.
    if msg_sender not in SENDERS:
        raise WireError("sender", f"unknown sender {msg_sender!r}")
    for name, value in ints if release_ns is None else (*ints, ("release_ns", release_ns)):
        if not 0 <= value < _INT_LIMIT:
            raise WireError("range", f"{name}={value} outside [0, 2**63)")
    pos, vel = _wire_pair(pos, "pos"), _wire_pair(vel, "vel")
    if not (_isfinite(pos[0]) and _isfinite(pos[1])):
        raise WireError("nonfinite", f"pos=({pos[0]}, {pos[1]})")
    if not (_isfinite(vel[0]) and _isfinite(vel[1])):
        raise WireError("nonfinite", f"vel=({vel[0]}, {vel[1]})")
    if dropped and (release_ns is None or any(pos) or any(vel)):
        raise WireError("dropped", "a drop notice has zero pos/vel and a release time")
    if msg_run != run_id:
        raise WireError("run_id", f"message of run {msg_run!r}")
    if msg_sender != sender:
        raise WireError("sender", f"from {msg_sender!r}, expected {sender!r}")
    return _message(msg_run, msg_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped)


class RejectCounter:
    """Decodes the state messages of one (run, sender) stream, counting rejections by reason.

    The control loop calls `try_decode` and never sees an exception. Not thread-safe: use one
    per consuming thread.
    """

    def __init__(self, *, run_id: str, sender: str) -> None:
        self.run_id = run_id
        self.sender = sender
        self.accepted = 0
        self._rejected = dict.fromkeys(REASONS, 0)

    def try_decode(self, data: bytes) -> StateMessage | None:
        """The decoded message, or None (counted under its reason) if `data` is rejected."""
        try:
            msg = decode(data, run_id=self.run_id, sender=self.sender)
        except WireError as exc:
            self._rejected[exc.reason] += 1
            return None
        self.accepted += 1
        return msg

    @property
    def rejected(self) -> int:
        """Total number of rejected payloads."""
        return sum(self._rejected.values())

    def counts(self) -> dict[str, int]:
        """Rejections per reason, every reason present (stable keys for status reports)."""
        return dict(self._rejected)


def _check_obj(value: Any, depth: int) -> None:
    """Raise WireError unless `value` is a control-plane value (see module doc)."""
    if value is None or isinstance(value, (bool, str, bytes)):
        return
    if isinstance(value, int):
        if not -_INT_LIMIT <= value < _INT_LIMIT:
            raise WireError("range", f"int {value} outside int64")
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise WireError("nonfinite", repr(value))
        return
    if depth >= MAX_OBJ_DEPTH:
        raise WireError("schema", f"nested deeper than {MAX_OBJ_DEPTH}")
    if type(value) in (list, tuple):  # exact: msgpack.ExtType is a namedtuple
        for item in value:
            _check_obj(item, depth + 1)
    elif type(value) is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise WireError("schema", f"map key {key!r} is not a str")
            _check_obj(item, depth + 1)
    else:
        raise WireError("type", f"{type(value).__name__} is not a control-plane type")


def encode_obj(obj: dict[str, Any]) -> bytes:
    """The msgpack bytes of a control-plane map (WireError if invalid or > MAX_OBJ_BYTES)."""
    if not isinstance(obj, dict):
        raise WireError("schema", "a control-plane object is a dict")
    _check_obj(obj, 1)
    data = msgpack.packb([PROTOCOL_VERSION, obj], use_bin_type=True)
    if len(data) > MAX_OBJ_BYTES:
        raise WireError("oversize", f"{len(data)} bytes > {MAX_OBJ_BYTES}")
    return data


def decode_obj(data: bytes) -> dict[str, Any]:
    """The control-plane map in `data` (arrays come back as lists); WireError on any defect."""
    items = _unpack(data, MAX_OBJ_BYTES)
    _check_version(items)
    if len(items) != 2 or not isinstance(items[1], dict):
        raise WireError("schema", "expected [version, map]")
    _check_obj(items[1], 1)
    return items[1]
