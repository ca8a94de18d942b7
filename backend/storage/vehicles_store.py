"""Vehicle rows: found or created by (fleet, vehicle_id); frames missing; sensor-health flags."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import ColumnElement, Integer, cast, func, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, aliased

from backend.storage.models import FrameLedgerEntry, FrameLedgerRange, Vehicle, VehicleBoot

_BIGINT_MAX = 2**63 - 1  # frames_missing saturates here rather than overflow the column


def vehicle_pk(session: Session, fleet: str, vehicle_id: str, vehicle_class: str, now: dt.datetime) -> int:
    """The vehicle's primary key, creating its row on first sight (safe against a concurrent worker)."""
    existing = session.scalar(select(Vehicle.id).where(Vehicle.fleet == fleet, Vehicle.vehicle_id == vehicle_id))
    if existing is not None:
        return int(existing)
    insert = postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
    session.execute(
        insert(Vehicle)
        .values(fleet=fleet, vehicle_id=vehicle_id, vehicle_class=vehicle_class, first_seen_at=now, health={})
        .on_conflict_do_nothing(index_elements=["fleet", "vehicle_id"])
    )
    return int(session.scalar(select(Vehicle.id).where(Vehicle.fleet == fleet, Vehicle.vehicle_id == vehicle_id)))


def frames_missing_of(dialect: str, vehicle_pk: ColumnElement[int]) -> ColumnElement[int]:
    """SQL for the frames lost in sequence gaps of a vehicle, over all its boots.

    Per boot: ``max_seq - min_seq + 1 - frames_seen``, where ``frames_seen`` counts the frames the
    ledger accepted (duplicates never) and ``min_seq`` is the lowest seq the ledger holds (its
    per-frame rows, or its compacted ranges once those expire). It is derived from what the
    database holds, not from any worker's memory, so it is the same after an ingest restart and
    over several workers, and a late frame that fills a gap lowers it. Frames before the first
    one received (a boot the backend first saw mid-way) are not counted.

    Parameters
    ----------
    dialect
        ``"postgresql"`` or ``"sqlite"`` (``LEAST`` vs the scalar two-argument ``min``).
    vehicle_pk
        The column or value that names the vehicle, e.g. ``Vehicle.id`` (correlated).

    Returns
    -------
    ColumnElement
        A scalar subquery (0 for a vehicle without accepted frames).
    """
    boot = aliased(VehicleBoot)
    first_entry = (
        select(func.min(FrameLedgerEntry.seq))
        .where(FrameLedgerEntry.vehicle_pk == boot.vehicle_pk, FrameLedgerEntry.boot_id == boot.boot_id)
        .scalar_subquery()
    )
    first_range = (
        select(func.min(FrameLedgerRange.seq_first))
        .where(FrameLedgerRange.vehicle_pk == boot.vehicle_pk, FrameLedgerRange.boot_id == boot.boot_id)
        .scalar_subquery()
    )
    least = func.least if dialect == "postgresql" else func.min
    # SQLite's min() is NULL when either side is: coalesce each side with the other first.
    first = least(func.coalesce(first_entry, first_range), func.coalesce(first_range, first_entry))
    # A boot row without ledger rows cannot happen (both are written in one transaction): count 0.
    first = func.coalesce(first, boot.max_seq - (boot.frames_seen - 1))
    # Grouped so that no step leaves BIGINT (seq reaches 2**63 - 1), and the sum saturates there:
    # SQLite's sum() raises on overflow (total() is a float, exact below 2**53), PostgreSQL's is numeric.
    per_boot = (boot.max_seq - first) - (boot.frames_seen - 1)
    if dialect == "postgresql":
        total = func.least(func.coalesce(func.sum(per_boot), 0), _BIGINT_MAX)
    else:
        total = cast(func.min(func.total(per_boot), _BIGINT_MAX), Integer)
    return select(total).where(boot.vehicle_pk == vehicle_pk).scalar_subquery()


def refresh_frames_missing(session: Session, pk: int) -> None:
    """Recompute ``vehicles.frames_missing`` of one vehicle from its boots and ledger."""
    dialect = session.get_bind().dialect.name
    session.execute(update(Vehicle).where(Vehicle.id == pk).values(frames_missing=frames_missing_of(dialect, Vehicle.id)))


def load_health(session: Session, pk: int) -> dict[str, Any]:
    """The vehicle's stored sensor-health flags ({} when never assessed)."""
    health = session.scalar(select(Vehicle.health).where(Vehicle.id == pk))
    return health if isinstance(health, dict) else {}
