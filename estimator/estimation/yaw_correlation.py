"""Wheelset and bogie yaw correlation (seed paper 000, §3.1 and the correlation finding of §3.2).

The paper's observation on its Mk3 (VAMPIRE): as adhesion falls, the yaw motions of the
leading and trailing wheelsets and of the bogie "converge and begin to move more as a single
unit" (creep forces too small to break out the stiff, friction-damped yaw connections), and
the leading/trailing bogie yaw-angle correlation rises from ≈ 0.2 (dry) to ≈ 0.8 (very low).

Statistic: the **decorrelation** ``1 − ρ`` over a 10 s window (positive, as calibration tables
need; it falls as μ falls), in one of two variants:

``variant="wheelset"`` (default; the wire-format channels of this indicator, ``w1.wz``,
``w2.wz``, and ``w3.wz``, ``w4.wz`` where present)
    ``1 − mean(ρ(ω_w1, ω_w2), ρ(ω_w3, ω_w4))``, yaw rates band-passed 0.5–8 Hz (the kinematic
    and track band at 60–200 km/h, where the gyros' signal-to-noise ratio is best),
    simultaneous. At high μ each wheelset is steered along the track with its own delay
    ``2a/v`` and has its own creep-driven yaw relative to the bogie; at low μ the wheelsets
    are carried by the stiff primary yaw connection (mbv1 62.8 MN·m/rad, mk3-bt10 110
    MN·m/rad stuck) and the true decorrelation tends to zero (< 1e-4). With MEMS gyros the
    measured ``1 − ρ`` then sits on the gyro-noise floor ``≈ σ_n² / σ_ω²``: the quality
    figure says how much of ``1 − ρ`` the (configured) gyro noise could explain.
``variant="bogie"`` (channels ``b1.wz``, ``b2.wz``)
    ``1 − ρ(ψ_b1, ψ_b2)`` of the drift-free integrated yaw angles (0.2–4 Hz), **not
    delayed** (the paper does not say it delayed this one; the delayed correlation is the
    direct estimator's ``D``). On our simulator this correlation rises from −0.2…−0.4 (dry) to
    0.5–0.7 (μ ≤ 0.072) on both vehicles: the paper's trend. The body-coupled yaw of the whole
    vehicle takes over when the creep forces no longer steer the bogies along the track.

Both saturate below μ ≈ 0.1: they separate dry from low adhesion, hardly low from very low.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from estimator.estimation.base import SampleBlock
from estimator.estimation.baseline import GYRO_NOISE_DENSITY, WindowedEstimator
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.direct import integrated_noise_rms
from estimator.estimation.numpy_scalars import np_mean
from estimator.estimation.signals import StreamingFilter, bandpass_integrator_sos, bandpass_sos
from estimator.estimation.windows import MovingCovariance, MovingMeanSquare
from estimator.vehicles.params import VehicleParams

VARIANTS = ("wheelset", "bogie")
#: Lowest quality reported while not abstaining (noise-dominated but still an output).
MIN_QUALITY = 0.05


class WheelsetYawCorrelationEstimator(WindowedEstimator):
    """Yaw decorrelation ``1 − ρ`` of wheelsets (or bogies), name ``"yaw_correlation"``.

    Parameters
    ----------
    vehicle : VehicleParams
    table : CalibrationTable or None
        Statistic → μ per speed; ``None``: statistic only.
    variant : {"wheelset", "bogie"}
        See the module notes.
    band_hz : (float, float) or None
        Pass band [Hz]; default 0.5–8 Hz (wheelset rates) or 0.2–4 Hz (bogie angles).
    gyro_noise_density : float
        Gyro noise density the quality assumes [rad/s/√Hz] (default MEMS 0.01 °/s/√Hz; give
        the real sensors' figure, e.g. 0.001 °/s/√Hz for fibre-optic gyros).
    **kwargs
        Window options of :class:`~estimator.estimation.baseline.WindowedEstimator`.

    Notes
    -----
    Required channels: ``w1.wz``, ``w2.wz`` (wheelset variant; ``w3.wz``, ``w4.wz`` used
    when present) or ``b1.wz``, ``b2.wz`` (bogie variant). :attr:`last` holds the last
    window's correlations (``rho_w12``, ``rho_w34``, ``rho_bogie``) and RMS values.
    """

    name: ClassVar[str] = "yaw_correlation"
    required_channels: ClassVar[tuple[str, ...]] = ("w1.wz", "w2.wz")

    def __init__(
        self,
        vehicle: VehicleParams,
        table: CalibrationTable | None = None,
        *,
        variant: str = "wheelset",
        band_hz: tuple[float, float] | None = None,
        gyro_noise_density: float = GYRO_NOISE_DENSITY,
        **kwargs: float,
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}")
        self.variant = variant
        self.band_hz = band_hz if band_hz is not None else ((0.5, 8.0) if variant == "wheelset" else (0.2, 4.0))
        self.gyro_noise_density = float(gyro_noise_density)
        self.last: dict[str, float] = {}
        self._pairs: tuple[tuple[str, str], ...] = ()
        super().__init__(vehicle, table, **kwargs)  # type: ignore[arg-type]

    def _channels_needed(self) -> tuple[str, ...]:
        return ("b1.wz", "b2.wz") if self.variant == "bogie" else self.required_channels

    def _setup(self, rate_hz: float) -> None:
        self._rate = rate_hz
        self._filters: dict[tuple[str, str], StreamingFilter] = {}
        self._cov: dict[tuple[str, str], MovingCovariance] = {}
        self._power: dict[tuple[str, str], MovingMeanSquare] = {}

    def _reset_state(self) -> None:
        self._filters, self._cov, self._power = {}, {}, {}
        self._pairs = ()
        self.last = {}

    def _pairs_in(self, block: SampleBlock) -> tuple[tuple[str, str], ...]:
        if self.variant == "bogie":
            return (("b1.wz", "b2.wz"),)
        pairs = [("w1.wz", "w2.wz")]
        if block.has(("w3.wz", "w4.wz")):
            pairs.append(("w3.wz", "w4.wz"))
        return tuple(pairs)

    def _process(self, block: SampleBlock, in_window: bool) -> None:
        pairs = self._pairs_in(block)
        if pairs != self._pairs:  # a channel set change restarts the windows (no mixing)
            if self._pairs:
                self._filters, self._cov, self._power = {}, {}, {}
            self._pairs = pairs
        for pair in pairs:
            if pair not in self._filters:
                sos = (bandpass_integrator_sos(self._rate, *self.band_hz) if self.variant == "bogie"
                       else bandpass_sos(self._rate, *self.band_hz))
                self._filters[pair] = StreamingFilter(sos, n_channels=2)
                self._cov[pair] = MovingCovariance(self.window_s)
                self._power[pair] = MovingMeanSquare(self.window_s)
            both = self._filters[pair](np.array([block.channels[pair[0]], block.channels[pair[1]]]))
            if in_window:
                self._cov[pair].push(both[0], both[1])
                self._power[pair].push(both.reshape(-1))  # mean power of the two channels (rows end to end)

    def _signal_rms(self, pair: tuple[str, str]) -> float:
        return self._power[pair].rms

    def _statistic(self, speed_mps: float) -> tuple[float, float, str | None]:
        if not self._pairs or not all(self._cov[p].full for p in self._pairs):
            return math.nan, 0.0, "window"
        rhos = [self._cov[p].correlation for p in self._pairs]
        rms = [self._signal_rms(p) for p in self._pairs]
        if self.variant == "bogie":
            noise = integrated_noise_rms(self.gyro_noise_density, *self.band_hz)
            self.last = {"rho_bogie": rhos[0], "psi_rms": rms[0]}
        else:
            noise = self.gyro_noise_density * math.sqrt(self.band_hz[1] - self.band_hz[0])
            self.last = {f"rho_{p[0][:2]}{p[1][1]}": r for p, r in zip(self._pairs, rhos)}
            self.last["rate_rms"] = np_mean(rms)
        if not all(math.isfinite(r) for r in rhos) or min(rms) < 3.0 * noise:
            return math.nan, 0.0, "excitation"
        statistic = 1.0 - np_mean(rhos)
        # independent noise of two gyros decorrelates a common signal by ≈ σ_n² / σ_s²
        noise_share = (noise / min(rms)) ** 2 / max(statistic, 1e-12)
        q = max(MIN_QUALITY, 1.0 - min(1.0, noise_share))
        return max(statistic, 1e-9), q, None
