"""Calibration fitting and the per-vehicle fusion of estimators, with simple test estimators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.estimation.base import Indication, SampleBlock, abstain
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.calibration_set import CalibrationSet, EstimatorCalibration
from estimator.estimation.fit import Sample, fit_all, fit_estimator
from estimator.estimation.fusion import Contribution, fuse
from estimator.estimation.vehicle import EstimatorSpec, VehicleEstimators
from estimator.estimation.windows import MovingMeanSquare
from estimator.vehicles import VEHICLE_CLASSES


class RmsEstimator:
    """Statistic: RMS of one channel over a window (a stand-in for a real estimator)."""

    name = "rms"
    required_channels = ("w1.ay",)

    def __init__(self, vehicle, table, window_s: int = 4, channel: str = "w1.ay") -> None:
        self.table, self.window, self.channel = table, MovingMeanSquare(window_s), channel

    def reset(self) -> None:
        self.window.reset()

    def push(self, block: SampleBlock) -> list[Indication]:
        self.window.push(block.channels[self.channel])
        centre = block.t0_s + block.duration_s - self.window.window_s / 2
        if not self.window.full:
            return [abstain(centre, "window")]
        stat = self.window.rms
        if self.table is None:
            return [Indication(centre, stat, math.nan, 0.0, "uncalibrated", block.speed_mps)]
        found = self.table.lookup(stat, block.speed_mps)
        return [Indication(centre, stat, found.mu, 0.5 if found.extrapolated else 1.0, None, block.speed_mps)]


def blocks(mu: float, seconds: int, speed: float, rng: np.random.Generator, t0: float = 0.0) -> list[SampleBlock]:
    # A synthetic 'vehicle' whose w1.ay RMS grows as sqrt(mu) and with speed.
    return [
        SampleBlock(t0 + k, 200.0, speed, {"w1.ay": rng.normal(0.0, math.sqrt(mu) * speed / 30.0, 200)})
        for k in range(seconds)
    ]


def statistics(mu: float, speed: float, seed: int) -> list[Sample]:
    estimator = RmsEstimator(None, None)
    out = []
    for block in blocks(mu, 30, speed, np.random.default_rng(seed)):
        for ind in estimator.push(block):
            if ind.reason == "uncalibrated":
                out.append(Sample(ind.statistic, ind.speed_mps, mu))
    return out


def test_fit_recovers_the_generating_relation() -> None:
    samples = [s for mu in (0.04, 0.07, 0.4) for v in (30.0, 50.0) for s in statistics(mu, v, int(mu * 1000 + v))]
    calibration, reason = fit_estimator(samples)
    assert reason is None and calibration is not None
    table = calibration.table
    assert table.mu.tolist() == [0.04, 0.07, 0.4]
    assert table.speed_mps.tolist() == pytest.approx([30.0, 50.0])
    # RMS ∝ sqrt(mu) · speed / 30 (the synthetic law) within the noise of 26 s of data per cell.
    assert table.statistic[0] == pytest.approx(np.sqrt([0.04, 0.07, 0.4]), rel=0.05)
    assert table.statistic[1] == pytest.approx(np.sqrt([0.04, 0.07, 0.4]) * 50 / 30, rel=0.05)
    assert 0.05 <= calibration.sigma_ln < 0.2


def test_fit_refuses_what_cannot_be_calibrated() -> None:
    flat = [Sample(1.0 + 0.01 * (i % 3), 40.0, mu) for mu in (0.04, 0.4) for i in range(20)]
    calibration, reason = fit_estimator(flat[:20])
    assert calibration is None and "two or more" in reason
    noisy = [Sample(s, 40.0, mu) for mu, stats in ((0.04, [1, 3, 2]), (0.07, [3, 1, 2]), (0.4, [2, 2, 2.5])) for s in stats * 4]
    fitted, notes = fit_all({"noisy": noisy})
    assert fitted == {} and "not calibrated" in notes[0]


def calibrated_set() -> CalibrationSet:
    samples = [s for mu in (0.04, 0.07, 0.4) for v in (30.0, 50.0) for s in statistics(mu, v, int(mu * 1000 + v))]
    fitted, _ = fit_all({"rms": samples})
    return CalibrationSet("mbv1", fitted, source="test")


def test_calibration_id_is_the_tables_digest_computed_once() -> None:
    """The id every vehicle's estimators read when they start: the SHA-256 of the tables, kept."""
    import hashlib
    import json

    calibration = calibrated_set()
    body = json.dumps({k: v.to_json() for k, v in sorted(calibration.estimators.items())}, sort_keys=True)
    assert calibration.calibration_id == f"mbv1-{hashlib.sha256(body.encode()).hexdigest()[:12]}"
    assert calibration.calibration_id is calibration.calibration_id  # kept, not computed again


def test_calibration_set_round_trip_and_id() -> None:
    calibration = calibrated_set()
    again = CalibrationSet.from_json(calibration.to_json())
    assert again.calibration_id == calibration.calibration_id and calibration.calibration_id.startswith("mbv1-")
    tampered = calibration.to_json()
    tampered["estimators"]["rms"]["sigma_ln"] = 9.0
    with pytest.raises(ValueError, match="does not match"):
        CalibrationSet.from_json(tampered)


def specs() -> tuple[EstimatorSpec, ...]:
    return (
        EstimatorSpec("rms", lambda v, t: RmsEstimator(v, t, 4), 4.0),
        EstimatorSpec("slow", lambda v, t: RmsEstimator(v, t, 10), 10.0),
    )


def test_vehicle_fuses_at_the_longest_window_centre() -> None:
    calibration = calibrated_set()
    both = CalibrationSet("mbv1", {"rms": calibration.estimators["rms"], "slow": calibration.estimators["rms"]})
    vehicle = VehicleEstimators(VEHICLE_CLASSES["mbv1"], both, specs())
    rng = np.random.default_rng(3)
    fused = [f for b in blocks(0.04, 20, 40.0, rng) + blocks(0.4, 20, 40.0, rng, t0=20.0) for f in vehicle.push(b)]
    assert [f.time_s for f in fused] == [float(t) for t in range(5, 36)]  # 10 s window: centres 5 … 35 s
    low = [f for f in fused if f.time_s <= 13]
    high = [f for f in fused if f.time_s >= 27]
    assert all(0.02 < f.mu < 0.08 for f in low) and all(0.2 < f.mu < 0.8 for f in high)
    assert all(f.used == ("rms", "slow") and f.confidence > 0 for f in low + high)
    vehicle.reset()
    assert vehicle.push(blocks(0.04, 1, 40.0, rng)[0]) == []


def test_uncalibrated_estimator_abstains_in_the_fusion() -> None:
    calibration = calibrated_set()  # has "rms" only
    vehicle = VehicleEstimators(VEHICLE_CLASSES["mbv1"], calibration, specs())
    fused = [f for b in blocks(0.07, 15, 40.0, np.random.default_rng(4)) for f in vehicle.push(b)]
    assert fused and all(f.used == ("rms",) and math.isnan(f.per_estimator["slow"]) for f in fused)


def test_fit_pools_levels_the_statistic_cannot_tell_apart() -> None:
    # Medians 10, 4, 5, 1 at μ 0.04, 0.07, 0.15, 0.4: 0.07 and 0.15 cross, pooled to 4.5.
    medians = {0.04: 10.0, 0.07: 4.0, 0.15: 5.0, 0.4: 1.0}
    samples = [Sample(m * (1 + 0.01 * (i % 3 - 1)), 40.0, mu) for mu, m in medians.items() for i in range(9)]
    calibration, reason = fit_estimator(samples)
    assert reason is None and calibration is not None
    row = calibration.table.statistic[0]
    assert np.all(np.diff(row) < 0)
    assert row[1] == pytest.approx(4.5, rel=0.01) and row[2] == pytest.approx(4.5, rel=0.01)
    assert row[0] == pytest.approx(10.0) and row[3] == pytest.approx(1.0, rel=1e-3)  # tie-break ramp


def test_conditional_residuals_say_where_an_estimator_is_good() -> None:
    # Statistic exact at μ 0.4 (and at 0.56, so 0.4 is not the table's end), ±50 % at the two low levels.
    rng = np.random.default_rng(8)
    samples = [Sample(mu * 10, 40.0, mu) for mu in (0.4, 0.56) for _ in range(40)]
    samples += [Sample(mu * 10 * float(np.exp(rng.normal(0, 0.5))), 40.0, mu) for mu in (0.04, 0.07) for _ in range(40)]
    calibration, _ = fit_estimator(samples)
    assert calibration is not None
    _, sigma_high = calibration.correction(0.4)
    _, sigma_low = calibration.correction(0.07)
    assert sigma_high < 0.1 < 0.3 < sigma_low
    again = CalibrationSet.from_json(CalibrationSet("mbv1", {"x": calibration}).to_json()).estimators["x"]
    assert again.correction(0.07) == pytest.approx(calibration.correction(0.07))


def test_an_end_band_is_no_more_certain_than_the_estimator() -> None:
    # Exact at the top level: lookups clamp there, so its in-sample spread says nothing.
    rng = np.random.default_rng(9)
    samples = [Sample(0.56 * 10, 40.0, 0.56) for _ in range(40)]
    samples += [Sample(mu * 10 * float(np.exp(rng.normal(0, 0.5))), 40.0, mu) for mu in (0.04, 0.07, 0.15) for _ in range(40)]
    calibration, _ = fit_estimator(samples)
    assert calibration is not None
    _, sigma_top = calibration.correction(0.56)
    _, sigma_bottom = calibration.correction(0.04)
    assert sigma_top == pytest.approx(calibration.sigma_ln) and sigma_top > 0.1
    assert sigma_bottom >= calibration.sigma_ln


@pytest.mark.parametrize("frame_s", [0.5, 2.0])
def test_one_fused_estimate_per_second_whatever_the_frame_length(frame_s: float) -> None:
    calibration = calibrated_set()
    vehicle = VehicleEstimators(VEHICLE_CLASSES["mbv1"], calibration, (EstimatorSpec("rms", lambda v, t: RmsEstimator(v, t, 4), 4.0),))
    rng = np.random.default_rng(5)
    n = int(200 * frame_s)
    blocks_ = [SampleBlock(k * frame_s, 200.0, 40.0, {"w1.ay": rng.normal(0, 0.2, n)}) for k in range(int(20 / frame_s))]
    times = [f.time_s for b in blocks_ for f in vehicle.push(b)]
    assert times == [float(t) for t in range(2, 19)]


class WindowMeanEstimator:
    """μ exactly: the geometric mean of a ``mu`` channel over the last ``window_s`` whole seconds."""

    name = "mean"
    required_channels = ("mu",)

    def __init__(self, vehicle, table, window_s: int) -> None:
        self.window_s, self.seconds = window_s, []

    def reset(self) -> None:
        self.seconds = []

    def push(self, block: SampleBlock) -> list[Indication]:
        self.seconds = [*self.seconds, float(np.mean(np.log(block.channels["mu"])))][-self.window_s:]
        centre = block.t0_s + block.duration_s - self.window_s / 2
        if len(self.seconds) < self.window_s:
            return [abstain(centre, "window")]
        return [Indication(centre, 0.0, math.exp(sum(self.seconds) / self.window_s), 1.0, None, block.speed_mps)]


def test_a_long_window_across_a_change_of_mu_is_trusted_less() -> None:
    # "slow" (10 s) is three times as certain as "fast" (4 s) on uniform rail; μ drops from 0.4
    # to 0.04 at 30 s. At 33 s the slow window holds 2 s of the dry side (it reads 0.063), the
    # fast windows centred at 30 and 36 s (its two halves) read 0.126 and 0.04.
    table = CalibrationTable(np.array([40.0]), np.array([0.04, 0.4]), np.array([[1.0, 2.0]]))
    calibration = CalibrationSet("mbv1", {"fast": EstimatorCalibration(table, 0.3, 100), "slow": EstimatorCalibration(table, 0.1, 100)})
    specs_ = (EstimatorSpec("fast", lambda v, t: WindowMeanEstimator(v, t, 4), 4.0),
              EstimatorSpec("slow", lambda v, t: WindowMeanEstimator(v, t, 10), 10.0))
    vehicle = VehicleEstimators(VEHICLE_CLASSES["mbv1"], calibration, specs_)
    mu = [0.4] * 30 + [0.04] * 30
    fused = {f.time_s: f for k, m in enumerate(mu) for f in vehicle.push(SampleBlock(float(k), 100.0, 40.0, {"mu": np.full(100, m)}))}
    plain = fuse(33.0, {"fast": Contribution(0.04, 1.0, 0.3), "slow": Contribution(0.4**0.2 * 0.04**0.8, 1.0, 0.1)})
    assert fused[33.0].per_estimator == pytest.approx(plain.per_estimator)
    assert plain.mu == pytest.approx(0.061, abs=0.001)  # what fusion without the windows' lengths says
    # slow's σ widened by the step ln(0.126 / 0.04) = 1.15: fast's 0.04 carries the fused value
    step = math.log(math.sqrt(0.4 * 0.04) / 0.04)
    widened = fuse(33.0, {"fast": Contribution(0.04, 1.0, 0.3), "slow": Contribution(0.4**0.2 * 0.04**0.8, 1.0, math.hypot(0.1, step))})
    assert fused[33.0].mu == pytest.approx(widened.mu, rel=1e-9) and fused[33.0].mu < 0.042
    assert fused[33.0].confidence < plain.confidence
    # uniform rail on both sides (no step in either window): exactly the plain inverse-variance mean
    for when, value in ((20.0, 0.4), (45.0, 0.04)):
        same = fuse(when, {"fast": Contribution(value, 1.0, 0.3), "slow": Contribution(value, 1.0, 0.1)})
        assert fused[when].mu == pytest.approx(same.mu, rel=1e-12) and fused[when].confidence == pytest.approx(same.confidence)


def _step_vehicle(before: float, after: float, fast_s: int = 4) -> dict[float, object]:
    """A ``fast_s`` and a 10 s window estimator over μ ``before`` until 30 s, ``after`` from then on; fused by time."""
    table = CalibrationTable(np.array([40.0]), np.array([0.04, 0.4]), np.array([[1.0, 2.0]]))
    calibration = CalibrationSet("mbv1", {"fast": EstimatorCalibration(table, 0.3, 100), "slow": EstimatorCalibration(table, 0.1, 100)})
    specs_ = (EstimatorSpec("fast", lambda v, t: WindowMeanEstimator(v, t, fast_s), float(fast_s)),
              EstimatorSpec("slow", lambda v, t: WindowMeanEstimator(v, t, 10), 10.0))
    vehicle = VehicleEstimators(VEHICLE_CLASSES["mbv1"], calibration, specs_)
    mu = [before] * 30 + [after] * 30
    return {f.time_s: f for k, m in enumerate(mu) for f in vehicle.push(SampleBlock(float(k), 100.0, 40.0, {"mu": np.full(100, m)}))}


def test_at_a_step_the_short_windows_on_the_side_of_the_fused_second_are_used() -> None:
    # μ 0.4 → 0.04 at 30 s. At 31 s the centred 4 s window (29–33 s) holds 1 s of dry rail and
    # reads 0.4^¼·0.04^¾ = 0.071; the 4 s windows just before (27–31 s, 0.225) and after
    # (31–35 s, 0.04) differ by ln 5.6 = 1.73, more than 2σ (2·√2·0.3 = 0.85): a step. The
    # centred value is nearer the after side, so 31 s is after the step: its 0.04 is fused.
    fused = _step_vehicle(0.4, 0.04)
    slow = Contribution(0.4**0.4 * 0.04**0.6, 1.0, math.hypot(0.1, math.log(0.4 / 0.04)))  # widened as before
    after = fuse(31.0, {"fast": Contribution(0.04, 1.0, 0.3), "slow": slow})
    centred = fuse(31.0, {"fast": Contribution(0.4**0.25 * 0.04**0.75, 1.0, 0.3), "slow": slow})
    assert fused[31.0].mu == pytest.approx(after.mu, rel=1e-9) and fused[31.0].mu < centred.mu
    # each estimator's own value is still its centred window's
    assert fused[31.0].per_estimator["fast"] == pytest.approx(0.4**0.25 * 0.04**0.75)
    # at 29 s (27–31 s: 3 s dry) the centred window is nearer the before side: 25–29 s, dry
    slow = Contribution(0.4**0.6 * 0.04**0.4, 1.0, math.hypot(0.1, math.log(0.4 / 0.04)))
    before = fuse(29.0, {"fast": Contribution(0.4, 1.0, 0.3), "slow": slow})
    assert fused[29.0].mu == pytest.approx(before.mu, rel=1e-9)


def test_the_side_is_decided_at_the_fused_second_itself_not_half_a_second_before() -> None:
    # 5 s windows end on whole seconds, so they are centred on half seconds: none at 30 s. μ
    # 0.4 → 0.04 at 30 s; the 5 s windows centred at 29.5 and 30.5 s hold 2 and 3 s of the low
    # side, and cross halfway (2.5 s of each) at 30 s: 30 s is on the step, and takes the after
    # side (its window 30–35 s: 0.04). The window nearest 30 s, 29.5 s, is on the dry side of
    # halfway: deciding by it (ties keep the earlier) took the before side, the rail up to 30 s.
    fused = _step_vehicle(0.4, 0.04, fast_s=5)
    slow = Contribution(math.sqrt(0.4 * 0.04), 1.0, math.hypot(0.1, math.log(0.4 / 0.04)))  # 25–35 s, widened by the step
    after = fuse(30.0, {"fast": Contribution(0.04, 1.0, 0.3), "slow": slow})
    before = fuse(30.0, {"fast": Contribution(0.4, 1.0, 0.3), "slow": slow})
    assert fused[30.0].mu == pytest.approx(after.mu, rel=1e-9) and after.mu < before.mu
    assert fused[30.0].per_estimator["fast"] == pytest.approx(0.4**0.6 * 0.04**0.4)  # its own: the nearest, 29.5 s
    # a second either side both rules agree; the 10 s window's halves differ by 4 of 5 s there
    widened = math.hypot(0.1, 0.8 * math.log(0.4 / 0.04))
    assert fused[29.0].mu == pytest.approx(
        fuse(29.0, {"fast": Contribution(0.4, 1.0, 0.3), "slow": Contribution(0.4**0.6 * 0.04**0.4, 1.0, widened)}).mu, rel=1e-9)
    assert fused[31.0].mu == pytest.approx(
        fuse(31.0, {"fast": Contribution(0.04, 1.0, 0.3), "slow": Contribution(0.4**0.4 * 0.04**0.6, 1.0, widened)}).mu, rel=1e-9)


def test_a_change_within_the_noise_keeps_the_centred_windows() -> None:
    # 0.4 → 0.3: the halves differ by ln(4/3) = 0.29 < 0.85, no step: the centred values are fused
    fused = _step_vehicle(0.4, 0.3)
    step = math.log(0.4 / 0.3)
    slow = Contribution(0.4**0.4 * 0.3**0.6, 1.0, math.hypot(0.1, step))
    centred = fuse(31.0, {"fast": Contribution(0.4**0.25 * 0.3**0.75, 1.0, 0.3), "slow": slow})
    assert fused[31.0].mu == pytest.approx(centred.mu, rel=1e-9)


class _Recomputing(VehicleEstimators):
    """A vehicle that recomputes every look-up: no calibrated contribution or short-window fusion is reused."""

    def _contribution(self, name, when):  # type: ignore[no-untyped-def]
        self._corrected.clear()
        return super()._contribution(name, when)

    def _contributions(self, when, short):  # type: ignore[no-untyped-def]
        return super()._contributions(when, {})


def test_each_indication_is_calibrated_once_and_the_fused_values_are_those_recomputed() -> None:
    table = CalibrationTable(np.array([40.0]), np.array([0.04, 0.4]), np.array([[1.0, 2.0]]))
    specs_ = (EstimatorSpec("fast", lambda v, t: WindowMeanEstimator(v, t, 4), 4.0),
              EstimatorSpec("slow", lambda v, t: WindowMeanEstimator(v, t, 10), 10.0))
    rng = np.random.default_rng(11)
    mu = np.exp(rng.normal(math.log(0.2), 0.6, 80)).clip(0.03, 0.5)  # steps large and small
    mu[30:45] = 0.04
    runs = {}
    for cls in (VehicleEstimators, _Recomputing):
        calibration = CalibrationSet("mbv1", {"fast": EstimatorCalibration(table, 0.3, 100), "slow": EstimatorCalibration(table, 0.1, 100)})
        calls: list[float] = []
        for estimator_calibration in calibration.estimators.values():
            correction = estimator_calibration.correction

            def counted(m, *args, _correction=correction):  # type: ignore[no-untyped-def]
                calls.append(m)
                return _correction(m, *args)

            object.__setattr__(estimator_calibration, "correction", counted)
        vehicle = cls(VEHICLE_CLASSES["mbv1"], calibration, specs_)
        fused = [f for k, m in enumerate(mu) for f in vehicle.push(SampleBlock(float(k), 100.0, 40.0, {"mu": np.full(100, m)}))]
        runs[cls] = (fused, len(calls))
    (cached, cached_calls), (recomputed, recomputed_calls) = runs[VehicleEstimators], runs[_Recomputing]
    assert [(f.time_s, f.mu, f.confidence, f.used, dict(f.per_estimator)) for f in cached] == \
        [(f.time_s, f.mu, f.confidence, f.used, dict(f.per_estimator)) for f in recomputed]
    assert any(f.mu < 0.06 for f in cached)  # the patch was seen
    # one correction per valid indication (77 of the fast, 71 of the slow estimator at most)
    assert cached_calls <= (80 - 3) + (80 - 9) < recomputed_calls
