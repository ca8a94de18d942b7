"""A mutation fuzzer over valid ``adhesion.imu/1`` payloads, deterministic by seed.

Each mutation takes a valid payload (bytes the project's encoder wrote) and returns a damaged
one, together with the rejection reasons the contract allows for it (``None``: any outcome is
acceptable, e.g. a bit flip that happens to land in the samples still decodes). Byte-level
mutations damage the MessagePack stream itself; field-level ones decode the map, change one
field, and pack it again (or write raw MessagePack bytes where ``msgpack.packb`` would refuse,
e.g. repeated keys or nesting deeper than its limit).

Used by the suite (``tests/fuzz/test_*``) with a few thousand cases and by
``tests/bench/bench_fuzz.py`` with hundreds of thousands; both go through :func:`mutants`.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final

import msgpack
import numpy as np

from backend.codec import MAX_PAYLOAD_BYTES, RejectReason, frame_key

R = RejectReason
ANY: Final = None  # "no expectation": the decoder may accept or reject, it must only not raise

#: Fields of the frame map (wire-format.md), required ones first.
REQUIRED_FIELDS: Final = ("schema", "vehicle_id", "fleet", "vehicle_class", "boot_id", "seq", "t0_ns", "rate_hz",
                          "channels", "data", "speed_mps", "lat", "lon")
OPTIONAL_FIELDS: Final = ("dtype", "scale", "gnss_accuracy_m", "heading_deg", "odometer_m", "leading_end", "track")
FLOAT_FIELDS: Final = ("rate_hz", "speed_mps", "lat", "lon")
OPTIONAL_FLOAT_FIELDS: Final = ("gnss_accuracy_m", "heading_deg", "odometer_m")
INT_FIELDS: Final = ("seq", "t0_ns")
TEXT_FIELDS: Final = ("vehicle_id", "fleet", "vehicle_class", "boot_id")

_INT64_MAX: Final = 2**63 - 1
_UINT64_MAX: Final = 2**64 - 1


@dataclass(frozen=True, slots=True)
class Mutant:
    """One fuzz case.

    Attributes
    ----------
    mutation
        Name of the mutation that made it (``"+"``-joined when several were stacked).
    payload
        The bytes to decode.
    expected
        Rejection reasons the contract allows, or ``None`` when a frame may also come out.
    """

    mutation: str
    payload: bytes
    expected: frozenset[RejectReason] | None
    key: str | None = None


Mutation = Callable[[random.Random, bytes], tuple[bytes, frozenset[RejectReason] | None]]


def _reasons(*reasons: RejectReason) -> frozenset[RejectReason]:
    return frozenset(reasons)


def _unpack(payload: bytes) -> dict[str, Any]:
    return msgpack.unpackb(payload, raw=False)


def _pack(m: Any) -> bytes:
    return msgpack.packb(m, use_bin_type=True)


def _size_guard(payload: bytes, expected: frozenset[RejectReason] | None) -> frozenset[RejectReason] | None:
    """A mutation that grew the payload past the limit is rejected for its size first."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        return _reasons(R.TOO_LARGE)
    return expected


def _n_channels(m: dict[str, Any]) -> int:
    return len(m["channels"])


def _itemsize(m: dict[str, Any]) -> int:
    return 2 if m.get("dtype") == "i2" else 4


# ------------------------------------------------------------------ byte level


def truncate(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """A proper prefix (possibly empty) of one MessagePack object never decodes."""
    return payload[: rng.randrange(0, len(payload))], _reasons(R.UNDECODABLE)


def bit_flips(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    data = bytearray(payload)
    for _ in range(rng.choice((1, 1, 2, 3, 8))):
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)
    return bytes(data), ANY


def header_bit_flips(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Bit flips in the first 200 bytes, where the keys and scalar fields live."""
    data = bytearray(payload)
    for _ in range(rng.choice((1, 2, 4))):
        i = rng.randrange(min(len(data), 200))
        data[i] ^= 1 << rng.randrange(8)
    return bytes(data), ANY


def byte_insert(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    i = rng.randrange(len(payload) + 1)
    extra = rng.randbytes(rng.choice((1, 1, 2, 7, 64)))
    return payload[:i] + extra + payload[i:], ANY


def byte_delete(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    i = rng.randrange(len(payload))
    n = rng.choice((1, 1, 2, 5, 100))
    return payload[:i] + payload[i + n:], ANY


def byte_overwrite(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    i = rng.randrange(len(payload))
    junk = rng.randbytes(rng.choice((1, 4, 16)))
    return payload[:i] + junk + payload[i + len(junk):], ANY


def trailing_bytes(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """A second object (or stray bytes) after the map: not exactly one object."""
    tail = rng.choice((payload, b"\x00", b"\xc0", rng.randbytes(3) + b"\xc0"))
    out = payload + tail
    return out, _size_guard(out, _reasons(R.UNDECODABLE))


def random_bytes(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    return rng.randbytes(rng.choice((0, 1, 5, 64, len(payload)))), ANY


def huge_length_prefix(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Containers that announce 2**32 - 1 entries or bytes and carry only a few."""
    kind = rng.choice((b"\xdf", b"\xdd", b"\xc6", b"\xdb"))  # map32, array32, bin32, str32
    return kind + b"\xff\xff\xff\xff" + payload[1:64], _reasons(R.UNDECODABLE)


def oversized(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Padding past the 256 KiB limit (checked before any decoding)."""
    pad = MAX_PAYLOAD_BYTES + 1 - len(payload) + rng.randrange(0, 4096)
    return payload + b"\x00" * pad, _reasons(R.TOO_LARGE)


def not_a_map(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    value = rng.choice((None, True, 7, -1, 1.5, "frame", b"frame", [1, 2], [_unpack(payload)]))
    return _pack(value), _reasons(R.UNDECODABLE)


def _with_raw_entries(payload: bytes, entries: bytes, count: int) -> bytes:
    """The map ``payload`` with ``count`` more key/value pairs, already packed, appended."""
    header = payload[0]
    if 0x80 <= header <= 0x8F:
        n, body = header & 0x0F, payload[1:]
    elif header == 0xDE:
        n, body = struct.unpack(">H", payload[1:3])[0], payload[3:]
    elif header == 0xDF:
        n, body = struct.unpack(">I", payload[1:5])[0], payload[5:]
    else:
        raise ValueError("not a MessagePack map")
    total = n + count
    head = bytes([0x80 | total]) if total < 16 else (b"\xde" + struct.pack(">H", total) if total < 2**16
                                                      else b"\xdf" + struct.pack(">I", total))
    return head + body + entries


def deep_nesting(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """An unknown field holding arrays or maps nested far deeper than any encoder would write."""
    depth = rng.choice((100, 1_000, 50_000))
    nested = (b"\x91" if rng.random() < 0.5 else b"\x81\xa1k") * depth + b"\xc0"
    out = _with_raw_entries(payload, _pack("garbage") + nested, 1)
    # Ignored when the unpacker copes with the depth, undecodable when it does not.
    return out, _size_guard(out, _reasons(R.UNDECODABLE) if depth > 1_000 else frozenset())


def repeated_key(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """The same key twice (a second ``seq``, or any other), which msgpack.packb cannot write."""
    name = rng.choice(REQUIRED_FIELDS)
    out = _with_raw_entries(payload, _pack(name) + _pack(rng.randrange(1 << 16)), 1)
    return out, _reasons(R.UNDECODABLE)


def non_string_key(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    key = rng.choice((1, -5, 2.5, b"seq", None))
    pairs = list(m.items()) + [(key, 0)]
    rng.shuffle(pairs)
    out = _pack_pairs(pairs)
    return out, _reasons(R.UNDECODABLE)


def _pack_pairs(pairs: Sequence[tuple[Any, Any]]) -> bytes:
    packer = msgpack.Packer(use_bin_type=True)
    return packer.pack_map_header(len(pairs)) + b"".join(packer.pack(k) + packer.pack(v) for k, v in pairs)


# ----------------------------------------------------------------- field level

#: One value of every MessagePack type, and the awkward corners of each.
def _any_value(rng: random.Random) -> Any:
    return rng.choice((
        None, True, False, 0, -1, 1, 2**31, -(2**63), _UINT64_MAX, 0.5, -0.0, math.nan, math.inf, -math.inf,
        "", "x", "adhesion.imu/1", "\x00\n\u202e", b"", b"\x00\x01", [], [1, "a"], {}, {"a": [None]},
        msgpack.ExtType(5, b"ext"), msgpack.Timestamp(1, 2),
    ))


def wrong_type(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """A required field of another MessagePack type than the spec's."""
    m = _unpack(payload)
    name = rng.choice(REQUIRED_FIELDS)
    replacements: dict[str, tuple[Any, ...]] = {
        "seq": (None, True, 1.0, "1", b"\x01", [1], {"v": 1}),
        "t0_ns": (None, False, 1.5e18, "0", [0], msgpack.Timestamp(1_700_000_000, 0)),
        "data": (None, "samples", [0.0] * 8, {"b": b""}, 1, msgpack.ExtType(1, b"\x00" * 8)),
        "channels": (None, "w1.ay", {"w1.ay": 0}, b"w1.ay", 4),
    }
    choices = replacements.get(name) or (None, True, [1.0], {"x": 1}, b"\x01", msgpack.ExtType(2, b""))
    if name in FLOAT_FIELDS:
        choices = (None, True, False, "1.0", b"1", [1.0], {"v": 1.0})
    if name in TEXT_FIELDS:
        choices = (None, 1, 1.5, b"bin", ["V1"], {"id": "V1"}, True)
    m[name] = rng.choice(choices)
    expected = _reasons(R.BAD_SCHEMA) if name == "schema" else _reasons(R.BAD_TYPE)
    return _pack(m), expected


def wrong_item_type(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """A channel name (or an ``i2`` scale factor) of the wrong type inside its array."""
    m = _unpack(payload)
    target = "scale" if m.get("dtype") == "i2" and rng.random() < 0.5 else "channels"
    items = list(m[target])
    items[rng.randrange(len(items))] = rng.choice((None, 3, b"w1.ay", ["w1.ay"], True) if target == "channels"
                                                  else (None, "1e-3", b"\x00", [1.0], True))
    m[target] = items
    return _pack(m), _reasons(R.BAD_TYPE)


def optional_wrong_type(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name = rng.choice(("gnss_accuracy_m", "heading_deg", "odometer_m", "leading_end", "track", "dtype"))
    m[name] = rng.choice(("A", b"A", [1], {"k": 1}, True, msgpack.ExtType(3, b"")) if name != "leading_end"
                         else (1, b"A", ["A"], True))
    if name in ("leading_end", "dtype") and isinstance(m[name], str):
        m[name] = 1
    if name == "track" and isinstance(m[name], dict):
        return _pack(m), _reasons(R.MISSING_FIELD)
    return _pack(m), _reasons(R.BAD_TYPE)


def any_field_any_value(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    m[rng.choice(REQUIRED_FIELDS + OPTIONAL_FIELDS)] = _any_value(rng)
    return _pack(m), ANY


def drop_field(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name = rng.choice(REQUIRED_FIELDS + OPTIONAL_FIELDS)
    i2 = m.get("dtype") == "i2"
    m.pop(name, None)
    if name == "schema":
        return _pack(m), _reasons(R.BAD_SCHEMA)
    if name in REQUIRED_FIELDS or (name == "scale" and i2):
        return _pack(m), _reasons(R.MISSING_FIELD)
    if name == "dtype" and i2:
        return _pack(m), ANY  # int16 bytes read as float32: other numbers, maybe NaN, maybe not dividing
    return _pack(m), frozenset()  # an absent optional field takes its default: still a frame


def unknown_fields(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Extra top-level keys are ignored (forward compatibility): the frame still decodes.

    The names come from a bounded vocabulary: msgpack interns map keys, so endless new names
    would grow the interpreter's interned-string table, which memory measurements would see.
    """
    m = _unpack(payload)
    for i in range(rng.choice((1, 3, 20))):
        m[f"x_{rng.randrange(1000)}_{i}"] = _nested_garbage(rng, depth=rng.randrange(1, 6))  # bounded vocabulary: see below
    out = _pack(m)
    return out, _size_guard(out, frozenset())


def _nested_garbage(rng: random.Random, depth: int) -> Any:
    if depth <= 0:
        return _any_value(rng)
    if rng.random() < 0.5:
        return [_nested_garbage(rng, depth - 1) for _ in range(rng.randrange(0, 4))]
    return {f"k{i}": _nested_garbage(rng, depth - 1) for i in range(rng.randrange(0, 4))}


def wrong_version(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    m["schema"] = rng.choice(("adhesion.imu/2", "adhesion.imu/0", "adhesion.imu/1 ", "ADHESION.IMU/1", "", "adhesion.imu",
                              b"adhesion.imu/1", 1, None, ["adhesion.imu/1"]))
    return _pack(m), _reasons(R.BAD_SCHEMA)


def huge_strings(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name = rng.choice(("vehicle_id", "fleet", "boot_id", "vehicle_class", "leading_end", "dtype", "schema"))
    size = rng.choice((129, 10_000, MAX_PAYLOAD_BYTES))
    m[name] = "x" * size
    out = _pack(m)
    by_name = {"vehicle_id": R.BAD_ID, "fleet": R.BAD_ID, "boot_id": R.BAD_ID, "schema": R.BAD_SCHEMA,
               "vehicle_class": R.UNKNOWN_VEHICLE_CLASS, "leading_end": R.OUT_OF_RANGE, "dtype": R.OUT_OF_RANGE}
    return out, _size_guard(out, _reasons(by_name[name]))


def huge_arrays(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    n = rng.choice((33, 1_000, 60_000))
    target = rng.choice(("channels", "scale", "unknown"))
    if target == "channels":
        m["channels"] = ["w1.ay"] * n
        expected = _reasons(R.BAD_CHANNELS)
    elif target == "scale":
        m["dtype"], m["scale"] = "i2", [1e-3] * n
        expected = _reasons(R.BAD_SHAPE)
    else:
        m["extra"] = [0] * n
        expected = frozenset()
    out = _pack(m)
    return out, _size_guard(out, expected)


def huge_ints(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name = rng.choice(INT_FIELDS + FLOAT_FIELDS)
    value = rng.choice((_UINT64_MAX, _INT64_MAX + 1, -(2**63)) if name in ("lat", "lon") else (_UINT64_MAX, _INT64_MAX + 1, -(2**63), -1))
    m[name] = value
    if name in INT_FIELDS:
        expected = _reasons(R.OUT_OF_RANGE)
        if name == "t0_ns" and value > 0:
            expected = _reasons(R.OUT_OF_RANGE, R.FUTURE_TIMESTAMP)
    elif name == "rate_hz":
        expected = _reasons(R.RATE_OUT_OF_RANGE)
    else:
        expected = _reasons(R.OUT_OF_RANGE)
    return _pack(m), expected


def non_finite_field(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name = rng.choice(FLOAT_FIELDS + OPTIONAL_FLOAT_FIELDS + ("track.chainage_m",))
    value = rng.choice((math.nan, math.inf, -math.inf, -math.nan))
    if name == "track.chainage_m":
        m["track"] = {"line_id": "FUZZ", "chainage_m": value}
    else:
        m[name] = value
    return _pack(m), _reasons(R.NON_FINITE)


def negative_zero(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """−0.0 is a valid value of every float field (it equals 0.0): the frame still decodes."""
    m = _unpack(payload)
    for name in rng.sample(("speed_mps", "lat", "lon", "gnss_accuracy_m", "heading_deg", "odometer_m"), 3):
        m[name] = -0.0
    return _pack(m), frozenset()


def non_finite_samples(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    if m.get("dtype") == "i2":
        # int16 cannot hold NaN: a scale factor that overflows float32 once applied does it instead.
        scale = list(m["scale"])
        scale[rng.randrange(len(scale))] = rng.choice((1e35, 1e300, math.inf, math.nan))
        m["scale"] = scale
        return _pack(m), _reasons(R.NON_FINITE)
    samples = np.frombuffer(m["data"], dtype="<f4").copy()
    for _ in range(rng.choice((1, 2, 50))):
        samples[rng.randrange(samples.size)] = rng.choice((np.nan, np.inf, -np.inf))
    m["data"] = samples.tobytes()
    return _pack(m), _reasons(R.NON_FINITE)


def channel_count(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Channel names that no longer fit the data, duplicates, unknown names, none, too many."""
    m = _unpack(payload)
    channels = list(m["channels"])
    choice = rng.randrange(6)
    if choice in (0, 5):
        # One channel fewer, or one more valid name: the data may still divide by chance.
        m["channels"] = channels[:-1] if choice == 0 else ["c.az", *channels]
        fits = m["channels"] and len(m["data"]) % (_itemsize(m) * len(m["channels"])) == 0
        if not m["channels"] or len(set(m["channels"])) != len(m["channels"]):
            expected: frozenset[RejectReason] | None = _reasons(R.BAD_CHANNELS)
        elif m.get("dtype") == "i2" or not fits:
            expected = _reasons(R.BAD_SHAPE)  # i2: the scale count no longer matches either
        else:
            expected = ANY  # the same bytes, reshaped: may decode, may hold NaN
    elif choice == 1:
        m["channels"] = channels + [channels[0]]
        expected = _reasons(R.BAD_CHANNELS)
    elif choice == 2:
        channels[rng.randrange(len(channels))] = rng.choice(("w5.ay", "w1.AY", "w1", "", "c.wz.x", "b3.ay", "W1.ay"))
        m["channels"] = channels
        expected = _reasons(R.BAD_CHANNELS)
    elif choice == 3:
        m["channels"] = []
        expected = _reasons(R.BAD_CHANNELS)
    else:
        every = [f"{b}.{q}" for b in ("w1", "w2", "w3", "w4", "b1", "b2", "c") for q in ("ay", "wz", "ax", "az")]
        m["channels"] = every + ["w1.ay"] * 5  # 33 names
        expected = _reasons(R.BAD_CHANNELS)
    return _pack(m), expected


def data_length(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    data: bytes = m["data"]
    row = _itemsize(m) * _n_channels(m)
    choice = rng.randrange(4)
    if choice == 0:
        m["data"] = b""
    elif choice == 1:
        m["data"] = data[: -rng.randrange(1, row)] if row > 1 else b""
    elif choice == 2:
        m["data"] = data + b"\x00" * rng.randrange(1, row) if row > 1 else b""
    else:
        m["data"] = data[: row - 1]
    return _pack(m), _reasons(R.BAD_SHAPE)


def int16_overflow(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """i2 frames at the int16 extremes, with scale counts and values that do not fit."""
    m = _unpack(payload)
    n = _n_channels(m)
    n_samples = rng.choice((1, 200)) if n <= 32 else 1  # a stacked huge channel list must not make a 24 MB frame
    raw = np.full((n, n_samples), rng.choice((-32768, 32767)), dtype="<i2")
    m["dtype"], m["data"] = "i2", raw.tobytes()
    choice = rng.randrange(4)
    if choice == 0:
        m["scale"] = [1e-3] * n  # extremes × a sane scale: valid
        expected: frozenset[RejectReason] | None = frozenset()
    elif choice == 1:
        m["scale"] = [1e-3] * (n + rng.choice((-1, 1)))
        expected = _reasons(R.BAD_SHAPE)
    elif choice == 2:
        m["scale"] = [rng.choice((0.0, -1e-3, -0.0))] + [1e-3] * (n - 1)
        expected = _reasons(R.OUT_OF_RANGE)
    else:
        m["scale"] = [3.4e38 / 32767 * 2] + [1e-3] * (n - 1)  # 32767 × scale overflows float32
        expected = _reasons(R.NON_FINITE)
    return _pack(m), expected


def i2_from_f4_bytes(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    """``dtype`` switched without re-encoding the data: twice as many samples, or a missing scale."""
    m = _unpack(payload)
    if m.get("dtype", "f4") == "f4":
        m["dtype"] = "i2"
        if rng.random() < 0.5:
            m.pop("scale", None)
            return _pack(m), _reasons(R.MISSING_FIELD)
        m["scale"] = [1e-3] * _n_channels(m)
        return _pack(m), frozenset()  # valid: the bytes read as int16 are just other numbers
    m["dtype"] = "f4"
    return _pack(m), ANY  # i2 bytes read as f4: may be NaN, may not divide


def extreme_timestamps(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    choice = rng.randrange(6)
    if choice == 0:
        m["t0_ns"] = rng.choice((-1, -(2**63)))
        expected: frozenset[RejectReason] | None = _reasons(R.OUT_OF_RANGE)
    elif choice == 1:
        m["t0_ns"] = rng.choice((_INT64_MAX + 1, _UINT64_MAX))
        expected = _reasons(R.OUT_OF_RANGE)
    elif choice == 2:
        m["t0_ns"] = _INT64_MAX  # in range for storage, far in the future of any clock
        expected = _reasons(R.FUTURE_TIMESTAMP)
    elif choice == 3:
        m["t0_ns"] = 0  # the epoch: valid, decades in the past
        expected = frozenset()
    elif choice == 4:
        m["seq"] = rng.choice((-1, _INT64_MAX + 1, _UINT64_MAX, -(2**63)))
        expected = _reasons(R.OUT_OF_RANGE)
    else:
        m["seq"] = rng.choice((0, _INT64_MAX))
        expected = frozenset()
    return _pack(m), expected


def future_timestamp(rng: random.Random, payload: bytes, now_ns: int) -> tuple[bytes, frozenset[RejectReason] | None]:
    """Just inside and just past the 5-minute future limit, relative to the decoder's clock."""
    m = _unpack(payload)
    five_min = 300 * 1_000_000_000
    if rng.random() < 0.5:
        m["t0_ns"] = now_ns + five_min
        return _pack(m), frozenset()
    m["t0_ns"] = now_ns + five_min + rng.choice((1, 1_000_000_000, 10**17))
    return _pack(m), _reasons(R.FUTURE_TIMESTAMP)


def out_of_range(rng: random.Random, payload: bytes) -> tuple[bytes, frozenset[RejectReason] | None]:
    m = _unpack(payload)
    name, value, reason = rng.choice((
        ("rate_hz", 9.999, R.RATE_OUT_OF_RANGE), ("rate_hz", 2000.001, R.RATE_OUT_OF_RANGE), ("rate_hz", 0, R.RATE_OUT_OF_RANGE),
        ("rate_hz", -200.0, R.RATE_OUT_OF_RANGE), ("rate_hz", 1e308, R.RATE_OUT_OF_RANGE),
        ("speed_mps", -0.001, R.OUT_OF_RANGE), ("speed_mps", 200.5, R.OUT_OF_RANGE),
        ("lat", 90.0001, R.OUT_OF_RANGE), ("lat", -1e300, R.OUT_OF_RANGE), ("lon", 180.5, R.OUT_OF_RANGE),
        ("heading_deg", 360.5, R.OUT_OF_RANGE), ("gnss_accuracy_m", -1.0, R.OUT_OF_RANGE), ("odometer_m", -5, R.OUT_OF_RANGE),
        ("leading_end", "C", R.OUT_OF_RANGE), ("leading_end", "a", R.OUT_OF_RANGE), ("dtype", "f8", R.OUT_OF_RANGE),
        ("vehicle_class", "tgv", R.UNKNOWN_VEHICLE_CLASS), ("vehicle_id", "a/b", R.BAD_ID), ("fleet", "", R.BAD_ID),
        ("boot_id", "", R.BAD_ID), ("boot_id", "a\nb", R.BAD_ID),
        ("track", {"line_id": "", "chainage_m": 1.0}, R.OUT_OF_RANGE), ("track", {"line_id": "NAJ2"}, R.MISSING_FIELD),
    ))
    m[name] = value
    return _pack(m), _reasons(reason)


# ---------------------------------------------------------------------- driver

#: Mutations that need only the payload, by name.
MUTATIONS: Final[dict[str, Mutation]] = {
    f.__name__: f
    for f in (
        truncate, bit_flips, header_bit_flips, byte_insert, byte_delete, byte_overwrite, trailing_bytes, random_bytes,
        huge_length_prefix, oversized, not_a_map, deep_nesting, repeated_key, non_string_key, wrong_type,
        wrong_item_type, optional_wrong_type, any_field_any_value, drop_field, unknown_fields, wrong_version,
        huge_strings, huge_arrays, huge_ints, non_finite_field, negative_zero, non_finite_samples, channel_count,
        data_length, int16_overflow, i2_from_f4_bytes, extreme_timestamps, out_of_range,
    )
}
#: Mutations that also need the decoder's clock.
CLOCKED_MUTATIONS: Final = {"future_timestamp": future_timestamp}
ALL_MUTATIONS: Final = (*MUTATIONS, *CLOCKED_MUTATIONS, "wrong_key")


def _key_of(payload: bytes) -> str:
    m = _unpack(payload)
    return frame_key(m["fleet"], m["vehicle_id"])


#: Keys a frame can arrive on that do not name its vehicle, and the reason each must give.
_WRONG_KEYS: Final = (
    ("adhesion/v1/other/V9/imu", R.KEY_MISMATCH),
    ("adhesion/v1/**/imu", R.KEY_MISMATCH),
    ("adhesion/v2/fuzz/V1/imu", R.KEY_MISMATCH),
    ("adhesion/v1/fuzz/V1/alive", R.KEY_MISMATCH),
    ("", R.KEY_MISMATCH),
    ("adhesion/v1/fuzz/V1/imu/extra", R.KEY_MISMATCH),
)


def mutate(rng: random.Random, payload: bytes, name: str, now_ns: int) -> Mutant:
    """Apply one named mutation to a valid payload; the case arrives on the payload's own key."""
    key = _key_of(payload)
    if name == "wrong_key":
        wrong, reason = rng.choice(_WRONG_KEYS)
        return Mutant(name, payload, _reasons(reason), wrong if wrong != key else "adhesion/v1/x/y/imu")
    if name in CLOCKED_MUTATIONS:
        out, expected = CLOCKED_MUTATIONS[name](rng, payload, now_ns)
    else:
        out, expected = MUTATIONS[name](rng, payload)
    return Mutant(name, out, expected, key)


def stacked(rng: random.Random, payload: bytes, now_ns: int) -> Mutant:
    """Two to three mutations in a row: no expectation survives, only "does not raise"."""
    names = [rng.choice(tuple(MUTATIONS)) for _ in range(rng.choice((2, 3)))]
    key = _key_of(payload)
    out = payload
    for name in names:
        if len(out) > 2 * MAX_PAYLOAD_BYTES:
            break  # already far past the limit: growing it further only costs the generator memory
        try:
            out = MUTATIONS[name](rng, out)[0]
        except (ValueError, TypeError, KeyError, IndexError, AttributeError, msgpack.UnpackException, struct.error):
            break  # a field-level mutation needs a decodable map of the right shape; the damage so far stands
    return Mutant("+".join(names), out, ANY, key)


def mutants(seed: int, payloads: Sequence[bytes], count: int, *, now_ns: int, stack_fraction: float = 0.15) -> Iterator[Mutant]:
    """``count`` fuzz cases from valid ``payloads``, the same sequence for the same seed.

    Every single mutation gets an equal share of the cases (round robin), the rest are stacked.

    Parameters
    ----------
    seed
        Seed of the case generator.
    payloads
        Valid payloads to start from (each case picks one at random).
    count
        Number of cases.
    now_ns
        The clock the cases will be decoded against (for the future-timestamp limit), ns.
    stack_fraction
        Share of cases that stack several mutations.

    Yields
    ------
    Mutant
    """
    rng = random.Random(seed)
    names = ALL_MUTATIONS
    for i in range(count):
        base = payloads[rng.randrange(len(payloads))]
        if rng.random() < stack_fraction:
            yield stacked(rng, base, now_ns)
        else:
            yield mutate(rng, base, names[i % len(names)], now_ns)
