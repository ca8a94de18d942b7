"""A short time-stamped history that answers "the entry nearest this time" without a full scan.

:class:`~estimator.estimation.vehicle.VehicleEstimators` keeps each estimator's last 24
indications and, once per fused second and estimator, picks the one nearest the fusion time:
``min(history, key=lambda i: abs(i.time_s - when))``, 24 key calls each time. Entries arrive in
time order (one per block), so a binary search finds the same entry in a few comparisons. The
answer is exactly ``min``'s, ties included (``min`` keeps the first of equally near entries, i.e.
the earlier one): where the times are not in order (never in the service, but nothing forbids a
caller), or a time is not finite, it falls back to ``min`` itself.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class NearestHistory(Generic[T]):
    """The last ``maxlen`` entries, each with a time [s]; :meth:`nearest` as ``min`` by ``|t − when|``.

    Parameters
    ----------
    maxlen : int
        Entries kept (the oldest go first).
    time_of : callable
        The time of an entry (``lambda i: i.time_s``).
    """

    def __init__(self, maxlen: int, time_of: Callable[[T], float]) -> None:
        if maxlen < 1:
            raise ValueError("maxlen must be at least 1")
        self.maxlen = maxlen
        self._time_of = time_of
        self._items: list[T] = []
        self._times: list[float] = []
        self._disorder = 0  # neighbouring pairs out of order (or with a NaN time)
        self._nonfinite = 0  # entries with an infinite or NaN time

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(self._items)

    def clear(self) -> None:
        self._items.clear()
        self._times.clear()
        self._disorder = 0
        self._nonfinite = 0

    def append(self, item: T) -> None:
        t = self._time_of(item)
        times = self._times
        if len(times) == self.maxlen:  # the oldest goes, and the pair it began
            if len(times) > 1 and not times[1] >= times[0]:
                self._disorder -= 1
            if not math.isfinite(times[0]):
                self._nonfinite -= 1
            del times[0], self._items[0]
        if times and not t >= times[-1]:
            self._disorder += 1
        if not math.isfinite(t):
            self._nonfinite += 1
        times.append(t)
        self._items.append(item)

    def extend(self, items: list[T]) -> None:
        for item in items:
            self.append(item)

    def nearest(self, when: float) -> T | None:
        """``min(entries, key=lambda e: abs(time_of(e) - when), default=None)``."""
        times, items = self._times, self._items
        if not times:
            return None
        if self._disorder or self._nonfinite or not math.isfinite(when):
            time_of = self._time_of
            return min(items, key=lambda e: abs(time_of(e) - when))
        k = bisect_left(times, when)  # times[:k] < when <= times[k:]
        if k == len(times):
            return items[self._first_of_left_run(k, when)]
        if k == 0:
            return items[0]
        # the nearest on each side; on a tie the earlier entry, as min() keeps the first
        if when - times[k - 1] <= times[k] - when:
            return items[self._first_of_left_run(k, when)]
        return items[k]

    def _first_of_left_run(self, k: int, when: float) -> int:
        """First index of the entries before ``k`` whose distance equals that of ``k - 1``.

        Several entries left of ``when`` can be equally near (equal times, or distances that
        round to the same float): ``min`` returns the first of them.
        """
        times = self._times
        distance = when - times[k - 1]
        j = k - 1
        while j > 0 and when - times[j - 1] == distance:
            j -= 1
        return j
