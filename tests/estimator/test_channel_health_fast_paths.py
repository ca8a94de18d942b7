"""The compiled and cached paths of the sensor-health checks give what the numpy forms give, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator import health
from estimator.health import ChannelHealthMonitor, ChannelReference, ReferenceTable


def _frames(seed: int) -> list[np.ndarray]:
    """Random frames with what the detectors look for: repeats, clipping, NaN, ±inf, both sample types."""
    rng = np.random.default_rng(seed)
    out = []
    for trial in range(600):
        # wide magnitudes: the extremes' tolerance must be computed in the samples' own type to count alike
        x = rng.normal(0.0, 1.0, (int(rng.integers(1, 8)), int(rng.integers(1, 230)))) * 10.0 ** rng.uniform(-8, 8)
        if trial % 3 == 1:
            x = np.round(x * 4) / 4  # many repeats
        if trial % 5 == 2:
            x = np.clip(x, -0.4, 0.4)  # on the extremes
        if trial % 7 == 3:
            x[rng.random(x.shape) < 0.05] = math.nan
        if trial % 11 == 4:
            x[rng.random(x.shape) < 0.05] = math.inf * rng.choice([-1.0, 1.0])
        x = x.astype(np.float32 if trial % 2 else np.float64)
        out.append(x[:, ::2] if trial % 4 == 0 and x.shape[1] > 1 else x)
    # the second sample is on the minimum's float32 tolerance, and would be off it in float64
    out.append(np.array([[-267456.7, -267456.4, 0.0, 243235.0]], dtype=np.float32))
    return out


def _numpy_counts(x: np.ndarray, limit: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """The counts of :func:`health._row_counts`, in plain numpy (the vectorised form it replaced)."""
    hi, lo = np.maximum.reduce(x, axis=1), np.minimum.reduce(x, axis=1)
    tol = 1e-6 * np.maximum(np.abs(hi), np.abs(lo)) + 1e-12  # in the samples' own precision
    upper, lower = hi - tol, lo + tol
    n = x.shape[1]
    extreme = np.maximum(np.add.reduce(x >= upper[:, None], axis=1), np.add.reduce(x <= lower[:, None], axis=1))
    longest = np.ones(x.shape[0], dtype=np.int64)
    if n > 1:
        edge = (x[:, 1:] >= upper[:, None]) | (x[:, 1:] <= lower[:, None])
        same = (x[:, 1:] == x[:, :-1]) & ~edge  # repeats on the extremes are clipping, not a frozen value
        index = np.arange(n - 1)
        last_change = np.maximum.accumulate(np.where(same, -1, index), axis=1)
        longest = np.where(same, index - last_change, 0).max(axis=1) + 1
    on_rail = np.zeros(x.shape[0], dtype=np.int64) if limit is None else np.add.reduce(np.abs(x) >= limit[:, None], axis=1)
    return extreme, longest, on_rail


@pytest.mark.parametrize("with_full_scale", [False, True])
def test_compiled_counts_equal_the_numpy_ones(with_full_scale: bool) -> None:
    rng = np.random.default_rng(1)
    for x in _frames(0):
        limit = None
        if with_full_scale:
            fs = np.abs(x.astype(np.float64)).max(axis=1) * rng.choice([0.9, 1.0, 1.1])
            limit = np.where(np.isfinite(fs) & (fs > 0), fs * (1.0 - 1e-6), np.inf)
        with np.errstate(invalid="ignore"):
            expected = _numpy_counts(x, limit)
        got = tuple(np.empty(x.shape[0], dtype=np.int64) for _ in range(3))
        health._row_counts(x, x.dtype.type(1e-6), x.dtype.type(1e-12), health._NO_RAIL if limit is None else limit, *got)
        for e, g in zip(expected, got, strict=True):
            assert g.dtype == np.int64 and np.array_equal(e, g)


def test_frame_statistics_of_other_sample_types_count_as_their_native_float() -> None:
    x = np.random.default_rng(2).normal(0.0, 1.0, (3, 50))
    x[:, 10:20] = x[:, 10:11]  # a run
    x[0, :5] = x[0].max()  # on an extreme
    for samples, native in ((x.astype(np.float16), x.astype(np.float16).astype(np.float32)), (x.astype(">f4"), x.astype(np.float32)),
                            (x.astype(">f8"), x), ((x * 1000).astype(np.int16), (x * 1000).astype(np.int16).astype(np.float64))):
        stats, expected = health.frame_statistics(samples), health.frame_statistics(native)
        assert stats.longest_run.dtype == np.int64 and stats.extreme_count.shape == (3,)
        assert np.array_equal(stats.longest_run, expected.longest_run) and np.array_equal(stats.extreme_count, expected.extreme_count)


def test_ema_step_equals_the_vectorised_update() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        value = rng.normal(0.0, 1.0, 24) * 10 ** rng.uniform(-6, 3, 24)
        value[rng.random(24) < 0.3] = math.nan
        seconds = np.where(rng.random(24) < 0.3, 0.0, rng.uniform(0.0, 500.0, 24))
        idx = rng.permutation(24)[: int(rng.integers(0, 16))].astype(np.intp)
        sample = rng.normal(0.0, 1.0, idx.size)
        duration, tau = float(rng.uniform(0.1, 3.0)), float(rng.choice([20.0, 120.0, 300.0]))
        had = seconds[idx]
        weight = np.where(had > 0.0, np.maximum(duration / tau, duration / (had + duration)), 1.0)
        old = np.where(np.isnan(value[idx]), sample, value[idx])
        expected_value, expected_seconds = value.copy(), seconds.copy()
        expected_value[idx] = old + weight * (sample - old)
        expected_seconds[idx] = had + duration
        for k, i in enumerate(idx.tolist()):
            health._ema_step(value, seconds, i, float(sample[k]), duration, tau)
        assert value.tobytes() == expected_value.tobytes() and seconds.tobytes() == expected_seconds.tobytes()


def test_a_reference_table_reads_as_the_mapping_it_was_made_from() -> None:
    entries = {"b1.ay": ChannelReference(0.1, 0.02, 0.3), "c.ay": ChannelReference(moving_std=0.5)}
    table = ReferenceTable(entries)
    assert dict(table) == entries and table == entries and len(table) == 2 and "b1.ay" in table
    names = ("c.ay", "w1.ay", "b1.ay")
    arrays = table.arrays(names)
    plain = health.ReferenceArrays.of(entries, names)
    for field in ("moving_std", "offset", "spread"):
        assert getattr(arrays, field).tobytes() == getattr(plain, field).tobytes()
        assert not getattr(arrays, field).flags.writeable
    assert table.arrays(names) is arrays  # built once per channel tuple


def test_monitor_with_a_table_or_a_dict_decides_the_same() -> None:
    rng = np.random.default_rng(4)
    names = ("b1.ay", "b2.ay", "c.ay", "w1.ay", "b1.wz", "b2.wz")
    reference = {"b1.ay": ChannelReference(0.0, 0.01, 0.2), "c.ay": ChannelReference(0.05, 0.01, math.nan)}
    monitors = (ChannelHealthMonitor(), ChannelHealthMonitor())
    for second in range(80):
        x = rng.normal(0.0, 0.05, (len(names), 200)).astype(np.float32)
        if second >= 30:
            x[0] += 0.5  # biased against its siblings
        out = [m.update(float(second), names, x, 200.0, 30.0, None, r) for m, r in zip(monitors, (reference, ReferenceTable(reference)))]
        assert out[0] == out[1]
        assert monitors[0].levels.offset.tobytes() == monitors[1].levels.offset.tobytes()
    assert out[0] == {"b1.ay"}
    assert [s.channel for s in monitors[0].faults()] == ["b1.ay"] == [n for n, s in monitors[0].status().items() if not s.healthy]


def test_compile_kernels_runs_once() -> None:
    health.compile_kernels()
    health.compile_kernels()
    assert health._compiled
