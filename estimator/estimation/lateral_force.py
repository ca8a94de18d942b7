"""Lateral-force estimator: how far the leading wheelset slides sideways instead of rolling.

The estimator keeps the name ``lateral_force`` (the interface the team agreed on) but, after
measuring both candidates the issue suggested on the simulator (``docs/estimators/multiple_model.md``),
its statistic is the wheelset's **lateral slip ratio**, not the lumped lateral force.

Physics
-------
A wheelset rolling on rails without slip moves sideways only as far as its heading takes it:
ẏ_w = V ψ_w (Klingel's kinematic motion). The lateral creepage

    ξ = ẏ_w / V − ψ_w                                   (seed paper 001 eq. 5, signs fixed)

is the part of the lateral velocity that is *sliding*; linear creep theory gives the force it
costs, F_y = −2 f22 ξ (paper 001 eqs. 9–10). For the same suspension, gravitational and flange
forces on the wheelset, the creepage is therefore ∝ 1 / f22: small on dry rail, where Polach's
initial slope is 0.70 of Kalker's f22, and large on contaminated rail (0.20 wet, ~0.05 at
μ0 = 0.072, ~0.025 at 0.038). At low adhesion the wheelset also swings further into its flange
zone, which adds sliding. The statistic

    S = RMS(ξ̂) / RMS(ẏ_w / V)                          over a 5 s window

compares the sliding to the whole lateral motion, so it normalises itself for the track's
excitation (a rougher track raises both) and is dimensionless. It *increases* as μ falls: in our
simulator 0.10–0.30 on dry rail at 100–200 km/h, 0.45–0.7 on wet rail (0.3), 0.75–1.3 at 0.15,
1.0–1.6 at 0.072, 1.1–2.8 at 0.038, on both vehicle classes. It depends on speed (dry rail
0.25 at 100 km/h, 0.10 at 200 km/h: the kinematic wavelength is fixed, so the excitation
frequency and the creep damping 2 f22 / V change), which the calibration's speed rows absorb.

What the sensors give: ẏ_w and ψ_w are the w1 accelerometer integrated once and the w1 gyro
integrated once, both through the same drift-free 2–15 Hz band-pass (bias, drift and the curve's
v/R removed). ψ_w is 1e-4–1e-3 rad, far above the integrated MEMS gyro noise (~2e-5 rad above
2 Hz): unlike the wheelset–*bogie* yaw (~1e-5 rad) that paper 000's moment needs, this is well
observed by MEMS. The nominal sensor-noise power is removed from both mean squares; below about
80 km/h on dry rail with MEMS sensors ẏ_w / V gets close to the noise and the estimator abstains
("excitation") or reports a low quality.

Why not the lumped lateral force
--------------------------------
The lumped lateral wheel–rail force on w1 is observable too,

    F̂ = m_w ÿ_w + 2 k_y (y_w − y_b − a ψ_b) + 2 c_y (ẏ_w − ẏ_b − a ψ̇_b)   (paper 000 eq. 2.1),

(:class:`WheelsetObserver`, correlation > 0.97 with the simulator's truth on error-free channels,
~0.3 kN of MEMS noise from the double-integrated primary deflection), and the apparent creep
stiffness RMS(F̂) / (2 f22 RMS(ξ̂)) is Polach's 0.70 on dry rail. But it is 0.15–0.2 at every μ
from wet rail (0.3) down to 0.038: below dry rail the lumped force is dominated by the growing
gravitational and flange forces of the wheelset's larger excursions, not by creep, so it cannot
tell wet from low adhesion. It is kept as a diagnostic (:attr:`LateralForceEstimator.apparent_creep_slope`).
The kinematic frequency (f = V/λ) separates dry from low adhesion on mbv1 only
(``docs/simulator.md``).

Channels: ``w1.ay``, ``w1.wz`` (the slip ratio), ``b1.ay``, ``b1.wz`` (the force diagnostic and
the curve check). Sample rate ≥ 100 Hz.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
from scipy import signal

from estimator.contact.kalker import creep_coefficients, wheel_rail_semi_axes
from estimator.estimation.base import Indication, SampleBlock, abstain, screen
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation import signals as _signals
from estimator.estimation.signals import SosBank, designed_once
from estimator.sensors import MEMS, SensorGrade
from estimator.vehicles.params import VehicleParams

FloatArray = npt.NDArray[np.float64]

#: Pass band of every signal [Hz] (2 Hz: the double-integrated axlebox noise floor, see module notes).
BAND_HZ: tuple[float, float] = (2.0, 15.0)
#: High-pass order: 4 zeros at DC, so a constant and a drifting accelerometer bias vanish even
#: after double integration (two of the zeros are used by the integrators).
HP_ORDER = 4
LP_ORDER = 2
#: Window of the RMS values [s].
WINDOW_S = 5
#: Seconds discarded after a (re)start while the band-pass settles (2 Hz, 4th order: ~1 s).
WARMUP_S = 1
#: Below this speed the creepage model (ẏ/V) and the calibration are not trusted [m/s].
MIN_SPEED_MPS = 15.0
#: Curves sharper than this (from the mean bogie yaw rate, V/R) are abstained on [m]:
#: sharp curves add steady creep and flange forces the straight-track calibration never saw.
MIN_RADIUS_M = 800.0


@designed_once
def _integrator_chain_sos(rate_hz: float, n_integrators: int, low_hz: float = BAND_HZ[0],
                          high_hz: float = BAND_HZ[1]) -> FloatArray:
    """Sections of ``HP(s)·LP(s)/s^n``: the band-pass followed by ``n`` drift-free integrators.

    Same construction as :func:`estimator.estimation.signals.bandpass_integrator_sos` (Butterworth
    high-/low-pass by the bilinear transform, trapezoidal integrators whose poles at z = 1 cancel
    zeros of the high-pass there), generalised to 0, 1 or 2 integrators so that acceleration,
    velocity and position of one body are the *same* band-pass of the accelerometer and obey
    a_f = d²y_f/dt² (in the trapezoidal sense) exactly.

    Parameters
    ----------
    rate_hz : float
        Sample rate [Hz].
    n_integrators : int
        0 (band-passed acceleration / rate), 1 (velocity / angle) or 2 (position).
    low_hz, high_hz : float
        Pass band [Hz].
    """
    if not 0 <= n_integrators < HP_ORDER - 1:
        raise ValueError("0..HP_ORDER-2 integrators keep at least one zero at DC")
    z, p, k = signal.butter(HP_ORDER, low_hz, "highpass", fs=rate_hz, output="zpk")
    for _ in range(n_integrators):
        at_one = int(np.argmin(np.abs(z - 1.0)))
        z = np.concatenate([np.delete(z, at_one), [-1.0]])
        k = k * 0.5 / rate_hz
    zl, pl, kl = signal.butter(LP_ORDER, min(high_hz, 0.45 * rate_hz), "lowpass", fs=rate_hz, output="zpk")
    return np.asarray(signal.zpk2sos(np.concatenate([z, zl]), np.concatenate([p, pl]), k * kl), dtype=np.float64)


def _energy(sos: FloatArray, rate_hz: float, seconds: float = 20.0) -> FloatArray:
    """Impulse response of ``sos`` (for noise-gain sums)."""
    return _impulse_response(np.ascontiguousarray(sos, dtype=np.float64).tobytes(), sos.shape[0], rate_hz, seconds)


@designed_once
def _impulse_response(sections: bytes, n_sections: int, rate_hz: float, seconds: float) -> FloatArray:
    sos = np.frombuffer(sections, dtype=np.float64).reshape(n_sections, 6).copy()  # sosfilt needs a writeable buffer
    impulse = np.zeros(int(seconds * rate_hz))
    impulse[0] = 1.0
    return signal.sosfilt(sos, impulse)


#: The observer's filters: (output, input row: 0 w1.ay, 1 b1.ay, 2 b1.wz, 3 w1.wz, integrators).
_BANK_OUTPUTS: tuple[tuple[str, int, int], ...] = (
    ("a_w", 0, 0), ("v_w", 0, 1), ("y_w", 0, 2), ("v_b", 1, 1), ("y_b", 1, 2),
    ("r_b", 2, 0), ("psi_b", 2, 1), ("psi_w", 3, 1))


#: Token of an observer whose filters start from scratch (see WheelsetObserver.process).
_FRESH = "fresh"


def kalker_f22(vehicle: VehicleParams) -> float:
    """Kalker's lateral creep coefficient f22 = G a b C22 of the static wheel load [N] (per wheel)."""
    prof = vehicle.profile
    a, b = wheel_rail_semi_axes(vehicle.wheel_load, prof.r0, prof.rail_head_radius, prof.wheel_transverse_radius)
    return float(creep_coefficients(a, b).f22)


@dataclass(frozen=True, slots=True)
class WheelsetSignals:
    """One block of the leading wheelset's band-passed signals (all the same pass band).

    Attributes
    ----------
    force : ndarray
        Lumped lateral wheel–rail force F̂ on w1 [N] (module notes, eq. for F̂).
    creepage : ndarray
        Lateral creepage ξ̂ = ẏ_w/V − ψ_w [-].
    y_w, v_w : ndarray
        Lateral position [m] and velocity [m/s] of w1 (absolute, band-passed).
    psi_w : ndarray
        Yaw angle of w1 [rad].
    y_bp, v_bp : ndarray
        Lateral position [m] and velocity [m/s] of the bogie frame at w1's axle, y_b + a ψ_b.
    a_w : ndarray
        Band-passed lateral acceleration of w1 [m/s²].
    """

    force: FloatArray
    creepage: FloatArray
    y_w: FloatArray
    v_w: FloatArray
    psi_w: FloatArray
    y_bp: FloatArray
    v_bp: FloatArray
    a_w: FloatArray


class WheelsetObserver:
    """Streaming band-passed kinematics and lumped lateral force of the leading wheelset.

    Shared by :class:`LateralForceEstimator` and the multiple-model estimator. Filters keep their
    state between blocks (one :class:`~estimator.estimation.signals.SosBank`); a change of
    sample rate rebuilds them.

    Parameters
    ----------
    vehicle : VehicleParams
        Wheelset mass, primary lateral stiffness/damping per wheelset (2 k_y, 2 c_y) and the bogie
        semi-wheelbase a.
    grade : SensorGrade
        Noise densities used for the noise floors (quality), default MEMS.
    """

    CHANNELS: ClassVar[tuple[str, ...]] = ("w1.ay", "w1.wz", "b1.ay", "b1.wz")

    def __init__(self, vehicle: VehicleParams, grade: SensorGrade = MEMS) -> None:
        self.vehicle = vehicle
        self.grade = grade
        self.m = vehicle.wheelset_mass
        self.k = 2.0 * vehicle.primary.k_y
        self.c = 2.0 * vehicle.primary.c_y
        self.a = vehicle.bogie_semi_wheelbase
        self.rate_hz: float | None = None
        self._bank: SosBank | None = None
        self._floor_terms: dict[str, float] = {}
        # What the filters' state is the result of: _FRESH, or the token left by the last block.
        self._token: object = _FRESH

    def reset(self) -> None:
        if self._bank is not None:
            self._bank.reset()
        self._token = _FRESH

    def _build(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._token = _FRESH
        sos = {n: _integrator_chain_sos(rate_hz, n) for n in (0, 1, 2)}
        # All eight filters in one compiled call per block (each as its own StreamingFilter would
        # run it): the rows of _BANK_OUTPUTS, from the input rows w1.ay, b1.ay, b1.wz, w1.wz.
        # (looked up in the signals module at build time, as StreamingFilter does: the equivalence
        # test swaps it for the scipy reference there)
        self._bank = _signals.SosBank([sos[n] for _, _, n in _BANK_OUTPUTS], [row for _, row, _ in _BANK_OUTPUTS])
        h = {n: _energy(s, rate_hz) for n, s in sos.items()}
        per_sample = 0.5 * rate_hz  # white noise of one-sided density n has variance n² f_s / 2 per sample
        na_w, na_b, ng = self.grade.accel_axlebox.noise_density, self.grade.accel.noise_density, self.grade.gyro.noise_density
        hf_w = self.m * h[0] + self.k * h[2] + self.c * h[1]
        hf_b = self.k * h[2] + self.c * h[1]
        hf_g = self.a * (self.k * h[1] + self.c * h[0])
        self._floor_terms = {
            "force": per_sample * (na_w**2 * hf_w @ hf_w + na_b**2 * hf_b @ hf_b + ng**2 * hf_g @ hf_g),
            "xi_acc": per_sample * na_w**2 * h[1] @ h[1],  # divided by V² at use
            "xi_gyro": per_sample * ng**2 * h[1] @ h[1],
            "pos": per_sample * na_w**2 * h[2] @ h[2],
            "vel": per_sample * na_w**2 * h[1] @ h[1],
        }

    def noise_floor(self, speed_mps: float) -> tuple[float, float]:
        """RMS of F̂ [N] and ξ̂ [-] that the sensor noise alone gives (white noise, nominal grade)."""
        t = self._floor_terms
        return math.sqrt(t["force"]), math.sqrt(t["xi_acc"] / speed_mps**2 + t["xi_gyro"])

    def kinematic_floors(self, speed_mps: float) -> tuple[float, float]:
        """RMS noise of ẏ_w / V [-] (accelerometer) and of ψ_w [rad] (gyro), nominal grade."""
        t = self._floor_terms
        return math.sqrt(t["xi_acc"]) / speed_mps, math.sqrt(t["xi_gyro"])

    def kinematic_noise(self) -> tuple[float, float]:
        """RMS noise of the band-passed w1 position [m] and velocity [m/s] (accelerometer noise)."""
        return math.sqrt(self._floor_terms["pos"]), math.sqrt(self._floor_terms["vel"])

    def process(self, block: SampleBlock) -> WheelsetSignals:
        """Filter one block (channels :attr:`CHANNELS` must be present; rate ≥ 100 Hz)."""
        if self.rate_hz != block.rate_hz:
            self._build(block.rate_hz)
        assert self._bank is not None
        # The slip-ratio and multiple-model estimators each have an observer, fed the same blocks
        # and reset together: the second to see a block takes the first's result, and its filter
        # state, when its own state has the same history (the same token: both fresh, or both
        # left by the same earlier block). Anything else computes, as if alone.
        if type(self._bank) is not SosBank:  # the equivalence test's scipy reference: each observer its own
            return self._filter(block)
        key = ("wheelset_observer", self.m, self.k, self.c, self.a, self.rate_hz, self._token)
        shared = block.memo.get(key)
        if shared is not None:
            signals, state, self._token = shared  # type: ignore[misc]
            self._bank.set_state(state)
            return signals  # type: ignore[no-any-return]
        signals = self._filter(block)
        self._token = object()
        block.memo[key] = (signals, self._bank.state(), self._token)
        return signals

    def _filter(self, block: SampleBlock) -> WheelsetSignals:
        assert self._bank is not None
        ch = block.channels
        inputs = np.array([ch["w1.ay"], ch["b1.ay"], ch["b1.wz"], ch["w1.wz"]], dtype=np.float64)
        if inputs.shape[1] == 0:
            a_w = v_w = y_w = v_b = y_b = r_b = psi_b = psi_w = inputs[0]
        else:
            a_w, v_w, y_w, v_b, y_b, r_b, psi_b, psi_w = self._bank(inputs)
        y_bp = y_b + self.a * psi_b
        v_bp = v_b + self.a * r_b
        force = self.m * a_w + self.k * (y_w - y_bp) + self.c * (v_w - v_bp)
        creepage = v_w / max(block.speed_mps, 1e-3) - psi_w
        return WheelsetSignals(force, creepage, y_w, v_w, psi_w, y_bp, v_bp, a_w)


def curve_radius(block: SampleBlock, channel: str = "b1.wz") -> float:
    """Curve radius from the block's mean yaw rate, R = V / |mean ψ̇| [m] (inf on straight track).

    A MEMS gyro bias of 0.2 °/s reads as R ≈ 16 km at 200 km/h, far above the abstention limit.
    """
    rate = abs(block.mean(channel))
    return math.inf if rate == 0.0 else block.speed_mps / rate


def snr_quality(ms: float, floor: float) -> float:
    """1 − floor²/mean-square, clipped to 0…1: the share of a signal's power that is not sensor noise."""
    if not (math.isfinite(ms) and ms > 0):
        return 0.0
    return float(min(1.0, max(0.0, 1.0 - floor**2 / ms)))


#: Share of a signal's power that must be above the nominal sensor noise to estimate.
MIN_SIGNAL_SHARE = 0.5


class LateralForceEstimator:
    """Lateral slip ratio of the leading wheelset (module notes).

    Parameters
    ----------
    vehicle : VehicleParams
        The vehicle class's parameters (wheelset mass, primary lateral suspension, Hertz patch).
    table : CalibrationTable or None
        Statistic → μ; ``None``: compute the statistic and abstain with reason ``"uncalibrated"``.
    grade : SensorGrade
        Noise densities assumed for the noise floors (default MEMS).

    Notes
    -----
    ``statistic`` = RMS(ξ̂) / RMS(ẏ_w / V) over the last :data:`WINDOW_S` seconds, both mean
    squares with the nominal sensor-noise power removed; it *increases* as μ falls. ``quality`` =
    product of the shares of ẏ_w/V's and ψ_w's power above the noise floor (½ where the
    calibration is extrapolated). Abstains with ``"excitation"`` when less than
    :data:`MIN_SIGNAL_SHARE` of either is signal.
    """

    name: ClassVar[str] = "lateral_force"
    required_channels: ClassVar[tuple[str, ...]] = WheelsetObserver.CHANNELS
    window_s: ClassVar[int] = WINDOW_S

    def __init__(self, vehicle: VehicleParams, table: CalibrationTable | None = None, grade: SensorGrade = MEMS) -> None:
        self.vehicle = vehicle
        self.table = table
        self.f22 = kalker_f22(vehicle)
        self.observer = WheelsetObserver(vehicle, grade)
        # per second: Σξ², Σ(ẏ/V)², Σψ², ΣF², n, V·dt, dt, Σ(ẏ/V)ψ
        self._sums: deque[tuple[float, float, float, float, int, float, float, float]] = deque(maxlen=WINDOW_S)
        self._warm = 0
        self._rate: float | None = None
        #: RMS(F̂) / (2 f22_Kalker RMS(ξ̂)) of the last window (diagnostic, see module notes).
        self.apparent_creep_slope: float = math.nan

    def reset(self) -> None:
        self.observer.reset()
        self._sums.clear()
        self._warm = 0

    def push(self, block: SampleBlock) -> list[Indication]:
        t_mid = block.t0_s + 0.5 * block.duration_s
        if block.n_samples == 0:
            return []
        problem = screen(block, self.required_channels, MIN_SPEED_MPS)
        if problem is not None:
            self.reset()
            return [abstain(t_mid, problem, speed_mps=block.speed_mps)]
        if self._rate is not None and block.rate_hz != self._rate:
            self.reset()
        self._rate = block.rate_hz
        sig = self.observer.process(block)
        self._warm += 1
        if self._warm <= WARMUP_S:
            return [abstain(t_mid, "window", speed_mps=block.speed_mps)]
        kin = sig.v_w / block.speed_mps
        self._sums.append((float(sig.creepage @ sig.creepage), float(kin @ kin), float(sig.psi_w @ sig.psi_w),
                           float(sig.force @ sig.force), sig.force.size, block.speed_mps * block.duration_s,
                           block.duration_s, float(kin @ sig.psi_w)))
        t_end = block.t0_s + block.duration_s
        columns = list(zip(*self._sums))  # each window sum adds the seconds in order, as sum() over them did
        duration = sum(columns[6])
        t_centre = t_end - 0.5 * duration
        speed = sum(columns[5]) / duration
        if len(self._sums) < WINDOW_S:
            return [abstain(t_centre, "window", speed_mps=speed)]
        if curve_radius(block) < MIN_RADIUS_M:
            return [abstain(t_centre, "curve", speed_mps=speed)]
        n = sum(columns[4])
        ms_xi, ms_kin, ms_psi, ms_f = (sum(columns[i]) / n for i in range(4))
        floor_kin, floor_psi = self.observer.kinematic_floors(speed)
        floor_f, floor_xi = self.observer.noise_floor(speed)
        q_kin, q_psi = snr_quality(ms_kin, floor_kin), snr_quality(ms_psi, floor_psi)
        if ms_xi > floor_xi**2:
            self.apparent_creep_slope = math.sqrt(max(ms_f - floor_f**2, 0.05 * ms_f)) / (
                2.0 * self.f22 * math.sqrt(ms_xi - floor_xi**2))
        if q_kin < MIN_SIGNAL_SHARE or q_psi < MIN_SIGNAL_SHARE:
            return [abstain(t_centre, "excitation", speed_mps=speed)]
        # a rolling wheelset's ẏ/V and ψ are positively correlated at every adhesion level (≥ 0.2 at
        # μ = 0.038 in the simulator); a clearly negative correlation means a lateral axis is
        # mirrored (e.g. a wrong leading-end mapping), which would read as extreme sliding
        rho = sum(columns[7]) / n / math.sqrt(ms_kin * ms_psi)
        if rho < -0.2:
            return [abstain(t_centre, "channels", speed_mps=speed)]
        # the creepage's noise is the accelerometer's (through ẏ/V) plus the gyro's (through ψ)
        slip_ms = max(ms_xi - floor_xi**2, 0.01 * ms_xi)
        stat = math.sqrt(slip_ms / (ms_kin - floor_kin**2))
        return [_calibrated(t_centre, stat, q_kin * q_psi, speed, self.table)]


def _calibrated(t: float, stat: float, quality: float, speed: float, table: CalibrationTable | None) -> Indication:
    """Look ``stat`` up in ``table`` (or abstain "uncalibrated" / "speed" with the statistic kept)."""
    if table is None:
        return abstain(t, "uncalibrated", statistic=stat, speed_mps=speed)
    if not table.in_speed_range(speed):
        return abstain(t, "speed", statistic=stat, speed_mps=speed)
    look = table.lookup(stat, speed)
    if not math.isfinite(look.mu):
        return abstain(t, "excitation", statistic=stat, speed_mps=speed)
    q = quality * (0.5 if look.extrapolated else 1.0)
    return Indication(t, stat, look.mu, float(max(min(q, 1.0), 1e-3)), None, speed)
