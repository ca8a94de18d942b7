"""Track curvature as the vehicle measures it, for the curvature axis of the calibration.

On gentle curves (R 2–5 km) every statistic reads a lower μ than on straight track at the same
adhesion: the steady curving creep forces and the cant deficiency use part of the adhesion, and
the wheelsets run off-centre (docs/estimators/curvature.md). The calibration therefore maps
each estimator's straight-track μ to the true μ per curvature level
(:class:`estimator.estimation.calibration_set.CurveMap`), and needs the curvature of the track
under the estimator's window, in service as in the calibration runs.

Curvature comes from the yaw gyros: on a curve of curvature κ a vehicle at speed V turns at
ψ̇ = V κ, so κ = mean(ψ̇) / V. Every yaw gyro present is averaged (body, bogies, wheelsets), as
the baseline estimator does: their switch-on biases (MEMS 0.2 °/s, 1 σ) are independent, so
the mean of seven has 0.08 °/s, i.e. κ ≈ 2.4e-5 1/m at 200 km/h and 8e-5 at 60 km/h, against
curve levels of 2e-4–5e-4. That is too much at low speed: a straight-track second with a 2 σ
bias read as an R = 5 km curve and got the curve correction (measured on the accuracy report's
runs, docs/estimators/curvature.md). So a curvature that a bias of :data:`DEAD_BAND_SIGMAS` σ
could explain counts as straight track (0). Above it the curvature is kept whole, not reduced
by the dead band: the calibration's levels are physical radii, and a reduced value put the
R = 3.5 km runs at 180 km/h into the R = 5 km level and left R = 3.5 km without fast maps.
The calibration is fitted on the same quantity, so both see the same levels.
"""

from __future__ import annotations

import math
from collections import deque

from estimator.estimation.base import SampleBlock

#: Yaw gyros averaged for the curvature (all see the curve's V κ; biases independent).
YAW_GYROS = ("c.wz", "b1.wz", "b2.wz", "w1.wz", "w2.wz", "w3.wz", "w4.wz")
#: Switch-on gyro bias the curvature must tolerate [rad/s]: MEMS, 0.2 °/s (1 σ, reference-values.md).
GYRO_BIAS_SIGMA = 0.2 * math.pi / 180.0
#: Curvature a bias of this many σ (of the mean of the gyros used) could fake is not counted.
DEAD_BAND_SIGMAS = 2.0
#: Seconds of per-block curvature kept (the longest estimator window is 10 s).
HISTORY_S = 24


def block_curvature(block: SampleBlock) -> float:
    """Signed mean curvature over one block, κ = mean(ψ̇) / V [1/m] (NaN without gyros or speed).

    Parameters
    ----------
    block : SampleBlock
        One frame; every yaw gyro of :data:`YAW_GYROS` present is used.
    """
    if not (block.n_samples and block.speed_mps > 0):
        return math.nan
    sums = [block.sum(c) for c in YAW_GYROS if c in block.channels]
    if not sums:
        return math.nan
    return sum(sums) / (len(sums) * block.n_samples) / float(block.speed_mps)  # mean of the gyros' means


class CurvatureTrack:
    """Per-block curvature of one vehicle's recent seconds; the mean over any window of them."""

    def __init__(self, history_s: int = HISTORY_S) -> None:
        self._blocks: deque[tuple[float, float, float, float]] = deque(maxlen=history_s)  # (t0, t1, κ, dead band)

    def reset(self) -> None:
        self._blocks.clear()

    def push(self, block: SampleBlock) -> None:
        kappa = block_curvature(block)
        if math.isfinite(kappa):
            gyros = sum(1 for c in YAW_GYROS if c in block.channels)
            dead = DEAD_BAND_SIGMAS * GYRO_BIAS_SIGMA / math.sqrt(gyros) / block.speed_mps
            self._blocks.append((block.t0_s, block.t0_s + block.duration_s, kappa, dead))

    def mean_abs(self, centre_s: float, window_s: float) -> float:
        """|mean κ| over the blocks overlapping ``centre_s ± window_s / 2`` [1/m]; 0 inside the bias dead band.

        The magnitude of the mean, not the mean magnitude: a gyro's noise averages out, the
        curve's steady yaw rate does not. 0 where a gyro bias could explain it all; NaN: no data.
        """
        lo, hi = centre_s - 0.5 * window_s, centre_s + 0.5 * window_s
        n, total, dead = 0, 0.0, 0.0
        for t0, t1, k, d in self._blocks:  # plain floats: this runs per estimator and second
            if t1 > lo and t0 < hi:
                n, total, dead = n + 1, total + k, dead + d
        if n == 0:
            return math.nan
        kappa = abs(total / n)
        return kappa if kappa > dead / n else 0.0
