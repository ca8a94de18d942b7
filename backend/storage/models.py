"""Tables of the service (SQLAlchemy 2). Why each is kept, and for how long: docs/storage.md."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    Date,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    SmallInteger,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# SQLite only autoincrements a column declared exactly INTEGER PRIMARY KEY.
BigIntKey = BigInteger().with_variant(Integer, "sqlite")

DIRECTIONS = ("increasing", "decreasing")
ROLLUP_DIRECTIONS = ("increasing", "decreasing", "both")


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, dt.datetime: DateTime(timezone=True)}


class Line(Base):
    """A line of route (e.g. an ELR) as last imported."""

    __tablename__ = "lines"

    line_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    from_m: Mapped[float] = mapped_column(Float)
    to_m: Mapped[float] = mapped_column(Float)
    length_m: Mapped[float] = mapped_column(Float)
    geometry: Mapped[dict[str, Any]] = mapped_column(JSON)  # GeoJSON LineString / MultiLineString
    vertex_chainage_m: Mapped[list[Any]] = mapped_column(JSON)  # shaped like the coordinates
    content_hash: Mapped[str] = mapped_column(String(64))  # re-import of the same line is a no-op
    imported_at: Mapped[dt.datetime]


class Segment(Base):
    """A fixed-length chainage range of a line; ids are stable across re-imports."""

    __tablename__ = "segments"

    segment_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    line_id: Mapped[str] = mapped_column(ForeignKey("lines.line_id"))
    from_m: Mapped[float] = mapped_column(Float)
    to_m: Mapped[float] = mapped_column(Float)
    geometry: Mapped[dict[str, Any]] = mapped_column(JSON)  # GeoJSON LineString
    # A segment no longer produced by the latest import is kept (its history stays readable).
    retired: Mapped[bool] = mapped_column(Boolean, default=False)

    __table_args__ = (Index("ix_segments_line_from", "line_id", "from_m"),)


class NetworkVersion(Base):
    """One row whose ``token`` is redrawn at random by triggers on every statement that changes
    ``segments`` (migration 0007): whatever writes them (``network import``, ``COPY``, a manual
    fix). A process may keep the segments it read while the token stays the same
    (``maps_store.network_segments``); random rather than a counter, so that another database,
    or one dropped and recreated, does not repeat a token."""

    __tablename__ = "network_version"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token: Mapped[int] = mapped_column(BigInteger)


class Vehicle(Base):
    """An instrumented vehicle, keyed by (fleet, vehicle_id), with counters over every worker."""

    __tablename__ = "vehicles"

    id: Mapped[int] = mapped_column(BigIntKey, primary_key=True, autoincrement=True)
    fleet: Mapped[str] = mapped_column(String(64))
    vehicle_id: Mapped[str] = mapped_column(String(64))
    vehicle_class: Mapped[str] = mapped_column(String(32))
    first_seen_at: Mapped[dt.datetime]
    last_frame_at: Mapped[dt.datetime | None]
    last_lat: Mapped[float | None] = mapped_column(Float)
    last_lon: Mapped[float | None] = mapped_column(Float)
    last_line_id: Mapped[str | None] = mapped_column(String(32))
    last_chainage_m: Mapped[float | None] = mapped_column(Float)
    frames_accepted: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    frames_rejected: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    frames_duplicate: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    frames_conflict: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    frames_missing: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    frames_off_map: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    health: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)  # sensor-health flags

    __table_args__ = (UniqueConstraint("fleet", "vehicle_id", name="uq_vehicles_fleet_vehicle"),)


class VehicleRejection(Base):
    """Rejected frames per vehicle and reason (wire-format.md), summed over workers and restarts."""

    __tablename__ = "vehicle_rejections"

    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True)
    reason: Mapped[str] = mapped_column(String(32), primary_key=True)
    count: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")


class VehicleBoot(Base):
    """One on-board-unit boot of a vehicle: where its frame sequence has got to (gap accounting)."""

    __tablename__ = "vehicle_boots"

    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True)
    boot_id: Mapped[str] = mapped_column(String(128), primary_key=True)  # wire format: 1 … 128 characters
    first_seen_at: Mapped[dt.datetime]
    max_seq: Mapped[int] = mapped_column(BigInteger)
    frames_seen: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")


class FrameLedgerEntry(Base):
    """Every frame accepted, by (vehicle, boot_id, seq), with a digest of its content.

    The first copy wins: a second copy is a duplicate (same digest) or a conflict (different).
    Entries older than the raw retention are folded into ``frame_ledger_ranges``.
    """

    __tablename__ = "frame_ledger"

    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True)
    boot_id: Mapped[str] = mapped_column(String(128), primary_key=True)  # wire format: 1 … 128 characters
    seq: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    t0_ns: Mapped[int] = mapped_column(BigInteger)
    digest: Mapped[bytes] = mapped_column(LargeBinary(16))
    received_at: Mapped[dt.datetime]

    __table_args__ = (Index("ix_frame_ledger_received", "received_at"),)


class FrameLedgerRange(Base):
    """Compacted ledger: runs of seq already received, kept after their per-frame rows expire."""

    __tablename__ = "frame_ledger_ranges"

    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True)
    boot_id: Mapped[str] = mapped_column(String(128), primary_key=True)  # wire format: 1 … 128 characters
    seq_first: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    seq_last: Mapped[int] = mapped_column(BigInteger)


class Pass(Base):
    """One vehicle's continuous run over one segment (interfaces.md), summarised."""

    __tablename__ = "passes"

    id: Mapped[int] = mapped_column(BigIntKey, primary_key=True, autoincrement=True)
    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id"))
    segment_id: Mapped[str] = mapped_column(ForeignKey("segments.segment_id"))
    direction: Mapped[str] = mapped_column(String(10))
    entered_at: Mapped[dt.datetime]
    left_at: Mapped[dt.datetime]
    local_day: Mapped[dt.date] = mapped_column(Date)
    n_obs: Mapped[int] = mapped_column(Integer)
    mu_median: Mapped[float] = mapped_column(Float)
    mu_min: Mapped[float] = mapped_column(Float)
    mu_model: Mapped[float | None] = mapped_column(Float)
    mu_direct: Mapped[float | None] = mapped_column(Float)
    mu_mm: Mapped[float | None] = mapped_column(Float)
    confidence: Mapped[float] = mapped_column(Float)
    speed_mps: Mapped[float] = mapped_column(Float)
    calibration_id: Mapped[str] = mapped_column(String(64))

    __table_args__ = (
        CheckConstraint("direction IN ('increasing', 'decreasing')", name="ck_passes_direction"),
        Index("ix_passes_segment_time", "segment_id", "entered_at"),
        Index("ix_passes_day", "local_day"),
    )


class Estimate(Base):
    """A per-second fused estimate (raw), kept for ``raw_retention_days``; located or off-map."""

    __tablename__ = "estimates"

    id: Mapped[int] = mapped_column(BigIntKey, primary_key=True, autoincrement=True)
    time: Mapped[dt.datetime]
    vehicle_pk: Mapped[int] = mapped_column(ForeignKey("vehicles.id"))
    segment_id: Mapped[str | None] = mapped_column(ForeignKey("segments.segment_id"))
    line_id: Mapped[str | None] = mapped_column(String(32))
    chainage_m: Mapped[float | None] = mapped_column(Float)
    direction: Mapped[str | None] = mapped_column(String(10))
    pass_id: Mapped[int | None] = mapped_column(ForeignKey("passes.id"))
    speed_mps: Mapped[float] = mapped_column(Float)
    mu: Mapped[float] = mapped_column(Float)
    confidence: Mapped[float] = mapped_column(Float)
    mu_model: Mapped[float | None] = mapped_column(Float)
    mu_direct: Mapped[float | None] = mapped_column(Float)
    mu_mm: Mapped[float | None] = mapped_column(Float)
    band: Mapped[str] = mapped_column(String(12))
    calibration_id: Mapped[str] = mapped_column(String(64))

    __table_args__ = (
        Index("ix_estimates_time", "time"),
        Index("ix_estimates_segment_time", "segment_id", "time"),
        Index("ix_estimates_line_chainage", "line_id", "chainage_m"),
        Index("ix_estimates_vehicle_time", "vehicle_pk", "time"),
    )


class SegmentDayRollup(Base):
    """Per segment × local day × direction: the daily map's row, kept permanently."""

    __tablename__ = "rollup_segment_day"

    segment_id: Mapped[str] = mapped_column(ForeignKey("segments.segment_id"), primary_key=True)
    local_day: Mapped[dt.date] = mapped_column(Date, primary_key=True)
    direction: Mapped[str] = mapped_column(String(10), primary_key=True)
    n_obs: Mapped[int] = mapped_column(Integer)
    n_passes: Mapped[int] = mapped_column(Integer)
    n_vehicles: Mapped[int] = mapped_column(Integer)
    mu_min: Mapped[float] = mapped_column(Float)
    mu_p10: Mapped[float] = mapped_column(Float)
    mu_median: Mapped[float] = mapped_column(Float)
    low_hours: Mapped[int] = mapped_column(Integer)  # bit h set: hour h's p10 was below the threshold
    mu_hist: Mapped[bytes] = mapped_column(LargeBinary)
    updated_at: Mapped[dt.datetime]
    #: Bit h set: local hour h has statistics in ``hour_stats`` (the hourly map selects on it).
    observed_hours: Mapped[int] = mapped_column(Integer, server_default="0")
    #: Each observed local hour's counts, minimum and μ histogram (backend.storage.hour_stats).
    hour_stats: Mapped[bytes | None] = mapped_column(LargeBinary)
    #: The vehicles ``n_vehicles`` counts (backend.storage.rollup_writes.encode_vehicles); NULL:
    #: not known, recounted from the passes when a batch next adds to the row.
    vehicle_pks: Mapped[bytes | None] = mapped_column(LargeBinary)

    __table_args__ = (
        CheckConstraint("direction IN ('increasing', 'decreasing', 'both')", name="ck_rollup_day_direction"),
        # Every map query asks for one direction over a day or a range of days (EXPLAIN in
        # docs/scale_out.md): (direction, local_day) keeps that range contiguous.
        Index("ix_rollup_day_direction_day", "direction", "local_day"),
    )


class SegmentCumulativeRollup(Base):
    """Per segment × direction × observed local day: running sums of the day rollups up to and
    including that day (backend.storage.rollup_cumulative), so a seasonal range is two rows.

    Derived from ``rollup_segment_day`` (rebuildable); ``days_low`` counts days whose p10 μ was
    below ``low_threshold``. The primary key's order serves the query "latest row at or before a
    day for this segment and direction".
    """

    __tablename__ = "rollup_segment_cumulative"

    segment_id: Mapped[str] = mapped_column(ForeignKey("segments.segment_id"), primary_key=True)
    direction: Mapped[str] = mapped_column(String(10), primary_key=True)
    local_day: Mapped[dt.date] = mapped_column(Date, primary_key=True)
    days_observed: Mapped[int] = mapped_column(Integer)
    days_low: Mapped[int] = mapped_column(Integer)
    low_threshold: Mapped[float] = mapped_column(Float)
    mu_hist: Mapped[bytes] = mapped_column(LargeBinary)  # running sum, u4 per bin

    __table_args__ = (
        CheckConstraint("direction IN ('increasing', 'decreasing', 'both')", name="ck_rollup_cumulative_direction"),
        Index("ix_rollup_cumulative_direction_day", "direction", "local_day"),  # a seasonal map's two ends (migration 0006)
    )


class SegmentBaseline(Base):
    """A segment's usual adhesion for a week of the year (over past years): the seasonal baseline
    that lets the daily map say Good / Expected / Reportable."""

    __tablename__ = "segment_baselines"

    segment_id: Mapped[str] = mapped_column(ForeignKey("segments.segment_id"), primary_key=True)
    week_of_year: Mapped[int] = mapped_column(SmallInteger, primary_key=True)
    direction: Mapped[str] = mapped_column(String(10), primary_key=True)
    days_observed: Mapped[int] = mapped_column(Integer)
    days_low: Mapped[int] = mapped_column(Integer)
    mu_p10: Mapped[float] = mapped_column(Float)
    updated_at: Mapped[dt.datetime]

    __table_args__ = (
        CheckConstraint("week_of_year >= 1 AND week_of_year <= 53", name="ck_baseline_week"),
    )


class ApiToken(Base):
    """An API token: its name, scopes and the SHA-256 of its secret (never the secret itself).

    Revoked and expired tokens are kept (they answer "who had access when"); docs/security.md.
    """

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[str] = mapped_column(String(64))  # space-separated, e.g. "read" or "admin read"
    secret_sha256: Mapped[str] = mapped_column(String(64), unique=True)  # hex digest
    created_at: Mapped[dt.datetime]
    last_used_at: Mapped[dt.datetime | None]
    revoked_at: Mapped[dt.datetime | None]
    expires_at: Mapped[dt.datetime | None]
