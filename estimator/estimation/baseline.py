"""The one-statistic baseline, and the windowed-estimator skeleton the direct estimators share.

:class:`WindowedEstimator` does everything the direct-data estimators have in common
(``base.py`` contract): channel / rate / speed / curve checks with abstention, a warm-up after
every reset (filter transients, delay-line history), per-second summaries in moving windows
(``windows.py``), the calibration lookup and the quality figure. A subclass says which
channels it needs, filters each block (:meth:`WindowedEstimator._process`) into per-second
sums, and turns the full window into a statistic (:meth:`WindowedEstimator._statistic`).

:class:`BaselineEstimator` ("baseline") is the floor every real estimator must beat:

    S = RMS(ω_b1) / RMS(a_b1)   [s/m],

the RMS of the leading bogie's yaw rate over the RMS of its lateral acceleration, both
band-passed 0.2–20 Hz (bias, drift and the curve's quasi-static ``v/R`` and cant deficiency
removed) over a 10 s window. For a bogie that follows the track kinematically, ``ω = v·y''``
and ``a = v²·y''`` (alignment ``y(s)``), so ``S ≈ 1/v``: the calibration table's speed rows
absorb that. At low adhesion the bogie stops following the track (hunting raises ``a``),
which is all this statistic sees. It has no physics of creep in it, hence "floor".
"""

from __future__ import annotations

import math
from collections import deque
from typing import ClassVar

import numpy as np

from estimator.estimation.base import MIN_RATE_HZ, Indication, SampleBlock, abstain
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.numpy_scalars import np_clip, np_mean
from estimator.estimation.signals import StreamingFilter, bandpass_sos
from estimator.estimation.windows import MovingMeanSquare
from estimator.vehicles.params import VehicleParams

#: Gyro white-noise density the quality figures assume [rad/s/√Hz]: MEMS grade, 0.01 °/s/√Hz
#: (reference-values.md "Sensors"). Conservative for better gyros.
GYRO_NOISE_DENSITY = 0.01 * math.pi / 180.0
#: Switch-on gyro bias the curvature estimate must tolerate [rad/s]: MEMS, 0.2 °/s (1 σ).
GYRO_BIAS_SIGMA = 0.2 * math.pi / 180.0
#: Yaw gyros averaged for the curvature estimate (all see the curve's v/R; biases independent).
YAW_GYROS = ("c.wz", "b1.wz", "b2.wz", "w1.wz", "w2.wz", "w3.wz", "w4.wz")
#: Accelerometer noise density assumed for quality figures [m/s²/√Hz]: 500 µg/√Hz (axlebox MEMS).
ACCEL_NOISE_DENSITY = 500e-6 * 9.80665
#: Key of :meth:`WindowedEstimator._block_curvature` in a block's memo.
_CURVATURE_KEY = ("windowed_block_curvature", YAW_GYROS)


class WindowedEstimator:
    """Skeleton of a windowed direct-data estimator (one instance per vehicle).

    Parameters
    ----------
    vehicle : VehicleParams
        The vehicle class's parameters (bogie spacing for delays).
    table : CalibrationTable or None
        Statistic → μ; ``None``: compute the statistic only (reason ``"uncalibrated"``).
    window_s : int
        Window length [s].
    min_speed_mps : float
        Below this speed the estimator abstains (``"speed"``) [m/s].
    max_curvature_1pm : float
        Abstain (``"curve"``) where the mean curvature over a block exceeds this [1/m].
    curve_quality_radius_m : float
        Quality is multiplied by ``1 / (1 + (|κ̄| R_q)²)`` (κ̄ the window's mean curvature,
        less the gyro-bias dead band): 0.8 at R = 10 km, 0.5 at R = R_q, 0.14 at 2 km [m].
    warmup_s : int
        Seconds after a reset that are filtered but kept out of the window (filter
        transients of the 0.2 Hz high-pass, the delay line's history).

    Notes
    -----
    Curvature is taken from the mean yaw rate of the block divided by speed (``κ = ω̄/v``),
    averaged over all yaw gyros present (body, bogies, wheelsets); their switch-on biases
    (0.2 °/s each, MEMS) make that uncertain by 2·0.2 °/s/√n / v (R ≈ 10 km at 30 m/s with
    seven gyros), so the quality's curve term only counts curvature beyond that dead band. On our simulator even gentle curves
    change these statistics a lot (docs/estimators/direct.md, "Curves"): the steady curving
    creep forces of a bogie whose wheelsets cannot steer radially use part of the adhesion (at
    R = 3 km about 40 % of μQ at μ = 0.15), so in a curve the vehicle behaves as on lower μ and
    the straight-track calibration reads too low a μ. Hence abstention below R = 2 km and a
    quality that falls with curvature. The calibration's curvature axis
    (docs/estimators/curvature.md) corrects the calibrated μ per curve level and speed.
    """

    name: ClassVar[str] = "windowed"
    required_channels: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        vehicle: VehicleParams,
        table: CalibrationTable | None = None,
        *,
        window_s: int = 10,
        min_speed_mps: float = 12.0,
        max_curvature_1pm: float = 1.0 / 2000.0,
        curve_quality_radius_m: float = 5000.0,
        warmup_s: int = 3,
    ) -> None:
        self.vehicle = vehicle
        self.table = table
        self.window_s = int(window_s)
        self.min_speed_mps = float(min_speed_mps)
        self.max_curvature_1pm = float(max_curvature_1pm)
        self.curve_quality_radius_m = float(curve_quality_radius_m)
        self.warmup_s = int(warmup_s)
        self._rate_hz: float | None = None
        self._speeds: deque[float] = deque(maxlen=self.window_s)
        self._curvatures: deque[float] = deque(maxlen=self.window_s)
        self._seen_s = 0
        self.reset()

    # -- to be provided by subclasses -------------------------------------------------------
    def _setup(self, rate_hz: float) -> None:
        """Design filters for ``rate_hz`` and create the per-second windows."""
        raise NotImplementedError

    def _reset_state(self) -> None:
        """Clear filters, delay lines and windows."""
        raise NotImplementedError

    def _process(self, block: SampleBlock, in_window: bool) -> None:
        """Filter one block; push its per-second sums into the windows when ``in_window``."""
        raise NotImplementedError

    def _statistic(self, speed_mps: float) -> tuple[float, float, str | None]:
        """``(statistic, signal quality 0..1, abstain reason or None)`` over the full window."""
        raise NotImplementedError

    def _channels_needed(self) -> tuple[str, ...]:
        return self.required_channels

    # -- the contract --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything (a gap in the data, a new boot, time going backwards)."""
        self._speeds.clear()
        self._curvatures.clear()
        self._seen_s = 0
        if self._rate_hz is not None:
            self._reset_state()

    def push(self, block: SampleBlock) -> list[Indication]:
        """Consume one block (normally 1 s); return the indication for the second it completes."""
        t_end = block.t0_s + block.duration_s
        centre = t_end - 0.5 * self.window_s
        speed = float(block.speed_mps)
        if block.rate_hz < MIN_RATE_HZ:
            self.reset()
            return [abstain(centre, "rate", speed_mps=speed)]
        if not block.has(self._channels_needed()) or block.n_samples == 0:
            self.reset()
            return [abstain(centre, "channels", speed_mps=speed)]
        if not (math.isfinite(speed) and speed >= self.min_speed_mps):
            self.reset()
            return [abstain(centre, "speed", speed_mps=speed)]
        if self._rate_hz != block.rate_hz:
            self._rate_hz = float(block.rate_hz)
            self._setup(self._rate_hz)
            self.reset()
        kappa = self._block_curvature(block)
        if abs(kappa) > self.max_curvature_1pm:
            self.reset()
            return [abstain(centre, "curve", speed_mps=speed)]
        in_window = self._seen_s >= self.warmup_s
        self._process(block, in_window)
        self._seen_s += 1
        if not in_window:
            return [abstain(centre, "window", speed_mps=speed)]
        self._speeds.append(speed)
        self._curvatures.append(kappa)
        if len(self._speeds) < self.window_s:
            return [abstain(centre, "window", speed_mps=speed)]
        v = np_mean(self._speeds)
        statistic, q_signal, reason = self._statistic(v)
        if reason is not None:
            return [abstain(centre, reason, statistic=statistic, speed_mps=v)]
        if not (math.isfinite(statistic) and statistic > 0):
            return [abstain(centre, "excitation", statistic=statistic, speed_mps=v)]
        # steady speed: the delay and the calibration row assume one speed over the window
        q_speed = max(0.0, 1.0 - (max(self._speeds) - min(self._speeds)) / (0.2 * v))
        # curvature beyond what the gyros' biases could fake (2 σ of the mean of n gyros)
        n_gyros = max(1, sum(c in block.channels for c in YAW_GYROS))
        dead = 2.0 * GYRO_BIAS_SIGMA / math.sqrt(n_gyros) / v
        kappa_w = max(0.0, abs(np_mean(self._curvatures)) - dead)
        q_curve = 1.0 / (1.0 + (kappa_w * self.curve_quality_radius_m) ** 2)
        q = q_signal * q_speed * q_curve
        if self.table is None:
            return [Indication(centre, statistic, math.nan, 0.0, "uncalibrated", v)]
        if not self.table.in_speed_range(v):
            return [abstain(centre, "speed", statistic=statistic, speed_mps=v)]
        found = self.table.lookup(statistic, v)
        if not math.isfinite(found.mu):
            return [abstain(centre, "excitation", statistic=statistic, speed_mps=v)]
        if found.extrapolated:
            q *= 0.5
        return [Indication(centre, statistic, found.mu, np_clip(q, 0.0, 1.0), None, v)]

    # -- helpers ---------------------------------------------------------------------------
    @staticmethod
    def _block_curvature(block: SampleBlock) -> float:
        """Mean curvature over the block from all yaw gyros present, ``κ = ω̄ / v`` [1/m].

        Kept in the block's memo: every windowed estimator of the vehicle needs it.
        """
        kappa = block.memo.get(_CURVATURE_KEY)
        if kappa is None:
            rates = [block.mean(c) for c in YAW_GYROS if c in block.channels]
            kappa = 0.0 if not rates or block.speed_mps <= 0 else np_mean(rates) / float(block.speed_mps)
            block.memo[_CURVATURE_KEY] = kappa
        return kappa  # type: ignore[return-value]


class BaselineEstimator(WindowedEstimator):
    """RMS of bogie yaw rate over RMS of bogie lateral acceleration (the floor to beat).

    Statistic ``S = RMS(ω_b1) / RMS(a_b1)`` [s/m] over a 10 s window, both band-passed
    0.2–20 Hz; channels ``b1.wz``, ``b1.ay``. Direction with μ: on our simulator it falls
    from dry to wet/low adhesion at 60–100 km/h and is flat or rising at 150–200 km/h
    (see docs/estimators/direct.md), i.e. it is not monotonic everywhere.

    Parameters
    ----------
    vehicle, table
        As for every estimator (``table=None``: statistic only).
    band_hz : (float, float)
        Pass band of both signals [Hz].
    **kwargs
        Window options of :class:`WindowedEstimator`.
    """

    name: ClassVar[str] = "baseline"
    required_channels: ClassVar[tuple[str, ...]] = ("b1.wz", "b1.ay")

    def __init__(self, vehicle: VehicleParams, table: CalibrationTable | None = None, *,
                 band_hz: tuple[float, float] = (0.2, 20.0), **kwargs: float) -> None:
        self.band_hz = band_hz
        super().__init__(vehicle, table, **kwargs)  # type: ignore[arg-type]

    def _setup(self, rate_hz: float) -> None:
        self._filter = StreamingFilter(bandpass_sos(rate_hz, *self.band_hz), n_channels=2)
        self._wz = MovingMeanSquare(self.window_s)
        self._ay = MovingMeanSquare(self.window_s)

    def _reset_state(self) -> None:
        self._filter.reset()
        self._wz.reset()
        self._ay.reset()

    def _process(self, block: SampleBlock, in_window: bool) -> None:
        wz, ay = self._filter(np.array([block.channels["b1.wz"], block.channels["b1.ay"]]))
        if in_window:
            self._wz.push(wz)
            self._ay.push(ay)

    def _statistic(self, speed_mps: float) -> tuple[float, float, str | None]:
        wz, ay = self._wz.rms, self._ay.rms
        bw = self.band_hz[1] - self.band_hz[0]
        noise_wz = GYRO_NOISE_DENSITY * math.sqrt(bw)
        if not (wz > 3.0 * noise_wz and ay > 0):
            return (wz / ay if ay > 0 else math.nan), 0.0, "excitation"
        q = 1.0 - (noise_wz / wz) ** 2
        return wz / ay, q, None
