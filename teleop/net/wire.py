"""Wire format of the state exchange and of the control plane: the one module that speaks msgpack.

One cohesive thing, over ~400 lines for that reason: the state message, its batches, its checks
and the control-plane objects are one format, and no other module imports msgpack.

State message, one per exchange tick and direction, encoded as a msgpack array in a fixed order
(positional: about 100 bytes, no key strings to parse, and "missing or extra field" becomes a
length check). Item 0 is the protocol version, checked first, so a future layout is reported as
"version", not as a schema error; the fields follow in the order of `STATE_FIELDS`, the one
description of the message: the dataclass `StateMessage`, its checks and decode's field-by-field
checks are derived from it; `encode`, `encode_state` and `decode`'s fast path name the fields in
its order, and the tests hold them to it, so a new field is one entry there and one in each of
those. The table (rendered from it):

{table}

The array is followed by a 4-byte trailer, the CRC-32 (zlib, big-endian) of the bytes before it:
what a link layer's frame check does, so that bits flipped on the way (netem's corrupt=P, or a
real link) are rejected as "checksum" instead of read as another number. The checksum is no
authentication (TLS and access control are): anyone can compute one.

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

import dataclasses
import math
import numbers
import zlib
from typing import Any, NamedTuple

import msgpack
import numpy as np

PROTOCOL_VERSION = 3  # 2: the scheme fields wave, force, energy (teleop/kernels/body.py); 3: lockstep batches
MAX_PAYLOAD_BYTES = 512  # a state message with a 64-char run id is < 200 bytes
MAX_OBJ_BYTES = 8192  # control-plane objects: status reports, profile changes
MAX_OBJ_DEPTH = 8  # nesting of arrays and maps in a control-plane object
SENDERS = ("leader", "follower")

REASONS = (
    "oversize",  # payload longer than the limit (checked before unpacking)
    "checksum",  # the CRC-32 trailer does not match the bytes (bits flipped on the way)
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
    "future",  # well formed, but its time is ahead of the receiver's clock by more than the run allows
)


class Field(NamedTuple):
    """One field of the state message. kind: "str"; "sender" (a str of SENDERS); "uint" (int in
    [0, 2**63)); "uint?" (the same, or nil); "pair" (two finite floats); "float" (a finite
    float); "flag" (a bool)."""

    name: str
    kind: str
    default: Any
    doc: str


_REQUIRED = dataclasses.MISSING
# The state message, items 1.. of the array (item 0 is PROTOCOL_VERSION).
STATE_FIELDS = (
    Field("run_id", "str", _REQUIRED, "run the message belongs to"),
    Field("sender", "sender", _REQUIRED, '"leader" | "follower" (the site that sampled the state)'),
    Field("seq", "uint", _REQUIRED, "sender's exchange tick index"),
    Field("t_ns", "uint", _REQUIRED, "simulation time of the sample [ns]"),
    Field("wall_ns", "uint", _REQUIRED, "sender's run clock at send (teleop/net/clock.py: wall-clock units, never steps) [ns]"),
    Field("pos", "pair", _REQUIRED, "leader: q_m [rad]; follower: z_s [m/s, rad/s]"),
    Field("vel", "pair", _REQUIRED, "leader: qdot_m [rad/s]; follower: zdot_s [m/s^2, rad/s^2]"),
    Field("release_ns", "uint?", None, "delivery time scheduled by the proxy [sim ns]; nil from a site"),
    Field("epoch", "uint", 0, "proxy delay-profile epoch; 0 from a site"),
    Field("dropped", "flag", False, "drop notice from the proxy: seq was lost, pos/vel are zeros"),
    Field("wave", "pair", (0.0, 0.0), "the scheme's wave variable (wave variables); zeros otherwise"),
    Field("force", "pair", (0.0, 0.0), "follower: the force at its channel port [N, N m]; leader: zeros"),
    Field("energy", "float", 0.0, "sender's cumulative energy into the channel at its port [J]"),
)
# The one rule across fields: what a drop notice (dropped=True) must carry.
_DROP_NOTICE = "a drop notice has zero pos/vel and a release time"


def _drop_notice_holds(release_ns: int | None, pos, vel) -> bool:
    """True iff a message with dropped=True is a well-formed drop notice: the proxy's notice that
    its seq was lost carries the release time and no state."""
    return release_ns is not None and not (any(pos) or any(vel))

_N_FIELDS = 1 + len(STATE_FIELDS)
_INT_LIMIT = 2**63  # integers are int64 on the wire, non-negative
_UNPACK_ERRORS = (ValueError, TypeError)  # msgpack's Format/Extra/Stack errors are ValueErrors
# One packer, reused: the same bytes as packb without building a Packer per call (its pack runs
# under the GIL, so threads cannot interleave in its buffer).
_packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack
_isfinite = math.isfinite
_crc32 = zlib.crc32
CHECKSUM_BYTES = 4


def seal(body: bytes) -> bytes:
    """body followed by its CRC-32 trailer: a state message as it goes on the wire."""
    return body + _crc32(body).to_bytes(CHECKSUM_BYTES, "big")


def _unseal(data: bytes) -> bytes:
    """The body of a sealed payload (size and CRC-32 checked), for unpacking."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversize", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    body = bytes(data[:-CHECKSUM_BYTES])
    if len(data) < CHECKSUM_BYTES or _crc32(body) != int.from_bytes(data[-CHECKSUM_BYTES:], "big"):
        raise WireError("checksum", f"CRC-32 of {len(data)} bytes does not match")
    return body
_WIRE_TYPE = {"str": "str", "sender": "str", "uint": "int", "uint?": "int or nil", "pair": "array", "float": "float",
              "flag": "bool"}
_PY_TYPE = {"str": str, "sender": str, "uint": int, "uint?": int | None, "pair": tuple[float, float], "float": float,
            "flag": bool}


class WireError(ValueError):
    """A message rejected by the wire format; `reason` is one of `REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _table() -> str:
    rows = [f"    {'idx':<5}{'field':<12}{'kind':<8}meaning", f"    {0:<5}{'version':<12}{'int':<8}PROTOCOL_VERSION"]
    rows += [f"    {i:<5}{f.name:<12}{f.kind:<8}{f.doc}" for i, f in enumerate(STATE_FIELDS, 1)]
    return "\n".join(rows)


__doc__ = __doc__.format(table=_table())


# --- checks of one field, from its kind ---------------------------------------------------------
# Python values (the constructor): normalize int-likes and reals, or raise.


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


def _normalized(f: Field, value: Any) -> Any:
    if f.kind in ("str", "sender"):
        if not isinstance(value, str):
            raise WireError("type", f"{f.name} must be a str")
        if f.kind == "sender" and value not in SENDERS:
            raise WireError("sender", f"unknown sender {value!r}")
        return value
    if f.kind == "flag":
        if not isinstance(value, bool):
            raise WireError("type", f"{f.name} must be a bool")
        return value
    if f.kind == "uint?" and value is None:
        return None
    if f.kind in ("uint", "uint?"):
        return _as_int(value, f.name)
    if f.kind == "float":
        if type(value) is not float and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
            raise WireError("type", f"{f.name} must be a float, got {type(value).__name__}")
        if not math.isfinite(value):
            raise WireError("nonfinite", f"{f.name}={value}")
        return float(value)
    return _as_pair(value, f.name)


# Wire values (decode's slow path): msgpack types exactly, then the values.


def _wire_type_ok(f: Field, value: Any) -> bool:
    if f.kind in ("str", "sender"):
        return type(value) is str
    if f.kind == "flag":
        return type(value) is bool
    if f.kind == "uint?" and value is None:
        return True
    if f.kind in ("uint", "uint?"):
        return type(value) is int
    if f.kind == "float":
        return type(value) is float
    if type(value) is not list:
        return False
    if len(value) != 2:
        raise WireError("shape", f"{f.name} has length {len(value)}, expected 2")
    if type(value[0]) is not float or type(value[1]) is not float:
        raise WireError("type", f"{f.name} items must be floats")
    return True


def _check_wire_value(f: Field, value: Any) -> None:
    if f.kind == "sender" and value not in SENDERS:
        raise WireError("sender", f"unknown sender {value!r}")
    if f.kind in ("uint", "uint?") and value is not None and not 0 <= value < _INT_LIMIT:
        raise WireError("range", f"{f.name}={value} outside [0, 2**63)")
    if f.kind == "float" and not _isfinite(value):
        raise WireError("nonfinite", f"{f.name}={value}")
    if f.kind == "pair" and not (_isfinite(value[0]) and _isfinite(value[1])):
        raise WireError("nonfinite", f"{f.name}=({value[0]}, {value[1]})")


def _post_init(self) -> None:
    put = object.__setattr__  # frozen: normalize in place once
    for f in STATE_FIELDS:
        put(self, f.name, _normalized(f, getattr(self, f.name)))
    if self.dropped and not _drop_notice_holds(self.release_ns, self.pos, self.vel):
        raise WireError("dropped", _DROP_NOTICE)


StateMessage = dataclasses.make_dataclass(
    "StateMessage", [(f.name, _PY_TYPE[f.kind]) if f.default is _REQUIRED else (f.name, _PY_TYPE[f.kind], f.default)
                     for f in STATE_FIELDS],
    frozen=True, namespace={"__post_init__": _post_init, "__module__": __name__})
StateMessage.__doc__ = """One timestamped state sample of a site, as sent and as delivered (STATE_FIELDS).

Construction validates every field (raising `WireError`), so an existing message always
encodes and decodes back to an equal one."""


# --- the per-message paths ----------------------------------------------------------------------
# encode, encode_state, decode and _message name the fields one by one, in the order of
# STATE_FIELDS: a combined test of the common case (a valid message of exact types) costs one
# expression, where a loop over the table would cost a call per field. tests/teleop/net/test_wire.py
# holds them to STATE_FIELDS (names, order, defaults) and to the table-driven checks (the same
# verdict for any input); whatever fails the combined test takes the table-driven path, which
# normalizes or names the reason.


def encode(msg: StateMessage) -> bytes:
    """The msgpack bytes of `msg` (at most MAX_PAYLOAD_BYTES, else WireError "oversize")."""
    data = seal(_packb([PROTOCOL_VERSION, msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, msg.pos, msg.vel,
                        msg.release_ns, msg.epoch, msg.dropped, msg.wave, msg.force, msg.energy]))
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError("oversize", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
    return data


def encode_state(run_id: str, sender: str, seq: int, t_ns: int, wall_ns: int,
                 pos0: float, pos1: float, vel0: float, vel1: float,
                 release_ns: int | None = None, epoch: int = 0, dropped: bool = False,
                 wave0: float = 0.0, wave1: float = 0.0, force0: float = 0.0, force1: float = 0.0,
                 energy: float = 0.0) -> bytes:
    """encode(StateMessage(...)) of these fields without building the message: the per-tick path
    of the sites and the proxy, a pair passed as two floats (pos0, pos1, ...). Python ints and
    finite floats of our own take the fast path; anything else goes through StateMessage, which
    normalizes or raises exactly as it does."""
    pos = (pos0, pos1)
    vel = (vel0, vel1)
    wave = (wave0, wave1)
    force = (force0, force1)
    if (type(run_id) is str
            and type(sender) is str and sender in SENDERS
            and type(seq) is int and 0 <= seq < _INT_LIMIT
            and type(t_ns) is int and 0 <= t_ns < _INT_LIMIT
            and type(wall_ns) is int and 0 <= wall_ns < _INT_LIMIT
            and (release_ns is None or (type(release_ns) is int and 0 <= release_ns < _INT_LIMIT))
            and type(epoch) is int and 0 <= epoch < _INT_LIMIT
            and (dropped is False or dropped is True)
            # Each float a float, and all finite, tested at once on their sum (NaN and ±inf
            # propagate through it; a finite sum that overflows only sends a valid message the slow way).
            and type(pos0) is float and type(pos1) is float and type(vel0) is float and type(vel1) is float
            and type(wave0) is float and type(wave1) is float and type(force0) is float and type(force1) is float
            and type(energy) is float
            and _isfinite(pos0 + pos1 + vel0 + vel1 + wave0 + wave1 + force0 + force1 + energy)
            and (dropped is False or _drop_notice_holds(release_ns, pos, vel))):   # last: on floats only
        data = seal(_packb([PROTOCOL_VERSION, run_id, sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch,
                            dropped, wave, force, energy]))
        if len(data) > MAX_PAYLOAD_BYTES:
            raise WireError("oversize", f"{len(data)} bytes > {MAX_PAYLOAD_BYTES}")
        return data
    return encode(StateMessage(run_id, sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped, wave, force,
                               energy))


def decode(data: bytes, *, run_id: str, sender: str) -> StateMessage:
    """The state message in `data`, which must belong to `run_id` and come from `sender`.

    Raises WireError on any defect; checks run from the cheapest and most structural (size,
    msgpack, version, layout, types) to the contextual (run id, sender). A valid message of the
    expected run and sender passes one combined test; anything else is examined field by field
    for the reason."""
    items = _unpack(_unseal(data), MAX_PAYLOAD_BYTES)
    if type(items) is list and len(items) == _N_FIELDS:
        (version, its_run_id, its_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped, wave, force,
         energy) = items
        if (type(version) is int and version == PROTOCOL_VERSION
                and type(its_run_id) is str
                and type(its_sender) is str and its_sender in SENDERS
                and type(seq) is int and 0 <= seq < _INT_LIMIT
                and type(t_ns) is int and 0 <= t_ns < _INT_LIMIT
                and type(wall_ns) is int and 0 <= wall_ns < _INT_LIMIT
                and type(pos) is list and len(pos) == 2 and type(pos[0]) is float and type(pos[1]) is float
                and _isfinite(pos[0]) and _isfinite(pos[1])
                and type(vel) is list and len(vel) == 2 and type(vel[0]) is float and type(vel[1]) is float
                and _isfinite(vel[0]) and _isfinite(vel[1])
                and (release_ns is None or (type(release_ns) is int and 0 <= release_ns < _INT_LIMIT))
                and type(epoch) is int and 0 <= epoch < _INT_LIMIT
                and (dropped is False or dropped is True)
                and type(wave) is list and len(wave) == 2 and type(wave[0]) is float and type(wave[1]) is float
                and _isfinite(wave[0]) and _isfinite(wave[1])
                and type(force) is list and len(force) == 2 and type(force[0]) is float and type(force[1]) is float
                and _isfinite(force[0]) and _isfinite(force[1])
                and type(energy) is float and _isfinite(energy)
                and its_run_id == run_id and its_sender == sender
                and (dropped is False or _drop_notice_holds(release_ns, pos, vel))):
            return _message(its_run_id, its_sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped, wave,
                            force, energy)
    return _decode_slowly(items, run_id, sender)


def _message(run_id, sender, seq, t_ns, wall_ns, pos, vel, release_ns, epoch, dropped, wave, force,
             energy) -> StateMessage:
    """The StateMessage of checked wire values (pairs as lists), built without checking them again."""
    msg = object.__new__(StateMessage)
    msg.__dict__.update(run_id=run_id, sender=sender, seq=seq, t_ns=t_ns, wall_ns=wall_ns, pos=(pos[0], pos[1]),
                        vel=(vel[0], vel[1]), release_ns=release_ns, epoch=epoch, dropped=dropped,
                        wave=(wave[0], wave[1]), force=(force[0], force[1]), energy=energy)
    return msg


_INT_LIMITS = np.array([128, 256, 65536, 2**32], dtype=np.int64)   # msgpack: the first value of each longer form
_INT_SIZES = np.array([1, 2, 3, 5, 9], dtype=np.int64)


def _int_bytes(v):
    """msgpack's size of non-negative integers v (array): 1, 2, 3, 5 or 9 bytes."""
    return _INT_SIZES[np.searchsorted(_INT_LIMITS, v, "right")]


def state_sizes(run_id: str, sender: str, seq, t_ns) -> "np.ndarray":
    """Wire sizes [bytes] of the state messages (seq, t_ns arrays) a site sends: what the proxy's
    rate= model serialises. The sender's wall clock (time.time_ns(), past 2**32) always takes 9;
    every float takes 9 whatever its value."""
    seq, t_ns = np.asarray(seq, dtype=np.int64), np.asarray(t_ns, dtype=np.int64)
    base = len(encode_state(run_id, sender, 0, 0, 2**62, 0.0, 0.0, 0.0, 0.0))
    return base + (_int_bytes(seq) - 1) + (_int_bytes(t_ns) - 1)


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


def _decode_slowly(items, run_id: str, sender: str):
    """decode's checks one by one, in order: the first defect found is the reason raised."""
    _check_version(items)
    if len(items) != _N_FIELDS:
        raise WireError("schema", f"{len(items)} fields, expected {_N_FIELDS}")
    values = items[1:]
    for f, value in zip(STATE_FIELDS, values):   # wire types (a pair's shape and items too)
        if not _wire_type_ok(f, value):
            raise WireError("type", f"{f.name} must be {_WIRE_TYPE[f.kind]}")
    for f, value in zip(STATE_FIELDS, values):   # the values, as StateMessage checks them
        _check_wire_value(f, value)
    msg = dict(zip((f.name for f in STATE_FIELDS), values))
    if msg["dropped"] and not _drop_notice_holds(msg["release_ns"], msg["pos"], msg["vel"]):
        raise WireError("dropped", _DROP_NOTICE)
    if msg["run_id"] != run_id:
        raise WireError("run_id", f"message of run {msg['run_id']!r}")
    if msg["sender"] != sender:
        raise WireError("sender", f"from {msg['sender']!r}, expected {sender!r}")
    return _message(*values)


# Batches (lockstep only): several sealed state messages of one stream as one Zenoh sample, so
# that a put, a transmission and a receiving callback serve many messages. A site in virtual time
# runs ahead of its peer by up to the delay, and holds what it sends until it must wait for the
# peer (teleop/site/receiver.py); the proxy forwards what one batch brought batched too (at most
# MAX_BATCH to a sample: drop notices and copies can make more than came in). Each message
# keeps its own checksum and is decoded and judged on its own, so a batch changes nothing of what
# is delivered. Layout: BATCH_MARK, then a msgpack array of the sealed messages (bin). The mark is
# the byte msgpack never uses, so a batch is never read as a message: in real time, where every
# message travels alone (each is due at its own time), a batch is rejected whole (its size or its
# checksum). A sender of an older version sends no batches and is rejected as "version".
BATCH_MARK = 0xC1
_BATCH_PREFIX = bytes((BATCH_MARK,))
MAX_BATCH = 256   # messages per batch: 34 KB (a 4-character run id) to 51 KB (64), within one Zenoh batch (64 KiB)
MAX_BATCH_BYTES = 1 + 5 + MAX_BATCH * (MAX_PAYLOAD_BYTES + 3)   # mark, array header, bin headers


def pack_batch(payloads: list[bytes]) -> bytes:
    """One batch of 1..MAX_BATCH sealed state messages, in order (ValueError otherwise)."""
    if not 0 < len(payloads) <= MAX_BATCH:
        raise ValueError(f"a batch holds 1..{MAX_BATCH} messages, got {len(payloads)}")
    return _BATCH_PREFIX + _packb(payloads)


def unpack_batch(data: bytes) -> list[bytes]:
    """The messages of a batch, in order; a payload that is not a batch is one message, alone.
    WireError if it is a batch but not a well-formed one of at most MAX_BATCH bin items."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(data).__name__}")
    if not data or data[0] != BATCH_MARK:
        return [data]
    if len(data) > MAX_BATCH_BYTES:
        raise WireError("oversize", f"a batch of {len(data)} bytes > {MAX_BATCH_BYTES}")
    try:
        items = msgpack.unpackb(memoryview(data)[1:], raw=False, strict_map_key=True)
    except _UNPACK_ERRORS as exc:
        raise WireError("malformed", f"batch: {type(exc).__name__}") from None
    if type(items) is not list or not 0 < len(items) <= MAX_BATCH or not all(type(x) is bytes for x in items):
        raise WireError("schema", f"a batch is an array of 1..{MAX_BATCH} bin items")
    return items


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

    def messages(self, data: bytes, batched: bool) -> list[bytes]:
        """The messages one sample brought: batched (lockstep), unpack_batch(data), or [] (counted
        under its reason) if it is a malformed batch; else (real time) the payload alone."""
        if not batched:
            return [data]
        try:
            return unpack_batch(data)
        except WireError as exc:
            self._rejected[exc.reason] += 1
            return []

    def reject(self, reason: str) -> None:
        """Count a message that decoded but that the receiver refuses (reason in REASONS, e.g. future)."""
        self._rejected[reason] += 1
        self.accepted -= 1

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
