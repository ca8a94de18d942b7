"""Backfilling days of history for a simulated fleet: generate each day on a process pool, write it
in one transaction per day.

A day is written whole or not at all, and a day that already has rollups on the fleet's lines is
skipped, so an interrupted or repeated backfill never counts anything twice.
"""

from __future__ import annotations

import datetime as dt
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from backend.fleet.backfill.aggregate import BOTH, DayBatch, DaySeconds, SegmentTable, summarise
from backend.fleet.backfill.diagram import vehicle_day
from backend.fleet.backfill.library import ESTIMATOR_COLUMNS, TemplateLibrary
from backend.fleet.backfill.synthesis import estimates, seen_mu, true_mu
from backend.fleet.vehicles import SimulatedVehicle
from backend.network.model import TrackLine
from backend.storage import bulk_store, histogram, rollup_cumulative
from backend.storage.vehicles_store import vehicle_pk
from estimator.estimation.bands import BAND_NAMES

ESTIMATOR_LAG_S = 5  # after a layover the estimators restart: no estimate for the first seconds of a trip
DIRECTION_NAMES = ("increasing", "decreasing", "both")


class BackfillError(ValueError):
    """The database cannot take the backfill (one line)."""


@dataclass(frozen=True)
class FleetPlan:
    """What every worker needs to generate a day (picklable)."""

    vehicles: tuple[tuple[str, str, TrackLine, str], ...]  # (vehicle_id, class, line, first direction)
    line_ids: tuple[str, ...]
    segments: SegmentTable
    library: TemplateLibrary
    timezone: str
    low_threshold: float
    seed: int
    raw_from: dt.date  # per-second estimates are kept from this day on (raw retention)


@dataclass
class BackfillSummary:
    first_day: dt.date
    last_day: dt.date
    days_written: int = 0
    days_skipped: int = 0
    vehicles: int = 0
    passes: int = 0
    estimates: int = 0
    hour_rollups: int = 0
    day_rollups: int = 0
    running_sum_rows: int = 0  # rollup_segment_cumulative rows rebuilt
    seconds: float = 0.0


def day_range(days: int, zone: ZoneInfo, today: dt.date | None = None) -> tuple[dt.date, dt.date]:
    """``days`` local days ending yesterday (live data continues from today)."""
    today = today or dt.datetime.now(zone).date()
    last = today - dt.timedelta(days=1)
    return last - dt.timedelta(days=days - 1), last


def generate_day(plan: FleetPlan, day: dt.date) -> DayBatch:
    """Every vehicle's estimates of ``day``, summarised (the worker's job)."""
    zone = ZoneInfo(plan.timezone)
    parts: list[dict[str, np.ndarray]] = []
    for index, (_, vehicle_class, line, direction) in enumerate(plan.vehicles):
        rng = np.random.default_rng([plan.seed, index, day.toordinal()])
        track = vehicle_day(line, direction if day.toordinal() % 2 == 0 else _other(direction), day, zone, rng)
        if track.time_ns.size == 0:
            continue
        seen = seen_mu(true_mu(line.line_id, day, zone, track), track.trip_starts)
        est = estimates(plan.library, vehicle_class, track, seen, rng)
        trip_start = np.asarray(track.trip_starts, dtype=np.int64)[track.trip]
        keep = (np.arange(track.time_ns.size) - trip_start >= ESTIMATOR_LAG_S) & np.isfinite(est.mu)
        class_index = plan.library.class_index(vehicle_class)
        parts.append({
            "time_ns": track.time_ns[keep], "vehicle": np.full(int(keep.sum()), index), "line": np.full(int(keep.sum()), plan.line_ids.index(line.line_id)),
            "segment": plan.segments.find(line.line_id, track.chainage_m[keep]), "chainage_m": track.chainage_m[keep],
            "increasing": track.increasing[keep], "trip": track.trip[keep].astype(np.int64), "hour": track.local_hour[keep].astype(np.int64),
            "speed_mps": track.speed_mps[keep], "mu": est.mu[keep], "confidence": est.confidence[keep], "band": est.band[keep],
            "calibration": np.full(int(keep.sum()), class_index),
            **{f"est_{name}": est.per_estimator[name][keep] for name in ESTIMATOR_COLUMNS},
        })
    joined = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]} if parts else None
    if joined is None:
        empty = np.zeros(0)
        joined = {k: empty.astype(np.int64) for k in ("time_ns", "vehicle", "line", "segment", "trip", "hour", "calibration")}
        joined.update({k: empty for k in ("chainage_m", "speed_mps", "mu", "confidence", *(f"est_{n}" for n in ESTIMATOR_COLUMNS))})
        joined.update(increasing=empty.astype(bool), band=empty.astype(np.int8))
    seconds = DaySeconds(
        **{k: v for k, v in joined.items() if not k.startswith("est_")},
        per_estimator={name: joined[f"est_{name}"] for name in ESTIMATOR_COLUMNS},
    )
    return summarise(seconds, len(plan.vehicles), plan.low_threshold, with_estimates=day >= plan.raw_from)


def _other(direction: str) -> str:
    return "decreasing" if direction == "increasing" else "increasing"


_PLAN: FleetPlan | None = None


def _init_worker(plan: FleetPlan) -> None:
    global _PLAN
    _PLAN = plan


def _worker_day(ordinal: int) -> DayBatch:
    assert _PLAN is not None, "worker not initialised"
    return generate_day(_PLAN, dt.date.fromordinal(ordinal))


def check_network(session: Session, vehicles: Sequence[SimulatedVehicle]) -> list[tuple[str, str, float, float]]:
    """The segments of the fleet's lines; refuses a database that lacks any of the lines."""
    line_ids = sorted({v.line.line_id for v in vehicles})
    rows = bulk_store.segments_on(session, line_ids)
    missing = sorted(set(line_ids) - {r[1] for r in rows})
    if missing:
        raise BackfillError(f"the database has no segments on line {', '.join(missing)}: import the network first ('adhesion network import FILE')")
    return rows


def make_plan(session: Session, vehicles: Sequence[SimulatedVehicle], library: TemplateLibrary, *, timezone: str,
              low_threshold: float, seed: int, raw_from: dt.date) -> FleetPlan:
    line_ids = tuple(sorted({v.line.line_id for v in vehicles}))
    rows = check_network(session, vehicles)
    for v in vehicles:
        if v.vehicle_class not in library.spec.vehicle_classes:
            raise BackfillError(f"the template library has no vehicle class {v.vehicle_class}")
    return FleetPlan(tuple((v.vehicle_id, v.vehicle_class, v.line, v.direction) for v in vehicles), line_ids,
                     SegmentTable.from_rows(rows), library, timezone, low_threshold, seed, raw_from)


def backfill(
    sessions: sessionmaker[Session], vehicles: Sequence[SimulatedVehicle], library: TemplateLibrary, *, fleet: str,
    first_day: dt.date, last_day: dt.date, timezone: str, low_threshold: float, raw_retention_days: int, seed: int = 1,
    workers: int | None = None, today: dt.date | None = None, progress: Callable[[dt.date, DayBatch | None, BackfillSummary], None] | None = None,
) -> BackfillSummary:
    """Generate and store every day from ``first_day`` to ``last_day`` that has no data yet."""
    started = time.perf_counter()
    summary = BackfillSummary(first_day, last_day, vehicles=len(vehicles))
    today = today or dt.datetime.now(ZoneInfo(timezone)).date()
    now = dt.datetime.now(dt.UTC)
    with sessions() as session, session.begin():
        plan = make_plan(session, vehicles, library, timezone=timezone, low_threshold=low_threshold, seed=seed,
                         raw_from=today - dt.timedelta(days=raw_retention_days))
        filled = bulk_store.filled_days(session, plan.line_ids, first_day, last_day)
        pks = [vehicle_pk(session, fleet, vid, cls, now) for vid, cls, _, _ in plan.vehicles]
    all_days = [first_day + dt.timedelta(days=k) for k in range((last_day - first_day).days + 1)]
    todo = [d for d in all_days if d not in filled]
    raw_days = [d for d in todo if d >= plan.raw_from]
    if raw_days:  # a local day's service hours fall within the UTC days either side of it
        with sessions() as session, session.begin():
            bulk_store.prepare_estimate_days(session, raw_days[0] - dt.timedelta(days=1), raw_days[-1] + dt.timedelta(days=1))
    for day in sorted(filled):
        summary.days_skipped += 1
        if progress:
            progress(day, None, summary)
    for day, batch in _generated(plan, todo, workers):
        with sessions() as session, session.begin():
            _write_day(session, plan, pks, day, batch, now, summary)
        summary.days_written += 1
        summary.seconds = time.perf_counter() - started
        if progress:
            progress(day, batch, summary)
    # The seasonal map reads running sums of the day rows; bulk writers rebuild them afterwards
    # (rollup_cumulative). Only segments whose sums lag their day rows: a re-run writes nothing.
    with sessions() as session, session.begin():
        stale = bulk_store.segments_without_running_sums(session, plan.line_ids)
        if stale:
            summary.running_sum_rows = rollup_cumulative.rebuild(session, low_threshold, stale)
    summary.seconds = time.perf_counter() - started
    return summary


def _generated(plan: FleetPlan, days: list[dt.date], workers: int | None):  # type: ignore[no-untyped-def]
    """(day, batch) in day order; days are generated ahead on a pool, a few at a time (memory)."""
    n = max(1, workers if workers is not None else (os.cpu_count() or 1))
    if n == 1 or len(days) <= 1:
        for day in days:
            yield day, generate_day(plan, day)
        return
    with ProcessPoolExecutor(n, initializer=_init_worker, initargs=(plan,)) as pool:
        pending: deque[tuple[dt.date, Future[DayBatch]]] = deque()
        queue = list(days)
        while queue or pending:
            while queue and len(pending) < n + 1:
                day = queue.pop(0)
                pending.append((day, pool.submit(_worker_day, day.toordinal())))
            day, future = pending.popleft()
            yield day, future.result()


def _write_day(session: Session, plan: FleetPlan, pks: list[int], day: dt.date, batch: DayBatch, now: dt.datetime,
               summary: BackfillSummary) -> None:
    bulk_store.skip_row_triggers(session)
    segment_ids = np.array(plan.segments.segment_ids, dtype=object)
    pk = np.asarray(pks, dtype=np.int64)
    calibration_ids = np.array(plan.library.calibration_ids, dtype=object)
    p = batch.passes
    ids = bulk_store.reserve_pass_ids(session, p["n_obs"].size)
    summary.passes += bulk_store.insert_columns(session, "passes", {
        "id": ids, "vehicle_pk": pk[p["vehicle"]], "segment_id": segment_ids[p["segment"]],
        "direction": np.where(p["increasing"], "increasing", "decreasing").astype(object), "entered_at": _times(p["entered_ns"]),
        "left_at": _times(p["left_ns"]), "local_day": [day.isoformat()] * ids.size, "n_obs": p["n_obs"], "mu_median": p["mu_median"],
        "mu_min": p["mu_min"], **{f"mu_{n}": p[f"mu_{n}"] for n in ESTIMATOR_COLUMNS}, "confidence": p["confidence"],
        "speed_mps": p["speed_mps"], "calibration_id": calibration_ids[p["calibration"]],
    })
    summary.hour_rollups += int(batch.hour_rollups["n_obs"].size)  # folded into the day rows below
    d = batch.day_rollups
    summary.day_rollups += bulk_store.insert_columns(session, "rollup_segment_day", {
        "segment_id": segment_ids[d["segment"]], "local_day": [day.isoformat()] * d["n_obs"].size,
        "direction": np.array(DIRECTION_NAMES, dtype=object)[d["direction"]], "n_obs": d["n_obs"], "n_passes": d["n_passes"],
        "n_vehicles": d["n_vehicles"], "mu_min": d["mu_min"], "mu_p10": d["mu_p10"], "mu_median": d["mu_median"],
        "low_hours": d["low_hours"], "mu_hist": [histogram.encode(row) for row in d["hist"]],
        "observed_hours": d["observed_hours"], "hour_stats": list(d["hour_stats"]),
        "updated_at": np.full(d["n_obs"].size, np.datetime64(now.replace(tzinfo=None), "us")),
    })
    e = batch.estimates
    if e is not None:
        placed = e["segment"] >= 0
        summary.estimates += bulk_store.insert_columns(session, "estimates", {
            "time": _times(e["time_ns"]), "vehicle_pk": pk[e["vehicle"]],
            "segment_id": np.where(placed, segment_ids[np.maximum(e["segment"], 0)], None),
            "line_id": np.array(plan.line_ids, dtype=object)[e["line"]], "chainage_m": e["chainage_m"],
            "direction": np.where(e["increasing"], "increasing", "decreasing").astype(object),
            "pass_id": np.where(placed, ids[np.maximum(e["pass_index"], 0)] if ids.size else 0, None).astype(object),
            "speed_mps": e["speed_mps"], "mu": e["mu"], "confidence": e["confidence"],
            **{f"mu_{n}": e[f"mu_{n}"] for n in ESTIMATOR_COLUMNS}, "band": np.array(BAND_NAMES, dtype=object)[e["band"]],
            "calibration_id": calibration_ids[e["calibration"]],
        })


def _times(ns: np.ndarray) -> np.ndarray:
    return (np.asarray(ns, dtype=np.int64) // 1000).astype("datetime64[us]")


__all__ = ["BOTH", "BackfillError", "BackfillSummary", "FleetPlan", "backfill", "check_network", "day_range", "generate_day", "make_plan"]
