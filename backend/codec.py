"""Wire codec for ``adhesion.imu/1`` IMU summary frames.

This module is the single implementation of the vehicle → backend contract in
``docs/wire-format.md`` (shared specs): Zenoh key expressions, the MessagePack
frame map, its validation rules, and the channel mapping for vehicles running
end B first.

The decoder is the backend's first line of defence against arbitrary input
from the network, so :func:`decode_frame` never raises: every problem becomes a
:class:`Rejection` with a :class:`RejectReason` (a Prometheus label) and a
one-line detail for the log. It reads no clock; the caller passes ``now_ns``.

Decisions where the contract leaves room (kept in one place so they can be
reviewed):

- Float fields accept MessagePack ints too (many encoders write ``200.0`` as
  ``200``); ``bool`` is never accepted as a number.
- An optional field whose value is ``nil`` counts as absent; a required field
  whose value is ``nil`` is a ``bad_type``.
- Unknown top-level keys are ignored (forward compatibility); they are not part
  of the decoded frame and therefore not part of :func:`frame_digest`.
- A map with a repeated key is ``undecodable``: two parsers could disagree on
  which copy wins, which would defeat the duplicate/conflict ledger. So is a map
  with a non-``str`` key, at any depth (``b"seq"`` beside ``"seq"`` is the same
  key to a parser that reads both as bytes; found by tests/fuzz).
- Channel names must be one of the 7 bodies × 4 quantities of the spec; any
  other name is ``bad_channels`` (the end-B mapping is only defined for those).
- ``boot_id`` and ``track.line_id`` must be 1 … 128 printable characters
  (they are identity/storage keys); ``seq`` and ``t0_ns`` must be
  0 … 2**63 - 1 (signed 64-bit storage).
- ``heading_deg`` is accepted in −360 … 360 and normalised to [0, 360), so
  ``atan2``-style headings (−180 … 180) from third-party units are not lost.
- ``gnss_accuracy_m`` and ``odometer_m`` must be ≥ 0; an ``i2`` ``scale`` must
  be > 0; a ``scale`` sent with ``f4`` data is ignored (f4 is already physical).
- The 256 KiB limit is inclusive: exactly 262 144 bytes is accepted.
- ``t0_ns`` exactly 5 minutes after ``now_ns`` is accepted; one ns more is not.
"""

from __future__ import annotations

import enum
import hashlib
import math
import operator
import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any, Final

import msgpack
import numpy as np
import numpy.typing as npt

__all__ = [
    "ALIVE_ALL_KEYEXPR",
    "BODIES",
    "CHANNEL_NAMES",
    "FRAMES_ALL_KEYEXPR",
    "ID_PATTERN",
    "MAX_CHANNELS",
    "MAX_FUTURE_NS",
    "MAX_PAYLOAD_BYTES",
    "MAX_RATE_HZ",
    "MIN_RATE_HZ",
    "QUANTITIES",
    "SCHEMA",
    "Frame",
    "RejectReason",
    "Rejection",
    "TrackPosition",
    "alive_key",
    "decode_frame",
    "encode_frame",
    "fleet_frames_keyexpr",
    "frame_digest",
    "frame_key",
    "is_valid_id",
    "parse_alive_key",
    "parse_frame_key",
    "travel_channels",
]

SCHEMA: Final = "adhesion.imu/1"

ID_PATTERN: Final = r"[A-Za-z0-9_.-]{1,64}"
_ID_RE: Final = re.compile(ID_PATTERN)

#: Subscribe to every vehicle's frames / liveliness tokens.
FRAMES_ALL_KEYEXPR: Final = "adhesion/v1/**/imu"
ALIVE_ALL_KEYEXPR: Final = "adhesion/v1/*/*/alive"

MAX_PAYLOAD_BYTES: Final = 256 * 1024
#: No rail vehicle runs faster (the record is 575 km/h); a larger speed is a broken unit.
MAX_SPEED_MPS: Final = 200.0
MIN_RATE_HZ: Final = 10.0
MAX_RATE_HZ: Final = 2000.0
MAX_CHANNELS: Final = 32
MAX_FUTURE_NS: Final = 5 * 60 * 1_000_000_000
_MAX_TEXT_CHARS: Final = 128
_INT64_MAX: Final = 2**63 - 1

#: Bodies numbered from vehicle end A, and the quantities each may carry.
BODIES: Final = ("w1", "w2", "w3", "w4", "b1", "b2", "c")
QUANTITIES: Final = ("ay", "wz", "ax", "az")
CHANNEL_NAMES: Final = frozenset(f"{b}.{q}" for b in BODIES for q in QUANTITIES)
# Canonical position of each name, for a stable order of travel_channels().
_CHANNEL_ORDER: Final = {f"{b}.{q}": i for i, (b, q) in enumerate((b, q) for b in BODIES for q in QUANTITIES)}

_DTYPES: Final = {"f4": np.dtype("<f4"), "i2": np.dtype("<i2")}
_LEADING_ENDS: Final = ("A", "B")

# End B first: the frame's body that plays each travel-order role (an involution).
_B_BODY: Final = {"w1": "w4", "w2": "w3", "w3": "w2", "w4": "w1", "b1": "b2", "b2": "b1", "c": "c"}
# A 180° turn about z maps (x, y, z) → (−x, −y, z): ax and ay flip, az and wz do not.
_B_SIGN: Final = {"ax": -1.0, "ay": -1.0, "az": 1.0, "wz": 1.0}

_REQUIRED: Final = (
    "vehicle_id",
    "fleet",
    "vehicle_class",
    "boot_id",
    "seq",
    "t0_ns",
    "rate_hz",
    "channels",
    "data",
    "speed_mps",
    "lat",
    "lon",
)

_ABSENT: Final = object()


# --------------------------------------------------------------------------- keys


def is_valid_id(value: object) -> bool:
    """Return whether ``value`` is a valid fleet code or vehicle id.

    Parameters
    ----------
    value
        Anything; only a ``str`` matching ``[A-Za-z0-9_.-]{1,64}`` is valid.

    Returns
    -------
    bool
    """
    return isinstance(value, str) and _ID_RE.fullmatch(value) is not None


def _check_ids(fleet: str, vehicle_id: str) -> None:
    for name, value in (("fleet", fleet), ("vehicle_id", vehicle_id)):
        if not is_valid_id(value):
            raise ValueError(f"{name} {value!r} does not match {ID_PATTERN}")


def frame_key(fleet: str, vehicle_id: str) -> str:
    """Zenoh key expression a vehicle publishes its frames on.

    Parameters
    ----------
    fleet, vehicle_id
        Fleet code and vehicle id, each matching :data:`ID_PATTERN`.

    Returns
    -------
    str
        ``adhesion/v1/<fleet>/<vehicle_id>/imu``.

    Raises
    ------
    ValueError
        If either id is invalid (it would not be a single key chunk).
    """
    _check_ids(fleet, vehicle_id)
    return f"adhesion/v1/{fleet}/{vehicle_id}/imu"


def alive_key(fleet: str, vehicle_id: str) -> str:
    """Zenoh liveliness token a connected on-board unit declares.

    Parameters
    ----------
    fleet, vehicle_id
        Fleet code and vehicle id, each matching :data:`ID_PATTERN`.

    Returns
    -------
    str
        ``adhesion/v1/<fleet>/<vehicle_id>/alive``.

    Raises
    ------
    ValueError
        If either id is invalid.
    """
    _check_ids(fleet, vehicle_id)
    return f"adhesion/v1/{fleet}/{vehicle_id}/alive"


def fleet_frames_keyexpr(fleet: str) -> str:
    """Key expression matching the frames of every vehicle of one fleet.

    Parameters
    ----------
    fleet
        Fleet code matching :data:`ID_PATTERN`.

    Returns
    -------
    str
        ``adhesion/v1/<fleet>/*/imu``.

    Raises
    ------
    ValueError
        If ``fleet`` is invalid.
    """
    if not is_valid_id(fleet):
        raise ValueError(f"fleet {fleet!r} does not match {ID_PATTERN}")
    return f"adhesion/v1/{fleet}/*/imu"


def _parse_key(key: object, leaf: str) -> tuple[str, str] | None:
    if not isinstance(key, str):
        return None
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != "adhesion" or parts[1] != "v1" or parts[4] != leaf:
        return None
    if not (is_valid_id(parts[2]) and is_valid_id(parts[3])):
        return None
    return parts[2], parts[3]


def parse_frame_key(key: str) -> tuple[str, str] | None:
    """Split a frame key into ``(fleet, vehicle_id)``.

    Parameters
    ----------
    key
        A concrete key such as ``adhesion/v1/chiltern/168110/imu``.

    Returns
    -------
    tuple of (str, str) or None
        ``None`` when ``key`` is not exactly a frame key with valid ids
        (wildcards, extra chunks and non-strings included); never raises.
    """
    return _parse_key(key, "imu")


def parse_alive_key(key: str) -> tuple[str, str] | None:
    """Split a liveliness-token key into ``(fleet, vehicle_id)``.

    Parameters
    ----------
    key
        A concrete key such as ``adhesion/v1/chiltern/168110/alive``.

    Returns
    -------
    tuple of (str, str) or None
        ``None`` when ``key`` is not exactly an alive key with valid ids.
    """
    return _parse_key(key, "alive")


# ------------------------------------------------------------------- data types


class RejectReason(enum.StrEnum):
    """Why a frame was rejected; values are Prometheus-label-safe.

    Members (checked in this order, so a frame with several faults reports the
    first):

    - ``too_large``: payload over :data:`MAX_PAYLOAD_BYTES` (checked before decoding).
    - ``undecodable``: not exactly one MessagePack object, not a map, a map key
      that is not a string, or a repeated map key.
    - ``bad_schema``: ``schema`` missing or not exactly ``"adhesion.imu/1"``.
    - ``missing_field``: a required field (or ``scale`` with ``i2``, or a
      ``track`` member) is absent.
    - ``bad_type``: a field has the wrong MessagePack type (``bool`` is not a
      number, ``str`` is not ``bin``, ``nil`` in a required field, …).
    - ``bad_id``: ``fleet``/``vehicle_id`` do not match :data:`ID_PATTERN`, or
      ``boot_id`` is empty, longer than 128 characters or not printable.
    - ``key_mismatch``: the Zenoh key is not a frame key, or names another
      fleet/vehicle than the payload.
    - ``unknown_vehicle_class``: ``vehicle_class`` not among the known classes.
    - ``bad_channels``: 0 or more than 32 channels, duplicates, or a name that
      is not ``<body>.<quantity>`` of the spec.
    - ``bad_shape``: ``data`` length is not a whole number ≥ 1 of samples per
      channel, or the ``scale`` count differs from the channel count.
    - ``non_finite``: NaN/±inf in a sample (also after ``i2`` scaling) or in
      any float field.
    - ``rate_out_of_range``: ``rate_hz`` outside 10 … 2000.
    - ``out_of_range``: any other value outside its domain: negative ``seq``,
      ``t0_ns``, ``speed_mps``, ``gnss_accuracy_m`` or ``odometer_m``; ``lat``
      outside ±90 or ``lon`` outside ±180; ``heading_deg`` outside ±360;
      ``scale`` ≤ 0; ``dtype`` not ``f4``/``i2``; ``leading_end`` not
      ``A``/``B``; a bad ``track.line_id``; integers beyond signed 64-bit.
    - ``future_timestamp``: ``t0_ns`` more than 5 minutes after ``now_ns``.
    """

    TOO_LARGE = "too_large"
    UNDECODABLE = "undecodable"
    BAD_SCHEMA = "bad_schema"
    MISSING_FIELD = "missing_field"
    BAD_TYPE = "bad_type"
    BAD_ID = "bad_id"
    KEY_MISMATCH = "key_mismatch"
    UNKNOWN_VEHICLE_CLASS = "unknown_vehicle_class"
    BAD_CHANNELS = "bad_channels"
    BAD_SHAPE = "bad_shape"
    NON_FINITE = "non_finite"
    RATE_OUT_OF_RANGE = "rate_out_of_range"
    OUT_OF_RANGE = "out_of_range"
    FUTURE_TIMESTAMP = "future_timestamp"


@dataclass(frozen=True, slots=True)
class Rejection:
    """A frame the backend refuses, with whatever identity could be read.

    Attributes
    ----------
    reason
        The counter/metric label.
    detail
        One human-readable line for the log (no newlines).
    fleet, vehicle_id
        Taken from the Zenoh key when it is a valid frame key (that is where
        the frame was published, so a bad payload cannot charge its rejection
        to another vehicle), otherwise from the payload when valid, else None.
    boot_id, seq
        From the payload when they have a usable type, else None.
    """

    reason: RejectReason
    detail: str
    fleet: str | None = None
    vehicle_id: str | None = None
    boot_id: str | None = None
    seq: int | None = None

    def __str__(self) -> str:
        return f"{self.reason}: {self.detail}"


@dataclass(frozen=True, slots=True)
class TrackPosition:
    """Linear position the on-board unit already knows (overrides map matching).

    Attributes
    ----------
    line_id
        Line identifier, e.g. an ELR such as ``"NAJ2"``.
    chainage_m
        Chainage at the frame's middle, metres.
    """

    line_id: str
    chainage_m: float


def _as_int(value: Any, name: str) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an int, not bool")
    return operator.index(value)  # accepts numpy integers, refuses floats


def _as_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    return float(value)


def _as_opt_float(value: Any, name: str) -> float | None:
    return None if value is None else _as_float(value, name)


@dataclass(frozen=True, slots=True, eq=False, repr=False)
class Frame:
    """One decoded ``adhesion.imu/1`` frame.

    Construction normalises types (tuples, Python ints/floats, a private
    read-only C-contiguous float32 copy of ``samples``) and checks only the
    structure; the full contract is enforced by :func:`decode_frame` and by
    :func:`encode_frame` (which refuses to write a frame the decoder would
    reject).

    Attributes
    ----------
    fleet, vehicle_id
        Vehicle identity, each matching :data:`ID_PATTERN`.
    vehicle_class
        Vehicle model used by the estimators, e.g. ``"mbv1"``.
    boot_id
        Changes whenever the on-board unit restarts.
    seq
        Frame counter within ``boot_id``.
    t0_ns
        UTC time of the first sample, ns since the Unix epoch.
    rate_hz
        Sample rate of every channel.
    channels
        Channel names in the frame's own end-A numbering, e.g. ``"w1.ay"``.
    samples
        float32 array ``(n_channels, n_samples)`` in physical units (for
        ``i2`` frames already multiplied by ``scale``).
    speed_mps, lat, lon
        Mean forward speed and GNSS fix nearest the frame's middle.
    dtype
        Wire sample type, ``"f4"`` or ``"i2"``.
    scale
        Per-channel scale factors for ``i2`` (``None`` for ``f4``).
    gnss_accuracy_m, heading_deg, odometer_m
        Optional position metadata (``heading_deg`` in [0, 360) once decoded).
    leading_end
        ``"A"`` or ``"B"``; see :func:`travel_channels`.
    track
        Linear position reported by the vehicle, if any.
    """

    fleet: str
    vehicle_id: str
    vehicle_class: str
    boot_id: str
    seq: int
    t0_ns: int
    rate_hz: float
    channels: tuple[str, ...]
    samples: npt.NDArray[np.float32]
    speed_mps: float
    lat: float
    lon: float
    dtype: str = "f4"
    scale: tuple[float, ...] | None = None
    gnss_accuracy_m: float | None = None
    heading_deg: float | None = None
    odometer_m: float | None = None
    leading_end: str = "A"
    track: TrackPosition | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: normalise through the back door, once
        put(self, "channels", tuple(self.channels))
        put(self, "seq", _as_int(self.seq, "seq"))
        put(self, "t0_ns", _as_int(self.t0_ns, "t0_ns"))
        for name in ("rate_hz", "speed_mps", "lat", "lon"):
            put(self, name, _as_float(getattr(self, name), name))
        for name in ("gnss_accuracy_m", "heading_deg", "odometer_m"):
            put(self, name, _as_opt_float(getattr(self, name), name))
        if self.scale is not None:
            put(self, "scale", tuple(_as_float(s, "scale") for s in self.scale))
        # Own copy: nobody else can mutate the samples of a frame already digested.
        samples = np.array(self.samples, dtype=np.float32, order="C", copy=True)
        if samples.ndim != 2 or samples.shape[0] != len(self.channels):
            raise ValueError(
                f"samples must have shape (n_channels={len(self.channels)}, n_samples), "
                f"got {samples.shape}"
            )
        samples.flags.writeable = False
        put(self, "samples", samples)

    # -- derived values

    @property
    def schema(self) -> str:
        """Always :data:`SCHEMA`."""
        return SCHEMA

    @property
    def n_channels(self) -> int:
        """Number of channels."""
        return int(self.samples.shape[0])

    @property
    def n_samples(self) -> int:
        """Samples per channel."""
        return int(self.samples.shape[1])

    @property
    def duration_s(self) -> float:
        """Time covered by the frame, ``n_samples / rate_hz`` seconds."""
        return self.n_samples / self.rate_hz

    @property
    def t_end_ns(self) -> int:
        """End of the frame: the time one sample period after the last sample.

        For back-to-back frames this equals the next frame's ``t0_ns``.
        """
        return self.t0_ns + round(self.n_samples * 1e9 / self.rate_hz)

    @property
    def t_mid_ns(self) -> int:
        """The frame's middle, the time its position fields refer to."""
        return self.t0_ns + round(self.n_samples * 0.5e9 / self.rate_hz)

    @property
    def vehicle(self) -> tuple[str, str]:
        """Vehicle identity ``(fleet, vehicle_id)``."""
        return (self.fleet, self.vehicle_id)

    @property
    def frame_id(self) -> tuple[str, str, str, int]:
        """Frame identity ``(fleet, vehicle_id, boot_id, seq)`` for the ledger."""
        return (self.fleet, self.vehicle_id, self.boot_id, self.seq)

    def channel(self, name: str) -> npt.NDArray[np.float32]:
        """Samples of one channel (frame numbering).

        Raises
        ------
        KeyError
            If the frame has no such channel.
        """
        try:
            return self.samples[self.channels.index(name)]
        except ValueError:
            raise KeyError(name) from None

    # -- value semantics (the ndarray field rules out the generated ones)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        return (
            self.fleet == other.fleet
            and self.vehicle_id == other.vehicle_id
            and self.vehicle_class == other.vehicle_class
            and self.boot_id == other.boot_id
            and self.seq == other.seq
            and self.t0_ns == other.t0_ns
            and self.rate_hz == other.rate_hz
            and self.channels == other.channels
            and self.speed_mps == other.speed_mps
            and self.lat == other.lat
            and self.lon == other.lon
            and self.dtype == other.dtype
            and self.scale == other.scale
            and self.gnss_accuracy_m == other.gnss_accuracy_m
            and self.heading_deg == other.heading_deg
            and self.odometer_m == other.odometer_m
            and self.leading_end == other.leading_end
            and self.track == other.track
            and self.samples.shape == other.samples.shape
            and bool(np.array_equal(self.samples, other.samples))
        )

    def __hash__(self) -> int:
        # Equal frames share their identity, so this is consistent with __eq__.
        return hash(self.frame_id)

    def __repr__(self) -> str:
        return (
            f"Frame({self.fleet}/{self.vehicle_id} boot={self.boot_id!r} seq={self.seq} "
            f"t0_ns={self.t0_ns} {self.n_channels}ch×{self.n_samples}@{self.rate_hz:g}Hz "
            f"{self.dtype} end={self.leading_end})"
        )


# ----------------------------------------------------------------------- decode


class _Reject(Exception):
    """Internal: carries a rejection out of the nested validators."""

    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def _one_line(text: str, limit: int = 160) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _show(value: Any) -> str:
    """Short, single-line, escaped rendering of an untrusted value."""
    return _one_line(repr(value), 60)


def _type_name(value: Any) -> str:
    if value is None:
        return "nil"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, bytes):
        return "bin"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "map"
    if isinstance(value, msgpack.ExtType):
        return "ext"
    if isinstance(value, msgpack.Timestamp):
        return "timestamp"
    return type(value).__name__


def _unique_map(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    """object_pairs_hook: refuse repeated keys instead of silently keeping the last.

    Also refuses ``bin`` keys, which ``strict_map_key`` lets through: ``b"seq"`` beside
    ``"seq"`` is a repeated key to a parser that reads both as bytes.
    """
    result: dict[Any, Any] = {}
    for k, v in pairs:
        if not isinstance(k, str):
            raise ValueError(f"map key {_show(k)} is a MessagePack {_type_name(k)}, not a str")
        if k in result:
            raise ValueError(f"repeated map key {_show(k)}")
        result[k] = v
    return result


def _bad_type(name: str, expected: str, value: Any) -> _Reject:
    return _Reject(RejectReason.BAD_TYPE, f"{name} must be {expected}, got {_type_name(value)}")


def _str(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise _bad_type(name, "str", value)
    return value


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _bad_type(name, "int", value)
    return value


def _float(value: Any, name: str) -> float:
    # ints are accepted: encoders commonly write whole floats as ints.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _bad_type(name, "float", value)
    return float(value)


def _opt(m: Mapping[str, Any], name: str) -> Any:
    """An optional field's value, ``None`` when absent or nil."""
    return m.get(name)


def _check_text(value: str, name: str, reason: RejectReason) -> None:
    if not 1 <= len(value) <= _MAX_TEXT_CHARS or not value.isprintable():
        raise _Reject(reason, f"{name} {_show(value)} must be 1…{_MAX_TEXT_CHARS} printable characters")


def _frame_from_map(
    m: dict[Any, Any],
    *,
    key: str | None,
    vehicle_classes: Collection[str] | None,
    now_ns: int | None,
) -> Frame:
    """Validate a decoded top-level map and build the Frame; raises _Reject.

    ``vehicle_classes=None`` / ``now_ns=None`` skip those checks (encoder use).
    """
    R = RejectReason

    # 1. schema first: another schema version may have entirely different fields.
    if "schema" not in m:
        raise _Reject(R.BAD_SCHEMA, f"missing schema (expected {SCHEMA!r})")
    if not isinstance(m["schema"], str) or m["schema"] != SCHEMA:
        raise _Reject(R.BAD_SCHEMA, f"schema is {_show(m['schema'])}, expected {SCHEMA!r}")

    # 2. presence, all at once so the log names every missing field.
    missing = [name for name in _REQUIRED if name not in m]
    if m.get("dtype") == "i2" and m.get("scale") is None:
        missing.append("scale")
    if missing:
        raise _Reject(R.MISSING_FIELD, f"missing required field(s): {', '.join(missing)}")

    # 3. types.
    fleet = _str(m["fleet"], "fleet")
    vehicle_id = _str(m["vehicle_id"], "vehicle_id")
    vehicle_class = _str(m["vehicle_class"], "vehicle_class")
    boot_id = _str(m["boot_id"], "boot_id")
    seq = _int(m["seq"], "seq")
    t0_ns = _int(m["t0_ns"], "t0_ns")
    rate_hz = _float(m["rate_hz"], "rate_hz")
    raw_channels = m["channels"]
    if not isinstance(raw_channels, list):
        raise _bad_type("channels", "array of str", raw_channels)
    channels = tuple(_str(c, f"channels[{i}]") for i, c in enumerate(raw_channels))
    dtype_value = _opt(m, "dtype")
    dtype = "f4" if dtype_value is None else _str(dtype_value, "dtype")
    scale: tuple[float, ...] | None = None
    if dtype == "i2":
        raw_scale = m["scale"]
        if not isinstance(raw_scale, list):
            raise _bad_type("scale", "array of float", raw_scale)
        scale = tuple(_float(s, f"scale[{i}]") for i, s in enumerate(raw_scale))
    data = m["data"]
    if not isinstance(data, bytes):
        raise _bad_type("data", "bin", data)
    speed_mps = _float(m["speed_mps"], "speed_mps")
    lat = _float(m["lat"], "lat")
    lon = _float(m["lon"], "lon")
    optional_floats: dict[str, float | None] = {}
    for name in ("gnss_accuracy_m", "heading_deg", "odometer_m"):
        value = _opt(m, name)
        optional_floats[name] = None if value is None else _float(value, name)
    end_value = _opt(m, "leading_end")
    leading_end = "A" if end_value is None else _str(end_value, "leading_end")
    track: TrackPosition | None = None
    raw_track = _opt(m, "track")
    if raw_track is not None:
        if not isinstance(raw_track, dict):
            raise _bad_type("track", "map", raw_track)
        absent = [f"track.{k}" for k in ("line_id", "chainage_m") if k not in raw_track]
        if absent:
            raise _Reject(R.MISSING_FIELD, f"missing required field(s): {', '.join(absent)}")
        track = TrackPosition(
            _str(raw_track["line_id"], "track.line_id"),
            _float(raw_track["chainage_m"], "track.chainage_m"),
        )

    # 4. identity.
    for name, value in (("fleet", fleet), ("vehicle_id", vehicle_id)):
        if not is_valid_id(value):
            raise _Reject(R.BAD_ID, f"{name} {_show(value)} does not match {ID_PATTERN}")
    _check_text(boot_id, "boot_id", R.BAD_ID)
    if key is not None:
        key_ids = parse_frame_key(key)
        if key_ids is None:
            raise _Reject(
                R.KEY_MISMATCH, f"key {_show(key)} is not adhesion/v1/<fleet>/<vehicle_id>/imu"
            )
        if key_ids != (fleet, vehicle_id):
            raise _Reject(
                R.KEY_MISMATCH,
                f"key is for {key_ids[0]}/{key_ids[1]} but payload says {fleet}/{vehicle_id}",
            )
    if vehicle_classes is not None and vehicle_class not in vehicle_classes:
        raise _Reject(R.UNKNOWN_VEHICLE_CLASS, f"unknown vehicle_class {_show(vehicle_class)}")

    # 5. channels and shape.
    if not 1 <= len(channels) <= MAX_CHANNELS:
        raise _Reject(R.BAD_CHANNELS, f"{len(channels)} channels, expected 1…{MAX_CHANNELS}")
    if len(set(channels)) != len(channels):
        dupes = sorted({c for c in channels if channels.count(c) > 1})
        raise _Reject(R.BAD_CHANNELS, f"duplicate channel(s): {_show(dupes)}")
    for name in channels:
        if name not in CHANNEL_NAMES:
            raise _Reject(R.BAD_CHANNELS, f"channel {_show(name)} is not <body>.<quantity> of the spec")
    wire_dtype = _DTYPES.get(dtype)
    if wire_dtype is None:
        raise _Reject(R.OUT_OF_RANGE, f"dtype {_show(dtype)} is not 'f4' or 'i2'")
    if scale is not None and len(scale) != len(channels):
        raise _Reject(R.BAD_SHAPE, f"{len(scale)} scale factors for {len(channels)} channels")
    row_bytes = wire_dtype.itemsize * len(channels)
    if len(data) == 0 or len(data) % row_bytes:
        raise _Reject(
            R.BAD_SHAPE,
            f"data is {len(data)} bytes, not a whole number >= 1 of samples of "
            f"{len(channels)} channel(s) x {wire_dtype.itemsize} bytes",
        )

    # 6. finiteness: scalars, then samples (i2 can overflow float32 once scaled).
    floats: dict[str, float | None] = {
        "rate_hz": rate_hz,
        "speed_mps": speed_mps,
        "lat": lat,
        "lon": lon,
        **optional_floats,
        "track.chainage_m": None if track is None else track.chainage_m,
    }
    for i, s in enumerate(scale or ()):
        floats[f"scale[{i}]"] = s
    for name, value in floats.items():
        if value is not None and not math.isfinite(value):
            raise _Reject(R.NON_FINITE, f"{name} is {value}")
    raw = np.frombuffer(data, dtype=wire_dtype).reshape(len(channels), -1)
    with np.errstate(all="ignore"):  # overflow is detected below, not warned about
        if scale is None:
            samples = raw.astype(np.float32)
        else:
            samples = (raw.astype(np.float64) * np.asarray(scale)[:, None]).astype(np.float32)
    finite = np.isfinite(samples)
    if not finite.all():
        row, col = (int(i) for i in np.argwhere(~finite)[0])
        raise _Reject(
            R.NON_FINITE,
            f"{int((~finite).sum())} non-finite sample(s), first in {channels[row]} at index {col}",
        )

    # 7. ranges.
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise _Reject(R.RATE_OUT_OF_RANGE, f"rate_hz {rate_hz:g} outside {MIN_RATE_HZ:g}…{MAX_RATE_HZ:g}")
    for name, value in (("seq", seq), ("t0_ns", t0_ns)):
        if not 0 <= value <= _INT64_MAX:
            raise _Reject(R.OUT_OF_RANGE, f"{name} {value} outside 0…2**63-1")
    if scale is not None and min(scale) <= 0.0:
        raise _Reject(R.OUT_OF_RANGE, f"scale factors must be > 0, got {min(scale):g}")
    ranges = (
        ("speed_mps", speed_mps, 0.0, MAX_SPEED_MPS),
        ("lat", lat, -90.0, 90.0),
        ("lon", lon, -180.0, 180.0),
        ("gnss_accuracy_m", optional_floats["gnss_accuracy_m"], 0.0, math.inf),
        ("heading_deg", optional_floats["heading_deg"], -360.0, 360.0),
        ("odometer_m", optional_floats["odometer_m"], 0.0, math.inf),
    )
    for name, value, low, high in ranges:
        if value is not None and not low <= value <= high:
            raise _Reject(R.OUT_OF_RANGE, f"{name} {value:g} outside {low:g}…{high:g}")
    heading = optional_floats["heading_deg"]
    if heading is not None:
        heading = heading % 360.0
        if heading >= 360.0:  # a tiny negative value rounds up to exactly 360
            heading = 0.0
    if leading_end not in _LEADING_ENDS:
        raise _Reject(R.OUT_OF_RANGE, f"leading_end {_show(leading_end)} is not 'A' or 'B'")
    if track is not None:
        _check_text(track.line_id, "track.line_id", R.OUT_OF_RANGE)

    # 8. time, against the caller's clock.
    if now_ns is not None and t0_ns - now_ns > MAX_FUTURE_NS:
        raise _Reject(
            R.FUTURE_TIMESTAMP, f"t0_ns is {(t0_ns - now_ns) / 1e9:.3f} s in the future (limit 300 s)"
        )

    return Frame(
        fleet=fleet,
        vehicle_id=vehicle_id,
        vehicle_class=vehicle_class,
        boot_id=boot_id,
        seq=seq,
        t0_ns=t0_ns,
        rate_hz=rate_hz,
        channels=channels,
        samples=samples,
        speed_mps=speed_mps,
        lat=lat,
        lon=lon,
        dtype=dtype,
        scale=scale,
        gnss_accuracy_m=optional_floats["gnss_accuracy_m"],
        heading_deg=heading,
        odometer_m=optional_floats["odometer_m"],
        leading_end=leading_end,
        track=track,
    )


def _peek_ids(m: Any, key_ids: tuple[str, str] | None) -> dict[str, Any]:
    """Best-effort identity for a Rejection; never raises."""
    ids: dict[str, Any] = {"fleet": None, "vehicle_id": None, "boot_id": None, "seq": None}
    if key_ids is not None:
        ids["fleet"], ids["vehicle_id"] = key_ids
    elif isinstance(m, dict) and is_valid_id(m.get("fleet")) and is_valid_id(m.get("vehicle_id")):
        ids["fleet"], ids["vehicle_id"] = m["fleet"], m["vehicle_id"]
    if isinstance(m, dict):
        boot_id = m.get("boot_id")
        if isinstance(boot_id, str):
            ids["boot_id"] = boot_id
        seq = m.get("seq")
        if isinstance(seq, int) and not isinstance(seq, bool):
            ids["seq"] = seq
    return ids


def decode_frame(
    payload: bytes,
    *,
    key: str | None,
    vehicle_classes: Collection[str],
    now_ns: int,
) -> Frame | Rejection:
    """Decode and validate one frame payload; never raises.

    Parameters
    ----------
    payload
        The put's bytes (any bytes-like object). Anything else is rejected as
        ``undecodable`` rather than raising.
    key
        The Zenoh key the payload arrived on (anything else is passed through
        ``str()``, so a ``zenoh.KeyExpr`` works), checked against the payload's
        ``fleet``/``vehicle_id``; ``None`` when there is no key (replay of a
        recording).
    vehicle_classes
        Vehicle classes the estimators know; others are rejected.
    now_ns
        The caller's current UTC time in ns, for the future-timestamp check.

    Returns
    -------
    Frame or Rejection
        The frame, or why it was refused (see :class:`RejectReason` for the
        order of the checks).
    """
    obj: Any = None
    key_ids: tuple[str, str] | None = None
    try:
        if key is not None and not isinstance(key, str):
            key = str(key)  # e.g. a zenoh.KeyExpr passed straight from the sample
        key_ids = parse_frame_key(key) if key is not None else None
        try:
            view = memoryview(payload)
        except TypeError:
            return Rejection(
                RejectReason.UNDECODABLE,
                f"payload must be bytes, got {type(payload).__name__}",
                **_peek_ids(None, key_ids),
            )
        size = view.nbytes
        if size > MAX_PAYLOAD_BYTES:
            return Rejection(
                RejectReason.TOO_LARGE,
                f"payload is {size} bytes, limit {MAX_PAYLOAD_BYTES}",
                **_peek_ids(None, key_ids),
            )
        try:
            obj = msgpack.unpackb(
                view.tobytes(),  # tobytes: also copes with non-contiguous buffers
                raw=False,
                strict_map_key=True,
                object_pairs_hook=_unique_map,
            )
        except Exception as exc:  # msgpack raises ValueError subclasses, TypeError, …
            detail = _one_line(f"{type(exc).__name__}: {exc}".rstrip(": "))
            return Rejection(
                RejectReason.UNDECODABLE,
                f"not one MessagePack object ({detail})",
                **_peek_ids(None, key_ids),
            )
        if not isinstance(obj, dict):
            return Rejection(
                RejectReason.UNDECODABLE,
                f"payload is a MessagePack {_type_name(obj)}, not a map",
                **_peek_ids(None, key_ids),
            )
        return _frame_from_map(obj, key=key, vehicle_classes=vehicle_classes, now_ns=now_ns)
    except _Reject as rejected:
        return Rejection(rejected.reason, rejected.detail, **_peek_ids(obj, key_ids))
    except Exception as exc:  # a decoder bug must not take the ingest loop down
        return Rejection(
            RejectReason.UNDECODABLE,
            _one_line(f"decoder error: {type(exc).__name__}: {exc}"),
            **_peek_ids(obj, key_ids),
        )


# ----------------------------------------------------------------------- encode


def _quantize(frame: Frame) -> npt.NDArray[np.int16]:
    if frame.scale is None or len(frame.scale) != frame.n_channels:
        raise ValueError("cannot encode frame: i2 needs one scale factor per channel")
    scale = np.asarray(frame.scale, dtype=np.float64)
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise ValueError("cannot encode frame: scale factors must be finite and > 0")
    with np.errstate(all="ignore"):
        raw = np.rint(frame.samples.astype(np.float64) / scale[:, None])
    if not (np.isfinite(raw).all() and raw.min() >= -32768 and raw.max() <= 32767):
        raise ValueError("cannot encode frame: samples / scale do not fit int16")
    return raw.astype("<i2")


def _wire_map(frame: Frame) -> dict[str, Any]:
    """The frame as a wire map, keys in the order of the spec's table."""
    m: dict[str, Any] = {
        "schema": SCHEMA,
        "vehicle_id": frame.vehicle_id,
        "fleet": frame.fleet,
        "vehicle_class": frame.vehicle_class,
        "boot_id": frame.boot_id,
        "seq": frame.seq,
        "t0_ns": frame.t0_ns,
        "rate_hz": frame.rate_hz,
        "channels": list(frame.channels),
        "dtype": frame.dtype,
    }
    if frame.dtype == "i2":
        m["scale"] = list(frame.scale or ())
        m["data"] = _quantize(frame).tobytes()
    else:
        m["data"] = frame.samples.astype("<f4").tobytes()
    m["speed_mps"] = frame.speed_mps
    m["lat"] = frame.lat
    m["lon"] = frame.lon
    for name in ("gnss_accuracy_m", "heading_deg", "odometer_m"):
        value = getattr(frame, name)
        if value is not None:
            m[name] = value
    m["leading_end"] = frame.leading_end
    if frame.track is not None:
        m["track"] = {"line_id": frame.track.line_id, "chainage_m": float(frame.track.chainage_m)}
    return m


def encode_frame(frame: Frame) -> bytes:
    """Encode a frame as its wire payload.

    Output is deterministic: fixed key order, floats as float64, ``data`` as
    bin, optional fields omitted when ``None`` (``dtype`` and ``leading_end``
    are always written). ``i2`` frames are quantised to their scale grid
    (round half to even), so ``decode(encode(f)) == f`` holds exactly for any
    frame whose samples are already on that grid, e.g. any decoded frame.

    Parameters
    ----------
    frame
        The frame to encode.

    Returns
    -------
    bytes
        One MessagePack map.

    Raises
    ------
    ValueError
        If :func:`decode_frame` would reject the result for any reason other
        than its vehicle class or the clock (an encoder should fail loudly, not
        publish frames the backend drops).
    """
    m = _wire_map(frame)
    try:
        _frame_from_map(m, key=None, vehicle_classes=None, now_ns=None)
    except _Reject as rejected:
        raise ValueError(f"cannot encode frame: {rejected.reason}: {rejected.detail}") from None
    payload: bytes = msgpack.packb(m, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"cannot encode frame: {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return payload


# ----------------------------------------------------------------------- digest


def _plus_zero(value: float | None) -> float | None:
    # -0.0 == 0.0 for Frame equality, so it must not change the digest either.
    return None if value is None else value + 0.0


def frame_digest(frame: Frame) -> bytes:
    """16-byte content digest of a frame, for the duplicate/conflict ledger.

    Computed over a canonical form of the *decoded* frame (every field, sorted
    keys, float64 scalars, float32 little-endian samples, −0.0 folded into
    0.0), so it does not depend on the payload's key order, integer/float
    widths, or unknown extra keys. Two frames have equal digests exactly when
    they compare equal (barring BLAKE2b collisions).

    Parameters
    ----------
    frame
        A frame, decoded or constructed.

    Returns
    -------
    bytes
        BLAKE2b-128 of the canonical form.
    """
    samples = np.ascontiguousarray(frame.samples + np.float32(0.0), dtype="<f4")
    canonical = {
        "boot_id": frame.boot_id,
        "channels": list(frame.channels),
        "dtype": frame.dtype,
        "fleet": frame.fleet,
        "gnss_accuracy_m": _plus_zero(frame.gnss_accuracy_m),
        "heading_deg": _plus_zero(frame.heading_deg),
        "lat": _plus_zero(frame.lat),
        "leading_end": frame.leading_end,
        "lon": _plus_zero(frame.lon),
        "odometer_m": _plus_zero(frame.odometer_m),
        "rate_hz": _plus_zero(frame.rate_hz),
        "samples": samples.tobytes(),
        "samples_shape": list(samples.shape),
        "scale": None if frame.scale is None else [_plus_zero(s) for s in frame.scale],
        "schema": SCHEMA,
        "seq": frame.seq,
        "speed_mps": _plus_zero(frame.speed_mps),
        "t0_ns": frame.t0_ns,
        "track": None
        if frame.track is None
        else [frame.track.line_id, _plus_zero(float(frame.track.chainage_m))],
        "vehicle_class": frame.vehicle_class,
        "vehicle_id": frame.vehicle_id,
    }
    packed = msgpack.packb(canonical, use_bin_type=True)
    return hashlib.blake2b(packed, digest_size=16, person=b"adhesion.imu/1").digest()


# ------------------------------------------------------------------ travel order


def travel_channels(frame: Frame) -> dict[str, npt.NDArray[np.float32]]:
    """Channels renamed to the frame of travel, for the estimators.

    With ``leading_end == "A"`` the names are unchanged. With ``"B"`` the
    vehicle runs end B first, i.e. end A's body frame turned by 180° about z:

    - bodies: travel-order ``w1, w2, w3, w4, b1, b2, c`` are the frame's
      ``w4, w3, w2, w1, b2, b1, c`` (the leading wheelset is ``w4``, the
      leading bogie ``b2``);
    - signs: a 180° rotation about z maps (x, y, z) to (−x, −y, z). So
      ``ay`` → −``ay`` (left of end A is right of travel) and ``ax`` →
      −``ax`` (x pointed towards end A, which is now at the back), while
      ``az`` is unchanged (z is the rotation axis, still up) and ``wz`` is
      unchanged (a rotation about z keeps its sense under a rotation about z:
      anticlockwise seen from above stays anticlockwise).

    Parameters
    ----------
    frame
        A decoded frame.

    Returns
    -------
    dict of str to numpy.ndarray
        Read-only float32 arrays keyed by travel-order names such as
        ``"w1.ay"``, in canonical order (bodies w1…c, quantities ay, wz, ax, az).
    """
    result: dict[str, npt.NDArray[np.float32]] = {}
    for index, name in enumerate(frame.channels):
        row = frame.samples[index]
        if frame.leading_end == "B":
            body, quantity = name.split(".", 1)
            name = f"{_B_BODY[body]}.{quantity}"
            if _B_SIGN[quantity] < 0:
                row = -row
                row.flags.writeable = False
        result[name] = row
    return dict(sorted(result.items(), key=lambda item: _CHANNEL_ORDER.get(item[0], len(_CHANNEL_ORDER))))
