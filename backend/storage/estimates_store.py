"""Writing estimates, passes and the rollups they feed, in one transaction per batch.

A pass is stored when it has ended, together with the estimates that refer to it, and the
segment × hour and segment × day rollups are updated at once from the same numbers, so the maps
never show a pass that is half counted (the running sums behind the seasonal map,
``rollup_cumulative``, in the same transaction). Estimates that match no segment (off the map) are
stored without a pass. The live path stores every estimate at once (:func:`store_estimates`,
for its latency) and only links it to its pass when the pass ends. Rollup rows are read ``FOR UPDATE`` on PostgreSQL, so two ingest workers
adding passes to the same segment serialise instead of losing a count.
"""

from __future__ import annotations

import datetime as dt
import math
from collections import defaultdict
from collections.abc import Sequence
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import func, insert, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import histogram, rollup_cumulative
from backend.storage.models import Estimate, Pass as PassRow, SegmentDayRollup, SegmentHourRollup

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
    rows = [_estimate_row(r, vehicle_pk, None, None) for r in records if math.isfinite(r.mu)]
    if rows:
        session.execute(insert(Estimate), rows)
    return len(rows)


def store_estimates(session: Session, vehicle_pk: int, placed: Sequence[tuple[EstimateRecord, str | None]]) -> int:
    """Per-second estimates as they are made, each with its segment (or none: off the map).

    The live path stores an estimate in the batch of the frame that completes it, so that its
    latency is not the length of a pass; :func:`store_pass` links it to its pass once the pass
    has ended (``estimates_stored=True``). One multi-row insert for the lot.
    """
    rows = [_estimate_row(r, vehicle_pk, segment_id, None) for r, segment_id in placed if math.isfinite(r.mu)]
    if rows:
        session.execute(insert(Estimate), rows)
    return len(rows)


def store_pass(session: Session, vehicle_pk: int, p: Pass, zone: ZoneInfo, low_threshold: float,
               *, estimates_stored: bool = False) -> int | None:
    """Store one ended pass, its estimates, and its share of the rollups; returns the pass id.

    With ``estimates_stored`` the estimates are already in the table (:func:`store_estimates`)
    and are only linked to the pass: the vehicle's estimates on this segment and direction
    between entry and exit that belong to no pass yet.
    """
    valid = p.valid()
    if not valid:
        return None
    mus = np.array([r.mu for r in valid])
    local_day = _utc(p.entered_ns).astimezone(zone).date()
    row = PassRow(
        vehicle_pk=vehicle_pk, segment_id=p.segment_id, direction=p.direction,
        entered_at=_utc(p.entered_ns), left_at=_utc(p.left_ns), local_day=local_day, n_obs=len(valid),
        mu_median=float(np.median(mus)), mu_min=float(mus.min()),
        mu_model=_finite_or_none(p.median("model")), mu_direct=_finite_or_none(p.median("direct")),
        mu_mm=_finite_or_none(p.median("mm")), confidence=float(np.mean([r.confidence for r in valid])),
        speed_mps=float(np.nanmean([r.speed_mps for r in valid])), calibration_id=valid[0].calibration_id,
    )
    session.add(row)
    session.flush()
    if estimates_stored:
        session.execute(
            update(Estimate)
            .where(Estimate.vehicle_pk == vehicle_pk, Estimate.time.between(row.entered_at, row.left_at),
                   Estimate.segment_id == p.segment_id, Estimate.direction == p.direction, Estimate.pass_id.is_(None))
            .values(pass_id=row.id)
        )
    else:
        session.execute(insert(Estimate), [_estimate_row(r, vehicle_pk, p.segment_id, row.id) for r in valid])
    _add_to_rollups(session, vehicle_pk, p.segment_id, p.direction, valid, zone, low_threshold)
    return row.id


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _locked(session: Session, model: type, key: dict, empty: dict) -> object:
    """The row for ``key``, created empty if missing, locked for this transaction.

    Insert-if-absent first (``ON CONFLICT DO NOTHING``), then ``SELECT … FOR UPDATE``: two workers
    adding the first pass of a segment-hour at the same moment both end up incrementing one row
    instead of one of them failing on the primary key.
    """
    dialect = session.get_bind().dialect.name
    insert_ = postgresql.insert if dialect == "postgresql" else sqlite.insert
    session.execute(insert_(model).values(**key, **empty).on_conflict_do_nothing())
    query = select(model).filter_by(**key)
    if dialect == "postgresql":
        query = query.with_for_update()
    return session.scalars(query).one()


def _empty_hist() -> bytes:
    return histogram.encode(np.zeros(histogram.N_BINS, dtype=np.uint32))


def _add_to_rollups(
    session: Session, vehicle_pk: int, segment_id: str, direction: str, records: Sequence[EstimateRecord],
    zone: ZoneInfo, low_threshold: float,
) -> None:
    by_hour: dict[tuple[dt.date, int], list[float]] = defaultdict(list)
    for r in records:
        local = _utc(r.time_ns).astimezone(zone)
        by_hour[(local.date(), local.hour)].append(r.mu)
    entered = _utc(records[0].time_ns).astimezone(zone)
    now = dt.datetime.now(dt.UTC)
    for rollup_direction in (direction, "both"):
        days: dict[dt.date, list[float]] = defaultdict(list)
        for (day, hour), mus in sorted(by_hour.items()):
            days[day].extend(mus)
            counts = histogram.counts_of(mus)
            first_hour = (day, hour) == (entered.date(), entered.hour)
            key = {"segment_id": segment_id, "local_day": day, "hour": hour, "direction": rollup_direction}
            row = _locked(session, SegmentHourRollup, key, {"n_obs": 0, "n_passes": 0, "mu_min": math.inf, "mu_hist": _empty_hist()})
            row.n_obs += len(mus)
            row.n_passes += int(first_hour)
            row.mu_min = min(row.mu_min, min(mus))
            row.mu_hist = histogram.encode(histogram.decode(row.mu_hist) + counts)
        session.flush()
        for day, mus in days.items():
            _update_day(session, segment_id, day, rollup_direction, mus, day == entered.date(), low_threshold, now)


def _update_day(session: Session, segment_id: str, day: dt.date, direction: str, mus: list[float],
                counts_pass: bool, low_threshold: float, now: dt.datetime) -> None:
    key = {"segment_id": segment_id, "local_day": day, "direction": direction}
    counts = histogram.counts_of(mus)
    row = _locked(session, SegmentDayRollup, key, {"n_obs": 0, "n_passes": 0, "n_vehicles": 0, "mu_min": math.inf, "mu_p10": 0.0,
                                                   "mu_median": 0.0, "low_hours": 0, "mu_hist": _empty_hist(), "updated_at": now})
    merged = histogram.decode(row.mu_hist) + counts
    new_day = row.n_obs == 0  # created empty just now by _locked
    was_low = not new_day and row.mu_p10 < low_threshold
    row.n_obs += len(mus)
    row.n_passes += int(counts_pass)
    row.mu_min = min(row.mu_min, min(mus))
    row.mu_hist = histogram.encode(merged)
    row.mu_p10 = histogram.quantile(merged, 0.1)
    row.mu_median = histogram.quantile(merged, 0.5)
    row.updated_at = now
    vehicles = select(func.count(func.distinct(PassRow.vehicle_pk))).where(PassRow.segment_id == segment_id, PassRow.local_day == day)
    if direction != "both":
        vehicles = vehicles.where(PassRow.direction == direction)
    row.n_vehicles = int(session.scalar(vehicles) or 0)
    hours = session.execute(
        select(SegmentHourRollup.hour, SegmentHourRollup.mu_hist).filter_by(segment_id=segment_id, local_day=day, direction=direction)
    )
    row.low_hours = sum(1 << hour for hour, blob in hours if histogram.quantile(histogram.decode(blob), 0.1) < low_threshold)
    session.flush()
    rollup_cumulative.add_day(session, segment_id, direction, day, counts, new_day, int(row.mu_p10 < low_threshold) - int(was_low),
                              low_threshold)
