"""Direct data analysis (seed paper 000, §3.2): leading/trailing bogie yaw comparison.

The paper's scheme (its Fig. 9), over a moving 10 s window:

    S_paper = RMS(ψ_B1(t − τ) − ψ_B2(t)) / RMS(ψ_B1) · RMS(a_lead),   τ = 2 l_c / v,

the RMS of the difference between the leading bogie's yaw angle, delayed so that both bogies
are compared over the same piece of track, and the trailing one's, normalised "for the
variances in track irregularity" by the leading bogie's yaw RMS and multiplied by the RMS of
the leading lateral acceleration: the *wheelset's* (``w1.ay``) in the paper's text, the
*bogie's* (``b1.ay``) in its figure's legend. Both are implemented (``variant="wheelset"``,
``variant="bogie"``).

Why a third, default form. The ratio ``D = RMS(Δψ)/RMS(ψ_B1)`` is amplitude-free (0 when
the trailing bogie repeats the leading one, √2 when they are unrelated), but the factor
``RMS(a_lead)`` brings the track's irregularity amplitude straight back: on our simulator the
paper's ``D·RMS(w1.ay)`` changes 3–7× between the low and high German track spectra at the
same low μ (docs/estimators/direct.md), far more than between μ = 0.072 and 0.038. The paper's
own conclusion is that without knowledge of the irregularity no instant μ is obtainable. So
``variant="normalised"`` (default) divides by a measure of the input excitation taken from the
same vehicle:

    S = D · RMS(a_w1) · (a_ref / RMS(a_B1, 0.2–2 Hz))^k,   a_ref = 1 m/s²,  k = 1.6   [m/s²],

the leading wheelset's lateral acceleration (which *rises* as adhesion falls: the wheelset
stops being steered by creep and wanders/hunts within its clearance) against the leading
bogie's long-wavelength (≲2 Hz, ≳15–30 m at 30–55 m/s) lateral acceleration, the vehicle
following the track's alignment through the suspension, which depends much less on μ.
The exponent ``k`` is empirical: on dry rail the vehicle is linear and every acceleration
scales with the track amplitude (k = 1 would cancel it), but at low μ the wheelset's response
grows faster than the excitation (creep saturation, flange contact: between the low and high
German spectra, an amplitude ratio of 0.59, RMS(a_w1) changes by e^1.2–e^1.4 where
RMS(a_B1, 0.2–2 Hz) changes by e^0.7–e^1.05), so k = 1.6 keeps the low-μ values within
0.5–1.7× across the two spectra (the paper's form: 0.14–0.32×) while moving the dry ones by
+30–60 %, still far from the low ones. Of k = 1, 1.3, 1.6, 2 it had the largest low-vs-dry
margins at the lowest track sensitivity (docs/estimators/direct.md, "Normalisation exponent").
``excitation_exponent`` sets it.

Statistic direction: **S rises as μ falls** (high-disturbance track, 100–200 km/h: dry
1.3–2.2, μ = 0.072 23–43, μ = 0.038 32–65), except that mk3-bt10 at 200 km/h reads 6.8 on dry
rail, above wet rail's 3.5, because the simulated Mk3 runs on its flanges there (still far
below low μ).

Yaw angles. They are not measured; ``b1.wz`` and ``b2.wz`` are integrated drift-free with
:func:`estimator.estimation.signals.bandpass_integrator_sos` (0.2–20 Hz, see there why). Both
bogies go through the same causal filter, so its phase lag cancels in the difference.

Delay. The leading bogie's angle is delayed by ``τ = 2 l_c / v`` at the block's speed with a
fractional-sample 4-point Lagrange delay line (the paper delays the leading data: "the
leading data is delayed so the comparisons are made as the bogies traverse the same piece of
track"); ``l_c`` is ``VehicleParams.bogie_centre_semi_spacing``.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from estimator.estimation.base import SampleBlock
from estimator.estimation.baseline import ACCEL_NOISE_DENSITY, GYRO_NOISE_DENSITY, WindowedEstimator
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation import signals as _signals
from estimator.estimation.signals import DelayLine, StreamingFilter, bandpass_integrator_sos, bandpass_sos
from estimator.estimation.windows import MovingMeanSquare
from estimator.vehicles.params import VehicleParams

VARIANTS = ("normalised", "wheelset", "bogie")


def integrated_noise_rms(noise_density: float, low_hz: float, high_hz: float) -> float:
    """RMS of white rate noise (density ``n`` [unit/s/√Hz]) integrated over ``low_hz``–``high_hz``.

    ``σ² = ∫ n² / (2π f)² df = n² / (4π²) · (1/f_l − 1/f_h)`` (ideal band edges).
    """
    return noise_density / (2.0 * math.pi) * math.sqrt(1.0 / low_hz - 1.0 / high_hz)


class BogieYawEstimator(WindowedEstimator):
    """Leading/trailing bogie yaw comparison (seed paper 000 §3.2), name ``"direct"``.

    Parameters
    ----------
    vehicle : VehicleParams
        Gives the bogie-centre semi-spacing ``l_c`` (delay ``τ = 2 l_c / v``).
    table : CalibrationTable or None
        Statistic → μ per speed; ``None``: statistic only (reason ``"uncalibrated"``).
    variant : {"normalised", "wheelset", "bogie"}
        ``"normalised"`` (default): ``D · RMS(w1.ay) · (1 m/s² / RMS(b1.ay, 0.2–2 Hz))^k`` [m/s²];
        ``"wheelset"``: the paper's text, ``D · RMS(w1.ay)`` [m/s²];
        ``"bogie"``: the paper's figure, ``D · RMS(b1.ay)`` [m/s²].
    yaw_band_hz : (float, float)
        Band of the drift-free yaw-angle integration [Hz].
    accel_band_hz : (float, float)
        Band of the lateral accelerations (bias and curving removed) [Hz].
    excitation_band_hz : (float, float)
        Band of the bogie's lateral acceleration used as the excitation measure [Hz].
    excitation_exponent : float
        ``k`` of the normalised variant (1: plain ratio; default 1.6, see the module notes).
    gyro_noise_density : float
        Gyro noise the quality figure assumes [rad/s/√Hz] (default MEMS, 0.01 °/s/√Hz).
    **kwargs
        Window options of :class:`~estimator.estimation.baseline.WindowedEstimator`
        (``window_s`` default 10, ``min_speed_mps`` 12, ``max_curvature_1pm`` 1/2000, ``curve_quality_radius_m`` 5000, ``warmup_s`` 3).

    Notes
    -----
    Required channels: ``b1.wz``, ``b2.wz``, ``b1.ay`` and (variants "normalised",
    "wheelset") ``w1.ay``. :attr:`last` holds the last window's components (``D``, ``a_w1``, ``a_b1``, ``a_exc`` [m/s²], ``psi_b1`` [rad],
    and the three variants' statistics) for reports.
    """

    name: ClassVar[str] = "direct"
    required_channels: ClassVar[tuple[str, ...]] = ("b1.wz", "b2.wz", "b1.ay", "w1.ay")

    def __init__(
        self,
        vehicle: VehicleParams,
        table: CalibrationTable | None = None,
        *,
        variant: str = "normalised",
        yaw_band_hz: tuple[float, float] = (0.2, 20.0),
        accel_band_hz: tuple[float, float] = (0.2, 20.0),
        excitation_band_hz: tuple[float, float] = (0.2, 2.0),
        excitation_exponent: float = 1.6,
        gyro_noise_density: float = GYRO_NOISE_DENSITY,
        **kwargs: float,
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}")
        self.variant = variant
        self.excitation_exponent = float(excitation_exponent)
        self.yaw_band_hz = yaw_band_hz
        self.accel_band_hz = accel_band_hz
        self.excitation_band_hz = excitation_band_hz
        self.gyro_noise_density = float(gyro_noise_density)
        self.spacing_m = 2.0 * vehicle.bogie_centre_semi_spacing
        self.last: dict[str, float] = {}
        super().__init__(vehicle, table, **kwargs)  # type: ignore[arg-type]

    def _channels_needed(self) -> tuple[str, ...]:
        return ("b1.wz", "b2.wz", "b1.ay") if self.variant == "bogie" else self.required_channels

    def _setup(self, rate_hz: float) -> None:
        self._yaw = StreamingFilter(bandpass_integrator_sos(rate_hz, *self.yaw_band_hz), n_channels=2)
        # w1.ay and b1.ay band-passed, and b1.ay's excitation band: one compiled call per block
        # (looked up in the signals module, as StreamingFilter does, so the reference can replace it)
        accel, excitation = bandpass_sos(rate_hz, *self.accel_band_hz), bandpass_sos(rate_hz, *self.excitation_band_hz)
        self._acc = _signals.SosBank([accel, accel, excitation], [0, 1, 1])
        self._delay = DelayLine(self.spacing_m / self.min_speed_mps * rate_hz)
        w = self.window_s
        self._diff, self._psi1, self._aw, self._ab, self._ae = (MovingMeanSquare(w) for _ in range(5))

    def _reset_state(self) -> None:
        for part in (self._yaw, self._acc, self._delay, self._diff, self._psi1, self._aw, self._ab, self._ae):
            part.reset()
        self.last = {}

    def _process(self, block: SampleBlock, in_window: bool) -> None:
        ch = block.channels
        psi = self._yaw(np.array([ch["b1.wz"], ch["b2.wz"]]))
        lead = self._delay(psi[0], self.spacing_m / block.speed_mps * block.rate_hz)
        w1 = ch["w1.ay"] if "w1.ay" in ch else np.zeros(block.n_samples)
        acc_w1, acc_b1, exc = self._acc(np.array([w1, ch["b1.ay"]], dtype=np.float64))
        if not in_window:
            return
        ok = np.isfinite(lead)  # the first τ after a reset has no delayed history
        self._diff.push((lead - psi[1])[ok])
        self._psi1.push(lead[ok])
        self._aw.push(acc_w1)
        self._ab.push(acc_b1)
        self._ae.push(exc)

    def _statistic(self, speed_mps: float) -> tuple[float, float, str | None]:
        psi1, diff = self._psi1.rms, self._diff.rms
        a_w, a_b, a_e = self._aw.rms, self._ab.rms, self._ae.rms
        noise_psi = integrated_noise_rms(self.gyro_noise_density, *self.yaw_band_hz)
        d = diff / psi1 if psi1 > 0 else math.nan
        stats = {
            # a_e in m/s² against a_ref = 1 m/s²
            "normalised": d * a_w * a_e ** (-self.excitation_exponent) if a_e > 0 else math.nan,
            "wheelset": d * a_w,
            "bogie": d * a_b,
        }
        self.last = {"D": d, "a_w1": a_w, "a_b1": a_b, "a_exc": a_e, "psi_b1": psi1, **stats}
        statistic = stats[self.variant]
        if not (psi1 > 3.0 * noise_psi and a_e > 0 and a_b > 0):
            return statistic, 0.0, "excitation"
        # share of the difference's power that two gyros' noise could explain, and of the
        # wheelset acceleration's that accelerometer noise could
        q_gyro = 1.0 - min(1.0, 2.0 * noise_psi**2 / max(diff**2, 1e-30))
        noise_a = ACCEL_NOISE_DENSITY * math.sqrt(self.accel_band_hz[1] - self.accel_band_hz[0])
        q_acc = 1.0 - min(1.0, (noise_a / a_w) ** 2) if a_w > 0 else 0.0
        q = q_gyro * (q_acc if self.variant != "bogie" else 1.0)
        return statistic, q, None
