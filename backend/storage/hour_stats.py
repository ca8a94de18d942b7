"""A day rollup row's hour-by-hour statistics, folded into one compact column (``hour_stats``).

The hourly map needs, per segment × local day × direction, each observed local hour's counts,
minimum and μ histogram. Kept as one row per hour (the former ``rollup_segment_hour``), that is
about 390 B an hour on disk, 175 M rows a year at national scale. Folded into the day row it is
one value, read and written with the row the batch touches anyway, and about 40 B an hour: a
histogram an hour holds 10–60 estimates, so most of its 48 bins are empty and only the others
are stored.

Layout (little-endian), a version byte then, per observed hour in increasing order::

    u1 hour (0–23) · u1 count width (2 or 4 bytes) · u4 n_obs · u4 n_passes · f8 mu_min
    · u8 mask of the non-empty histogram bins (bit b: bin b) · one count per set bit, in bin order

The row's ``observed_hours`` column holds the same hours as a bit mask, so that the hourly map
selects the rows that have its hour in SQL. Merging is exact: counts add, minima take the
minimum, as the hour rows did.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from backend.storage import histogram
from backend.storage.rollup_cumulative import quantile_rows

VERSION = 1
_HEADER = struct.Struct("<BBIIdQ")  # hour, width, n_obs, n_passes, mu_min, bin mask
_WIDTH_DTYPE = {2: np.dtype("<u2"), 4: np.dtype("<u4")}
_BIT = np.left_shift(np.uint64(1), np.arange(histogram.N_BINS, dtype=np.uint64))
EMPTY = bytes([VERSION])


@dataclass(frozen=True, slots=True)
class HourStats:
    """One local hour of one day row: estimates, passes entered, lowest μ, μ histogram."""

    n_obs: int
    n_passes: int
    mu_min: float
    counts: npt.NDArray[np.int64]  # histogram.N_BINS bins (backend.storage.histogram)

    def merged(self, n_obs: int, n_passes: int, mu_min: float, counts: npt.NDArray[np.int64]) -> HourStats:
        """These statistics with another set's added (exact: sums, a minimum, summed counts)."""
        return HourStats(self.n_obs + n_obs, self.n_passes + n_passes, min(self.mu_min, mu_min), self.counts + counts)


def encode(hours: Mapping[int, HourStats]) -> bytes:
    """The column value for ``hours`` (hour → statistics); ``EMPTY`` when there are none."""
    return b"".join([EMPTY, *(_encode_hour(hour, hours[hour]) for hour in sorted(hours))])


def merge(blob: bytes | None, adds: Mapping[int, HourStats]) -> tuple[bytes, int, dict[int, HourStats]]:
    """A column value with ``adds`` merged into its hours (exact: see :meth:`HourStats.merged`).

    Returns the new value, its ``observed_hours`` mask and the merged statistics of the hours in
    ``adds``. The hours not in ``adds`` are copied as stored bytes, not decoded: the live writer
    changes one or two hours of a day row at a time.
    """
    parts = dict(_raw_hours(blob))
    merged: dict[int, HourStats] = {}
    for hour, add in adds.items():
        old = parts.get(hour)
        stats = add if old is None else _decode_hour(old).merged(add.n_obs, add.n_passes, add.mu_min, add.counts)
        merged[hour] = stats
        parts[hour] = memoryview(_encode_hour(hour, stats))
    mask = 0
    for hour in parts:
        mask |= 1 << hour
    return b"".join([EMPTY, *(parts[hour] for hour in sorted(parts))]), mask, merged


def _encode_hour(hour: int, stats: HourStats) -> bytes:
    if not 0 <= hour <= 23:
        raise ValueError(f"local hour {hour} is outside 0–23")
    counts = np.asarray(stats.counts, dtype=np.int64)
    if counts.shape != (histogram.N_BINS,) or (counts < 0).any():
        raise ValueError(f"an hour's μ histogram needs {histogram.N_BINS} non-negative bins")
    largest = int(counts.max())
    if largest > 0xFFFFFFFF:
        raise ValueError("an hour's histogram bin exceeds 2**32 - 1 estimates")
    width = 2 if largest <= 0xFFFF else 4
    present = counts > 0
    mask = int(_BIT[present].sum(dtype=np.uint64))
    return _HEADER.pack(hour, width, stats.n_obs, stats.n_passes, stats.mu_min, mask) + counts[present].astype(_WIDTH_DTYPE[width]).tobytes()


def decode(blob: bytes | None) -> dict[int, HourStats]:
    """Every hour in a column value (None, from a row written before any hour: none)."""
    return {hour: _decode_hour(raw) for hour, raw in _raw_hours(blob)}


def hour_of(blob: bytes | None, hour: int) -> HourStats | None:
    """One hour's statistics (None: not observed), without decoding the other hours."""
    for found, raw in _raw_hours(blob):
        if found == hour:
            return _decode_hour(raw)
        if found > hour:
            break
    return None


def observed_hour(blob: bytes | None, hour: int, row: str) -> HourStats:
    """The statistics of an hour that the row's ``observed_hours`` marks; ``row`` names it in the error."""
    stats = hour_of(blob, hour)
    if stats is None:
        raise ValueError(f"day row {row} marks hour {hour} observed but holds no statistics for it")
    return stats


def hour_of_rows(rows: Sequence[tuple[str, bytes | None]], hour: int, row_suffix: str
                 ) -> tuple[list[HourStats], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """One hour of many day rows (``(segment_id, hour_stats)``, each marking it observed): their
    statistics, and the p10 and median μ of each, computed for all rows at once.

    ``row_suffix`` completes each row's name in the error of :func:`observed_hour` (its day and direction).
    """
    found = [observed_hour(blob, hour, f"{segment_id} {row_suffix}") for segment_id, blob in rows]
    if not found:
        empty = np.zeros(0)
        return found, empty, empty
    counts = np.stack([stats.counts for stats in found])
    return found, quantile_rows(counts, 0.1), quantile_rows(counts, 0.5)


def mask_of(hours: Mapping[int, HourStats]) -> int:
    """The ``observed_hours`` bit mask of ``hours``."""
    mask = 0
    for hour in hours:
        mask |= 1 << hour
    return mask


def _raw_hours(blob: bytes | None):  # type: ignore[no-untyped-def]
    """(hour, that hour's bytes) in hour order, checked; found by the lengths alone, not decoded."""
    if not blob:
        return
    view = memoryview(blob)
    if view[0] != VERSION:
        raise ValueError(f"hour statistics of format {view[0]}, this code reads {VERSION}")
    offset = 1
    previous = -1
    while offset < len(view):
        if offset + _HEADER.size > len(view):
            raise ValueError("hour statistics end inside an hour's header")
        hour, width, _, _, _, mask = _HEADER.unpack_from(view, offset)
        if hour <= previous or hour > 23 or width not in _WIDTH_DTYPE or mask >> histogram.N_BINS:
            raise ValueError(f"hour statistics are malformed at byte {offset}")
        end = offset + _HEADER.size + mask.bit_count() * width
        if end > len(view):
            raise ValueError("hour statistics end inside an hour's histogram")
        yield hour, view[offset:end]
        previous, offset = hour, end


def _decode_hour(raw: memoryview) -> HourStats:
    _, width, n_obs, n_passes, mu_min, mask = _HEADER.unpack_from(raw, 0)
    bits = np.unpackbits(np.frombuffer(mask.to_bytes(8, "little"), dtype=np.uint8), bitorder="little")[:histogram.N_BINS]
    counts = np.zeros(histogram.N_BINS, dtype=np.int64)
    counts[bits.astype(bool)] = np.frombuffer(raw[_HEADER.size:], dtype=_WIDTH_DTYPE[width])
    return HourStats(int(n_obs), int(n_passes), float(mu_min), counts)
