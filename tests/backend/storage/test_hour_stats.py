"""The day row's hour column: exact round trips, compact, and a clear error on a damaged value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.storage import histogram, hour_stats
from backend.storage.hour_stats import HourStats


def _stats(mus: list[float], n_passes: int = 1) -> HourStats:
    return HourStats(len(mus), n_passes, min(mus), histogram.counts_of(mus).astype(np.int64))


def _same(a: HourStats, b: HourStats) -> bool:
    return (a.n_obs, a.n_passes, a.mu_min, a.counts.tolist()) == (b.n_obs, b.n_passes, b.mu_min, b.counts.tolist())


def test_round_trip_is_exact_for_any_hours_and_counts() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        hours = {}
        for hour in rng.choice(24, int(rng.integers(0, 25)), replace=False):
            counts = rng.integers(0, 5, histogram.N_BINS) * (rng.random(histogram.N_BINS) < 0.3)
            if rng.random() < 0.1:
                counts[int(rng.integers(histogram.N_BINS))] = int(rng.integers(70_000, 2**32 - 1))  # needs 4-byte counts
            hours[int(hour)] = HourStats(int(counts.sum()), int(rng.integers(0, 9)), float(rng.uniform(0.01, 0.9)), counts.astype(np.int64))
        decoded = hour_stats.decode(hour_stats.encode(hours))
        assert sorted(decoded) == sorted(hours)
        assert all(_same(decoded[h], hours[h]) for h in hours)
        assert hour_stats.mask_of(decoded) == sum(1 << h for h in hours)
        for hour in range(24):
            one = hour_stats.hour_of(hour_stats.encode(hours), hour)
            assert (one is None) == (hour not in hours) and (one is None or _same(one, hours[hour]))


def test_an_empty_day_row_and_a_row_from_before_the_column() -> None:
    assert hour_stats.decode(hour_stats.EMPTY) == {} and hour_stats.decode(None) == {}
    assert hour_stats.hour_of(None, 5) is None
    assert hour_stats.mask_of({}) == 0


def test_eight_hours_of_a_typical_day_take_a_tenth_of_eight_hour_rows() -> None:
    """The former hour row held a 192-byte histogram alone (48 × u4), before its key and row overhead."""
    rng = np.random.default_rng(2)
    hours = {h: _stats(list(np.exp(rng.normal(np.log(0.15), 0.25, int(rng.integers(10, 60)))))) for h in (5, 6, 7, 8, 16, 17, 18, 19)}
    size = len(hour_stats.encode(hours))
    assert size < 8 * 60  # 22 B of header and about 10 two-byte counts an hour
    assert size < 8 * histogram.N_BINS * 4 / 3


def test_merging_adds_counts_and_keeps_the_lowest_mu() -> None:
    merged = _stats([0.2, 0.3], 2).merged(1, 1, 0.04, histogram.counts_of([0.04]).astype(np.int64))
    assert (merged.n_obs, merged.n_passes, merged.mu_min) == (3, 3, 0.04)
    assert np.array_equal(merged.counts, histogram.counts_of([0.2, 0.3, 0.04]))


@pytest.mark.parametrize(("blob", "message"), [
    (bytes([2]), "format 2"),
    (hour_stats.encode({3: _stats([0.1])})[:-1], "inside an hour's histogram"),
    (hour_stats.encode({3: _stats([0.1])})[:10], "inside an hour's header"),
    (hour_stats.encode({7: _stats([0.1])}) + hour_stats.encode({3: _stats([0.1])})[1:], "malformed"),  # hours out of order
])
def test_a_damaged_value_is_a_clear_error(blob: bytes, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        hour_stats.decode(blob)


def test_invalid_statistics_are_refused_when_encoding() -> None:
    with pytest.raises(ValueError, match="outside 0–23"):
        hour_stats.encode({24: _stats([0.1])})
    with pytest.raises(ValueError, match="non-negative"):
        hour_stats.encode({1: HourStats(1, 1, 0.1, np.full(histogram.N_BINS, -1, dtype=np.int64))})
    with pytest.raises(ValueError, match="2\\*\\*32"):
        hour_stats.encode({1: HourStats(1, 1, 0.1, np.full(histogram.N_BINS, 2**33, dtype=np.int64))})
    empty = HourStats(0, 0, math.inf, np.zeros(histogram.N_BINS, dtype=np.int64))  # allowed: as an hour row created empty
    assert math.isinf(hour_stats.decode(hour_stats.encode({2: empty}))[2].mu_min)


def test_an_hour_marked_observed_but_missing_names_the_row() -> None:
    with pytest.raises(ValueError, match="S1 2026-11-02 both marks hour 4"):
        hour_stats.observed_hour(hour_stats.encode({3: _stats([0.1])}), 4, "S1 2026-11-02 both")


def test_merge_in_place_gives_the_value_of_merging_decoded_hours() -> None:
    rng = np.random.default_rng(3)
    for _ in range(100):
        stored = {int(h): _stats(list(rng.uniform(0.02, 0.5, int(rng.integers(1, 40))))) for h in rng.choice(24, int(rng.integers(0, 10)), replace=False)}
        adds = {int(h): _stats(list(rng.uniform(0.02, 0.5, int(rng.integers(1, 40)))), 2) for h in rng.choice(24, int(rng.integers(1, 4)), replace=False)}
        value, mask, merged = hour_stats.merge(hour_stats.encode(stored), adds)
        expected = dict(stored)
        for hour, add in adds.items():
            expected[hour] = stored[hour].merged(add.n_obs, add.n_passes, add.mu_min, add.counts) if hour in stored else add
        assert value == hour_stats.encode(expected)
        assert mask == hour_stats.mask_of(expected)
        assert sorted(merged) == sorted(adds) and all(_same(merged[h], expected[h]) for h in adds)
    assert hour_stats.merge(None, {4: _stats([0.1])})[0] == hour_stats.encode({4: _stats([0.1])})  # a row from before the column


def test_one_hour_of_many_rows_has_each_rows_quantiles() -> None:
    rows = [("A", hour_stats.encode({5: _stats([0.03] * 9 + [0.3]), 6: _stats([0.3])})), ("B", hour_stats.encode({5: _stats([0.2, 0.25])}))]
    found, p10, median = hour_stats.hour_of_rows(rows, 5, "2026-11-02 both")
    assert [s.n_obs for s in found] == [10, 2]
    for k, stats in enumerate(found):
        assert p10[k] == histogram.quantile(stats.counts, 0.1) and median[k] == histogram.quantile(stats.counts, 0.5)
    assert hour_stats.hour_of_rows([], 5, "x")[0] == []
    with pytest.raises(ValueError, match="B 2026-11-02 both marks hour 6"):
        hour_stats.hour_of_rows(rows, 6, "2026-11-02 both")
