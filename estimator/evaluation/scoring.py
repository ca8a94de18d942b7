"""Accuracy of low-adhesion detection, scored per pass of a vehicle through a 200 m segment.

Definitions (interfaces.md §4): a pass's estimate is the median μ of the estimates that refer to
it; the pass is truly *low* where ≥ 90 % of the segment has μ below the threshold (0.09), *not
low* where ≤ 10 % has, and passes in between (patch edges) are left out. Recall and precision
are those of low detection over passes; the false-alarm rate is the share of *dry* passes
(μ ≥ 0.15 throughout) estimated low; band accuracy compares bands; the log error is the median
|ln μ_est − ln μ_true|. A low patch is detected when a low estimate refers to it between the
leading wheelset's entry and 30 s after the vehicle has left it; the delay is measured from the
leading wheelset's entry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from estimator.estimation.bands import LOW_ADHESION_MU, band_of

SEGMENT_M = 200.0
DRY_MU = 0.15
DETECTION_GRACE_S = 30.0
_PROBE_M = 1.0  # the μ profile is sampled this finely along a segment

FloatArray = npt.NDArray[np.float64]
MuOfChainage = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class RunTruth:
    """One simulated run: where the body centre was each second, and μ along the line."""

    time_s: FloatArray
    chainage_m: FloatArray  # body centre
    mu_at: MuOfChainage
    leading_offset_m: float  # leading wheelset ahead of the body centre
    low_patches: tuple[tuple[float, float], ...] = ()  # chainage ranges with μ below the threshold


@dataclass(frozen=True)
class RunEstimates:
    time_s: FloatArray
    chainage_m: FloatArray  # NaN where not placed
    mu: FloatArray  # NaN where abstained


@dataclass(frozen=True, slots=True)
class PassScore:
    segment_from_m: float
    truth_low_fraction: float
    truth_mu: float  # median μ over the segment
    estimate_mu: float  # median of the estimates referring to the pass (NaN: none)
    dry: bool


@dataclass
class Score:
    passes: list[PassScore] = field(default_factory=list)
    patches: int = 0
    patches_detected: int = 0
    delays_s: list[float] = field(default_factory=list)

    def _scored(self) -> list[PassScore]:
        return [p for p in self.passes if math.isfinite(p.estimate_mu)]

    def _low(self, p: PassScore) -> bool:
        return p.truth_low_fraction >= 0.9

    def _clear(self, p: PassScore) -> bool:
        return p.truth_low_fraction <= 0.1

    @property
    def low_passes(self) -> int:
        """Scored passes that are truly low: the sample :attr:`recall` is a share of."""
        return sum(self._low(p) for p in self._scored())

    @property
    def dry_passes(self) -> int:
        """Scored dry passes: the sample :attr:`false_alarm_rate` is a share of."""
        return sum(p.dry for p in self._scored())

    @property
    def recall(self) -> float:
        low = [p for p in self._scored() if self._low(p)]
        return sum(p.estimate_mu < LOW_ADHESION_MU for p in low) / len(low) if low else math.nan

    @property
    def recall_standard_error(self) -> float:
        """Binomial standard error of :attr:`recall`, √(r (1 − r) / n), as if the passes were independent.

        Passes of one patch are not (they share its μ, speed and curve), so this is a lower bound on
        how much a test set of this size can move the figure.
        """
        r, n = self.recall, self.low_passes
        return math.sqrt(r * (1.0 - r) / n) if n else math.nan

    @property
    def precision(self) -> float:
        flagged = [p for p in self._scored() if (self._low(p) or self._clear(p)) and p.estimate_mu < LOW_ADHESION_MU]
        return sum(self._low(p) for p in flagged) / len(flagged) if flagged else math.nan

    @property
    def false_alarm_rate(self) -> float:
        dry = [p for p in self._scored() if p.dry]
        return sum(p.estimate_mu < LOW_ADHESION_MU for p in dry) / len(dry) if dry else math.nan

    @property
    def band_accuracy(self) -> float:
        scored = [p for p in self._scored() if self._low(p) or self._clear(p)]
        return sum(band_of(p.estimate_mu) == band_of(p.truth_mu) for p in scored) / len(scored) if scored else math.nan

    @property
    def median_log_error(self) -> float:
        scored = [p for p in self._scored() if self._low(p) or self._clear(p)]
        return float(np.median([abs(math.log(p.estimate_mu / p.truth_mu)) for p in scored])) if scored else math.nan

    @property
    def coverage(self) -> float:
        """Share of passes that got an estimate at all."""
        return len(self._scored()) / len(self.passes) if self.passes else math.nan

    def merge(self, other: Score) -> Score:
        return Score(self.passes + other.passes, self.patches + other.patches,
                     self.patches_detected + other.patches_detected, self.delays_s + other.delays_s)

    def summary(self) -> dict[str, float]:
        return {
            "passes": float(len(self.passes)),
            "coverage": self.coverage,
            "low_passes": float(self.low_passes),
            "dry_passes": float(self.dry_passes),
            "recall": self.recall,
            "recall_standard_error": self.recall_standard_error,
            "precision": self.precision,
            "false_alarm_rate": self.false_alarm_rate,
            "band_accuracy": self.band_accuracy,
            "median_log_error": self.median_log_error,
            "patches": float(self.patches),
            "patches_detected": float(self.patches_detected),
            "median_delay_s": float(np.median(self.delays_s)) if self.delays_s else math.nan,
        }


def score_run(truth: RunTruth, estimates: RunEstimates) -> Score:
    """Score one run's estimates (one vehicle) against its truth."""
    score = Score()
    lo, hi = float(np.min(truth.chainage_m)), float(np.max(truth.chainage_m))
    first = math.ceil(lo / SEGMENT_M) * SEGMENT_M  # only segments the body centre crossed whole
    for start in np.arange(first, hi - SEGMENT_M + 1e-9, SEGMENT_M):
        probe = np.arange(start + _PROBE_M / 2, start + SEGMENT_M, _PROBE_M)
        mu = truth.mu_at(probe)
        inside = (estimates.chainage_m >= start) & (estimates.chainage_m < start + SEGMENT_M) & np.isfinite(estimates.mu)
        estimate = float(np.median(estimates.mu[inside])) if inside.any() else math.nan
        score.passes.append(PassScore(float(start), float(np.mean(mu < LOW_ADHESION_MU)), float(np.median(mu)),
                                      estimate, bool(np.all(mu >= DRY_MU))))
    increasing = truth.chainage_m[-1] >= truth.chainage_m[0]
    for a, b in truth.low_patches:
        entry_c, exit_c = (a, b) if increasing else (b, a)
        t_entry = _time_at(truth, entry_c - (truth.leading_offset_m if increasing else -truth.leading_offset_m))
        t_exit = _time_at(truth, exit_c + (truth.leading_offset_m if increasing else -truth.leading_offset_m))
        if not (math.isfinite(t_entry) and math.isfinite(t_exit)):
            continue  # the run does not cross the whole patch
        score.patches += 1
        hits = (
            (estimates.chainage_m >= a) & (estimates.chainage_m < b) & (estimates.mu < LOW_ADHESION_MU)
            & (estimates.time_s >= t_entry) & (estimates.time_s <= t_exit + DETECTION_GRACE_S)
        )
        if hits.any():
            score.patches_detected += 1
            score.delays_s.append(float(estimates.time_s[hits].min() - t_entry))
    return score


def _time_at(truth: RunTruth, chainage: float) -> float:
    """When the body centre was at ``chainage`` (NaN outside the run)."""
    c, t = truth.chainage_m, truth.time_s
    if c[-1] < c[0]:
        c, t = c[::-1], t[::-1]
    if not (c[0] <= chainage <= c[-1]):
        return math.nan
    return float(np.interp(chainage, c, t))


def combine(scores: Sequence[Score]) -> Score:
    total = Score()
    for score in scores:
        total = total.merge(score)
    return total
