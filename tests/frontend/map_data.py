"""A database with known and realistic-looking data for the web map's browser tests and screenshots.

Two kinds of data, both written through the storage layer:

- a few **known segments** (``KNOWN``) with real passes (``estimates_store.store_pass``: passes,
  estimates and rollups exactly as ingest writes them), whose bands and statuses the tests check;
- **every other segment** of the demo network, with hour and day rollups generated in bulk from a
  simple μ model: dry rail μ ≈ 0.3, a dawn dip (dew, 05–09 h), and leaf contamination at the
  traction-gel sites in autumn (the sites the railway treats are where adhesion is usually low),
  plus a few low patches that are *not* usual there (reportable).

Vehicles get last positions and recent per-second estimates (frames/s in the KPI strip, a week
ago too). Nothing here draws random numbers from the clock: one seed, one result.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass
from importlib import resources
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import func, insert, select, update

from backend.network.files import read_network_file
from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import histogram, hour_stats, migrate, network_store, rollup_cumulative
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.estimates_store import store_pass, store_unplaced
from backend.storage.models import Estimate, Segment, SegmentDayRollup, Vehicle
from backend.storage.vehicles_store import vehicle_pk

LONDON = ZoneInfo("Europe/London")
THRESHOLD = 0.09
SERVICE_HOURS = tuple(range(5, 24))  # trains run 05:00–23:59
FLEET = "chiltern"


@dataclass(frozen=True, slots=True)
class KnownSegment:
    """A segment with real passes of known μ on the map day (local times, hour, μ per estimate)."""

    segment_id: str
    band: str  # band of the day's p10 (reference-values.md)
    status: str  # against last year's baseline
    passes: tuple[tuple[str, int, int, tuple[float, ...]], ...]  # (vehicle, hour, minute, μ per second)
    last_year_mu: float | None  # μ of the five baseline days last year (None: no history)


KNOWN = (
    KnownSegment("NAJ2:0010000-0010200", "extreme", "reportable",
                 (("V101", 6, 10, (0.020, 0.022, 0.024, 0.021, 0.020, 0.023)), ("V102", 7, 25, (0.025, 0.022, 0.024, 0.026))), None),
    KnownSegment("NAJ2:0010200-0010400", "poor", "expected",
                 (("V101", 6, 10, (0.060, 0.062, 0.061, 0.063, 0.060)), ("V103", 12, 40, (0.065, 0.064, 0.066))), 0.05),
    KnownSegment("NAJ2:0010400-0010600", "excellent", "good",
                 (("V101", 6, 11, (0.30, 0.31, 0.29, 0.30)), ("V103", 12, 41, (0.32, 0.33, 0.31))), 0.3),
)
#: Observed on no day at all: must be drawn as "no data", never as good.
UNOBSERVED = "NAJ2:0010600-0010800"


def local(day: dt.date, hour: int, minute: int = 0, second: int = 0) -> dt.datetime:
    return dt.datetime.combine(day, dt.time(hour, minute, second), tzinfo=LONDON).astimezone(dt.UTC)


def _record(when: dt.datetime, segment: Segment | None, fraction: float, mu: float, vehicle: str, direction: str) -> EstimateRecord:
    chainage = None if segment is None else segment.from_m + fraction * (segment.to_m - segment.from_m)
    return EstimateRecord(
        time_ns=int(when.timestamp() * 1e9), fleet=FLEET, vehicle_id=vehicle, line_id=None if segment is None else segment.line_id,
        chainage_m=chainage, direction=direction, speed_mps=30.0, mu=mu, confidence=0.8, band=None,
        per_estimator={"model": mu * 1.12, "direct": mu * 0.9, "mm": mu * 1.03}, calibration_id="mbv1-test",
    )


def _known_pass(session, segment: Segment, vehicle: str, start: dt.datetime, mus: tuple[float, ...], direction: str = "increasing") -> None:
    pk = vehicle_pk(session, FLEET, vehicle, "mbv1", start)
    n = len(mus)
    p = Pass(segment.segment_id, direction, [
        _record(start + dt.timedelta(seconds=i), segment, (i + 0.5) / n, mu, vehicle, direction) for i, mu in enumerate(mus)
    ])
    store_pass(session, pk, p, LONDON, THRESHOLD)


# --- the bulk μ model -----------------------------------------------------------------------

def _gel_chainages() -> dict[tuple[str, str], np.ndarray]:
    """Chainages of gel sites on the demo network by (line, direction that meets them)."""
    document = json.loads(resources.files("backend.data").joinpath("tga_sites.json").read_text(encoding="utf-8"))
    out: dict[tuple[str, str], list[float]] = {}
    for site in document["sites"]:
        if site["lon"] is None:
            continue
        for direction, tracks in (("increasing", ("Down", "Bi Di")), ("decreasing", ("Up", "Bi Di"))):
            if site["line"] in tracks:
                out.setdefault((site["elr"], direction), []).append(site["chainage_m"])
    return {k: np.array(v) for k, v in out.items()}


def _contamination(day: dt.date) -> float:
    """Railhead contamination at the sites the railway treats, 0…1: leaf fall peaks in early
    November; through the treatment season (October–February) mulch, frost and damp keep it up."""
    peak = dt.date(day.year if day.month >= 6 else day.year - 1, 11, 5)
    leaf = math.exp(-(((day - peak).days) / 28.0) ** 2)
    season = 0.6 if day.month in (10, 11, 12, 1, 2) else 0.1
    return float(max(leaf, season))


def _dew(hours: np.ndarray) -> np.ndarray:
    """Dawn dip factor on μ, by local hour."""
    return 1.0 - 0.5 * np.exp(-(((hours - 6.5) / 1.3) ** 2))


def _hist_rows(mu: np.ndarray, n_obs: np.ndarray, sigma: float = 0.12) -> np.ndarray:
    """Histogram counts (rows × bins) of log-normal μ around ``mu`` with ``n_obs`` estimates."""
    from scipy.special import ndtr

    z = (np.log(histogram.EDGES)[None, :] - np.log(mu)[:, None]) / sigma
    cdf = ndtr(z)
    cdf[:, 0], cdf[:, -1] = 0.0, 1.0
    counts = np.floor(np.diff(cdf, axis=1) * n_obs[:, None]).astype(np.int64)
    mode = np.argmax(counts, axis=1)
    counts[np.arange(len(mu)), mode] += n_obs - counts.sum(axis=1)
    return counts.astype(np.uint32)


def _quantile_rows(counts: np.ndarray, q: float) -> np.ndarray:
    """``histogram.quantile`` of each row (rows × bins), vectorised; NaN for an empty row."""
    counts = counts.astype(np.float64)
    total = counts.sum(axis=1)
    cumulative = np.cumsum(counts, axis=1)
    target = q * total
    b = np.minimum((cumulative < target[:, None]).sum(axis=1), histogram.N_BINS - 1)
    rows = np.arange(len(counts))
    below = np.where(b > 0, cumulative[rows, np.maximum(b - 1, 0)], 0.0)
    here = counts[rows, b]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.clip(np.where(here > 0, (target - below) / here, 0.0), 0.0, 1.0)
    log_edges = np.log(histogram.EDGES)
    out = np.exp(log_edges[b] + fraction * (log_edges[b + 1] - log_edges[b]))
    return np.where(total > 0, out, np.nan)


@dataclass
class BulkModel:
    """Per-segment constants of the μ model, for the segments not in ``KNOWN``."""

    ids: list[str]
    dry: np.ndarray  # dry-rail μ
    gel: dict[str, np.ndarray]  # direction → near a gel site that this direction meets
    unusual: np.ndarray  # a low patch today that is not usual here (reportable)

    @classmethod
    def of(cls, segments: list[Segment], seed: int = 7) -> BulkModel:
        rng = np.random.default_rng(seed)
        sites = _gel_chainages()
        mids = np.array([(s.from_m + s.to_m) / 2 for s in segments])
        gel = {}
        for direction in ("increasing", "decreasing"):
            near = np.zeros(len(segments), dtype=bool)
            for i, s in enumerate(segments):
                at = sites.get((s.line_id, direction))
                near[i] = at is not None and bool(np.any(np.abs(at - mids[i]) < 500.0))
            gel[direction] = near
        unusual = np.zeros(len(segments), dtype=bool)
        starts = rng.choice(len(segments), size=12, replace=False)
        for k in starts:  # patches of 3 consecutive segments
            unusual[k:k + 3] = True
        return cls([s.segment_id for s in segments], 0.30 * np.exp(0.12 * rng.standard_normal(len(segments))), gel, unusual)

    def mu(self, day: dt.date, hour: int, direction: str, rng: np.random.Generator, *, today: bool) -> np.ndarray:
        dawn = float(_dew(np.array([hour]))[0]) < 0.8
        contaminated = self.gel[direction] | (self.unusual if today else False)
        factor = np.where(contaminated, 1.0 - 0.9 * _contamination(day) * (1.0 if dawn else 0.6), 1.0)
        mu = self.dry * float(_dew(np.array([hour]))[0]) * factor * np.exp(0.08 * rng.standard_normal(len(self.ids)))
        return np.clip(mu, 0.012, 0.9)


def _bulk_day(session, model: BulkModel, day: dt.date, rng: np.random.Generator, *, hours: tuple[int, ...],
              with_hours: bool, today: bool) -> None:
    """Day rows of every bulk segment for one local day, with their hours if ``with_hours``."""
    n = len(model.ids)
    now = dt.datetime.now(dt.UTC)
    day_counts: dict[str, np.ndarray] = {}
    day_min: dict[str, np.ndarray] = {}
    day_obs: dict[str, np.ndarray] = {}
    day_passes: dict[str, np.ndarray] = {}
    day_low: dict[str, np.ndarray] = {}
    per_dir: dict[str, list] = {"increasing": [], "decreasing": []}
    for hour in hours:
        for direction in ("increasing", "decreasing"):
            passes = rng.poisson(0.9, n) + (rng.random(n) < 0.6)
            mu = model.mu(day, hour, direction, rng, today=today)
            per_dir[direction].append((hour, passes, mu))
    day_hours: dict[str, list[dict[int, hour_stats.HourStats]]] = {d: [{} for _ in range(n)] for d in ("increasing", "decreasing", "both")}
    for direction in ("increasing", "decreasing", "both"):
        total = np.zeros((n, histogram.N_BINS), dtype=np.uint32)
        lowest = np.full(n, np.inf)
        obs = np.zeros(n, dtype=np.int64)
        npass = np.zeros(n, dtype=np.int64)
        low_bits = np.zeros(n, dtype=np.int64)
        for index, hour in enumerate(hours):
            if direction == "both":
                parts = [per_dir[d][index] for d in ("increasing", "decreasing")]
                passes = parts[0][1] + parts[1][1]
                counts = sum(_hist_rows(p[2], p[1] * 7) for p in parts)
                mu_min = np.minimum(np.where(parts[0][1] > 0, parts[0][2], np.inf), np.where(parts[1][1] > 0, parts[1][2], np.inf)) * 0.75
            else:
                _, passes, mu = per_dir[direction][index]
                counts = _hist_rows(mu, passes * 7)
                mu_min = np.where(passes > 0, mu * 0.75, np.inf)
            seen = passes > 0
            total += counts
            lowest = np.minimum(lowest, mu_min)
            obs += passes * 7
            npass += passes
            p10 = np.full(n, np.nan)
            if seen.any():
                p10[seen] = _quantile_rows(counts[seen], 0.1)
            low_bits |= np.where(seen & (p10 < THRESHOLD), 1 << hour, 0)
            if with_hours:
                for i in np.flatnonzero(seen):
                    day_hours[direction][i][hour] = hour_stats.HourStats(
                        int(passes[i] * 7), int(passes[i]), float(mu_min[i]), counts[i].astype(np.int64))
        day_counts[direction], day_min[direction], day_obs[direction] = total, lowest, obs
        day_passes[direction], day_low[direction] = npass, low_bits
    day_rows = []
    for direction in ("increasing", "decreasing", "both"):
        seen = np.flatnonzero(day_obs[direction] > 0)
        p10 = _quantile_rows(day_counts[direction][seen], 0.1)
        median = _quantile_rows(day_counts[direction][seen], 0.5)
        vehicles = np.minimum(day_passes[direction][seen], 1 + (np.arange(len(seen)) % 5))
        day_rows += [
            {"segment_id": model.ids[i], "local_day": day, "direction": direction, "n_obs": int(day_obs[direction][i]),
             "n_passes": int(day_passes[direction][i]), "n_vehicles": int(vehicles[k]), "mu_min": float(day_min[direction][i]),
             "mu_p10": float(p10[k]), "mu_median": float(median[k]), "low_hours": int(day_low[direction][i]),
             "mu_hist": histogram.encode(day_counts[direction][i]), "updated_at": now,
             "observed_hours": hour_stats.mask_of(day_hours[direction][i]), "hour_stats": hour_stats.encode(day_hours[direction][i])}
            for k, i in enumerate(seen)
        ]
    session.connection().execute(insert(SegmentDayRollup.__table__), day_rows)


# --- vehicles -------------------------------------------------------------------------------

REPORTING = 5  # of the eight vehicles, the first five report now; the first four did a week ago


def _vehicles(session, segments: dict[str, Segment], now: dt.datetime) -> None:
    """Eight vehicles with last positions along the network."""
    ordered = sorted(segments.values(), key=lambda s: (s.line_id, s.from_m))
    picks = [ordered[i] for i in np.linspace(40, len(ordered) - 40, 8).astype(int)]
    for k, segment in enumerate(picks):
        pk = vehicle_pk(session, FLEET, f"V{201 + k}", "mbv1" if k % 2 == 0 else "mk3-bt10", now - dt.timedelta(days=30))
        lon, lat = segment.geometry["coordinates"][0]
        session.execute(update(Vehicle).where(Vehicle.id == pk).values(
            last_frame_at=now - dt.timedelta(hours=k + 1), last_lat=lat, last_lon=lon, last_line_id=segment.line_id,
            last_chainage_m=segment.from_m, frames_accepted=100_000 + 977 * k))
    _activity(session, now)


def _activity(session, now: dt.datetime, seconds: int = 180, *, week_ago: bool = True) -> None:
    """The reporting vehicles' last frame just now, and one estimate a second (one per frame) over
    the last ``seconds`` — and over the same window a week ago for the first four."""
    rng = np.random.default_rng(11)
    for k in range(8):
        name = f"V{201 + k}"
        pk = session.scalar(select(Vehicle.id).where(Vehicle.fleet == FLEET, Vehicle.vehicle_id == name))
        windows = ([now] if k < REPORTING else []) + ([now - dt.timedelta(days=7)] if week_ago and k < REPORTING - 1 else [])
        if k < REPORTING:
            session.execute(update(Vehicle).where(Vehicle.id == pk).values(last_frame_at=now - dt.timedelta(seconds=2)))
        for end in windows:
            # Never two estimates of one vehicle in the same second (a refresh continues the run).
            latest = session.scalar(select(func.max(Estimate.time)).where(
                Estimate.vehicle_pk == pk, Estimate.time > end - dt.timedelta(seconds=seconds), Estimate.time <= end))
            start = seconds if latest is None else int((end - latest.replace(tzinfo=latest.tzinfo or dt.UTC)).total_seconds()) - 1
            records = [_record(end - dt.timedelta(seconds=s), None, 0.0, float(0.2 + 0.05 * rng.random()), name, "increasing")
                       for s in range(start, 0, -1)]
            if records:
                store_unplaced(session, pk, records)


def refresh_activity(database_url: str, *, week_ago: bool = False) -> None:
    """Vehicles keep reporting: stamp their last frames and add the last three minutes' estimates
    (and a week ago's, for the comparison, with ``week_ago``)."""
    engine = make_engine(database_url)
    try:
        with transaction(session_factory(engine)) as session:
            _activity(session, dt.datetime.now(dt.UTC), week_ago=week_ago)
    finally:
        engine.dispose()


# --- the whole database ---------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class MapData:
    database_url: str
    day: dt.date  # the map day (today, local)
    known: tuple[KnownSegment, ...]
    segments_total: int


def build(database_url: str, *, day: dt.date | None = None, history_days: tuple[int, ...] = (7,),
          last_year: bool = True, hours: tuple[int, ...] = SERVICE_HOURS, last_year_hours: tuple[int, ...] = (6, 9, 13, 17),
          seed: int = 7) -> MapData:
    """Create and fill a database: the demo network, ``KNOWN`` passes on ``day``, bulk rollups
    for ``day`` (with hours) and for ``day - d`` for each d in ``history_days`` (days only), and
    last year's ±2 days around ``day`` (the baseline behind Expected / Reportable)."""
    now = dt.datetime.now(dt.UTC)
    day = day or now.astimezone(LONDON).date()
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    factory = session_factory(engine)
    rng = np.random.default_rng(seed)
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    with transaction(factory) as session:
        network_store.import_lines(session, lines, 200.0, now)
    with transaction(factory) as session:
        segments = {s.segment_id: s for s in session.scalars(select(Segment).where(Segment.retired.is_(False)))}
        excluded = {k.segment_id for k in KNOWN} | {UNOBSERVED}
        model = BulkModel.of([s for sid, s in sorted(segments.items()) if sid not in excluded], seed)
        _bulk_day(session, model, day, rng, hours=hours, with_hours=True, today=True)
        for back in history_days:
            _bulk_day(session, model, day - dt.timedelta(days=back), rng, hours=hours, with_hours=False, today=False)
        if last_year:
            for shift in range(-2, 3):
                _bulk_day(session, model, day - dt.timedelta(days=365 + shift), rng, hours=last_year_hours, with_hours=False, today=False)
        for known in KNOWN:
            segment = segments[known.segment_id]
            for vehicle, hour, minute, mus in known.passes:
                _known_pass(session, segment, vehicle, local(day, hour, minute), mus)
            if known.last_year_mu is not None:
                for shift in range(5):
                    _known_pass(session, segment, "V101", local(day - dt.timedelta(days=365 + shift), 6, 30), (known.last_year_mu,) * 3)
        _vehicles(session, segments, now)
        rollup_cumulative.rebuild(session, THRESHOLD)  # the bulk days above bypass the live writer's running sums
    engine.dispose()
    return MapData(database_url, day, KNOWN, len(segments))
