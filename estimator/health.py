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
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numba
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
    # float32 frames stay float32 (no copy); the sums accumulate in float64. The ufuncs' own
    # reductions: what x.mean(axis=1, dtype=np.float64) computes, without its wrappers
    mean = np.add.reduce(x, axis=1, dtype=np.float64) / n
    # x.std(axis=1, dtype=np.float64) as numpy computes it (deviations from this same mean, squared,
    # summed, divided by n, square root), without computing the mean a second time
    deviation = x - mean[:, None]
    np.multiply(deviation, deviation, out=deviation)
    std = np.sqrt(np.add.reduce(deviation, axis=1) / n)
    limit = None
    if full_scale is not None:
        fs = np.asarray(full_scale, dtype=np.float64)
        known = np.isfinite(fs) & (fs > 0)
        if known.any():
            limit = np.where(known, fs * (1.0 - 1e-6), np.inf)
    if x.dtype not in _KERNEL_DTYPES:
        # a native type the kernel takes: byte-swapped floats keep theirs; float16 is widened to
        # float32, long double rounded to float64 (their tolerance on the extremes is then computed
        # in that type)
        x = x.astype(np.float32 if x.dtype.itemsize <= 4 else np.float64)
    eps, tiny = x.dtype.type(1e-6), x.dtype.type(1e-12)
    rows = x.shape[0]
    extreme, longest, on_rail = np.empty(rows, dtype=np.int64), np.empty(rows, dtype=np.int64), np.empty(rows, dtype=np.int64)
    _row_counts(x, eps, tiny, _NO_RAIL if limit is None else limit, extreme, longest, on_rail)
    return FrameStatistics(mean, std, longest, extreme / n, extreme, on_rail / n, n)


#: Sample types the compiled counts take (native byte order); others are converted.
_KERNEL_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
#: The ``limit`` of :func:`_row_counts` when no full scale is known.
_NO_RAIL = np.empty(0)


@numba.njit(cache=True, fastmath=False)
def _row_counts(x, eps, tiny, limit, extreme, longest, on_rail):  # pragma: no cover - compiled
    """Fill, per row of ``x``: ``extreme``, the samples on the second's extremes (the larger of the
    two counts); ``longest``, the longest run of identical consecutive samples away from them; and
    ``on_rail``, the samples with ``|x| >= limit`` (0 where ``limit`` is empty: no full scale known).

    The extremes are the samples at or beyond ``maximum - tol`` or ``minimum + tol``, with
    ``tol = eps · max(|maximum|, |minimum|) + tiny`` computed in the samples' own type (``eps`` and
    ``tiny`` are of it: 1e-6 and 1e-12); a NaN in a row makes both NaN (as ``np.maximum.reduce``
    does), and then no sample is on them. ``|x|`` is compared with the float64 ``limit``.
    """
    rows, m = x.shape
    for i in range(rows):
        row = x[i]
        hi, lo = row[0], row[0]
        for j in range(1, m):
            v = row[j]
            # a NaN, once there, stays (v > NaN is false), as in np.maximum.reduce; all in the row's type
            hi = v if (v > hi or v != v) else hi
            lo = v if (v < lo or v != v) else lo
        a, b = abs(hi), abs(lo)
        tol = eps * (a if (a >= b or a != a) else b) + tiny
        upper, lower = hi - tol, lo + tol
        at_hi, at_lo, run, best = int(row[0] >= upper), int(row[0] <= lower), 0, 0
        for j in range(1, m):
            v = row[j]
            up, down = v >= upper, v <= lower
            at_hi += up
            at_lo += down
            # a repeat of the previous sample, unless on an extreme (clipping: saturated, not frozen)
            run = (run + 1) * (v == row[j - 1] and not (up or down))
            best = max(best, run)
        rail = 0
        if limit.size:
            for j in range(m):
                rail += abs(row[j]) >= limit[i]
        extreme[i], longest[i], on_rail[i] = max(at_hi, at_lo), best + 1, rail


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
    # positions of each quantity with 3 or more channels, one group after another, and where each starts and ends
    group_members: npt.NDArray[np.intp]
    group_bounds: npt.NDArray[np.intp]
    nan: FloatArray  # read-only NaN per channel: copied, cheaper than np.full every frame
    zero: FloatArray  # read-only zero per channel

    @staticmethod
    def of(channels: tuple[str, ...], thresholds: HealthThresholds) -> _Layout:
        quantities = tuple(quantity_of(name) for name in channels)
        limits = [thresholds.limits.get(q) for q in quantities]
        groups = [[i for i, other in enumerate(quantities) if other == q] for q in sorted(set(quantities))
                  if quantities.count(q) >= 3 and thresholds.limits.get(q) is not None]
        return _Layout(
            quantities,
            np.array([lim is not None for lim in limits]),
            np.array([lim.dead_std if lim else 0.0 for lim in limits]),
            np.array([lim.bias_limit if lim else math.inf for lim in limits]),
            np.array([lim.zero_level if lim else 0.0 for lim in limits]),
            np.array([q == "wz" and quantities.count(q) < 3 and lim is not None for q, lim in zip(quantities, limits)]),
            np.array([i for group in groups for i in group], dtype=np.intp),
            np.cumsum([0] + [len(group) for group in groups], dtype=np.intp),
            _read_only(np.full(len(channels), math.nan)),
            _read_only(np.zeros(len(channels))),
        )


def _read_only(values: np.ndarray) -> np.ndarray:
    values.flags.writeable = False
    return values


def _fault_codes(layout: _Layout, stats: FrameStatistics, rate_hz: float, th: HealthThresholds, quiet: FloatArray) -> npt.NDArray[np.int8]:
    """Vectorised per-second detectors (dead, stuck, saturated) → codes per channel."""
    min_run, min_extreme = _min_counts(rate_hz, stats.n_samples, th)
    codes = np.empty(len(layout.quantities), dtype=np.int8)
    # one compiled pass instead of some twenty numpy calls on arrays of a dozen channels
    _fault_codes_kernel(stats.std, stats.mean, stats.longest_run, stats.extreme_count, stats.extreme_share, stats.rail_share,
                        layout.known, layout.dead_std, layout.zero_level, np.asarray(quiet, dtype=np.float64),
                        float(th.quiet_ratio), float(th.saturated_share), min_run, min_extreme, codes)
    return codes


def _min_counts(rate_hz: float, n_samples: int, th: HealthThresholds) -> tuple[int, int]:
    """The repeats that make a run stuck and the samples on an extreme that can make a second saturated."""
    return max(5, int(math.ceil(th.stuck_run_s * rate_hz))), max(3, int(math.ceil(th.saturated_share * n_samples)))


@numba.njit(cache=True, fastmath=False, error_model="numpy")
def _fault_codes_kernel(std, mean, longest_run, extreme_count, extreme_share, rail_share, known, dead_std, zero_level, quiet,
                        quiet_ratio, saturated_share, min_run, min_extreme, codes):  # pragma: no cover - compiled
    """Per channel: dead, else stuck, else saturated, else healthy (0); 0 for a quantity without limits.

    Dead: flat (std below ``dead_std``) at zero, or quiet (std below ``quiet_ratio`` × a finite
    reference) without being flat. Stuck: flat, or a run of at least ``min_run`` repeats.
    Saturated: ``saturated_share`` of the samples on the rail, or (not flat) at least ``min_extreme``
    samples, and that share, on the second's extreme. Comparisons only, plus the one product
    ``quiet_ratio × reference``, as the vectorised form had them.
    """
    for i in range(codes.size):
        flat = std[i] < dead_std[i]
        reference = quiet[i]
        is_quiet = math.isfinite(reference) and std[i] < quiet_ratio * reference and not flat
        code = 0
        if (flat and abs(mean[i]) <= zero_level[i]) or is_quiet:
            code = _DEAD
        elif flat or longest_run[i] >= min_run:
            code = _STUCK
        elif rail_share[i] >= saturated_share or (not flat and extreme_count[i] >= min_extreme
                                                   and extreme_share[i] >= saturated_share):
            code = _SATURATED
        codes[i] = code if known[i] else 0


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
class ReferenceArrays:
    """A fleet reference's figures for one channel tuple, as arrays in that order.

    Attributes
    ----------
    moving_std : ndarray
        :attr:`ChannelReference.moving_std` per channel (NaN: no reference for the channel).
    offset, spread : ndarray
        :attr:`ChannelReference.offset` and :attr:`ChannelReference.spread` (0: no reference).
    """

    moving_std: FloatArray
    offset: FloatArray
    spread: FloatArray

    @staticmethod
    def of(reference: Mapping[str, ChannelReference], names: Sequence[str]) -> ReferenceArrays:
        refs = [reference.get(name) for name in names]
        arrays = ReferenceArrays(np.array([r.moving_std if r is not None else math.nan for r in refs]),
                                 np.array([r.offset if r is not None else 0.0 for r in refs]),
                                 np.array([r.spread if r is not None else 0.0 for r in refs]))
        for values in (arrays.moving_std, arrays.offset, arrays.spread):
            values.flags.writeable = False  # shared by every vehicle that reads the same table
        return arrays


class ReferenceTable(Mapping[str, ChannelReference]):
    """A read-only mapping of channel → :class:`ChannelReference` that keeps its arrays per channel tuple.

    The fleet's reference for a class is shared by all its vehicles for seconds at a time, so the
    per-frame lookups of :meth:`ChannelHealthMonitor.update` become one dictionary hit.

    Parameters
    ----------
    entries : mapping of str to ChannelReference
        Copied: the table never changes, which is what makes its arrays safe to keep.
    """

    __slots__ = ("_entries", "_arrays")

    def __init__(self, entries: Mapping[str, ChannelReference]) -> None:
        self._entries = dict(entries)
        self._arrays: dict[tuple[str, ...], ReferenceArrays] = {}

    def __getitem__(self, name: str) -> ChannelReference:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"ReferenceTable({self._entries!r})"

    def arrays(self, names: tuple[str, ...]) -> ReferenceArrays:
        """The figures of ``names``, in that order (built once per channel tuple)."""
        arrays = self._arrays.get(names)
        if arrays is None:
            arrays = self._arrays[names] = ReferenceArrays.of(self._entries, names)
        return arrays


def _reference_arrays(reference: Mapping[str, ChannelReference] | None, names: tuple[str, ...]) -> ReferenceArrays | None:
    if not reference:
        return None
    if isinstance(reference, ReferenceTable):
        return reference.arrays(names)
    return ReferenceArrays.of(reference, names)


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

    State is kept in arrays indexed by channel, so one update costs some two dozen numpy calls
    (most of them allocations) and two compiled loops (the counts of :func:`frame_statistics`;
    the rest of the second in :func:`_update_kernel`: detectors, exponential means, bias and
    hysteresis; see :func:`compile_kernels`) whatever the number of channels.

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
        # positions of the unhealthy channels, kept until a flag changes (None: to be worked out)
        self._faulty: tuple[int, ...] | None = ()
        self._unhealthy: frozenset[str] = frozenset()
        #: The latest frame's contribution to the fleet reference.
        self.levels = ChannelLevels((), np.zeros(0), np.zeros(0))

    @property
    def unhealthy(self) -> frozenset[str]:
        """Channels (end-A names) the estimators must not use."""
        self._faulty_positions()
        return self._unhealthy

    def faults(self) -> list[ChannelStatus]:
        """The unhealthy channels' status, in the order of :meth:`status` (which builds every channel's)."""
        return [ChannelStatus(self._names[i], False, _CODES[int(self._fault[i])], float(self._since[i]), self._detail[i])
                for i in self._faulty_positions()]

    def _faulty_positions(self) -> tuple[int, ...]:
        """Positions of the unhealthy channels (and :attr:`unhealthy`), worked out again after a flag changed."""
        if self._faulty is None:
            self._faulty = tuple(np.nonzero(self._fault[: len(self._names)])[0].tolist())
            self._unhealthy = frozenset(self._names[i] for i in self._faulty)
        return self._faulty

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
        refs = _reference_arrays(reference, names)
        min_run, min_extreme = _min_counts(rate_hz, stats.n_samples, th)
        n = idx.size
        codes, current = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.int8)
        offsets, excess, limit = np.empty(n), np.empty(n), np.empty(n)
        drifting, tripping = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
        level_offset, level_std = np.empty(n), np.empty(n)
        # numpy's exp and log, outside the kernel (its vectorised forms and libm's may differ in the last bit);
        # the kernel reads them only while moving
        own_quiet = np.exp(self._log_std[idx])
        log_std = np.log(np.maximum(stats.std, 1e-12))
        fleet = (layout.nan, layout.zero, layout.zero) if refs is None else (refs.moving_std, refs.offset, refs.spread)
        cleared, tripped = _update_kernel(
            idx, stats.std, stats.mean, stats.longest_run, stats.extreme_count, stats.extreme_share, stats.rail_share,
            log_std, own_quiet, layout.known, layout.dead_std, layout.zero_level, layout.bias_limit, layout.drift_candidates,
            layout.group_members, layout.group_bounds, refs is not None, *fleet,
            self._level, self._level_s, self._drift, self._drift_s, self._log_std, self._log_std_s,
            self._ring, self._ring_pos, self._clean_run, self._fault, self._since,
            moving, stats.n_samples / rate_hz, float(th.quiet_ratio), float(th.saturated_share), min_run, min_extreme,
            float(th.bias_tau_s), float(th.drift_tau_s), float(th.fleet_sigmas),
            int(th.trip_window_s), int(th.clear_seconds), int(th.trip_seconds),
            codes, current, offsets, excess, limit, drifting, tripping, level_offset, level_std)
        if cleared:
            self._faulty = None
        if tripped:
            self._trip(idx, tripping, codes, time_s, stats, excess, limit, drifting)
        self.levels = ChannelLevels(names, level_offset, level_std)
        return self.unhealthy

    def _trip(self, idx: npt.NDArray[np.intp], tripping: npt.NDArray[np.bool_], codes: npt.NDArray[np.int8], time_s: float,
              stats: FrameStatistics, excess: FloatArray, limit: FloatArray, drifting: npt.NDArray[np.bool_]) -> None:
        """Flag the channels :func:`_update_kernel` found tripping: which fault, since when, and the figure behind it."""
        th = self.thresholds
        for pos in np.nonzero(tripping)[0].tolist():
            self._faulty = None
            i = int(idx[pos])
            # the fault seen most often in the window names it (ties: the order of FAULTS)
            code = int(np.argmax(np.bincount(self._ring[i], minlength=len(_CODES))[1:])) + 1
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
            self._faulty = None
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


@numba.njit(cache=True, fastmath=False)
def _advance_kernel(idx, codes, current, ring, ring_pos, clean_run, fault, since, window_s, clear_seconds, trip_seconds,
                    tripping):  # pragma: no cover - compiled
    """Hysteresis, per channel, in place (the flags' names and figures: :meth:`ChannelHealthMonitor._trip`).

    Puts each second's code in the channel's ring, counts its clean run, clears a faulty channel
    after ``clear_seconds`` clean seconds, and marks in ``tripping`` the healthy channels faulty
    now with at least ``trip_seconds`` faulty seconds in the ring. Integers only. Returns the
    number of channels cleared.
    """
    cleared = 0
    for k in range(idx.size):
        i = idx[k]
        clean = codes[k] == 0
        ring[i, ring_pos[i] % window_s] = codes[k]
        ring_pos[i] += 1
        clean_run[i] = clean_run[i] + 1 if clean else 0
        if clean and current[k] != 0 and clean_run[i] >= clear_seconds:
            fault[i] = 0
            since[i] = math.nan
            cleared += 1
        faulty = 0
        for j in range(ring.shape[1]):
            if ring[i, j] != 0:
                faulty += 1
        tripping[k] = not clean and current[k] == 0 and faulty >= trip_seconds
    return cleared


_compiled = False


def compile_kernels() -> None:
    """Have numba load (or, the first time, compile: a few seconds of CPU) the monitor's kernels now.

    For the types frames bring (read-only float32 samples, with and without a full scale), so
    that this happens at start-up (``warm_up_estimators``) rather than on a vehicle's first frame.
    """
    global _compiled
    if _compiled:
        return
    names = ("b1.wz", "b2.wz", "c.wz", "b1.ay", "b2.ay", "c.ay")
    samples = np.random.default_rng(0).normal(0.0, 0.05, (len(names), 200)).astype(np.float32)
    samples.flags.writeable = False
    monitor = ChannelHealthMonitor()
    for second in range(3):  # moving: every update path, the own-history one included
        monitor.update(float(second), names, samples, 200.0, 30.0, np.full(len(names), 100.0) if second else None)
    _compiled = True


@numba.njit(cache=True, fastmath=False, error_model="numpy")
def _update_kernel(idx, std, mean, longest_run, extreme_count, extreme_share, rail_share, log_std_sample, own_quiet,
                   known, dead_std, zero_level, bias_limit, drift_candidates, group_members, group_bounds,
                   has_fleet, fleet_moving_std, fleet_offset, fleet_spread,
                   level, level_s, drift, drift_s, log_std, log_std_s, ring, ring_pos, clean_run, fault, since,
                   moving, duration, quiet_ratio, saturated_share, min_run, min_extreme, bias_tau, drift_tau, fleet_sigmas,
                   window_s, clear_seconds, trip_seconds,
                   codes, current, offsets, excess, limit, drifting, tripping, level_offset, level_std):  # pragma: no cover - compiled
    """One frame of :meth:`ChannelHealthMonitor.update` after its statistics, in place; returns
    whether some channel cleared, and whether some trips (marked in ``tripping``, for the caller
    to name the fault: :meth:`ChannelHealthMonitor._trip`).

    In the order of the steps, each over every channel before the next: the quiet reference (the
    fleet's where it has one, else ``own_quiet``, the channel's own once it has 60 s of it; only
    while ``moving``), the per-second codes (:func:`_fault_codes_kernel`), the exponential means
    of the sound channels (:func:`_ema_step`: level, drift, and while moving the log-std of those
    also not flagged), the offsets of the warm levels from their group's median (groups of 3 or
    more warm members), the bias and drift tests, the hysteresis (:func:`_advance_kernel`) and the
    levels for the fleet (``level_offset``, ``level_std``). Comparisons and the arithmetic of
    the numpy form it replaced, operation for operation (``fastmath`` off); ``log_std_sample``
    and ``own_quiet`` come from numpy (its ``log`` and ``exp``). Outputs: ``codes``, ``current``
    (the flags before this frame), ``offsets``, ``excess``, ``limit``, ``drifting``, ``tripping``,
    ``level_offset``, ``level_std``.
    """
    n = idx.size
    quiet = np.full(n, np.nan)
    if moving:
        for k in range(n):
            if log_std_s[idx[k]] >= 60.0:
                quiet[k] = own_quiet[k]
            if has_fleet and math.isfinite(fleet_moving_std[k]):
                quiet[k] = fleet_moving_std[k]
    _fault_codes_kernel(std, mean, longest_run, extreme_count, extreme_share, rail_share, known, dead_std, zero_level, quiet,
                        quiet_ratio, saturated_share, min_run, min_extreme, codes)
    for k in range(n):
        current[k] = fault[idx[k]]
    # levels: only from seconds the channel itself looks sound, so a fault does not drag them
    for k in range(n):
        if codes[k] == 0:
            _ema_step(level, level_s, idx[k], mean[k], duration, bias_tau)
    for k in range(n):
        if codes[k] == 0:
            _ema_step(drift, drift_s, idx[k], mean[k], duration, drift_tau)
    if moving:
        for k in range(n):
            if codes[k] == 0 and current[k] == 0:
                _ema_step(log_std, log_std_s, idx[k], log_std_sample[k], duration, 120.0)
    # bias against the siblings, less what is normal for the channel in the fleet
    levels = np.empty(n)
    warm = np.empty(n, dtype=np.bool_)
    for k in range(n):
        levels[k] = level[idx[k]]
        warm[k] = codes[k] == 0 and (current[k] == 0 or current[k] == _BIASED) and level_s[idx[k]] >= bias_tau
        offsets[k] = np.nan
    for g in range(group_bounds.size - 1):
        members = group_members[group_bounds[g]:group_bounds[g + 1]]
        members = members[warm[members]]
        if members.size >= 3:  # with two, a difference cannot say which one is wrong
            ordered = np.sort(levels[members])
            median = 0.5 * (ordered[(members.size - 1) // 2] + ordered[members.size // 2])
            for m in members:
                offsets[m] = levels[m] - median
    for k in range(n):
        i = idx[k]
        lim = bias_limit[k]
        if has_fleet:
            wide = fleet_sigmas * fleet_spread[k]
            lim = lim if (lim >= wide or lim != lim) else wide  # np.maximum: NaN wins
        limit[k] = lim
        excess[k] = offsets[k] - (fleet_offset[k] if has_fleet else 0.0)
        sound = codes[k] == 0
        biased = sound and abs(excess[k]) > lim
        drifting[k] = (sound and not biased and drift_candidates[k] and drift_s[i] >= drift_tau
                       and abs(drift[i]) > bias_limit[k])
        if biased or drifting[k]:
            codes[k] = _BIASED
    cleared = _advance_kernel(idx, codes, current, ring, ring_pos, clean_run, fault, since, window_s, clear_seconds,
                              trip_seconds, tripping)
    for k in range(n):
        level_offset[k] = offsets[k] if codes[k] == 0 else np.nan
        level_std[k] = std[k] if (moving and codes[k] == 0 and fault[idx[k]] == 0) else np.nan
    return cleared > 0, tripping.any()


@numba.njit(cache=True, fastmath=False, error_model="numpy")
def _ema_step(value, seconds, i, sample, duration, tau):  # pragma: no cover - compiled
    """Exponential mean ``i`` with the time constant ``tau`` [s], in place: a plain mean until ``tau``
    is covered (``seconds`` holds the seconds of data behind each mean).

    ``weight = max(d/τ, d/(had + d))`` (1 for a first second), ``old + weight · (sample − old)``,
    in the operations (and order) of the numpy form it replaced (no fused multiply-add: ``fastmath``
    is off)."""
    had = seconds[i]
    weight = 1.0
    if had > 0.0:
        by_tau, by_data = duration / tau, duration / (had + duration)
        weight = by_tau if (by_tau >= by_data or by_tau != by_tau) else by_data  # np.maximum: NaN wins
    old = value[i]
    if math.isnan(old):
        old = sample
    value[i] = old + weight * (sample - old)
    seconds[i] = had + duration


def _detail(code: int, stats: FrameStatistics, i: int) -> str:
    if code == _DEAD:
        return f"std {stats.std[i]:.3g}, level {stats.mean[i]:+.4g}"
    if code == _SATURATED:
        share = max(float(stats.rail_share[i]), float(stats.extreme_share[i]))
        return f"{100 * share:.0f} % of samples on a rail"
    if code == _STUCK:
        return f"{int(stats.longest_run[i])} identical samples in a row, level {stats.mean[i]:+.4g}"
    return ""
