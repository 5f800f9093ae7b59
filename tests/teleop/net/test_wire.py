"""Wire format: bit-exact round trips, and one test per rejection path of decode."""

from __future__ import annotations

import math
import pathlib
import random
import re
import struct
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.net import wire
from teleop.net.wire import (
    MAX_OBJ_BYTES,
    MAX_PAYLOAD_BYTES,
    PROTOCOL_VERSION,
    REASONS,
    RejectCounter,
    StateMessage,
    WireError,
    decode,
    decode_obj,
    encode,
    encode_obj,
)

RUN = "run-7"
IMPORTS_MSGPACK = re.compile(r"^\s*(import|from)\s+msgpack\b", re.MULTILINE)


def sample(**overrides: object) -> StateMessage:
    fields: dict[str, object] = dict(
        run_id=RUN,
        sender="leader",
        seq=42,
        t_ns=42_000_000,
        wall_ns=1_765_000_000_123_456_789,
        pos=(0.25, 1.5707963267948966),
        vel=(-0.0, 3.0e-3),
    )
    fields.update(overrides)
    return StateMessage(**fields)  # type: ignore[arg-type]


def items_of(msg: StateMessage) -> list[object]:
    """The positional wire layout of `msg`, for hand-made defective payloads."""
    return msgpack.unpackb(encode(msg)[:-wire.CHECKSUM_BYTES])


def pack_obj(items: object) -> bytes:
    return msgpack.packb(items, use_bin_type=True)


def pack(items: object) -> bytes:
    """A hand-made state payload, sealed with its checksum as a sender would."""
    return wire.seal(pack_obj(items))


def reason_of(data: bytes, *, run_id: str = RUN, sender: str = "leader") -> str:
    with pytest.raises(WireError) as info:
        decode(data, run_id=run_id, sender=sender)
    assert info.value.reason in REASONS
    return info.value.reason


def bits(values: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


def random_float64(rng: random.Random) -> float:
    """Any finite float64, drawn by bit pattern so subnormals and signed zeros occur."""
    while True:
        x = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
        if math.isfinite(x):
            return x


# --- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "values",
    [
        (-0.0, 0.0, -0.0, -0.0),
        (5e-324, -5e-324, 2.2250738585072009e-308, -1e-310),  # subnormals
        (1.7976931348623157e308, -1.7976931348623157e308, 2.2250738585072014e-308, 0.1),
        (math.pi, -math.e, 1 / 3, 1e-9),
    ],
)
def test_round_trip_is_bit_exact_for_edge_floats(values: tuple[float, float, float, float]) -> None:
    msg = sample(pos=values[:2], vel=values[2:])
    back = decode(encode(msg), run_id=RUN, sender="leader")
    assert bits(back.pos + back.vel) == bits(values)
    assert back == msg


def test_round_trip_is_bit_exact_for_random_float64() -> None:
    rng = random.Random(20251213)
    for i in range(2000):
        values = tuple(random_float64(rng) for _ in range(4))
        msg = sample(seq=i, pos=values[:2], vel=values[2:])
        back = decode(encode(msg), run_id=RUN, sender="leader")
        assert bits(back.pos + back.vel) == bits(values), f"message {i}: {values}"


def test_round_trip_of_every_field_including_proxy_fields() -> None:
    msg = sample(sender="follower", seq=2**63 - 1, release_ns=2**63 - 1, epoch=3)
    assert decode(encode(msg), run_id=RUN, sender="follower") == msg
    notice = sample(pos=(0.0, 0.0), vel=(0.0, 0.0), release_ns=123, dropped=True)
    assert decode(encode(notice), run_id=RUN, sender="leader") == notice


@pytest.mark.parametrize("msg", [
    sample(),
    sample(sender="follower", seq=2**63 - 1, release_ns=2**63 - 1, epoch=3),
    sample(seq=np.int64(3), pos=(np.float64(1.0), 2.5), vel=(np.float32(0.5), 0)),   # the normalizing path
    sample(pos=(0.0, 0.0), vel=(0.0, 0.0), release_ns=123, dropped=True),
])
def test_encode_state_writes_the_bytes_of_encode(msg: StateMessage) -> None:
    (p0, p1), (v0, v1) = msg.pos, msg.vel
    fields = (msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, p0, p1, v0, v1, msg.release_ns, msg.epoch,
              msg.dropped)
    assert wire.encode_state(*fields) == encode(msg)


@pytest.mark.parametrize("overrides, reason", [
    ({"seq": -1}, "range"), ({"pos0": float("nan")}, "nonfinite"), ({"vel1": float("inf")}, "nonfinite"),
    ({"sender": "proxy"}, "sender"), ({"t_ns": 1.5}, "type"), ({"run_id": "r" * MAX_PAYLOAD_BYTES}, "oversize"),
])
def test_encode_state_refuses_what_encode_refuses(overrides: dict[str, object], reason: str) -> None:
    fields = dict(run_id=RUN, sender="leader", seq=1, t_ns=1_000_000, wall_ns=5, pos0=0.1, pos1=0.2, vel0=0.3,
                  vel1=0.4) | overrides
    with pytest.raises(WireError) as info:
        wire.encode_state(**fields)  # type: ignore[arg-type]
    assert info.value.reason == reason


def test_floats_are_sent_as_float64_never_downcast() -> None:
    data = encode(sample(pos=(0.1, 0.2), vel=(0.3, 0.4)))[:-wire.CHECKSUM_BYTES]   # the trailer is any 4 bytes
    assert data.count(b"\xcb") >= 4  # msgpack float64 marker, one per float
    assert b"\xca" not in data  # float32 marker


def test_numpy_and_int_values_are_normalized_to_python_types() -> None:
    msg = sample(seq=np.int64(3), pos=np.array([1, 2.5]), vel=(np.float32(0.5), 0))
    assert type(msg.seq) is int
    assert msg.pos == (1.0, 2.5) and all(type(x) is float for x in msg.pos + msg.vel)
    assert decode(encode(msg), run_id=RUN, sender="leader") == msg


def test_longest_message_fits_the_payload_limit() -> None:
    msg = sample(run_id="r" * 64, seq=2**63 - 1, t_ns=2**63 - 1, wall_ns=2**63 - 1,
                 release_ns=2**63 - 1, epoch=2**63 - 1)
    assert len(encode(msg)) < MAX_PAYLOAD_BYTES / 2


# --- construction validates --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "reason"),
    [
        ({"seq": -1}, "range"),
        ({"seq": True}, "type"),
        ({"seq": 1.0}, "type"),
        ({"t_ns": 2**63}, "range"),
        ({"release_ns": -5}, "range"),
        ({"epoch": "0"}, "type"),
        ({"pos": (1.0,)}, "shape"),
        ({"pos": 1.0}, "type"),
        ({"vel": "ab"}, "type"),
        ({"vel": (True, 0.0)}, "type"),
        ({"pos": (math.nan, 0.0)}, "nonfinite"),
        ({"vel": (0.0, -math.inf)}, "nonfinite"),
        ({"sender": "netem"}, "sender"),
        ({"run_id": 7}, "type"),
        ({"dropped": 1}, "type"),
        ({"dropped": True, "release_ns": None, "pos": (0.0, 0.0), "vel": (0.0, 0.0)}, "dropped"),
        ({"dropped": True, "release_ns": 9, "pos": (1.0, 0.0), "vel": (0.0, 0.0)}, "dropped"),
    ],
)
def test_constructor_rejects_invalid_fields(overrides: dict[str, object], reason: str) -> None:
    with pytest.raises(WireError) as info:
        sample(**overrides)
    assert info.value.reason == reason


def test_replace_revalidates() -> None:
    with pytest.raises(WireError):
        replace(sample(), seq=-3)


def test_encode_rejects_oversize() -> None:
    with pytest.raises(WireError) as info:
        encode(sample(run_id="r" * MAX_PAYLOAD_BYTES))
    assert info.value.reason == "oversize"


# --- every rejection path of decode ------------------------------------------------------------


def test_decode_rejects_oversize_before_unpacking() -> None:
    # Valid msgpack that unpacking would call "schema", and garbage it would call "malformed".
    assert reason_of(pack(b"\0" * MAX_PAYLOAD_BYTES)) == "oversize"
    assert reason_of(b"\xc1" * (MAX_PAYLOAD_BYTES + 1)) == "oversize"
    assert reason_of(wire.seal(b"\xc1" * (MAX_PAYLOAD_BYTES - wire.CHECKSUM_BYTES))) == "malformed"


def test_a_flipped_bit_anywhere_is_a_checksum_rejection() -> None:
    data = encode(sample())
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert reason_of(bytes(flipped)) == "checksum", bit
    assert reason_of(data[:-1]) == "checksum"
    assert reason_of(b"") == "checksum"


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",  # the one byte msgpack never uses
        b"hello, not msgpack",  # a fixstr header announcing more bytes than follow
        b"\x9b\x01",  # array of 11, truncated
        b"\xd9\x02\xff\xfe",  # str of invalid UTF-8
    ],
)
def test_decode_rejects_garbage_as_malformed(data: bytes) -> None:
    assert reason_of(wire.seal(data)) == "malformed"  # garbage with a valid checksum


def test_decode_rejects_truncated_and_trailing_bytes() -> None:
    body = encode(sample())[:-wire.CHECKSUM_BYTES]
    for cut in range(len(body)):
        assert reason_of(wire.seal(body[:cut])) == "malformed", f"cut at {cut}"
        assert reason_of(encode(sample())[:cut]) == "checksum", f"cut at {cut}"
    assert reason_of(wire.seal(body + b"\x00")) == "malformed"


def test_decode_rejects_non_bytes() -> None:
    assert reason_of("not bytes") == "type"  # type: ignore[arg-type]


@pytest.mark.parametrize("top", [7, "x", {"v": 1}, [], None])
def test_decode_rejects_non_array_as_schema(top: object) -> None:
    assert reason_of(pack(top)) == "schema"


@pytest.mark.parametrize("version", [0, 1, PROTOCOL_VERSION + 100, "2", 2.0, True, None])
def test_decode_rejects_other_versions(version: object) -> None:
    items = items_of(sample())
    items[0] = version
    assert reason_of(pack(items)) == "version"


def test_decode_rejects_missing_and_extra_fields() -> None:
    items = items_of(sample())
    assert reason_of(pack(items[:-1])) == "schema"
    assert reason_of(pack(items + [0])) == "schema"


@pytest.mark.parametrize(
    ("index", "value"),
    [
        (1, 7),  # run_id
        (2, b"leader"),  # sender as bin, not str
        (3, True),  # seq: bool is not int
        (3, 1.0),  # seq as float
        (4, "42"),  # t_ns as str
        (5, None),  # wall_ns
        (6, 1.0),  # pos not an array
        (6, {"a": 1.0, "b": 2.0}),
        (7, [1, 2]),  # ints in float fields are rejected on the wire
        (7, [True, 0.0]),
        (7, ["0.1", 0.0]),
        (8, 1.5),  # release_ns
        (8, False),
        (9, None),  # epoch
        (10, 0),  # dropped must be a bool
        (6, [msgpack.ExtType(1, b"x"), 0.0]),
    ],
)
def test_decode_rejects_wrong_types(index: int, value: object) -> None:
    items = items_of(sample())
    items[index] = value
    assert reason_of(pack(items)) == "type"


@pytest.mark.parametrize(("index", "value"), [(6, [0.1]), (6, []), (7, [0.1, 0.2, 0.3])])
def test_decode_rejects_wrong_array_lengths(index: int, value: list[float]) -> None:
    items = items_of(sample())
    items[index] = value
    assert reason_of(pack(items)) == "shape"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [6, 7])
def test_decode_rejects_nonfinite(index: int, bad: float) -> None:
    items = items_of(sample())
    items[index] = [0.0, bad]
    assert reason_of(pack(items)) == "nonfinite"


@pytest.mark.parametrize(
    ("index", "value"), [(3, -1), (4, -1), (5, -7), (8, -1), (9, -1), (3, 2**64 - 1)]
)
def test_decode_rejects_out_of_range_ints(index: int, value: int) -> None:
    items = items_of(sample())
    items[index] = value
    assert reason_of(pack(items)) == "range"


def test_decode_rejects_inconsistent_drop_notice() -> None:
    items = items_of(sample())
    items[10] = True  # dropped, but carrying a state and no release time
    assert reason_of(pack(items)) == "dropped"


def test_decode_rejects_other_run() -> None:
    assert reason_of(encode(sample(run_id="other"))) == "run_id"


def test_decode_rejects_unexpected_and_unknown_sender() -> None:
    assert reason_of(encode(sample(sender="follower")), sender="leader") == "sender"
    items = items_of(sample())
    items[2] = "netem"
    assert reason_of(pack(items)) == "sender"


def test_decode_never_raises_anything_but_wire_error_on_corrupted_input() -> None:
    rng = random.Random(7)
    data = bytearray(encode(sample())[:-wire.CHECKSUM_BYTES])
    for _ in range(3000):
        corrupted = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            corrupted[rng.randrange(len(corrupted))] = rng.randrange(256)
        try:  # sealed after the damage: the decoder's own checks, past the checksum
            decode(wire.seal(bytes(corrupted)), run_id=RUN, sender="leader")
        except WireError as exc:
            assert exc.reason in REASONS
    for _ in range(3000):
        try:
            decode(rng.randbytes(rng.randint(0, 64)), run_id=RUN, sender="leader")
        except WireError as exc:
            assert exc.reason in REASONS


# --- RejectCounter -----------------------------------------------------------------------------


def test_reject_counter_counts_by_reason_and_never_raises() -> None:
    counter = RejectCounter(run_id=RUN, sender="leader")
    good = encode(sample())
    inputs = [good, wire.seal(b"\xc1"), encode(sample(run_id="x")), good, b"\0" * 1000,
              encode(sample(sender="follower"))]
    results = [counter.try_decode(d) for d in inputs]
    assert [r is not None for r in results] == [True, False, False, True, False, False]
    assert counter.accepted == 2
    assert counter.rejected == 4
    counts = counter.counts()
    assert set(counts) == set(REASONS)
    assert {k: v for k, v in counts.items() if v} == {
        "malformed": 1, "run_id": 1, "oversize": 1, "sender": 1}


# --- control-plane objects ---------------------------------------------------------------------


def test_obj_round_trip() -> None:
    obj = {"cmd": "set_profile", "T1_s": 0.25, "nested": {"a": [1, -2, None, True], "b": b"\x00"},
           "tuple": (1.5, -0.0)}
    back = decode_obj(encode_obj(obj))
    assert back == {**obj, "tuple": [1.5, -0.0]}
    assert math.copysign(1.0, back["tuple"][1]) == -1.0


@pytest.mark.parametrize(
    ("obj", "reason"),
    [
        ([1, 2], "schema"),  # not a map
        ({1: "x"}, "schema"),  # non-str key
        ({"a": {b"k": 1}}, "schema"),  # nested non-str key
        ({"a": math.nan}, "nonfinite"),
        ({"a": [math.inf]}, "nonfinite"),
        ({"a": {1, 2}}, "type"),
        ({"a": object()}, "type"),
        ({"a": 2**64}, "range"),
        ({"s": "x" * MAX_OBJ_BYTES}, "oversize"),
        ({"a": [[[[[[[[[1]]]]]]]]]}, "schema"),  # too deep
    ],
)
def test_encode_obj_rejects(obj: object, reason: str) -> None:
    with pytest.raises(WireError) as info:
        encode_obj(obj)  # type: ignore[arg-type]
    assert info.value.reason == reason


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"\xff" * (MAX_OBJ_BYTES + 1), "oversize"),
        (b"\x92\x01", "malformed"),
        (b"", "malformed"),
        (pack_obj({"a": 1}), "schema"),  # not wrapped in [version, map]
        (pack_obj([PROTOCOL_VERSION, [1]]), "schema"),
        (pack_obj([PROTOCOL_VERSION, {"a": 1}, 3]), "schema"),
        (pack_obj([PROTOCOL_VERSION + 1, {"a": 1}]), "version"),
        (pack_obj([PROTOCOL_VERSION, {"a": {b"bin-key": 1}}]), "schema"),
        (pack_obj([PROTOCOL_VERSION, {"a": math.nan}]), "nonfinite"),
        (pack_obj([PROTOCOL_VERSION, {"a": msgpack.ExtType(3, b"")}]), "type"),
        (pack_obj([PROTOCOL_VERSION, {(1, 2): 1}]), "malformed"),  # unhashable key in msgpack
    ],
)
def test_decode_obj_rejects(data: bytes, reason: str) -> None:
    with pytest.raises(WireError) as info:
        decode_obj(data)
    assert info.value.reason == reason


def test_only_wire_imports_msgpack() -> None:
    root = pathlib.Path(wire.__file__).parents[2]
    sources = [p for pkg in ("teleop", "leader_site", "follower_site", "netem")
               for p in (root / pkg).rglob("*.py")]
    importers = [p.name for p in sources if IMPORTS_MSGPACK.search(p.read_text())]
    assert importers == ["wire.py"]


# Every field a value of its own, so that two fields swapped in a per-message path show.
DISTINCT = dict(run_id=RUN, sender="follower", seq=3, t_ns=5, wall_ns=7, pos=(0.25, 0.5), vel=(0.75, 1.25),
                release_ns=11, epoch=13, dropped=False, wave=(1.5, 1.75), force=(2.25, 2.5), energy=2.75)


def state_args(msg: StateMessage) -> list[object]:
    """encode_state's positional arguments for msg: its fields in order, a pair as two floats."""
    return [x for f in wire.STATE_FIELDS for x in (getattr(msg, f.name) if f.kind == "pair"
                                                    else (getattr(msg, f.name),))]


def test_one_description_drives_the_message() -> None:
    """StateMessage, encode, encode_state and decode all follow STATE_FIELDS: its names in its
    order, one item each, encode_state's parameters and defaults too."""
    import inspect
    from dataclasses import fields

    assert [f.name for f in fields(StateMessage)] == [f.name for f in wire.STATE_FIELDS]
    assert list(DISTINCT) == [f.name for f in wire.STATE_FIELDS]
    msg = StateMessage(**DISTINCT)
    items = items_of(msg)
    assert items == [PROTOCOL_VERSION] + [list(v) if type(v) is tuple else v for v in DISTINCT.values()]
    assert decode(encode(msg), run_id=RUN, sender="follower") == msg
    assert wire.encode_state(*state_args(msg)) == encode(msg)
    params = [(p.name, p.default) for p in inspect.signature(wire.encode_state).parameters.values()]
    expected = []
    for f in wire.STATE_FIELDS:
        names = (f"{f.name}0", f"{f.name}1") if f.kind == "pair" else (f.name,)
        defaults = f.default if f.kind == "pair" and f.default is not wire._REQUIRED else (f.default,) * len(names)
        expected += [(n, inspect.Parameter.empty if d is wire._REQUIRED else d) for n, d in zip(names, defaults)]
    assert params == expected
    assert "release_ns" in wire.__doc__  # the table of the module doc is rendered from it


def verdict(fn, *args: object, **kwargs: object) -> tuple[str, object]:
    """("ok", what fn returned: a message by its repr, which tells 1 from 1.0 and -0.0 from 0.0) or
    ("error", its WireError's reason)."""
    try:
        out = fn(*args, **kwargs)
    except WireError as exc:
        return "error", exc.reason
    return "ok", repr(out) if isinstance(out, StateMessage) else out


# Values of every kind, valid and not: what a foreign or buggy sender might write in any field.
JUNK = [None, True, False, 0, 1, -1, 2**63 - 1, 2**63, 0.0, -0.0, 1.5, math.nan, math.inf, -math.inf, 1e308, "", RUN,
        "leader", "follower", "proxy", b"leader", [], [0.0], [0.0, 0.0], [1.5, -0.0], [0, 0.0], [0.0, math.nan],
        [math.inf, 0.0], [0.0, 0.0, 0.0], {"a": 1}]
NOTICE = DISTINCT | dict(pos=(0.0, -0.0), vel=(0.0, 0.0), dropped=True)   # a drop notice


def test_decode_fast_path_agrees_with_the_field_by_field_checks() -> None:
    """Each field of a message and of a drop notice set to each junk value in turn: decode (its
    combined test first) and the field-by-field checks give the same message or the same reason."""
    for base in (DISTINCT, NOTICE):
        for i in range(len(wire.STATE_FIELDS)):
            for junk in JUNK:
                items = items_of(StateMessage(**base))
                items[1 + i] = junk
                assert verdict(decode, pack(items), run_id=RUN, sender="follower") == \
                    verdict(wire._decode_slowly, items, RUN, "follower"), (wire.STATE_FIELDS[i].name, junk)


def test_encode_state_fast_path_agrees_with_the_message() -> None:
    """Each argument of encode_state set to each junk value in turn (numpy scalars too): the same
    bytes or the same reason as encode(StateMessage(...))."""
    for base in (DISTINCT, NOTICE):
        args = state_args(StateMessage(**base))
        for i in range(len(args)):
            for junk in JUNK + [np.int64(3), np.float64(0.5), np.float32(-0.0), 10**300]:
                bad = args[:i] + [junk] + args[i + 1:]
                rest, fields = iter(bad), []
                for f in wire.STATE_FIELDS:
                    fields.append((next(rest), next(rest)) if f.kind == "pair" else next(rest))
                assert verdict(wire.encode_state, *bad) == verdict(lambda: encode(StateMessage(*fields))), (i, junk)


# --- batches (lockstep) --------------------------------------------------------------------------

floats = st.floats(allow_nan=False, allow_infinity=False)
states = st.builds(
    StateMessage, run_id=st.just(RUN), sender=st.just("leader"), seq=st.integers(0, 2**63 - 1),
    t_ns=st.integers(0, 2**63 - 1), wall_ns=st.integers(0, 2**63 - 1), pos=st.tuples(floats, floats),
    vel=st.tuples(floats, floats), release_ns=st.none() | st.integers(0, 2**63 - 1),
    epoch=st.integers(0, 2**63 - 1), wave=st.tuples(floats, floats), force=st.tuples(floats, floats),
    energy=floats)


@given(st.lists(states, min_size=1, max_size=wire.MAX_BATCH))
def test_a_batch_carries_its_messages_in_order_each_decoded_alone(msgs: list[StateMessage]) -> None:
    data = wire.pack_batch([encode(m) for m in msgs])
    assert len(data) <= wire.MAX_BATCH_BYTES
    assert [decode(p, run_id=RUN, sender="leader") for p in wire.unpack_batch(data)] == msgs


@given(states)
def test_a_message_is_a_batch_of_itself_and_a_batch_is_no_message(msg: StateMessage) -> None:
    assert wire.unpack_batch(encode(msg)) == [encode(msg)]
    with pytest.raises(WireError) as exc:   # in real time every message travels alone
        decode(wire.pack_batch([encode(msg)]), run_id=RUN, sender="leader")
    assert exc.value.reason in ("checksum", "oversize")


def test_pack_batch_refuses_an_empty_or_overfull_batch() -> None:
    for n in (0, wire.MAX_BATCH + 1):
        with pytest.raises(ValueError, match=f"1..{wire.MAX_BATCH} messages, got {n}"):
            wire.pack_batch([encode(sample())] * n)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"\xc1", "malformed"),                                   # the mark alone
        (b"\xc1" + pack_obj([b"x"])[:-1], "malformed"),           # truncated
        (b"\xc1" + pack_obj([b"x"]) + b"\x00", "malformed"),      # trailing bytes
        (b"\xc1" + pack_obj(b"x"), "schema"),                     # not an array
        (b"\xc1" + pack_obj([]), "schema"),                       # empty
        (b"\xc1" + pack_obj([b"x", 1]), "schema"),                # an item that is no bin
        (b"\xc1" + pack_obj(["x"]), "schema"),                    # a str is no bin
        (b"\xc1" + pack_obj([b"x"] * (wire.MAX_BATCH + 1)), "schema"),
        (b"\xc1" + b"\x00" * wire.MAX_BATCH_BYTES, "oversize"),   # checked before unpacking
    ],
)
def test_unpack_batch_rejects_a_malformed_batch_with_its_reason(data: bytes, reason: str) -> None:
    with pytest.raises(WireError) as exc:
        wire.unpack_batch(data)
    assert exc.value.reason == reason


@given(st.binary(max_size=600))
def test_unpack_batch_and_decode_never_raise_anything_but_wire_error(data: bytes) -> None:
    for payload in [data, b"\xc1" + data]:
        try:
            parts = wire.unpack_batch(payload)
        except WireError as exc:
            assert exc.reason in REASONS
            continue
        for part in parts:
            try:
                decode(part, run_id=RUN, sender="leader")
            except WireError as exc:
                assert exc.reason in REASONS


def test_reject_counter_counts_a_malformed_batch_once_and_passes_a_good_one() -> None:
    counter = RejectCounter(run_id=RUN, sender="leader")
    good = [encode(sample(seq=k)) for k in range(3)]
    assert counter.messages(wire.pack_batch(good), batched=True) == good
    assert counter.messages(b"\xc1" + pack_obj([1]), batched=True) == []
    assert counter.rejected == 1 and counter.counts()["schema"] == 1
    batch = wire.pack_batch(good)   # in real time a batch is one payload, which decode rejects whole
    assert counter.messages(batch, batched=False) == [batch] and counter.try_decode(batch) is None
