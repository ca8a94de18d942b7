"""Running sums of the day rollups per segment × direction, so that a season is two rows.

A seasonal map over any date range needs, per segment, the days observed, the days whose p10 μ
was low, and the μ histogram summed over the range. Summing the day rows at query time reads
20 000 segments × 90 days of histograms (≈ 350 MB) for one national 90-day map. Instead each
observed segment-day also has a row in ``rollup_segment_cumulative`` holding those three sums
over every day up to and including it; a range ``[first, last]`` is then the latest row at or
before ``last`` minus the latest row before ``first``, two index probes per segment.

``days_low`` depends on the low-adhesion threshold, so each row records the threshold it was
counted with (``low_threshold``); a query for another threshold counts the day rows instead.
The table is derived: :func:`rebuild` recomputes it from ``rollup_segment_day``, which every bulk
writer of day rows must call (the live path keeps it up to date with :func:`add_day`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Iterable, Sequence

import numpy as np
import numpy.typing as npt
from sqlalchemy import and_, delete, func, insert, select, text
from sqlalchemy.orm import Session

from backend.storage import bulk_rows, histogram
from backend.storage.models import Segment, SegmentCumulativeRollup, SegmentDayRollup

_DTYPE = np.dtype("<u4")
_U4_MAX = np.iinfo(np.uint32).max
REBUILD_CHUNK = 500  # segments read and rewritten together by rebuild()


def encode(counts: npt.ArrayLike) -> bytes:
    """A running μ histogram as stored (u4 per bin); raises if a bin outgrew u4."""
    values = np.asarray(counts, dtype=np.int64)
    if values.shape != (histogram.N_BINS,):
        raise ValueError(f"a μ histogram has {histogram.N_BINS} bins, got {values.size}")
    if values.min() < 0 or values.max() > _U4_MAX:
        raise ValueError("a running μ histogram bin is outside 0…2^32-1")
    return values.astype(_DTYPE).tobytes()


def decode_many(blobs: Sequence[bytes]) -> npt.NDArray[np.int64]:
    """Many stored histograms at once, (n, N_BINS) int64; a blob of the wrong size raises."""
    size = histogram.N_BINS * _DTYPE.itemsize
    for blob in blobs:
        if len(blob) != size:
            histogram.decode(blob)  # raises its ValueError
    if not blobs:
        return np.zeros((0, histogram.N_BINS), dtype=np.int64)
    return np.frombuffer(b"".join(blobs), dtype=_DTYPE).reshape(len(blobs), histogram.N_BINS).astype(np.int64)


def quantile_rows(counts: npt.NDArray[np.integer], q: float) -> npt.NDArray[np.float64]:
    """:func:`histogram.quantile` of each row of ``counts`` (n, N_BINS), with the same arithmetic
    (so the same floats); NaN for an empty row."""
    counts = np.asarray(counts)
    n = counts.shape[0]
    out = np.full(n, np.nan)
    if n == 0:
        return out
    cumulative = np.cumsum(counts, axis=1, dtype=np.float64)
    total = cumulative[:, -1]
    target = q * total
    b = np.minimum((cumulative >= target[:, None]).argmax(axis=1), histogram.N_BINS - 1)
    rows = np.arange(n)
    below = np.where(b > 0, cumulative[rows, np.maximum(b - 1, 0)], 0.0)
    in_bin = counts[rows, b].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.where(in_bin > 0, (target - below) / np.where(in_bin > 0, in_bin, 1.0), 0.0)
    log_lo, log_hi = np.log(histogram.EDGES[b]), np.log(histogram.EDGES[b + 1])
    values = np.exp(log_lo + np.clip(fraction, 0.0, 1.0) * (log_hi - log_lo))
    return np.where(total > 0, values, out)


def _lock(session: Session, segment_id: str, direction: str) -> None:
    """Serialise the writers of one segment × direction's running sums (PostgreSQL): a late day
    changes every later row, and a new row is copied from the one before it."""
    if session.get_bind().dialect.name != "postgresql":
        return  # SQLite: one writer at a time already
    session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": lock_key(segment_id, direction)})


def lock_key(segment_id: str, direction: str) -> int:
    """The advisory lock (a signed 64-bit key) of one segment × direction's running sums."""
    digest = hashlib.blake2b(f"cumulative/{segment_id}/{direction}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big", signed=True)


def add_day(session: Session, segment_id: str, direction: str, day: dt.date, counts: npt.NDArray[np.integer],
            new_day: bool, low_delta: int, threshold: float) -> bool:
    """Add one update of a day row to the running sums of ``day`` and every later day.

    ``counts``: the μ histogram just added to the day row; ``new_day``: the day row did not exist
    before (one more day observed); ``low_delta``: how the day's "p10 below threshold" changed
    (-1, 0, +1). Rows counted with another threshold are rebuilt from the day rows instead.

    Returns True when it rebuilt the segment (every direction) from its day rows: those already
    hold every update written so far, so a caller must not add any of them again.
    """
    _lock(session, segment_id, direction)
    c = SegmentCumulativeRollup
    mine = and_(c.segment_id == segment_id, c.direction == direction)
    previous = session.execute(
        select(c.days_observed, c.days_low, c.low_threshold, c.mu_hist).where(mine, c.local_day < day)
        .order_by(c.local_day.desc()).limit(1)
    ).first()
    if previous is not None and previous.low_threshold != threshold:
        rebuild(session, threshold, [segment_id])
        return True
    if previous is None:
        start = {"days_observed": 0, "days_low": 0, "low_threshold": threshold, "mu_hist": encode(np.zeros(histogram.N_BINS))}
    else:
        start = dict(previous._mapping)
    existing = set(session.scalars(select(c.local_day).where(mine, c.local_day == day)))
    if not existing and not new_day:
        # The day row was written without its running sums (a bulk writer that did not rebuild).
        rebuild(session, threshold, [segment_id])
        return True
    if not existing:
        session.execute(insert(c).values(segment_id=segment_id, direction=direction, local_day=day, **start))
    later = session.scalars(select(c).where(mine, c.local_day >= day).order_by(c.local_day).execution_options(populate_existing=True)).all()
    if any(row.low_threshold != threshold for row in later):
        rebuild(session, threshold, [segment_id])
        return True
    added = np.asarray(counts, dtype=np.int64)
    for row in later:
        row.days_observed += int(new_day)
        row.days_low += int(low_delta)
        row.mu_hist = encode(decode_many([row.mu_hist])[0] + added)
    session.flush()
    return False


def rebuild(session: Session, threshold: float, segment_ids: Iterable[str] | None = None) -> int:
    """Recompute the running sums of ``segment_ids`` (None: every segment) from the day rows,
    counting low days against ``threshold``; returns the number of rows written."""
    if segment_ids is None:
        ids = list(session.scalars(select(Segment.segment_id).order_by(Segment.segment_id)))
    else:
        ids = sorted(set(segment_ids))
    written = 0
    for start in range(0, len(ids), REBUILD_CHUNK):
        chunk = ids[start:start + REBUILD_CHUNK]
        for segment_id in chunk:
            for direction in sorted(("increasing", "decreasing", "both")):  # the order batches lock pairs in
                _lock(session, segment_id, direction)
        session.execute(delete(SegmentCumulativeRollup).where(SegmentCumulativeRollup.segment_id.in_(chunk)))
        d = SegmentDayRollup
        rows = session.execute(
            select(d.segment_id, d.direction, d.local_day, d.mu_p10, d.mu_hist).where(d.segment_id.in_(chunk))
            .order_by(d.segment_id, d.direction, d.local_day)
        ).all()
        values = running_rows(rows, threshold)
        if values:
            session.execute(insert(SegmentCumulativeRollup), values)
        written += len(values)
    session.flush()
    return written


def running_rows(day_rows: Sequence[tuple[str, str, dt.date, float, bytes]], threshold: float) -> list[dict]:
    """Cumulative rows from day rows ``(segment_id, direction, local_day, mu_p10, mu_hist)``
    sorted by segment, direction and day."""
    if not day_rows:
        return []
    hists = decode_many([r[4] for r in day_rows])
    low = np.array([r[3] < threshold for r in day_rows], dtype=np.int64)
    keys = [(r[0], r[1]) for r in day_rows]
    out = []
    start = 0
    for end in range(1, len(day_rows) + 1):
        if end < len(day_rows) and keys[end] == keys[start]:
            continue
        running = np.cumsum(hists[start:end], axis=0)
        lows = np.cumsum(low[start:end])
        for k in range(end - start):
            segment_id, direction, day = day_rows[start + k][:3]
            out.append({"segment_id": segment_id, "direction": direction, "local_day": day, "days_observed": k + 1,
                        "days_low": int(lows[k]), "low_threshold": threshold, "mu_hist": encode(running[k])})
        start = end
    return out


def range_sums(session: Session, first: dt.date, last: dt.date, direction: str
               ) -> tuple[list[str], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64], set[float]]:
    """Per segment observed in ``[first, last]``: (segment ids, days observed, days low, μ
    histograms (n, N_BINS)) and the set of thresholds the days low were counted with.

    Per segment, the latest row at or before ``last`` and the latest before ``first``, whatever
    the length of the range. On PostgreSQL the rows of exactly ``last`` and of the day before
    ``first`` (a segment observed on those days: every segment of a busy network) come from two
    range scans of ``ix_rollup_cumulative_direction_day``; only the other segments probe the
    primary key (segment_id, direction, local_day) backwards (docs/scale_out.md, national scale).
    """
    if session.get_bind().dialect.name == "postgresql":
        # JIT off for this statement: its estimated cost (the probes it seldom runs) is over
        # jit_above_cost, and compiling took 20–30 ms, a fifth of the query.
        jit = session.execute(text("SELECT current_setting('jit'), set_config('jit', 'off', true)")).scalar_one()
        rows = bulk_rows.fetch_all(session, _EXACT_OR_LATERAL_RANGE, {
            "first": first, "last": last, "before": first - dt.timedelta(days=1), "direction": direction})
        session.execute(text("SELECT set_config('jit', :jit, true)"), {"jit": jit})
    else:
        rows = _portable_range(session, first, last, direction)
    if not rows:
        return [], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, histogram.N_BINS), dtype=np.int64), set()
    ids, hi_days, hi_low, hi_threshold, hi_hist, lo_days, lo_low, lo_threshold, lo_hist = zip(*rows, strict=True)
    days = np.array(hi_days, dtype=np.int64) - np.array([d or 0 for d in lo_days], dtype=np.int64)
    keep = np.flatnonzero(days > 0)
    if keep.size < len(ids):  # segments with no day in the range
        ids, hi_low, hi_threshold, hi_hist, lo_low, lo_threshold, lo_hist = (
            [column[i] for i in keep] for column in (ids, hi_low, hi_threshold, hi_hist, lo_low, lo_threshold, lo_hist))
    thresholds = set(hi_threshold) | {t for t in lo_threshold if t is not None}
    hists = decode_many(hi_hist)
    has_lo = np.array([h is not None for h in lo_hist], dtype=bool)
    if has_lo.any():
        hists[has_lo] -= decode_many([h for h in lo_hist if h is not None])
    low = np.array(hi_low, dtype=np.int64) - np.array([n or 0 for n in lo_low], dtype=np.int64)
    return list(ids), days[keep], low, hists, thresholds


# PostgreSQL: the end rows dated exactly ``last`` / ``before`` (= first - 1) are read by two
# (direction, local_day) range scans and hash-joined; a backward probe of the primary key, returning
# the row itself, runs only where they found nothing (the ``IS NULL`` on the outer row gates it: no
# index read otherwise). Probing every segment's two ends was 40 000 probes for a national map,
# ≈ 0.6–0.9 s of index reads. The columns are NOT NULL: coalesce() takes a whole row from one source.
_EXACT_OR_LATERAL_RANGE = text("""
SELECT s.segment_id,
       coalesce(hx.days_observed, hp.days_observed), coalesce(hx.days_low, hp.days_low),
       coalesce(hx.low_threshold, hp.low_threshold), coalesce(hx.mu_hist, hp.mu_hist),
       coalesce(lx.days_observed, lp.days_observed), coalesce(lx.days_low, lp.days_low),
       coalesce(lx.low_threshold, lp.low_threshold), coalesce(lx.mu_hist, lp.mu_hist)
FROM segments s
LEFT JOIN rollup_segment_cumulative hx
       ON hx.segment_id = s.segment_id AND hx.direction = :direction AND hx.local_day = :last
LEFT JOIN rollup_segment_cumulative lx
       ON lx.segment_id = s.segment_id AND lx.direction = :direction AND lx.local_day = :before
LEFT JOIN LATERAL (
    SELECT c.days_observed, c.days_low, c.low_threshold, c.mu_hist FROM rollup_segment_cumulative c
    WHERE hx.segment_id IS NULL AND c.segment_id = s.segment_id AND c.direction = :direction AND c.local_day <= :last
    ORDER BY c.local_day DESC LIMIT 1) hp ON true
LEFT JOIN LATERAL (
    SELECT c.days_observed, c.days_low, c.low_threshold, c.mu_hist FROM rollup_segment_cumulative c
    WHERE lx.segment_id IS NULL AND c.segment_id = s.segment_id AND c.direction = :direction AND c.local_day < :first
    ORDER BY c.local_day DESC LIMIT 1) lp ON true
WHERE hx.segment_id IS NOT NULL OR hp.days_observed IS NOT NULL
""")


def _portable_range(session: Session, first: dt.date, last: dt.date, direction: str) -> list:
    """The same rows as ``_EXACT_OR_LATERAL_RANGE`` without LATERAL (SQLite; it runs on PostgreSQL too)."""
    c = SegmentCumulativeRollup
    hi_day = (select(func.max(c.local_day)).where(c.segment_id == Segment.segment_id, c.direction == direction, c.local_day <= last)
              .correlate(Segment).scalar_subquery())
    lo_day = (select(func.max(c.local_day)).where(c.segment_id == Segment.segment_id, c.direction == direction, c.local_day < first)
              .correlate(Segment).scalar_subquery())
    # MATERIALIZED: else SQLite flattens "ends" into the join, scans every running-sum row and
    # runs both subqueries per row (1.3 s instead of 0.15 s for 90 days of the demo fleet).
    ends = (select(Segment.segment_id.label("segment_id"), hi_day.label("hi_day"), lo_day.label("lo_day"))
            .cte("ends").prefix_with("MATERIALIZED"))
    hi = c.__table__.alias("hi")
    lo = c.__table__.alias("lo")
    query = (
        select(ends.c.segment_id, hi.c.days_observed, hi.c.days_low, hi.c.low_threshold, hi.c.mu_hist,
               lo.c.days_observed, lo.c.days_low, lo.c.low_threshold, lo.c.mu_hist)
        .select_from(ends)
        .join(hi, and_(hi.c.segment_id == ends.c.segment_id, hi.c.direction == direction, hi.c.local_day == ends.c.hi_day))
        .outerjoin(lo, and_(lo.c.segment_id == ends.c.segment_id, lo.c.direction == direction, lo.c.local_day == ends.c.lo_day))
    )
    return session.execute(query).all()
