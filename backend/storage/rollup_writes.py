"""Adding passes to the day rows (with their hours) and running-sum rollups: a handful of statements per batch.

The live worker ends tens of passes per batch, over many segments. Each pass adds to one or two
local hours and one day row per direction (its own and ``both``), and each day row to its
segment's running sums (``rollup_cumulative``). The hours are statistics inside the day row
(``hour_stats``, backend/storage/hour_stats.py), so a day row and its hours are one row. Written
one pass at a time that is some twenty statements a pass; here the increments of the whole batch
are summed per rollup key first, and each table is read and written with one statement over all
its keys (a fixed number per batch, whatever its size). The result is the same as adding the
passes one by one: the rows hold sums, counts, minima and histograms, and the derived fields
(p10, median, vehicles, low hours) are recomputed from the merged rows.

``n_vehicles`` counts the distinct vehicles of the passes on the segment that local day (a pass
is on every day from the one it entered to the one it left). The row keeps that set
(``vehicle_pks``) and a batch adds its passes' vehicles to it, so the work per batch does not
grow with the day's traffic. A row whose set is not known (NULL: new, written by a backfill,
or older than the column) is recounted from the passes table, once. A pass that is also on a
day where it has no estimate (it crossed midnight) does not add to that day's row in this
batch, so it sets that row's set to NULL: the row's next update recounts it, as every update
did before the set was kept.

On PostgreSQL the rows are locked (``SELECT … ORDER BY key FOR UPDATE``, in key order, so two
workers adding to the same segments queue instead of deadlocking) before they are changed.
"""

from __future__ import annotations

import datetime as dt
import math
from collections import defaultdict
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from zoneinfo import ZoneInfo

import numpy as np
import numpy.typing as npt
from sqlalchemy import Row, String, and_, bindparam, func, select, text, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.storage import histogram, hour_stats, rollup_cumulative
from backend.storage.key_sets import key_join, key_params, per_dialect
from backend.storage.models import Pass as PassRow, SegmentCumulativeRollup, SegmentDayRollup

HourKey = tuple[str, dt.date, int, str]  # segment_id, local_day, hour, direction
DayKey = tuple[str, dt.date, str]  # segment_id, local_day, direction


@dataclass
class Increment:
    """What a batch adds to one rollup row."""

    n_obs: int = 0
    n_passes: int = 0
    mu_min: float = math.inf
    counts: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(histogram.N_BINS, dtype=np.int64))

    def add(self, mus: Sequence[float], counts_pass: bool) -> None:
        self.n_obs += len(mus)
        self.n_passes += int(counts_pass)
        self.mu_min = min(self.mu_min, min(mus))
        self.counts += histogram.counts_of(mus)


@dataclass
class RollupIncrements:
    """The batch's additions, per hour key and per day key (each pass in its direction and ``both``)."""

    hours: dict[HourKey, Increment] = field(default_factory=lambda: defaultdict(Increment))
    days: dict[DayKey, Increment] = field(default_factory=lambda: defaultdict(Increment))
    #: The vehicles each day key's passes add (every local day from a pass's entry to its exit).
    vehicles: dict[DayKey, set[int]] = field(default_factory=lambda: defaultdict(set))

    def add_pass(self, segment_id: str, direction: str, local_times: Sequence[dt.datetime], mus: Sequence[float],
                 vehicle_pk: int, days_on: tuple[dt.date, dt.date]) -> None:
        """One pass's valid estimates (local time and μ each, in time order).

        A pass counts once in the hour and the day it entered (interfaces.md §3), and its
        estimates in the hours and days they fall in. ``vehicle_pk`` and ``days_on`` (the local
        days it entered and left) say whose pass it is and on which days it counts as a vehicle.
        """
        day, last = days_on
        while day <= last:
            self.vehicles[(segment_id, day, direction)].add(vehicle_pk)
            self.vehicles[(segment_id, day, "both")].add(vehicle_pk)
            day += _DAY_SPAN
        by_hour: dict[tuple[dt.date, int], list[float]] = defaultdict(list)
        for local, mu in zip(local_times, mus):
            by_hour[(local.date(), local.hour)].append(mu)
        entered = (local_times[0].date(), local_times[0].hour)
        for rollup_direction in (direction, "both"):
            days: dict[dt.date, list[float]] = defaultdict(list)
            for (day, hour), hour_mus in sorted(by_hour.items()):
                days[day].extend(hour_mus)
                self.hours[(segment_id, day, hour, rollup_direction)].add(hour_mus, (day, hour) == entered)
            for day, day_mus in days.items():
                self.days[(segment_id, day, rollup_direction)].add(day_mus, day == entered[0])


def write(session: Session, increments: RollupIncrements, low_threshold: float, zone: ZoneInfo, now: dt.datetime) -> None:
    """Add the increments to the day rows and their hours, then to the running sums.

    The passes themselves must already be in ``passes`` (a day row counts the distinct vehicles
    of the passes that were on the segment that local day, in ``zone``).
    """
    if not increments.days:
        return
    cumulative = _add_days(session, increments.days, increments.hours, increments.vehicles, low_threshold, zone, now)
    _add_running_sums(session, cumulative, low_threshold)


_DAY_KINDS = ("str", "date", "str")  # segment_id, local_day, direction
_SEGMENT_DAY_KINDS = ("str", "date", "datetime", "datetime")  # segment_id, local_day; entered_at from, to
_PAIR_KINDS = ("str", "str")  # segment_id, direction


class _Statements:
    """The reads of a batch on one dialect, built once (compiled once; the keys bound as one value, ``key_sets``)."""

    def __init__(self, dialect: str) -> None:
        postgres = dialect == "postgresql"
        c = _DAY.c
        key_columns = (c.segment_id, c.local_day, c.direction)
        # Locked in key order, Python's (code points), hence ``COLLATE "C"`` on the text columns:
        # two workers lock the rows they share in the same order and cannot wait on each other.
        order = [k.collate("C") if postgres and isinstance(k.type, String) else k for k in key_columns]
        days = (select(c.segment_id, c.local_day, c.direction, c.n_obs, c.n_passes, c.mu_min, c.mu_p10, c.low_hours,
                       c.mu_hist, c.hour_stats, c.vehicle_pks)
                .select_from(key_join(dialect, _DAY, key_columns, _DAY_KINDS)).order_by(*order))
        self.days = days.with_for_update(of=_DAY) if postgres else days
        # The passes of a segment × local day; the bounds on entered_at (its local day of entry
        # lies within them) let the lookup use the index on (segment_id, entered_at).
        self.passes = (select(PassRow.segment_id, PassRow.local_day, PassRow.direction, PassRow.vehicle_pk, PassRow.left_at)
                       .select_from(key_join(dialect, _PASSES, (_PASSES.c.segment_id, _PASSES.c.local_day), _SEGMENT_DAY_KINDS,
                                             within=_PASSES.c.entered_at)))
        k = _CUM.c
        self.later = (select(k.segment_id, k.direction, k.local_day, k.low_threshold, k.mu_hist)
                      .select_from(key_join(dialect, _CUM, (k.segment_id, k.direction), _PAIR_KINDS))
                      .where(k.local_day >= bindparam("first")))
        before = (select(k.segment_id, k.direction, func.max(k.local_day).label("local_day"))
                  .select_from(key_join(dialect, _CUM, (k.segment_id, k.direction), _PAIR_KINDS))
                  .where(k.local_day < bindparam("day")).group_by(k.segment_id, k.direction).subquery())
        self.latest = select(k.segment_id, k.direction, k.days_observed, k.days_low, k.low_threshold, k.mu_hist).join(
            before, and_(k.segment_id == before.c.segment_id, k.direction == before.c.direction, k.local_day == before.c.local_day))
        self.insert_day = (postgresql.insert if postgres else sqlite.insert)(_DAY).on_conflict_do_nothing()


_statements = per_dialect(_Statements)


def _empty_hist() -> bytes:
    return histogram.encode(np.zeros(histogram.N_BINS, dtype=np.uint32))


_DAY = SegmentDayRollup.__table__
_DAY_SPAN = dt.timedelta(days=1)
_PASSES = PassRow.__table__
_DAY_UPDATE = (
    update(_DAY)
    .where(_DAY.c.segment_id == bindparam("k_segment"), _DAY.c.local_day == bindparam("k_day"), _DAY.c.direction == bindparam("k_direction"))
    .values(n_obs=bindparam("v_n_obs"), n_passes=bindparam("v_n_passes"), n_vehicles=bindparam("v_n_vehicles"),
            mu_min=bindparam("v_mu_min"), mu_p10=bindparam("v_mu_p10"), mu_median=bindparam("v_mu_median"),
            low_hours=bindparam("v_low_hours"), mu_hist=bindparam("v_mu_hist"), updated_at=bindparam("v_updated_at"),
            observed_hours=bindparam("v_observed_hours"), hour_stats=bindparam("v_hour_stats"),
            vehicle_pks=bindparam("v_vehicle_pks"))
)
#: A day row whose vehicles a batch could not add (see the module docstring): recounted at its next update.
_DAY_FORGET_VEHICLES = (
    update(_DAY)
    .where(_DAY.c.segment_id == bindparam("k_segment"), _DAY.c.local_day == bindparam("k_day"), _DAY.c.direction == bindparam("k_direction"))
    .values(vehicle_pks=None)
)
#: Vehicle primary keys in a day row: sorted, distinct, little-endian unsigned 32 bit (``vehicles.id`` is an INTEGER).
_VEHICLE_DTYPE = np.dtype("<u4")


def encode_vehicles(pks: Iterable[int]) -> bytes:
    """Vehicle primary keys as ``rollup_segment_day.vehicle_pks`` holds them (sorted, each once)."""
    array = np.unique(np.asarray(pks if isinstance(pks, np.ndarray) else list(pks), dtype=np.int64))
    if array.size and (array[0] < 0 or array[-1] > np.iinfo(_VEHICLE_DTYPE).max):
        raise ValueError(f"vehicle keys {array[0]}…{array[-1]} do not fit in 32 bits")
    return array.astype(_VEHICLE_DTYPE).tobytes()


def decode_vehicles(blob: bytes) -> npt.NDArray[np.int64]:
    """The keys :func:`encode_vehicles` wrote, sorted."""
    return np.frombuffer(blob, dtype=_VEHICLE_DTYPE).astype(np.int64)


@dataclass(frozen=True)
class _DayChange:
    """What one day row's update means for its running sums (``rollup_cumulative.add_day``)."""

    counts: npt.NDArray[np.int64]
    new_day: bool
    low_delta: int


def _add_days(session: Session, increments: dict[DayKey, Increment], hour_increments: dict[HourKey, Increment],
              vehicle_increments: dict[DayKey, set[int]], low_threshold: float, zone: ZoneInfo,
              now: dt.datetime) -> dict[DayKey, _DayChange]:
    keys = sorted(increments)
    dialect, statements = _statements(session)
    session.execute(statements.insert_day, [
        {"segment_id": s, "local_day": d, "direction": r, "n_obs": 0, "n_passes": 0, "n_vehicles": 0, "mu_min": math.inf,
         "mu_p10": 0.0, "mu_median": 0.0, "low_hours": 0, "mu_hist": _empty_hist(), "updated_at": now,
         "observed_hours": 0, "hour_stats": hour_stats.EMPTY}
        for s, d, r in keys
    ])
    # The rows, locked in key order on PostgreSQL (before they are changed).
    rows = session.execute(statements.days, key_params(dialect, keys, _DAY_KINDS)).all()
    vehicles = _vehicles_after(session, rows, vehicle_increments, zone)
    hours_of_day: dict[DayKey, dict[int, Increment]] = defaultdict(dict)
    for (segment_id, day, hour, direction), add in hour_increments.items():
        hours_of_day[(segment_id, day, direction)][hour] = add
    if len(rows) != len(keys):
        raise RuntimeError(f"{len(keys) - len(rows)} day rollup rows vanished while being updated")
    row_keys = [(row.segment_id, row.local_day, row.direction) for row in rows]
    adds = [increments[key] for key in row_keys]
    # All rows at once: stored histograms plus the batch's, their p10 and median, their encoding.
    merged = rollup_cumulative.decode_many([row.mu_hist for row in rows]) + np.stack([add.counts for add in adds])
    p10s = rollup_cumulative.quantile_rows(merged, 0.1).tolist()
    medians = rollup_cumulative.quantile_rows(merged, 0.5).tolist()
    encoded = merged.astype(np.dtype("<u4"))  # histogram.encode of each row
    updates = []
    changes: dict[DayKey, _DayChange] = {}
    for i, (row, key, add) in enumerate(zip(rows, row_keys, adds)):
        new_day = row.n_obs == 0  # created empty just now
        was_low = not new_day and row.mu_p10 < low_threshold
        p10 = p10s[i]
        stats_value, observed, low_hours = _merge_hours(row.hour_stats, int(row.low_hours), hours_of_day.get(key, {}), low_threshold)
        updates.append({"k_segment": key[0], "k_day": key[1], "k_direction": key[2],
                        "v_n_obs": row.n_obs + add.n_obs, "v_n_passes": row.n_passes + add.n_passes,
                        "v_n_vehicles": len(vehicles[key]), "v_vehicle_pks": encode_vehicles(vehicles[key]),
                        "v_mu_min": min(row.mu_min, add.mu_min),
                        "v_mu_p10": p10, "v_mu_median": medians[i], "v_low_hours": low_hours,
                        "v_mu_hist": encoded[i].tobytes(), "v_updated_at": now,
                        "v_observed_hours": observed, "v_hour_stats": stats_value})
        changes[key] = _DayChange(add.counts, new_day, int(p10 < low_threshold) - int(was_low))
    session.execute(_DAY_UPDATE, updates)
    elsewhere = sorted(set(vehicle_increments) - set(increments))  # days a pass is on without an estimate there
    if elsewhere:
        session.execute(_DAY_FORGET_VEHICLES, [{"k_segment": s, "k_day": d, "k_direction": r} for s, d, r in elsewhere])
    return changes


def _vehicles_after(session: Session, rows: Sequence[Row], added: dict[DayKey, set[int]],
                    zone: ZoneInfo) -> dict[DayKey, Collection[int]]:
    """Each day row's vehicles with the batch's: its kept set and the batch's passes' vehicles, or,
    where the row does not know its set, a recount from the passes (the batch's are stored already)."""
    out: dict[DayKey, Collection[int]] = {}
    unknown: list[DayKey] = []
    for row in rows:
        key = (row.segment_id, row.local_day, row.direction)
        if row.vehicle_pks is None:
            unknown.append(key)
        else:
            out[key] = np.union1d(decode_vehicles(row.vehicle_pks), np.fromiter(added.get(key, ()), dtype=np.int64))
    if unknown:
        out.update(_vehicles_of_days(session, unknown, zone))
    return out


def _merge_hours(stored: bytes | None, low_hours: int, adds: dict[int, Increment],
                 low_threshold: float) -> tuple[bytes, int, int]:
    """A day row's ``hour_stats`` with the batch's additions: the new value, its
    ``observed_hours`` and its ``low_hours`` mask after them.

    Only the hours the batch wrote can change their bit (p10 of the merged hour below the
    threshold); the other bits are the row's own. A new hour's p10 is that of its whole
    histogram, as a recount from the hours would give.
    """
    value, observed, merged = hour_stats.merge(
        stored, {hour: hour_stats.HourStats(add.n_obs, add.n_passes, add.mu_min, add.counts) for hour, add in adds.items()})
    if merged:
        written = sorted(merged)
        p10 = rollup_cumulative.quantile_rows(np.stack([merged[hour].counts for hour in written]), 0.1)
        for hour, p in zip(written, p10):
            bit = 1 << hour
            low_hours = low_hours | bit if p < low_threshold else low_hours & ~bit  # NaN (empty) is never low
    return value, observed, low_hours


def _vehicles_of_days(session: Session, keys: Sequence[DayKey], zone: ZoneInfo) -> dict[DayKey, set[int]]:
    """Distinct vehicles that were on each segment that local day (a pass counts on every day
    from the one it entered to the one it left: a pass across midnight is on both), per
    direction and in ``both``, recounted from the passes table."""
    days = {(s, d) for s, d, _ in keys}
    pairs = sorted(days | {(s, d - dt.timedelta(days=1)) for s, d in days})  # a pass entered the day before may end on the day
    seen: dict[DayKey, set[int]] = defaultdict(set)
    dialect, statements = _statements(session)
    # A pass entered on local day d entered between UTC midnight before d - 1 and after d + 1, whatever the zone.
    bounds = {day: (dt.datetime.combine(day - _DAY_SPAN, dt.time(), dt.UTC), dt.datetime.combine(day + 2 * _DAY_SPAN, dt.time(), dt.UTC))
              for day in {d for _, d in pairs}}
    if pairs:
        lookups = [(segment_id, day, *bounds[day]) for segment_id, day in pairs]
        for segment_id, first, direction, vehicle, left_at in session.execute(statements.passes,
                                                                              key_params(dialect, lookups, _SEGMENT_DAY_KINDS)):
            left = (left_at if left_at.tzinfo is not None else left_at.replace(tzinfo=dt.UTC)).astimezone(zone).date()
            day = first
            while day <= left:
                if (segment_id, day) in days:
                    seen[(segment_id, day, direction)].add(vehicle)
                    seen[(segment_id, day, "both")].add(vehicle)
                day += dt.timedelta(days=1)
    return {key: seen.get(key, set()) for key in keys}


_CUM = SegmentCumulativeRollup.__table__
_CUM_UPDATE = (
    update(_CUM)
    .where(_CUM.c.segment_id == bindparam("k_segment"), _CUM.c.direction == bindparam("k_direction"), _CUM.c.local_day == bindparam("k_day"))
    .values(days_low=_CUM.c.days_low + bindparam("v_low_delta"), mu_hist=bindparam("v_mu_hist"))
)


def _add_running_sums(session: Session, changes: dict[DayKey, _DayChange], low_threshold: float) -> None:
    """The day rows' changes into ``rollup_segment_cumulative``.

    The common case (a later pass on a day already observed, the latest day of its segment) is
    one row per segment and direction, changed in one statement for the batch; so is a new day
    after the latest (:func:`_append_days`, one insert). A day before the latest, several days
    of one pair, or rows counted with another threshold go through
    :func:`rollup_cumulative.add_day`, which inserts and shifts rows (or rebuilds).
    """
    per_pair: dict[tuple[str, str], list[dt.date]] = defaultdict(list)
    for segment_id, day, direction in changes:
        per_pair[(segment_id, direction)].append(day)
    pairs = sorted(per_pair)
    _lock_pairs(session, pairs)
    first = min(day for days in per_pair.values() for day in days)
    dialect, statements = _statements(session)
    later: dict[tuple[str, str], list] = defaultdict(list)
    for row in session.execute(statements.later, {**key_params(dialect, pairs, _PAIR_KINDS), "first": first}):
        later[(row.segment_id, row.direction)].append(row)
    fast = []
    appended: list[tuple[str, str, dt.date]] = []  # a new day after every row of its pair
    slow: list[tuple[str, str]] = []
    for pair in pairs:
        days = per_pair[pair]
        change = changes[(pair[0], days[0], pair[1])]
        rows = [r for r in later.get(pair, ()) if r.local_day >= min(days)]
        if (len(days) == 1 and not change.new_day and len(rows) == 1 and rows[0].local_day == days[0]
                and rows[0].low_threshold == low_threshold):
            hist = rollup_cumulative.decode_many([rows[0].mu_hist])[0] + change.counts
            fast.append({"k_segment": pair[0], "k_direction": pair[1], "k_day": days[0], "v_low_delta": change.low_delta,
                         "v_mu_hist": rollup_cumulative.encode(hist)})
        elif len(days) == 1 and change.new_day and not rows:
            appended.append((pair[0], pair[1], days[0]))
        else:
            slow.append(pair)
    slow.extend(_append_days(session, appended, changes, low_threshold))
    rebuilt: set[str] = set()  # segments recomputed from their day rows, which hold this whole batch already
    for pair in sorted(slow):
        for day in sorted(per_pair[pair]):
            if pair[0] in rebuilt:
                break
            slow = changes[(pair[0], day, pair[1])]
            if rollup_cumulative.add_day(session, pair[0], pair[1], day, slow.counts, slow.new_day, slow.low_delta, low_threshold):
                rebuilt.add(pair[0])
    fast = [row for row in fast if row["k_segment"] not in rebuilt]  # a rebuild counted them already
    if fast:
        session.execute(_CUM_UPDATE, fast)


def _append_days(session: Session, appended: Sequence[tuple[str, str, dt.date]], changes: dict[DayKey, _DayChange],
                 low_threshold: float) -> list[tuple[str, str]]:
    """Running-sum rows for new days that come after every row of their segment × direction
    (a segment's first pass of the day, the usual new day): each is the pair's latest row plus
    the day's counts, read for the lot and inserted with one statement, as
    :func:`rollup_cumulative.add_day` would one by one. Returns the pairs it left to
    ``add_day``: the latest row was counted with another threshold (``add_day`` rebuilds)."""
    latest: dict[tuple[str, str], Row] = {}
    by_day: dict[dt.date, list[tuple[str, str]]] = defaultdict(list)
    for segment_id, direction, day in appended:
        by_day[day].append((segment_id, direction))
    dialect, statements = _statements(session)
    for day, day_pairs in by_day.items():
        rows = session.execute(statements.latest, {**key_params(dialect, day_pairs, _PAIR_KINDS), "day": day})
        latest.update(((row.segment_id, row.direction), row) for row in rows)
    rows, left = [], []
    for segment_id, direction, day in appended:
        previous = latest.get((segment_id, direction))
        if previous is not None and previous.low_threshold != low_threshold:
            left.append((segment_id, direction))
            continue
        change = changes[(segment_id, day, direction)]
        hist = change.counts if previous is None else rollup_cumulative.decode_many([previous.mu_hist])[0] + change.counts
        rows.append({"segment_id": segment_id, "direction": direction, "local_day": day,
                     "days_observed": 1 + (previous.days_observed if previous is not None else 0),
                     "days_low": change.low_delta + (previous.days_low if previous is not None else 0),
                     "low_threshold": low_threshold, "mu_hist": rollup_cumulative.encode(hist)})
    if rows:
        session.execute(_CUM.insert(), rows)
    return left


def _lock_pairs(session: Session, pairs: Sequence[tuple[str, str]]) -> None:
    """``rollup_cumulative``'s advisory lock of each segment × direction, taken in sorted order."""
    if session.get_bind().dialect.name != "postgresql" or not pairs:
        return
    keys = [rollup_cumulative.lock_key(s, d) for s, d in pairs]
    # unnest yields the array in order, so the locks are taken in sorted order.
    session.execute(text("SELECT pg_advisory_xact_lock(k) FROM unnest(CAST(:keys AS BIGINT[])) AS t(k)"), {"keys": keys}).all()

