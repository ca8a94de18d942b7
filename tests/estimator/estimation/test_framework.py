import math

import numpy as np
import pytest

from estimator.estimation.base import SampleBlock, abstain
from estimator.estimation.calibration import CalibrationError, CalibrationTable
from estimator.estimation.windows import MovingCovariance, MovingMeanSquare


def test_moving_rms_equals_rms_of_the_last_seconds() -> None:
    rng = np.random.default_rng(0)
    seconds = [rng.normal(0, 1 + i, 200) for i in range(8)]
    window = MovingMeanSquare(5)
    for i, block in enumerate(seconds):
        window.push(block)
        assert window.full is (i >= 4)
    expected = np.sqrt(np.mean(np.concatenate(seconds[-5:]) ** 2))
    assert window.rms == pytest.approx(expected)
    window.reset()
    assert math.isnan(window.rms)


def test_moving_correlation() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=2000)
    b = 0.6 * a + 0.8 * rng.normal(size=2000)
    window = MovingCovariance(10)
    for k in range(10):
        window.push(a[k * 200 : (k + 1) * 200], b[k * 200 : (k + 1) * 200])
    assert window.full
    assert window.correlation == pytest.approx(np.corrcoef(a, b)[0, 1])


def test_sample_block_checks_lengths() -> None:
    block = SampleBlock(0.0, 200.0, 30.0, {"w1.ay": np.zeros(200), "b1.wz": np.zeros(200)})
    assert block.n_samples == 200 and block.duration_s == 1.0 and block.has(("w1.ay",))
    with pytest.raises(ValueError):
        SampleBlock(0.0, 200.0, 30.0, {"w1.ay": np.zeros(200), "b1.wz": np.zeros(100)})
    assert abstain(1.0, "window").abstained


PAPER = CalibrationTable(np.array([55.6]), np.array([0.038, 0.072, 0.56]), np.array([[900.6, 1237.0, 3088.0]]))


def test_lookup_reproduces_the_calibration_points() -> None:
    for mu, ratio in zip(PAPER.mu, PAPER.statistic[0]):
        result = PAPER.lookup(float(ratio), 55.6)
        assert result.mu == pytest.approx(mu) and not result.extrapolated


def test_lookup_interpolates_log_log_and_clamps_outside() -> None:
    middle = math.exp((math.log(1237.0) + math.log(3088.0)) / 2)
    assert PAPER.lookup(middle, 55.6).mu == pytest.approx(math.sqrt(0.072 * 0.56))
    low = PAPER.lookup(500.0, 55.6)
    assert low.mu == pytest.approx(0.038) and low.extrapolated
    assert math.isnan(PAPER.lookup(-1.0, 55.6).mu)


def test_two_speed_rows_interpolate() -> None:
    table = CalibrationTable(np.array([30.0, 50.0]), np.array([0.05, 0.5]), np.array([[100.0, 400.0], [200.0, 800.0]]))
    assert table.row(40.0) == pytest.approx([math.sqrt(100 * 200), math.sqrt(400 * 800)])
    assert table.in_speed_range(52.0) and not table.in_speed_range(70.0)
    again = CalibrationTable.from_json(table.to_json())
    assert np.array_equal(again.statistic, table.statistic)


@pytest.mark.parametrize(
    "values",
    [
        [[1.0, 3.0, 2.0]],  # not monotonic
        [[1.0, -3.0, 2.0]],
        [[1.0, np.nan, 2.0]],
    ],
)
def test_bad_tables_are_refused(values) -> None:
    with pytest.raises(CalibrationError):
        CalibrationTable(np.array([50.0]), np.array([0.04, 0.07, 0.5]), np.array(values))


def test_decreasing_statistic_is_supported() -> None:
    table = CalibrationTable(np.array([50.0]), np.array([0.04, 0.4]), np.array([[0.8, 0.2]]))
    assert table.lookup(0.4, 50.0).mu == pytest.approx(math.exp(np.interp(math.log(0.4), [math.log(0.2), math.log(0.8)], [math.log(0.4), math.log(0.04)])))


@pytest.mark.parametrize("layout", ["stacked float64", "separate float64", "float32", "mixed"])
def test_block_channel_sums_and_means_are_numpys_bit_for_bit(layout: str) -> None:
    """SampleBlock.sum / .mean against np.add.reduce(…, dtype=float64) and np.mean, per channel."""
    rng = np.random.default_rng(len(layout))
    names = ("w1.ay", "w1.wz", "b1.ay", "b1.wz", "b2.wz", "c.wz")
    for _ in range(100):
        n = int(rng.integers(1, 400))
        rows = rng.normal(size=(len(names), n)) * 10.0 ** rng.uniform(-6, 2, (len(names), 1)) + rng.normal(size=(len(names), 1))
        channels = {
            "stacked float64": dict(zip(names, rows)),
            "separate float64": {k: row.copy() for k, row in zip(names, rows)},
            "float32": {k: row.astype(np.float32) for k, row in zip(names, rows)},
            "mixed": {k: row.astype(np.float32) if i % 2 else row.copy() for i, (k, row) in enumerate(zip(names, rows))},
        }[layout]
        block = SampleBlock(0.0, 200.0, 30.0, channels)
        asked = list(names)
        rng.shuffle(asked)
        for k in asked:  # in any order, means before sums or after
            assert block.mean(k) == float(np.mean(channels[k]))
            assert block.sum(k) == float(np.add.reduce(channels[k], dtype=np.float64))
        block.forget()
        assert block.sum(names[0]) == float(np.add.reduce(channels[names[0]], dtype=np.float64))
