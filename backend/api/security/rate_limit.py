"""A token bucket per caller (token id, or client IP for callers without a valid token), in memory.

Per process: with several API processes each allows the configured rate. Buckets idle long
enough to be full again are forgotten, so memory stays bounded by the recent callers.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

MAX_BUCKETS = 100_000


@dataclass(slots=True)
class _Bucket:
    tokens: float
    updated: float


class RateLimiter:
    """``burst`` requests at once, refilled at ``per_minute`` / 60 requests per second.

    Parameters
    ----------
    per_minute : float
        sustained rate (requests per minute); 0 turns the limiter off.
    burst : int
        bucket capacity (requests).
    clock : callable
        monotonic seconds (injected by tests).
    """

    def __init__(self, per_minute: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_per_s = per_minute / 60.0
        self.burst = float(burst)
        self._clock = clock
        self._lock = threading.Lock()
        self._buckets: OrderedDict[str, _Bucket] = OrderedDict()

    @property
    def enabled(self) -> bool:
        return self.rate_per_s > 0

    def acquire(self, key: str) -> float:
        """Take one request from ``key``'s bucket: 0.0 if allowed, else the seconds to wait."""
        if not self.enabled:
            return 0.0
        now = self._clock()
        with self._lock:
            bucket = self._buckets.pop(key, None)
            if bucket is None:
                bucket = _Bucket(self.burst, now)
            else:
                bucket.tokens = min(self.burst, bucket.tokens + (now - bucket.updated) * self.rate_per_s)
                bucket.updated = now
            self._buckets[key] = bucket  # most recent last
            self._forget_idle(now)
            if bucket.tokens >= 1.0:
                bucket.tokens -= 1.0
                return 0.0
            return (1.0 - bucket.tokens) / self.rate_per_s

    def _forget_idle(self, now: float) -> None:
        refill_s = self.burst / self.rate_per_s
        while self._buckets:
            key, oldest = next(iter(self._buckets.items()))
            if len(self._buckets) <= MAX_BUCKETS and now - oldest.updated < refill_s:
                break
            del self._buckets[key]


def retry_after_header(wait_s: float) -> str:
    """Retry-After in whole seconds, at least 1."""
    return str(max(1, math.ceil(wait_s)))
