"""One backfilled day of the fleet, summarised as live ingest would: passes, hour and day rollups.

The hour rollups are folded into their day rows (``observed_hours``, ``hour_stats``) as live
ingest folds them (backend/storage/hour_stats.py).

The numbers follow :mod:`backend.storage.estimates_store` exactly (pass = a vehicle's
consecutive seconds on one segment in one direction; rollups from the estimates' μ histogram;
``both`` rows beside the direction rows; ``n_vehicles`` counted from passes; ``low_hours`` from
each hour's p10), computed for the whole day at once with numpy instead of pass by pass.
Live ingest counts a pass across midnight on both days; a backfilled diagram ends by 23:30
(:mod:`backend.fleet.backfill.diagram`), so here every pass lies within its day.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from backend.storage import histogram, hour_stats

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BOTH = 2  # direction code of the combined rollup rows (0 increasing, 1 decreasing)


@dataclass(frozen=True, eq=False)
class SegmentTable:
    """The network's segments as arrays: per line, sorted starts and ends and a global index."""

    segment_ids: tuple[str, ...]
    by_line: dict[str, tuple[FloatArray, FloatArray, IntArray]]

    @classmethod
    def from_rows(cls, rows: list[tuple[str, str, float, float]]) -> SegmentTable:
        """``rows``: (segment_id, line_id, from_m, to_m) of the segments in service."""
        ordered = sorted(rows, key=lambda r: (r[1], r[2]))
        by_line: dict[str, list[tuple[float, float, int]]] = {}
        for index, (_, line_id, from_m, to_m) in enumerate(ordered):
            by_line.setdefault(line_id, []).append((from_m, to_m, index))
        arrays = {line: (np.array([r[0] for r in v]), np.array([r[1] for r in v]), np.array([r[2] for r in v], dtype=np.int64))
                  for line, v in by_line.items()}
        return cls(tuple(r[0] for r in ordered), arrays)

    def find(self, line_id: str, chainage_m: FloatArray) -> IntArray:
        """Global segment index of each chainage (-1: on no segment), as SegmentIndex.find."""
        if line_id not in self.by_line:
            return np.full(chainage_m.size, -1, dtype=np.int64)
        starts, ends, index = self.by_line[line_id]
        i = np.searchsorted(starts, chainage_m, side="right") - 1
        ok = (i >= 0) & (chainage_m <= ends[np.clip(i, 0, None)])
        return np.where(ok, index[np.clip(i, 0, None)], -1)


@dataclass(frozen=True, eq=False)
class DaySeconds:
    """Every estimate of one day, all vehicles, each vehicle's in time order (finite μ only)."""

    time_ns: IntArray
    vehicle: IntArray  # index into the fleet
    line: IntArray  # index into the fleet's line ids
    segment: IntArray  # global segment index, -1 off the map
    chainage_m: FloatArray
    increasing: npt.NDArray[np.bool_]
    trip: IntArray
    hour: IntArray  # local hour
    speed_mps: FloatArray
    mu: FloatArray
    confidence: FloatArray
    band: npt.NDArray[np.int8]
    per_estimator: dict[str, FloatArray]
    calibration: IntArray  # index into the library's calibration ids


@dataclass(frozen=True, eq=False)
class DayBatch:
    """What one day adds to the database; ``pass_index`` links estimates to ``passes`` rows."""

    passes: dict[str, np.ndarray]
    hour_rollups: dict[str, np.ndarray]
    day_rollups: dict[str, np.ndarray]
    estimates: dict[str, np.ndarray] | None


def quantiles(counts: npt.NDArray[np.integer], q: float) -> FloatArray:
    """:func:`backend.storage.histogram.quantile` of each row of ``counts`` (n, N_BINS)."""
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum(axis=1)
    cumulative = np.cumsum(counts, axis=1)
    target = q * total
    b = np.minimum((cumulative < target[:, None]).sum(axis=1), histogram.N_BINS - 1)
    rows = np.arange(counts.shape[0])
    below = np.where(b > 0, cumulative[rows, np.maximum(b - 1, 0)], 0.0)
    in_bin = counts[rows, b]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(in_bin > 0, (target - below) / np.where(in_bin > 0, in_bin, 1.0), 0.0)
    log_edges = np.log(histogram.EDGES)
    value = np.exp(log_edges[b] + np.clip(fraction, 0.0, 1.0) * (log_edges[b + 1] - log_edges[b]))
    return np.where(total > 0, value, np.nan)


def _group_median(values: FloatArray, starts: IntArray, sizes: IntArray) -> FloatArray:
    """Median of the finite values of each contiguous group (NaN for none), as np.median."""
    if starts.size == 0:
        return np.zeros(0)
    width = int(sizes.max())
    offsets = np.arange(width)
    inside = offsets[None, :] < sizes[:, None]
    padded = np.where(inside, values[np.minimum(starts[:, None] + offsets[None, :], values.size - 1)], np.nan)
    padded.sort(axis=1)  # NaN last
    n = np.isfinite(padded).sum(axis=1)
    rows = np.arange(starts.size)
    lo, hi = padded[rows, np.maximum(n - 1, 0) // 2], padded[rows, n // 2]
    return np.where(n > 0, (lo + hi) / 2.0, np.nan)


def summarise(day: DaySeconds, n_vehicles: int, low_threshold: float, with_estimates: bool) -> DayBatch:
    placed = day.segment >= 0
    n = day.time_ns.size
    new_pass = placed.copy()
    if n:
        same = np.zeros(n, dtype=bool)
        same[1:] = ((day.vehicle[1:] == day.vehicle[:-1]) & (day.segment[1:] == day.segment[:-1])
                    & (day.increasing[1:] == day.increasing[:-1]) & (day.trip[1:] == day.trip[:-1]) & placed[:-1])
        new_pass &= ~same
    pass_index = np.where(placed, np.cumsum(new_pass) - 1, -1)
    starts = np.flatnonzero(new_pass)
    sizes = np.bincount(pass_index[placed], minlength=starts.size).astype(np.int64)
    # Placed records of one pass are contiguous, so group sums run over [start, start + size).
    passes = {
        "vehicle": day.vehicle[starts], "segment": day.segment[starts], "increasing": day.increasing[starts],
        "entered_ns": day.time_ns[starts], "left_ns": day.time_ns[starts + sizes - 1], "n_obs": sizes,
        "mu_median": _group_median(day.mu, starts, sizes),
        "mu_min": np.minimum.reduceat(day.mu, starts) if starts.size else np.zeros(0),
        "confidence": np.add.reduceat(day.confidence, starts) / sizes if starts.size else np.zeros(0),
        "speed_mps": np.add.reduceat(day.speed_mps, starts) / sizes if starts.size else np.zeros(0),
        "calibration": day.calibration[starts],
        **{f"mu_{name}": _group_median(values, starts, sizes) for name, values in day.per_estimator.items()},
    }
    hours, hour_of_pass_key = _hour_rollups(day, placed, starts)
    passes_per_hour = np.bincount(hour_of_pass_key, minlength=hours["n_obs"].size)
    hours["n_passes"] = passes_per_hour.astype(np.int64)
    days = _day_rollups(hours, passes, n_vehicles, low_threshold)
    estimates = None
    if with_estimates:
        estimates = {
            "time_ns": day.time_ns, "vehicle": day.vehicle, "line": day.line, "segment": day.segment, "chainage_m": day.chainage_m,
            "increasing": day.increasing, "pass_index": pass_index, "speed_mps": day.speed_mps, "mu": day.mu,
            "confidence": day.confidence, "band": day.band, "calibration": day.calibration,
            **{f"mu_{name}": values for name, values in day.per_estimator.items()},
        }
    return DayBatch(passes, hours, days, estimates)


def _hour_rollups(day: DaySeconds, placed: npt.NDArray[np.bool_], starts: IntArray) -> tuple[dict[str, np.ndarray], IntArray]:
    """segment × hour × direction rows (and 'both'); also each pass's row per direction code."""
    seg, hour, mu = day.segment[placed], day.hour[placed], day.mu[placed]
    direction = np.where(day.increasing[placed], 0, 1)
    base = (seg * 24 + hour) * 3
    keys = np.concatenate((base + direction, base + BOTH))
    unique, inverse = np.unique(keys, return_inverse=True)
    bins = np.clip(np.searchsorted(histogram.EDGES, np.clip(mu, histogram.MU_MIN, histogram.MU_MAX * (1 - 1e-12)), side="right") - 1,
                   0, histogram.N_BINS - 1)
    both_bins = np.concatenate((bins, bins))
    hist = np.bincount(inverse * histogram.N_BINS + both_bins, minlength=unique.size * histogram.N_BINS).reshape(unique.size, histogram.N_BINS)
    mu_min = np.full(unique.size, np.inf)
    np.minimum.at(mu_min, inverse, np.concatenate((mu, mu)))
    # The pass counts in the hour of its first estimate: that record's row, once per direction code.
    placed_position = np.cumsum(placed) - 1
    first = placed_position[starts]
    pass_keys = np.concatenate((inverse[first], inverse[first + seg.size]))
    rows = {
        "segment": unique // 72, "hour": (unique // 3) % 24, "direction": unique % 3,
        "n_obs": hist.sum(axis=1).astype(np.int64), "mu_min": mu_min, "hist": hist.astype(np.uint32),
    }
    return rows, pass_keys


def _day_rollups(hours: dict[str, np.ndarray], passes: dict[str, np.ndarray], n_vehicles: int, low_threshold: float) -> dict[str, np.ndarray]:
    keys = hours["segment"] * 3 + hours["direction"]
    unique, inverse = np.unique(keys, return_inverse=True)
    hist = np.zeros((unique.size, histogram.N_BINS), dtype=np.int64)
    np.add.at(hist, inverse, hours["hist"].astype(np.int64))
    mu_min = np.full(unique.size, np.inf)
    np.minimum.at(mu_min, inverse, hours["mu_min"])
    low_bits = np.where(quantiles(hours["hist"], 0.1) < low_threshold, np.left_shift(1, hours["hour"].astype(np.int64)), 0)
    low_hours = np.zeros(unique.size, dtype=np.int64)
    np.bitwise_or.at(low_hours, inverse, low_bits)
    observed = np.zeros(unique.size, dtype=np.int64)
    np.bitwise_or.at(observed, inverse, np.left_shift(1, hours["hour"].astype(np.int64)))
    # Distinct vehicles: per direction from (segment, direction, vehicle), 'both' from (segment, vehicle).
    seg, veh, dirn = passes["segment"], passes["vehicle"], np.where(passes["increasing"], 0, 1)
    pairs = np.unique(np.concatenate(((seg * 3 + dirn) * n_vehicles + veh, (seg * 3 + BOTH) * n_vehicles + veh)))
    vehicles = np.bincount(np.searchsorted(unique, pairs // n_vehicles), minlength=unique.size)
    return {
        "segment": unique // 3, "direction": unique % 3, "n_obs": np.bincount(inverse, weights=hours["n_obs"]).astype(np.int64),
        "n_passes": np.bincount(inverse, weights=hours["n_passes"]).astype(np.int64), "n_vehicles": vehicles.astype(np.int64),
        "mu_min": mu_min, "mu_p10": quantiles(hist, 0.1), "mu_median": quantiles(hist, 0.5), "low_hours": low_hours,
        "hist": hist.astype(np.uint32), "observed_hours": observed, "hour_stats": _hour_stats_of_days(hours, inverse, unique.size),
    }


def _hour_stats_of_days(hours: dict[str, np.ndarray], day_of_hour: IntArray, n_days: int) -> npt.NDArray[np.object_]:
    """Each day row's ``hour_stats`` value from its hour rows (``day_of_hour``: the day row of each)."""
    order = np.argsort(day_of_hour, kind="stable")  # hour rows come in hour order within a day row
    bounds = np.searchsorted(day_of_hour[order], np.arange(n_days + 1))
    out = np.empty(n_days, dtype=object)
    for d in range(n_days):
        rows = order[bounds[d]:bounds[d + 1]]
        out[d] = hour_stats.encode({int(hours["hour"][r]): hour_stats.HourStats(
            int(hours["n_obs"][r]), int(hours["n_passes"][r]), float(hours["mu_min"][r]), hours["hist"][r].astype(np.int64))
            for r in rows})
    return out
