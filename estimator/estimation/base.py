"""What every adhesion estimator consumes and produces.

An estimator is fed one :class:`SampleBlock` per frame (normally 1 s) of one vehicle, in the
frame of travel (the codec has already applied the ``leading_end`` mapping), and emits one
:class:`Indication` per second once its window is full. It keeps all memory in itself: one
instance per vehicle, reset when the vehicle's data has a gap.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np
import numpy.typing as npt

from estimator.estimation.numpy_scalars import array_mean

FloatArray = npt.NDArray[np.floating]

#: Estimators need at least this sample rate (wire-format.md).
MIN_RATE_HZ = 100.0


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """One frame's samples, channels named in travel order (``w1`` leads).

    Attributes
    ----------
    t0_s : float
        Time of the first sample [s] (any fixed origin; only differences matter).
    rate_hz : float
        Sample rate of every channel [Hz].
    speed_mps : float
        Mean forward speed over the block [m/s].
    channels : mapping of str to ndarray (n,)
        ``"w1.ay"`` [m/s²], ``"b1.wz"`` [rad/s], … as in wire-format.md, travel order.
    """

    t0_s: float
    rate_hz: float
    speed_mps: float
    channels: Mapping[str, FloatArray]
    n_samples: int = field(init=False)
    #: Every channel's float64 sum, all computed at the first ask (several estimators need the
    #: same yaw-rate sums and means).
    _sums: dict[str, float] = field(init=False, repr=False, compare=False, default_factory=dict)
    #: Channel means computed so far (those of float64 channels with the sums).
    _means: dict[str, float] = field(init=False, repr=False, compare=False, default_factory=dict)
    #: Results that estimators of the same vehicle share for this block (see :meth:`memo`).
    _memo: dict[object, object] = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.channels.values()}
        if len(lengths) > 1:
            raise ValueError("every channel of a block must have the same number of samples")
        object.__setattr__(self, "n_samples", lengths.pop() if lengths else 0)

    def mean(self, name: str) -> float:
        """``float(np.mean(channels[name]))``, computed once per block and channel."""
        value = self._means.get(name)
        if value is None:
            if not self._sums:
                self._sum_all()
            value = self._means.get(name)
            if value is None:  # not float64: np.mean's own accumulation
                value = self._means[name] = array_mean(self.channels[name])
        return value

    def sum(self, name: str) -> float:
        """``float(np.add.reduce(channels[name], dtype=np.float64))``, computed once per block and channel."""
        if not self._sums:
            self._sum_all()
        value = self._sums.get(name)
        return float(np.add.reduce(self.channels[name], dtype=np.float64)) if value is None else value

    def _sum_all(self) -> None:
        """Every channel's sum, and the float64 channels' means (``np.mean``: the sum over the count).

        Where all channels are float64, in one reduction over the stacked rows: a row's sum in
        ``np.add.reduce(rows, axis=1)`` is ``np.add.reduce(row)``, bit for bit (numpy's pairwise
        sum along the contiguous samples either way; tested). One call instead of one per gyro
        and estimator.
        """
        values = list(self.channels.values())
        if not (values and self.n_samples):
            return
        if all(v.dtype == np.float64 and v.ndim == 1 for v in values):
            self._sums.update(zip(self.channels, np.add.reduce(np.array(values), axis=1).tolist(), strict=True))
            n = self.n_samples
            self._means.update((name, total / n) for name, total in self._sums.items())
        else:
            self._sums.update((name, float(np.add.reduce(v, dtype=np.float64))) for name, v in self.channels.items())

    @property
    def memo(self) -> dict[object, object]:
        """A scratch mapping that lives as long as the block: two estimators that run the same
        computation on it (the slip-ratio and multiple-model estimators' wheelset observer) keep
        the result here for each other, under a key that says exactly what it depends on."""
        return self._memo

    def forget(self) -> None:
        """Drop the channel sums and means and the :attr:`memo` (a block fed again, as the benches and tests
        do, is then computed again: only the estimators of one push share them)."""
        self._sums.clear()
        self._means.clear()
        self._memo.clear()

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.rate_hz

    def has(self, names: tuple[str, ...]) -> bool:
        return all(name in self.channels for name in names)


@dataclass(frozen=True, slots=True)
class Indication:
    """One estimator's output for one second.

    Attributes
    ----------
    time_s : float
        Centre of the window the value refers to [s], same origin as the blocks.
    statistic : float
        The estimator's own calibration-free indicator (NaN when it abstains).
    mu : float
        Friction coefficient from the calibration (NaN when it abstains).
    quality : float
        0…1, how far to trust this value (1: inside the calibrated range, steady speed, well
        excited); 0 with ``mu`` NaN means abstained.
    reason : str or None
        Why it abstained (``"window"``, ``"speed"``, ``"channels"``, ``"rate"``, ``"curve"``,
        ``"excitation"``, ``"uncalibrated"``, ``"sensor_health"``: a channel it needs was declared
        unusable, see :mod:`estimator.health`), or None.
    speed_mps : float
        Mean speed over the window [m/s].
    """

    time_s: float
    statistic: float
    mu: float
    quality: float
    reason: str | None = None
    speed_mps: float = math.nan

    @property
    def abstained(self) -> bool:
        return not math.isfinite(self.mu)


def abstain(time_s: float, reason: str, statistic: float = math.nan, speed_mps: float = math.nan) -> Indication:
    return Indication(time_s, statistic, math.nan, 0.0, reason, speed_mps)


class Estimator(Protocol):
    """One vehicle's estimator state (the Kalman filter, the windows)."""

    name: ClassVar[str]
    #: Channels (travel order) without which the estimator abstains.
    required_channels: ClassVar[tuple[str, ...]]

    def reset(self) -> None:
        """Forget everything (a gap in the data, a new boot, time going backwards)."""

    def push(self, block: SampleBlock) -> list[Indication]:
        """Consume one block; return the indications for the seconds it completes."""


def screen(block: SampleBlock, required: tuple[str, ...], min_speed_mps: float) -> str | None:
    """Why an estimator cannot use this block at all (the abstention reason), or None.

    ``"channels"``: a required channel is missing; ``"rate"``: below ``MIN_RATE_HZ``;
    ``"speed"``: below the estimator's lowest usable speed. Each of these also restarts its filters.
    """
    if not block.has(required):
        return "channels"
    if block.rate_hz < MIN_RATE_HZ:
        return "rate"
    if block.speed_mps < min_speed_mps:
        return "speed"
    return None
