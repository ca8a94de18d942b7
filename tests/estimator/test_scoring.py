import math

import numpy as np
import pytest

from estimator.evaluation.scoring import RunEstimates, RunTruth, combine, score_run

PATCH = (1000.0, 1600.0)  # three whole 200 m segments of μ = 0.04


def mu_at(c: np.ndarray) -> np.ndarray:
    return np.where((c >= PATCH[0]) & (c < PATCH[1]), 0.04, 0.3)


def truth(increasing: bool = True) -> RunTruth:
    t = np.arange(0.0, 100.0)
    c = 200.0 + 30.0 * t if increasing else 3200.0 - 30.0 * t
    return RunTruth(t, c, mu_at, leading_offset_m=10.0, low_patches=(PATCH,))


def perfect(run: RunTruth, bias: float = 1.0) -> RunEstimates:
    return RunEstimates(run.time_s, run.chainage_m.copy(), mu_at(run.chainage_m) * bias)


def test_perfect_estimates_score_perfectly() -> None:
    run = truth()
    score = score_run(run, perfect(run))
    summary = score.summary()
    assert summary["recall"] == 1.0 and summary["precision"] == 1.0
    assert summary["false_alarm_rate"] == 0.0 and summary["band_accuracy"] == 1.0
    assert summary["median_log_error"] == pytest.approx(0.0)
    assert score.patches == score.patches_detected == 1
    # Leading wheelset enters at t = (990 - 200) / 30; the first estimate inside is at t = 27 s.
    assert score.delays_s[0] == pytest.approx(27.0 - 790.0 / 30.0)


def test_low_passes_and_dry_passes_are_counted() -> None:
    run = truth()
    score = score_run(run, perfect(run))
    low = [p for p in score.passes if p.truth_low_fraction >= 0.9]
    assert [p.segment_from_m for p in low] == [1000.0, 1200.0, 1400.0]
    assert all(p.dry for p in score.passes if p.segment_from_m >= 1600.0 or p.segment_from_m < 1000.0)
    assert score.low_passes == 3 and score.dry_passes == len(score.passes) - 3
    assert score.recall_standard_error == 0.0  # every low pass found: no spread


def test_recall_standard_error_is_binomial_over_the_low_passes() -> None:
    run = truth()
    estimates = perfect(run)
    miss = (estimates.chainage_m >= 1000.0) & (estimates.chainage_m < 1200.0)  # the first low segment read dry
    score = score_run(run, RunEstimates(estimates.time_s, estimates.chainage_m, np.where(miss, 0.3, estimates.mu)))
    assert score.recall == pytest.approx(2 / 3)
    assert score.recall_standard_error == pytest.approx(math.sqrt(2 / 3 * 1 / 3 / 3))
    assert score.summary()["low_passes"] == 3.0


def test_biased_estimates_raise_false_alarms_and_miss_bands() -> None:
    run = truth()
    low_biased = score_run(run, perfect(run, bias=0.25))  # dry 0.3 → 0.075: false alarms everywhere
    assert low_biased.false_alarm_rate == 1.0 and low_biased.precision < 0.5
    high_biased = score_run(run, perfect(run, bias=3.0))  # low 0.04 → 0.12: every low pass missed
    assert high_biased.recall == 0.0 and high_biased.patches_detected == 0
    assert high_biased.median_log_error == pytest.approx(math.log(3.0))


def test_unplaced_or_abstaining_estimates_do_not_count() -> None:
    run = truth()
    estimates = perfect(run)
    none = RunEstimates(estimates.time_s, np.full_like(estimates.chainage_m, np.nan), estimates.mu)
    score = score_run(run, none)
    assert score.coverage == 0.0 and math.isnan(score.recall)
    assert score.low_passes == 0 and math.isnan(score.recall_standard_error)


def test_decreasing_run_and_combination() -> None:
    up, down = truth(True), truth(False)
    total = combine([score_run(up, perfect(up)), score_run(down, perfect(down))])
    assert total.patches == 2 and total.recall == 1.0 and total.false_alarm_rate == 0.0
