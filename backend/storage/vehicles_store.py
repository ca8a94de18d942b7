"""Vehicle rows: found or created by (fleet, vehicle_id); counters, boots and frames missing;
sensor-health flags. The ingest batch writes counters and boots of all its vehicles with one
statement each (:func:`add_counters`, :func:`note_boots`)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Boolean, ColumnElement, Integer, bindparam, case, cast, func, select, true, tuple_, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, aliased

from backend.storage.key_sets import per_dialect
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


def find_vehicle_pks(session: Session, keys: Sequence[tuple[str, str]]) -> dict[tuple[str, str], int | None]:
    """The primary keys of vehicles by (fleet, vehicle_id); None for one not in the database."""
    found: dict[tuple[str, str], int | None] = dict.fromkeys(keys)
    for start in range(0, len(keys), 400):
        chunk = list(keys[start:start + 400])
        rows = session.execute(select(Vehicle.fleet, Vehicle.vehicle_id, Vehicle.id).where(tuple_(Vehicle.fleet, Vehicle.vehicle_id).in_(chunk)))
        found.update({(fleet, vehicle_id): int(pk) for fleet, vehicle_id, pk in rows})
    return found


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


def refresh_frames_missing_many(session: Session, pks: Sequence[int]) -> None:
    """:func:`refresh_frames_missing` of several vehicles, in one statement run over them."""
    if pks:
        session.execute(_refresh_missing(session)[1], [{"k_id": pk} for pk in pks])


_refresh_missing = per_dialect(lambda dialect: update(_VEHICLES).where(_VEHICLES.c.id == bindparam("k_id"))
                               .values(frames_missing=frames_missing_of(dialect, _VEHICLES.c.id)))


@dataclass(frozen=True, slots=True)
class CounterUpdate:
    """What one ingest batch did for one vehicle: counter increments and, if it had frames, where it was last."""

    pk: int
    accepted: int
    duplicate: int
    conflict: int
    off_map: int
    last_frame_at: dt.datetime | None = None  # None: no frame accepted (the last_* columns stay)
    last_lat: float | None = None
    last_lon: float | None = None
    last_line_id: str | None = None  # None with ``placed`` False: not placed in this batch (stays)
    last_chainage_m: float | None = None
    placed: bool = False


def _kept_unless(flag: str, value: str, column):  # type: ignore[no-untyped-def]
    """``value`` where the bound ``flag`` is true, else the column's current value."""
    return case((bindparam(flag, type_=Boolean()) == true(), bindparam(value, type_=column.type)), else_=column)


_VEHICLES = Vehicle.__table__
_V = _VEHICLES.c
_ADD_COUNTERS = (
    update(_VEHICLES)
    .where(_V.id == bindparam("k_id"))
    .values(
        frames_accepted=_V.frames_accepted + bindparam("d_accepted"),
        frames_duplicate=_V.frames_duplicate + bindparam("d_duplicate"),
        frames_conflict=_V.frames_conflict + bindparam("d_conflict"),
        frames_off_map=_V.frames_off_map + bindparam("d_off_map"),
        last_frame_at=_kept_unless("has_last", "v_last_frame_at", _V.last_frame_at),
        last_lat=_kept_unless("has_last", "v_last_lat", _V.last_lat),
        last_lon=_kept_unless("has_last", "v_last_lon", _V.last_lon),
        last_line_id=_kept_unless("placed", "v_last_line_id", _V.last_line_id),
        last_chainage_m=_kept_unless("placed", "v_last_chainage_m", _V.last_chainage_m),
    )
)


def add_counters(session: Session, updates: Sequence[CounterUpdate]) -> None:
    """Each vehicle's counters and last position after a batch, in one statement run over them
    (in the order given: sorted by the caller, so that workers lock vehicle rows in one order)."""
    if not updates:
        return
    session.execute(_ADD_COUNTERS, [
        {"k_id": u.pk, "d_accepted": u.accepted, "d_duplicate": u.duplicate, "d_conflict": u.conflict, "d_off_map": u.off_map,
         "has_last": u.last_frame_at is not None, "v_last_frame_at": u.last_frame_at, "v_last_lat": u.last_lat, "v_last_lon": u.last_lon,
         "placed": u.placed, "v_last_line_id": u.last_line_id, "v_last_chainage_m": u.last_chainage_m}
        for u in updates
    ])


def note_boots(session: Session, boots: Sequence[tuple[int, str, int, int]], now: dt.datetime) -> None:
    """Boots seen in a batch: (vehicle_pk, boot_id, highest seq, frames seen), one upsert run over them.

    A worker taking over a vehicle mid-boot must not fail on the other worker's row: the highest
    seq is the greater of the two, the frames seen add up.
    """
    if not boots:
        return
    session.execute(_note_boots(session)[1], [{"vehicle_pk": pk, "boot_id": boot_id, "first_seen_at": now, "max_seq": top, "frames_seen": n}
                                              for pk, boot_id, top, n in boots])


_BOOTS = VehicleBoot.__table__


def _boots_upsert(dialect: str):  # type: ignore[no-untyped-def]
    """The boots' upsert on ``dialect``: Core, not the ORM entity (no per-row bookkeeping)."""
    postgres = dialect == "postgresql"
    insert = (postgresql.insert if postgres else sqlite.insert)(_BOOTS)
    greatest = func.greatest if postgres else func.max  # SQLite: the two-argument (scalar) max
    return insert.on_conflict_do_update(
        index_elements=["vehicle_pk", "boot_id"],
        set_={"max_seq": greatest(_BOOTS.c.max_seq, insert.excluded.max_seq),
              "frames_seen": _BOOTS.c.frames_seen + insert.excluded.frames_seen},
    )


_note_boots = per_dialect(_boots_upsert)


def plausible_seqs(session: Session, pk: int, seqs: Sequence[tuple[str, int]]) -> list[tuple[str, int]]:
    """The rejected (boot, seq) that lie within a known boot's run, or extend it by one at a time.

    A rejected frame's seq may be as damaged as its content: one far beyond its boot would open
    a gap of frames never sent. Within the run it fills a gap (or duplicates a frame stored); the
    next seq after the run is the frame that came next.
    """
    boots = sorted({boot_id for boot_id, _ in seqs})
    top = dict(session.execute(select(VehicleBoot.boot_id, VehicleBoot.max_seq)
                               .where(VehicleBoot.vehicle_pk == pk, VehicleBoot.boot_id.in_(boots))).all())
    out = []
    for boot_id, seq in sorted(set(seqs)):
        if boot_id in top and seq <= top[boot_id] + 1:
            out.append((boot_id, seq))
            top[boot_id] = max(top[boot_id], seq)
    return out
