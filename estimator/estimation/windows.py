"""Moving windows over per-second summaries, so estimators never keep raw samples longer than needed.

A moving RMS over a window of W seconds, advanced one second at a time, is the sum of W
per-second sums of squares: each block contributes its own sum, and the window is a ring of
them. That keeps memory at W numbers per signal and work at O(1) per second.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import numpy.typing as npt


class MovingMeanSquare:
    """Mean square over the last ``window_s`` whole seconds of a signal (pushed second by second)."""

    def __init__(self, window_s: int) -> None:
        if window_s < 1:
            raise ValueError("window must be at least one second")
        self.window_s = window_s
        # per second: sum of squares, and samples (two rings: sum() runs over each in C)
        self._squares: deque[float] = deque(maxlen=window_s)
        self._counts: deque[int] = deque(maxlen=window_s)

    def push(self, samples: npt.ArrayLike) -> None:
        x = np.asarray(samples, dtype=np.float64)
        self._squares.append(float(np.dot(x, x)))
        self._counts.append(x.size)

    @property
    def full(self) -> bool:
        return len(self._squares) == self.window_s

    @property
    def value(self) -> float:
        """Mean square (NaN until any data is in)."""
        count = sum(self._counts)
        return sum(self._squares) / count if count else math.nan

    @property
    def rms(self) -> float:
        value = self.value  # one pass over the window, not two
        return math.sqrt(value) if math.isfinite(value) else math.nan

    def reset(self) -> None:
        self._squares.clear()
        self._counts.clear()


class MovingCovariance:
    """Windowed covariance and correlation of two zero-mean-ish signals, second by second."""

    def __init__(self, window_s: int) -> None:
        self.window_s = window_s
        self._terms: deque[tuple[float, float, float, float, float, int]] = deque(maxlen=window_s)

    def push(self, a: npt.ArrayLike, b: npt.ArrayLike) -> None:
        x = np.asarray(a, dtype=np.float64)
        y = np.asarray(b, dtype=np.float64)
        self._terms.append((float(x.sum()), float(y.sum()), float(x @ x), float(y @ y), float(x @ y), x.size))

    @property
    def full(self) -> bool:
        return len(self._terms) == self.window_s

    @property
    def correlation(self) -> float:
        if not self._terms:
            return math.nan
        sx, sy, sxx, syy, sxy, n = map(sum, zip(*self._terms))  # each adds in window order, as before
        if n < 2:
            return math.nan
        cov = sxy / n - (sx / n) * (sy / n)
        vx = sxx / n - (sx / n) ** 2
        vy = syy / n - (sy / n) ** 2
        return cov / math.sqrt(vx * vy) if vx > 0 and vy > 0 else math.nan

    def reset(self) -> None:
        self._terms.clear()
