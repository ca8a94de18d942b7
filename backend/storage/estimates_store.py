"""Writing estimates, passes and the rollups they feed, in one transaction per batch.

A pass is stored when it has ended, together with the estimates that refer to it, and the
segment × hour and segment × day rollups are updated at once from the same numbers, so the maps
never show a pass that is half counted (the running sums behind the seasonal map,
``rollup_cumulative``, in the same transaction). Estimates that match no segment (off the map) are
stored without a pass. The live path stores every estimate at once (:func:`store_estimates`,
for its latency) and only links it to its pass when the pass ends. The passes of a batch are
written together (:func:`store_passes`, rollups by ``rollup_writes``): a fixed number of
statements per batch. Rollup rows are read ``FOR UPDATE`` on PostgreSQL, so two ingest workers
adding passes to the same segment serialise instead of losing a count.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Sequence
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import bindparam, update
from sqlalchemy.orm import Session

from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import rollup_writes
from backend.storage.models import Estimate, Pass as PassRow

NS = 1_000_000_000


def _utc(time_ns: int) -> dt.datetime:
    return dt.datetime.fromtimestamp(time_ns // 1000 / 1e6, tz=dt.UTC)


def _estimate_row(record: EstimateRecord, vehicle_pk: int, segment_id: str | None, pass_id: int | None) -> dict:
    own = record.per_estimator
    def value(name: str) -> float | None:
        v = own.get(name, math.nan)
        return float(v) if math.isfinite(v) else None
    return {
        "time": _utc(record.time_ns), "vehicle_pk": vehicle_pk, "segment_id": segment_id,
        "line_id": record.line_id, "chainage_m": record.chainage_m, "direction": record.direction,
        "pass_id": pass_id, "speed_mps": record.speed_mps if math.isfinite(record.speed_mps) else 0.0,
        "mu": record.mu, "confidence": record.confidence, "mu_model": value("model"), "mu_direct": value("direct"),
        "mu_mm": value("mm"), "band": record.band or "", "calibration_id": record.calibration_id,
    }


def store_unplaced(session: Session, vehicle_pk: int, records: Sequence[EstimateRecord]) -> int:
    """Estimates that refer to no segment (off the map), kept for the record."""
    return insert_estimate_rows(session, [_estimate_row(r, vehicle_pk, None, None) for r in records if math.isfinite(r.mu)])


def store_estimates(session: Session, vehicle_pk: int, placed: Sequence[tuple[EstimateRecord, str | None]]) -> int:
    """Per-second estimates as they are made, each with its segment (or none: off the map).

    The live path stores an estimate in the batch of the frame that completes it, so that its
    latency is not the length of a pass; :func:`store_passes` links it to its pass once the pass
    has ended (``estimates_stored=True``). One multi-row insert for the lot.
    """
    return insert_estimate_rows(session, estimate_rows(vehicle_pk, placed))


def estimate_rows(vehicle_pk: int, placed: Sequence[tuple[EstimateRecord, str | None]]) -> list[dict]:
    """The rows :func:`store_estimates` writes (estimates with a μ), for a writer that batches vehicles."""
    return [_estimate_row(r, vehicle_pk, segment_id, None) for r, segment_id in placed if math.isfinite(r.mu)]


def insert_estimate_rows(session: Session, rows: Sequence[dict]) -> int:
    if rows:
        session.execute(_ESTIMATES.insert(), list(rows))  # Core: the ORM's per-row bookkeeping is not needed
    return len(rows)


_ESTIMATES = Estimate.__table__
_PASSES = PassRow.__table__
_LINK = (
    update(_ESTIMATES)
    .where(_ESTIMATES.c.vehicle_pk == bindparam("k_vehicle"), _ESTIMATES.c.time.between(bindparam("k_entered"), bindparam("k_left")),
           _ESTIMATES.c.segment_id == bindparam("k_segment"), _ESTIMATES.c.direction == bindparam("k_direction"),
           _ESTIMATES.c.pass_id.is_(None))
    .values(pass_id=bindparam("v_pass"))
)


def store_pass(session: Session, vehicle_pk: int, p: Pass, zone: ZoneInfo, low_threshold: float,
               *, estimates_stored: bool = False) -> int | None:
    """Store one ended pass, its estimates, and its share of the rollups; returns the pass id
    (None: the pass has no valid estimate). :func:`store_passes` with one pass."""
    return store_passes(session, [(vehicle_pk, p)], zone, low_threshold, estimates_stored=estimates_stored)[0]


def store_passes(session: Session, passes: Sequence[tuple[int, Pass]], zone: ZoneInfo, low_threshold: float,
                 *, estimates_stored: bool = False) -> list[int | None]:
    """Store ended passes of any vehicles, their estimates, and their share of the rollups.

    Returns each pass's id, or None for a pass without a valid estimate (not stored). With
    ``estimates_stored`` the estimates are already in the table (:func:`store_estimates`) and
    are only linked to the pass: the vehicle's estimates on this segment and direction between
    entry and exit that belong to no pass yet. A fixed number of statements whatever the number
    of passes (``rollup_writes``).
    """
    ids: list[int | None] = [None] * len(passes)
    kept = [(i, pk, p, p.valid()) for i, (pk, p) in enumerate(passes)]
    kept = [(i, pk, p, valid) for i, pk, p, valid in kept if valid]
    if not kept:
        return ids
    rows = [_pass_row(pk, p, valid, zone) for _i, pk, p, valid in kept]
    new_ids = _insert_passes(session, rows)
    increments = rollup_writes.RollupIncrements()
    links = []
    estimates = []
    for (i, pk, p, valid), row, pass_id in zip(kept, rows, new_ids, strict=True):
        ids[i] = pass_id
        if estimates_stored:
            links.append({"k_vehicle": pk, "k_entered": row["entered_at"], "k_left": row["left_at"], "k_segment": p.segment_id,
                          "k_direction": p.direction, "v_pass": pass_id})
        else:
            estimates.extend(_estimate_row(r, pk, p.segment_id, pass_id) for r in valid)
        increments.add_pass(p.segment_id, p.direction, [_utc(r.time_ns).astimezone(zone) for r in valid], [r.mu for r in valid],
                            pk, (row["local_day"], _utc(p.left_ns).astimezone(zone).date()))
    if links:
        session.execute(_LINK, links)
    insert_estimate_rows(session, estimates)
    rollup_writes.write(session, increments, low_threshold, zone, dt.datetime.now(dt.UTC))
    return ids


_INSERT_PASSES = _PASSES.insert().returning(_PASSES.c.id, sort_by_parameter_order=True)
_INSERT_PASSES_SQLITE = _PASSES.insert().returning(_PASSES.c.id)


def _insert_passes(session: Session, rows: list[dict]) -> list[int]:
    """Insert the pass rows; their ids, in the order of ``rows``.

    PostgreSQL inserts them all with one statement that returns the ids in parameter order.
    SQLAlchemy cannot do that on SQLite (no sentinel it trusts there), and would insert one row
    per statement. But ``passes.id`` is SQLite's rowid (``INTEGER PRIMARY KEY``, no
    ``AUTOINCREMENT``): a multi-row insert gives its rows increasing ids in ``VALUES`` order, the
    ids one-row inserts would have given them, so the ids returned, sorted, are those of the rows
    in order. (The returned order itself is not guaranteed on SQLite.)
    """
    if session.get_bind().dialect.name != "sqlite":
        return [int(pass_id) for pass_id in session.execute(_INSERT_PASSES, rows).scalars()]
    ids = sorted(int(pass_id) for pass_id in session.execute(_INSERT_PASSES_SQLITE, rows).scalars())
    if len(ids) != len(rows) or (ids and ids[-1] - ids[0] != len(ids) - 1):
        raise RuntimeError(f"{len(rows)} passes inserted, ids not consecutive: {ids[:3]}…")
    return ids


def _pass_row(vehicle_pk: int, p: Pass, valid: Sequence[EstimateRecord], zone: ZoneInfo) -> dict:
    mus = np.array([r.mu for r in valid])
    entered = _utc(p.entered_ns)
    return {
        "vehicle_pk": vehicle_pk, "segment_id": p.segment_id, "direction": p.direction,
        "entered_at": entered, "left_at": _utc(p.left_ns), "local_day": entered.astimezone(zone).date(),
        "n_obs": len(valid), "mu_median": float(np.median(mus)), "mu_min": float(mus.min()),
        "mu_model": _finite_or_none(p.median("model")), "mu_direct": _finite_or_none(p.median("direct")),
        "mu_mm": _finite_or_none(p.median("mm")), "confidence": float(np.mean([r.confidence for r in valid])),
        "speed_mps": float(np.nanmean([r.speed_mps for r in valid])), "calibration_id": valid[0].calibration_id,
    }


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
