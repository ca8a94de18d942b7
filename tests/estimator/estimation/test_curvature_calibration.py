"""The calibration's curvature axis: measured curvature, curve maps, and their use in correction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.estimation.base import SampleBlock
from estimator.estimation.calibration_set import CalibrationSet, CurveMap, EstimatorCalibration
from estimator.estimation.curvature import GYRO_BIAS_SIGMA, YAW_GYROS, CurvatureTrack, block_curvature
from estimator.estimation.fit import CURVATURE_LEVELS_1PM, Sample, curvature_level, fit_estimator

MUS = (0.025, 0.05, 0.09, 0.15, 0.3, 0.56)
SPEEDS = (20.0, 40.0)


def _block(t0: float, speed: float, kappa: float, gyros: tuple[str, ...] = YAW_GYROS) -> SampleBlock:
    rng = np.random.default_rng(int(t0))
    return SampleBlock(t0, 100.0, speed, {g: speed * kappa + 1e-4 * rng.standard_normal(100) for g in gyros})


def test_block_curvature_is_yaw_rate_over_speed() -> None:
    assert block_curvature(_block(0.0, 40.0, -1 / 3000)) == pytest.approx(-1 / 3000, rel=1e-3)
    assert math.isnan(block_curvature(SampleBlock(0.0, 100.0, 40.0, {"w1.ay": np.zeros(100)})))


def test_track_mean_removes_the_gyro_bias_dead_band() -> None:
    track = CurvatureTrack()
    for t in range(10):
        track.push(_block(float(t), 20.0, 1e-5))  # a bias-sized yaw rate on straight track
    assert track.mean_abs(5.0, 10.0) == 0.0
    track.reset()
    assert math.isnan(track.mean_abs(5.0, 10.0))
    for t in range(10):
        track.push(_block(float(t), 40.0, 1 / 2000))
    kappa = track.mean_abs(5.0, 10.0)
    assert kappa == pytest.approx(1 / 2000, rel=0.01)
    assert 1 / 2000 > 2 * GYRO_BIAS_SIGMA / math.sqrt(len(YAW_GYROS)) / 40.0 > 1e-5


def _samples(kappa: float, statistic_of_mu, n: int = 12) -> list[Sample]:
    rng = np.random.default_rng(7)
    return [Sample(statistic_of_mu(mu, v) * float(np.exp(0.02 * rng.standard_normal())), v, mu, kappa)
            for mu in MUS for v in SPEEDS for _ in range(n)]


def _straight(mu: float, v: float) -> float:
    return 10.0 * mu * (1.0 + v / 100.0)


def _curved(mu: float, v: float) -> float:
    # on the curve the statistic reads a lower μ, the more so the faster (cant deficiency)
    return _straight(mu, v) * (0.8 if v < 30 else 0.6)


def test_curve_maps_undo_what_the_curve_does() -> None:
    kappa = CURVATURE_LEVELS_1PM[2]
    straight_only, _ = fit_estimator(_samples(0.0, _straight))
    calibration, reason = fit_estimator(_samples(0.0, _straight) + _samples(kappa, _curved))
    assert reason is None and calibration is not None and straight_only is not None
    # the table and straight-track residuals come from the straight seconds only
    np.testing.assert_allclose(calibration.table.statistic, straight_only.table.statistic)
    assert calibration.conditional == straight_only.conditional
    assert {(c.curvature_1pm, round(c.speed_mps)) for c in calibration.curves} == {(kappa, 20), (kappa, 40)}
    for mu in (0.05, 0.15, 0.3):
        for v in SPEEDS:
            mu_straight = calibration.table.lookup(_curved(mu, v), v).mu
            bias, sigma = calibration.correction(mu_straight, kappa, v)
            assert math.exp(math.log(mu_straight) + bias) == pytest.approx(mu, rel=0.1)
            assert 0 < sigma < 0.5
            # without the curvature the curve's reading is taken at face value: wrong by far more
            uncorrected = calibration.table.lookup(_curved(mu, v), v).mu * math.exp(calibration.correction(mu_straight)[0])
            if v > 30 and mu < 0.5:
                assert abs(math.log(uncorrected / mu)) > 0.4


def test_correction_interpolates_curvature_from_straight_and_speed_between_maps() -> None:
    level = CURVATURE_LEVELS_1PM[1]
    slow = CurveMap(level, 20.0, (0.05, 0.3), (0.04, 0.2), 0.3)
    fast = CurveMap(level, 40.0, (0.05, 0.3), (0.02, 0.1), 0.5)
    calibration = EstimatorCalibration(fit_estimator(_samples(0.0, _straight))[0].table, 0.2, 10, (), (slow, fast))
    assert calibration.correction(0.1, 0.0, 30.0) == (0.0, 0.2)  # straight (within the dead band)
    b_slow, s_slow = calibration.correction(0.1, level, 20.0)
    b_fast, s_fast = calibration.correction(0.1, level, 40.0)
    assert (b_slow, s_slow) == pytest.approx(slow.correction(0.1))
    assert (b_fast, s_fast) == pytest.approx(fast.correction(0.1))
    assert b_fast > b_slow > 0  # the faster, the more a curve's reading is raised back
    b_mid, s_mid = calibration.correction(0.1, level, 30.0)
    assert b_mid == pytest.approx(0.5 * (b_slow + b_fast)) and s_mid == pytest.approx(0.4)
    assert calibration.correction(0.1, level, 60.0) == pytest.approx((b_fast, s_fast))
    # half way from straight to the level: half the correction, σ half way from the straight σ
    b_half, s_half = calibration.correction(0.1, 0.5 * level, 40.0)
    assert b_half == pytest.approx(0.5 * b_fast) and s_half == pytest.approx(0.5 * (0.2 + s_fast))
    assert calibration.correction(0.1, 3 * level, 40.0) == pytest.approx((b_fast, s_fast))  # beyond: the sharpest
    assert calibration.correction(0.1, math.nan, 30.0) == (0.0, 0.2)


def test_curve_maps_survive_json_and_leave_straight_ids_alone() -> None:
    straight, _ = fit_estimator(_samples(0.0, _straight))
    curved, _ = fit_estimator(_samples(0.0, _straight) + _samples(CURVATURE_LEVELS_1PM[3], _curved))
    assert "curves" not in straight.to_json() and curved.curves
    one = CalibrationSet("mbv1", {"x": curved})
    again = CalibrationSet.from_json(one.to_json())
    assert again.calibration_id == one.calibration_id
    assert again.estimators["x"].correction(0.1, CURVATURE_LEVELS_1PM[3], 30.0) == pytest.approx(
        curved.correction(0.1, CURVATURE_LEVELS_1PM[3], 30.0))
    assert CalibrationSet("mbv1", {"x": straight}).calibration_id != one.calibration_id


def test_curvature_level_of_unknown_curvature_is_straight() -> None:
    assert curvature_level(math.nan) == 0
    assert curvature_level(-CURVATURE_LEVELS_1PM[3]) == len(CURVATURE_LEVELS_1PM) - 1
