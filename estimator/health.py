"""Sensor health: dead, stuck, saturated and biased channels, from the frames themselves.

One bad sensor would otherwise feed every estimator that reads it: a gyro that holds its last
value makes the wheelset look as if it slid, an accelerometer clipped at its range makes the
lateral force look small (both paint false lows in the simulator). This module decides, per
channel and per second of data, whether a channel can be used, so the estimators that need an
unusable channel abstain instead.

Per frame and channel (vectorised over the frame's ``(n_channels, n_samples)`` array,
:func:`frame_statistics`): mean, standard deviation, the longest run of identical consecutive
samples, the share of samples at the second's extreme (a clipped signal sits on its rail), and,
where the full scale is known (int16 frames: the int16 limits), the share at full scale.

Faults (:data:`FAULTS`), each second, in this order of precedence:

``dead``
    The channel does not move and reads zero: standard deviation below
    :attr:`QuantityLimits.dead_std` (far below the white noise of the best sensor grade, so a live
    sensor cannot get there) at a level within :attr:`QuantityLimits.zero_level` of zero — or,
    while the vehicle runs, its standard deviation below :attr:`HealthThresholds.quiet_ratio` of
    the reference for that channel (the fleet's median for the same channel of the same vehicle
    class, else the channel's own history).
``stuck``
    Flat at a level other than zero, or repeating one value for at least
    :attr:`HealthThresholds.stuck_run_s` (a frozen data path, a sample-and-hold): sensor noise
    never gives identical consecutive samples for that long.
``saturated``
    At least :attr:`HealthThresholds.saturated_share` of the samples (and 3 or more) at the
    full-scale limit, or sitting exactly on the second's maximum or minimum while the channel
    otherwise moves: sensor noise makes the extreme of a healthy second unique.
``biased``
    The channel's level (an exponential mean over :attr:`HealthThresholds.bias_tau_s`) differs
    from the median level of its siblings — the same quantity on the other bodies of the same
    vehicle, which all follow the same track, so their mean yaw rates and lateral accelerations
    agree to far better than a sensor bias — by more than :attr:`HealthThresholds.bias_limit`,
    after removing what is normal for that channel in the fleet (its median offset). Where fewer
    than three siblings exist, a yaw-rate channel is compared with zero over
    :attr:`HealthThresholds.drift_tau_s` instead (a train cannot keep turning one way).

Hysteresis: a channel becomes unhealthy once it was faulty in at least
:attr:`HealthThresholds.trip_seconds` of the last :attr:`HealthThresholds.trip_window_s`
seconds, and healthy again after :attr:`HealthThresholds.clear_seconds` consecutive clean
seconds, so flags do not flicker. Thresholds are chosen from the sensor model
(:mod:`estimator.sensors`): every limit is at least 7 standard deviations of what a healthy MEMS
or FOG sensor can show, so a healthy simulated sensor never trips (tested over long runs).
Units are those of the channels: m/s² for ``ay``, ``ax``, ``az``; rad/s for ``wz``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.floating]

#: Fault names, in order of precedence.
FAULTS: tuple[str, ...] = ("dead", "stuck", "saturated", "biased")

#: Below this speed [m/s] the "quiet" (relative dead) check and its history are not used: at a
#: standstill a live sensor shows only its own noise.
MOVING_SPEED_MPS = 15.0


@dataclass(frozen=True, slots=True)
class QuantityLimits:
    """Limits for one kind of channel, in its unit (m/s² or rad/s).

    Attributes
    ----------
    dead_std : float
        Standard deviation over a second below which the channel is flat. The best grade of the
        sensor model (FOG: gyro 0.001 °/s/√Hz, accelerometer 50 µg/√Hz) shows at least 1.1e-4
        rad/s and 3.1e-3 m/s² of white noise at 100 Hz; these limits are 5-10 times lower.
    bias_limit : float
        Largest healthy level offset from the siblings. MEMS switch-on bias is 0.2 °/s (gyro) and
        3-5 mg (accelerometers) at 1 σ: the limits are 7.5 σ (1.5 °/s) and 7 σ (35 mg).
    zero_level : float
        A flat channel whose level is within this of zero is dead (no output); farther, stuck.
    """

    dead_std: float
    bias_limit: float
    zero_level: float


#: Per quantity (the part of the channel name after the dot).
QUANTITY_LIMITS: Mapping[str, QuantityLimits] = {
    "wz": QuantityLimits(dead_std=2e-5, bias_limit=1.5 * math.pi / 180.0, zero_level=2e-4),
    "ay": QuantityLimits(dead_std=3e-4, bias_limit=0.35, zero_level=3e-3),
    "ax": QuantityLimits(dead_std=3e-4, bias_limit=0.35, zero_level=3e-3),
    "az": QuantityLimits(dead_std=3e-4, bias_limit=0.35, zero_level=3e-3),
}


@dataclass(frozen=True, slots=True)
class HealthThresholds:
    """The detectors' settings (defaults: see the module notes).

    Attributes
    ----------
    limits : mapping of str to QuantityLimits
        Per quantity (``"wz"``, ``"ay"``, …).
    stuck_run_s : float
        Longest healthy run of identical consecutive samples [s] (at least 5 samples).
    saturated_share : float
        Share of a second's samples on a rail that makes the second saturated [-].
    quiet_ratio : float
        A running vehicle's channel whose standard deviation falls below this share of its
        reference (fleet, or own history) is dead [-]. In the simulator a bogie accelerometer's
        std at 15 m/s is down to 1/23 of its median at 55 m/s (MEMS; a quieter grade of
        accelerometer could reach ~1/70): 1/333 keeps a margin of 4 or more.
    bias_tau_s : float
        Time constant of the level compared with the siblings [s].
    drift_tau_s : float
        Time constant of the yaw-rate level compared with zero when siblings are lacking [s].
    trip_seconds, trip_window_s : int
        Unhealthy after ``trip_seconds`` faulty seconds within the last ``trip_window_s``.
    clear_seconds : int
        Healthy again after this many consecutive clean seconds.
    fleet_sigmas : float
        With a fleet reference, the bias limit is at least this many robust standard deviations
        of the fleet's spread for that channel [-].
    """

    limits: Mapping[str, QuantityLimits] = field(default_factory=lambda: dict(QUANTITY_LIMITS))
    stuck_run_s: float = 0.05
    saturated_share: float = 0.02
    quiet_ratio: float = 0.003
    bias_tau_s: float = 20.0
    drift_tau_s: float = 300.0
    trip_seconds: int = 3
    trip_window_s: int = 10
    clear_seconds: int = 30
    fleet_sigmas: float = 6.0


DEFAULT_THRESHOLDS = HealthThresholds()


@dataclass(frozen=True, slots=True)
class FrameStatistics:
    """Per-channel statistics of one frame (arrays of length ``n_channels``).

    Attributes
    ----------
    mean, std : ndarray
        Mean and standard deviation [channel unit].
    longest_run : ndarray of int
        Longest run of identical consecutive samples away from the frame's maximum and minimum
        [samples] (1: no repeat; runs on the extremes are what ``extreme_share`` measures).
    extreme_share : ndarray
        Share of samples equal to the frame's maximum or minimum, the larger of the two [-].
    extreme_count : ndarray of int
        The number of samples behind ``extreme_share``.
    rail_share : ndarray
        Share of samples at or beyond the known full scale (0 where it is not known) [-].
    n_samples : int
    """

    mean: FloatArray
    std: FloatArray
    longest_run: npt.NDArray[np.int64]
    extreme_share: FloatArray
    extreme_count: npt.NDArray[np.int64]
    rail_share: FloatArray
    n_samples: int


def frame_statistics(samples: npt.ArrayLike, full_scale: npt.ArrayLike | None = None) -> FrameStatistics:
    """Statistics of every channel of one frame, vectorised.

    Parameters
    ----------
    samples : array (n_channels, n_samples)
        Physical values [m/s² or rad/s].
    full_scale : array (n_channels,), optional
        Largest value each channel can report (e.g. 32767 × scale for int16 frames); samples with
        ``|x| >= full_scale`` (within 1e-6) are on the rail. NaN or ≤ 0: unknown.

    Returns
    -------
    FrameStatistics
    """
    x = np.asarray(samples)
    if x.dtype.kind != "f":
        x = x.astype(np.float64)
    if x.ndim != 2 or x.shape[1] == 0:
        raise ValueError("samples must be (n_channels, n_samples) with n_samples >= 1")
    n = x.shape[1]
    # float32 frames stay float32 (no copy); the sums accumulate in float64
    mean = x.mean(axis=1, dtype=np.float64)
    # x.std(axis=1, dtype=np.float64) as numpy computes it (deviations from this same mean, squared,
    # summed, divided by n, square root), without computing the mean a second time
    deviation = x - mean[:, None]
    np.multiply(deviation, deviation, out=deviation)
    std = np.sqrt(np.add.reduce(deviation, axis=1) / n)
    hi, lo = x.max(axis=1), x.min(axis=1)
    tol = 1e-6 * np.maximum(np.abs(hi), np.abs(lo)) + 1e-12
    at_hi = np.count_nonzero(x >= (hi - tol)[:, None], axis=1)
    at_lo = np.count_nonzero(x <= (lo + tol)[:, None], axis=1)
    extreme = np.maximum(at_hi, at_lo)
    longest = np.ones(x.shape[0], dtype=np.int64)
    if n > 1:
        same = x[:, 1:] == x[:, :-1]
        rows = np.flatnonzero(same.any(axis=1))  # a healthy channel never repeats: usually none
        if rows.size:
            # repeats on the second's extremes are clipping (saturated), not a frozen value
            xr = x[rows, 1:]
            edge = (xr >= (hi[rows] - tol[rows])[:, None]) | (xr <= (lo[rows] + tol[rows])[:, None])
            same = same[rows] & ~edge
            index = np.arange(n - 1)
            # index of the last change at or before each position: a run of repeats ends there
            last_change = np.maximum.accumulate(np.where(same, -1, index), axis=1)
            longest[rows] = np.where(same, index - last_change, 0).max(axis=1) + 1
    rail = np.zeros(x.shape[0])
    if full_scale is not None:
        fs = np.asarray(full_scale, dtype=np.float64)
        known = np.isfinite(fs) & (fs > 0)
        if known.any():
            limit = np.where(known, fs * (1.0 - 1e-6), np.inf)
            rail = (np.abs(x) >= limit[:, None]).sum(axis=1) / n
    return FrameStatistics(mean, std, longest, extreme / n, extreme.astype(np.int64), rail, n)


def quantity_of(channel: str) -> str:
    """``"b1.wz"`` → ``"wz"``."""
    return channel.rsplit(".", 1)[-1]


def second_faults(
    channels: Sequence[str],
    stats: FrameStatistics,
    rate_hz: float,
    thresholds: HealthThresholds = DEFAULT_THRESHOLDS,
    quiet_reference: Mapping[str, float] | None = None,
) -> list[str | None]:
    """The fault each channel shows in this second on its own (``dead``, ``stuck``, ``saturated``).

    Parameters
    ----------
    channels : sequence of str
        Names, in the order of the statistics' arrays.
    stats : FrameStatistics
    rate_hz : float
        Sample rate [Hz].
    thresholds : HealthThresholds
    quiet_reference : mapping of str to float, optional
        Reference standard deviation per channel for the relative dead ("quiet") check; give it
        only while the vehicle runs (above :data:`MOVING_SPEED_MPS`).

    Returns
    -------
    list of str or None
        One entry per channel; None where the second looks healthy. Bias needs history and is
        decided by :class:`ChannelHealthMonitor`.
    """
    layout = _Layout.of(tuple(channels), thresholds)
    quiet = np.array([(quiet_reference or {}).get(name, math.nan) for name in channels], dtype=np.float64)
    return [_CODES[c] for c in _fault_codes(layout, stats, rate_hz, thresholds, quiet).tolist()]


#: Fault codes of the vectorised detectors: 0 is healthy, then :data:`FAULTS` in order.
_CODES: tuple[str | None, ...] = (None, *FAULTS)
_DEAD, _STUCK, _SATURATED, _BIASED = 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class _Layout:
    """What depends only on a frame's channel names (cached per name tuple)."""

    quantities: tuple[str, ...]
    known: npt.NDArray[np.bool_]  # a quantity with limits
    dead_std: FloatArray
    bias_limit: FloatArray
    zero_level: FloatArray
    drift_candidates: npt.NDArray[np.bool_]  # yaw rates with fewer than 3 siblings
    groups: tuple[npt.NDArray[np.intp], ...]  # positions of each quantity with 3 or more channels

    @staticmethod
    def of(channels: tuple[str, ...], thresholds: HealthThresholds) -> _Layout:
        quantities = tuple(quantity_of(name) for name in channels)
        limits = [thresholds.limits.get(q) for q in quantities]
        groups = tuple(
            np.array([i for i, other in enumerate(quantities) if other == q], dtype=np.intp)
            for q in sorted(set(quantities))
            if quantities.count(q) >= 3 and thresholds.limits.get(q) is not None
        )
        return _Layout(
            quantities,
            np.array([lim is not None for lim in limits]),
            np.array([lim.dead_std if lim else 0.0 for lim in limits]),
            np.array([lim.bias_limit if lim else math.inf for lim in limits]),
            np.array([lim.zero_level if lim else 0.0 for lim in limits]),
            np.array([q == "wz" and quantities.count(q) < 3 and lim is not None for q, lim in zip(quantities, limits)]),
            groups,
        )


def _fault_codes(layout: _Layout, stats: FrameStatistics, rate_hz: float, th: HealthThresholds, quiet: FloatArray) -> npt.NDArray[np.int8]:
    """Vectorised per-second detectors (dead, stuck, saturated) → codes per channel."""
    min_run = max(5, int(math.ceil(th.stuck_run_s * rate_hz)))
    min_extreme = max(3, int(math.ceil(th.saturated_share * stats.n_samples)))
    flat = stats.std < layout.dead_std
    with np.errstate(invalid="ignore"):
        is_quiet = np.isfinite(quiet) & (stats.std < th.quiet_ratio * quiet) & ~flat
    dead = (flat & (np.abs(stats.mean) <= layout.zero_level)) | is_quiet
    saturated = (stats.rail_share >= th.saturated_share) | (
        ~flat & (stats.extreme_count >= min_extreme) & (stats.extreme_share >= th.saturated_share))
    stuck = flat | (stats.longest_run >= min_run)
    codes = np.where(dead, _DEAD, np.where(stuck, _STUCK, np.where(saturated, _SATURATED, 0))).astype(np.int8)
    codes[~layout.known] = 0
    return codes


@dataclass(frozen=True, slots=True)
class ChannelReference:
    """What the fleet says is normal for one channel of one vehicle class.

    Attributes
    ----------
    offset : float
        Median offset of the channel's level from its siblings' median over the fleet [unit].
    spread : float
        Robust standard deviation of that offset over the fleet (1.4826 × MAD) [unit].
    moving_std : float
        Median standard deviation of the channel per second while running [unit] (NaN: unknown).
    """

    offset: float = 0.0
    spread: float = 0.0
    moving_std: float = math.nan


@dataclass(frozen=True, slots=True)
class ChannelStatus:
    """One channel's health.

    Attributes
    ----------
    channel : str
        Name in the frame's own end-A numbering (the physical sensor).
    healthy : bool
    fault : str or None
        Why it is unhealthy (one of :data:`FAULTS`), None while healthy.
    since_s : float or None
        Time the fault was declared [s, the frames' time base].
    detail : str
        One line with the figure behind the decision.
    """

    channel: str
    healthy: bool
    fault: str | None = None
    since_s: float | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ChannelLevels:
    """What the latest frame's channels contribute to the fleet reference.

    Attributes
    ----------
    channels : tuple of str
    offset : ndarray
        Level minus the siblings' median level [unit] (NaN: not enough siblings or history, or
        a fault this second).
    moving_std : ndarray
        Standard deviation this second while running and healthy [unit] (NaN otherwise).
    """

    channels: tuple[str, ...]
    offset: FloatArray
    moving_std: FloatArray


class ChannelHealthMonitor:
    """Health of every channel of one vehicle; feed it each frame, in order.

    State is kept in arrays indexed by channel, so one update costs a few dozen numpy calls
    whatever the number of channels.

    Parameters
    ----------
    thresholds : HealthThresholds
    """

    _GROW = 32

    def __init__(self, thresholds: HealthThresholds = DEFAULT_THRESHOLDS) -> None:
        self.thresholds = thresholds
        self._names: list[str] = []
        self._index: dict[str, int] = {}
        self._layouts: dict[tuple[str, ...], tuple[_Layout, npt.NDArray[np.intp]]] = {}
        n, w = self._GROW, thresholds.trip_window_s
        self._level, self._level_s = np.full(n, math.nan), np.zeros(n)
        self._drift, self._drift_s = np.full(n, math.nan), np.zeros(n)
        self._log_std, self._log_std_s = np.full(n, math.nan), np.zeros(n)
        self._clean_run = np.zeros(n, dtype=np.int64)
        self._fault = np.zeros(n, dtype=np.int8)
        self._since = np.full(n, math.nan)
        self._ring = np.zeros((n, w), dtype=np.int8)
        self._ring_pos = np.zeros(n, dtype=np.int64)
        self._detail: list[str] = [""] * n
        #: The latest frame's contribution to the fleet reference.
        self.levels = ChannelLevels((), np.zeros(0), np.zeros(0))

    @property
    def unhealthy(self) -> frozenset[str]:
        """Channels (end-A names) the estimators must not use."""
        return frozenset(self._names[i] for i in np.flatnonzero(self._fault[: len(self._names)]))

    def status(self) -> dict[str, ChannelStatus]:
        """Every channel seen, healthy or not."""
        out = {}
        for i, name in enumerate(self._names):
            code = int(self._fault[i])
            out[name] = (ChannelStatus(name, True) if code == 0
                         else ChannelStatus(name, False, _CODES[code], float(self._since[i]), self._detail[i]))
        return out

    def update(
        self,
        time_s: float,
        channels: Sequence[str],
        samples: npt.ArrayLike,
        rate_hz: float,
        speed_mps: float,
        full_scale: npt.ArrayLike | None = None,
        reference: Mapping[str, ChannelReference] | None = None,
    ) -> frozenset[str]:
        """Take one frame; return the channels unhealthy after it.

        Parameters
        ----------
        time_s : float
            Time of the frame [s] (any fixed origin; used for ``since_s``).
        channels : sequence of str
            Names (end-A numbering), in the rows' order.
        samples : array (n_channels, n_samples)
            Physical values [m/s² or rad/s].
        rate_hz : float
            Sample rate [Hz].
        speed_mps : float
            Mean forward speed over the frame [m/s].
        full_scale : array (n_channels,), optional
            See :func:`frame_statistics`.
        reference : mapping of str to ChannelReference, optional
            The fleet's reference per channel; without it the vehicle's own history is used.

        Returns
        -------
        frozenset of str
        """
        th = self.thresholds
        names = tuple(channels)
        layout, idx = self._layout(names)
        stats = frame_statistics(samples, full_scale)
        moving = speed_mps >= MOVING_SPEED_MPS
        duration = stats.n_samples / rate_hz
        refs = [reference.get(name) for name in names] if reference else None
        quiet = np.full(len(names), math.nan)
        if moving:
            own = self._log_std_s[idx] >= 60.0
            quiet[own] = np.exp(self._log_std[idx[own]])
            if refs is not None:
                fleet = np.array([r.moving_std if r is not None else math.nan for r in refs])
                quiet = np.where(np.isfinite(fleet), fleet, quiet)
        codes = _fault_codes(layout, stats, rate_hz, th, quiet)
        sound = codes == 0
        current = self._fault[idx]
        # levels: only from seconds the channel itself looks sound, so a fault does not drag them
        sound_idx, sound_mean = idx[sound], stats.mean[sound]
        _ema_into(self._level, self._level_s, sound_idx, sound_mean, duration, th.bias_tau_s)
        _ema_into(self._drift, self._drift_s, sound_idx, sound_mean, duration, th.drift_tau_s)
        steady = sound & (current == 0)
        if moving:
            _ema_into(self._log_std, self._log_std_s, idx[steady], np.log(np.maximum(stats.std[steady], 1e-12)), duration, 120.0)
        # bias against the siblings, less what is normal for the channel in the fleet
        offsets = np.full(len(names), math.nan)
        level = self._level[idx]
        warm = sound & ((current == 0) | (current == _BIASED)) & (self._level_s[idx] >= th.bias_tau_s)
        for group in layout.groups:
            members = group[warm[group]]
            if members.size >= 3:  # with two, a difference cannot say which one is wrong
                offsets[members] = level[members] - _median(level[members])
        ref_offset, limit = np.zeros(len(names)), layout.bias_limit
        if refs is not None:
            ref_offset = np.array([r.offset if r is not None else 0.0 for r in refs])
            spread = np.array([r.spread if r is not None else 0.0 for r in refs])
            limit = np.maximum(limit, th.fleet_sigmas * spread)
        excess = offsets - ref_offset
        with np.errstate(invalid="ignore"):
            biased = sound & (np.abs(excess) > limit)
            drifting = (sound & ~biased & layout.drift_candidates & (self._drift_s[idx] >= th.drift_tau_s)
                        & (np.abs(self._drift[idx]) > layout.bias_limit))
        codes[biased | drifting] = _BIASED
        self._advance(idx, codes, current, time_s, stats, excess, limit, drifting)
        fine = (codes == 0) & (self._fault[idx] == 0)
        self.levels = ChannelLevels(names, np.where(codes == 0, offsets, math.nan),
                                    np.where(fine & moving, stats.std, math.nan))
        return self.unhealthy

    def _advance(self, idx: npt.NDArray[np.intp], codes: npt.NDArray[np.int8], current: npt.NDArray[np.int8], time_s: float,
                 stats: FrameStatistics, excess: FloatArray, limit: FloatArray, drifting: npt.NDArray[np.bool_]) -> None:
        """Hysteresis: trip on enough faulty seconds in the window, clear after a clean run."""
        th = self.thresholds
        self._ring[idx, self._ring_pos[idx] % th.trip_window_s] = codes
        self._ring_pos[idx] += 1
        clean = codes == 0
        self._clean_run[idx] = np.where(clean, self._clean_run[idx] + 1, 0)
        cleared = idx[clean & (current != 0) & (self._clean_run[idx] >= th.clear_seconds)]
        self._fault[cleared] = 0
        self._since[cleared] = math.nan
        window = self._ring[idx]
        tripping = ~clean & (current == 0) & (np.count_nonzero(window, axis=1) >= th.trip_seconds)
        for pos in np.flatnonzero(tripping).tolist():
            i = int(idx[pos])
            # the fault seen most often in the window names it (ties: the order of FAULTS)
            code = int(np.argmax(np.bincount(window[pos], minlength=len(_CODES))[1:])) + 1
            self._fault[i], self._since[i] = code, time_s
            # the figure at the moment of the decision (kept: the stored flags change only with it)
            if code == _BIASED:
                self._detail[i] = (f"yaw-rate level {self._drift[i]:+.4g} rad/s over {th.drift_tau_s:.0f} s (limit {limit[pos]:.3g})"
                                   if drifting[pos] else f"level {excess[pos]:+.4g} from its siblings (limit {limit[pos]:.3g})")
            else:
                self._detail[i] = _detail(code, stats, pos) if code == int(codes[pos]) else ""

    def restore(self, flags: Mapping[str, tuple[str, float, str]]) -> None:
        """Start with channels already unhealthy (flags stored by an earlier process).

        Parameters
        ----------
        flags : mapping of str to (str, float, str)
            Channel → (fault, since_s, detail); a restored channel clears like any other, after
            ``clear_seconds`` clean seconds.
        """
        for name, (fault, since_s, detail) in flags.items():
            if fault not in FAULTS:
                continue
            if name not in self._index:
                self._add(name)
            i = self._index[name]
            self._fault[i], self._since[i] = _CODES.index(fault), since_s
            self._clean_run[i] = 0
            self._detail[i] = detail

    def _layout(self, names: tuple[str, ...]) -> tuple[_Layout, npt.NDArray[np.intp]]:
        cached = self._layouts.get(names)
        if cached is None:
            for name in names:
                if name not in self._index:
                    self._add(name)
            cached = self._layouts[names] = (_Layout.of(names, self.thresholds), np.array([self._index[n] for n in names], dtype=np.intp))
        return cached

    def _add(self, name: str) -> None:
        i = len(self._names)
        if i >= self._fault.size:
            grow = self._GROW
            for attr, fill in (("_level", math.nan), ("_level_s", 0.0), ("_drift", math.nan), ("_drift_s", 0.0),
                               ("_log_std", math.nan), ("_log_std_s", 0.0), ("_since", math.nan)):
                setattr(self, attr, np.concatenate([getattr(self, attr), np.full(grow, fill)]))
            self._clean_run = np.concatenate([self._clean_run, np.zeros(grow, dtype=np.int64)])
            self._fault = np.concatenate([self._fault, np.zeros(grow, dtype=np.int8)])
            self._ring = np.concatenate([self._ring, np.zeros((grow, self._ring.shape[1]), dtype=np.int8)])
            self._ring_pos = np.concatenate([self._ring_pos, np.zeros(grow, dtype=np.int64)])
            self._detail.extend([""] * grow)
        self._names.append(name)
        self._index[name] = i


def _ema_into(value: FloatArray, seconds: FloatArray, idx: npt.NDArray[np.intp], sample: FloatArray, duration: float, tau: float) -> None:
    """Exponential means with the time constant ``tau`` [s], in place; a plain mean until ``tau`` is covered.

    ``seconds`` holds the seconds of data behind each mean.
    """
    if idx.size == 0:
        return
    had = seconds[idx]
    weight = np.where(had > 0.0, np.maximum(duration / tau, duration / (had + duration)), 1.0)
    old = np.where(np.isnan(value[idx]), sample, value[idx])
    value[idx] = old + weight * (sample - old)
    seconds[idx] = had + duration


def _median(values: FloatArray) -> float:
    """The median of a short array (np.median's overhead is most of its cost at this size)."""
    ordered = np.sort(values)
    n = ordered.size
    return float(0.5 * (ordered[(n - 1) // 2] + ordered[n // 2]))


def _detail(code: int, stats: FrameStatistics, i: int) -> str:
    if code == _DEAD:
        return f"std {stats.std[i]:.3g}, level {stats.mean[i]:+.4g}"
    if code == _SATURATED:
        share = max(float(stats.rail_share[i]), float(stats.extreme_share[i]))
        return f"{100 * share:.0f} % of samples on a rail"
    if code == _STUCK:
        return f"{int(stats.longest_run[i])} identical samples in a row, level {stats.mean[i]:+.4g}"
    return ""
