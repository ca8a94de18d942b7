"""numpy's reductions on a handful of Python floats, without numpy's per-call cost.

The estimators reduce short sequences every second (the speeds of a 5–10 s window, five
estimators' weights in the fusion): ``np.mean`` of ten floats costs ~3 µs of argument handling
and array building for a few additions. These give *bit-identical* results to the numpy calls
they replace, so the estimates do not change:

* :func:`np_sum` follows ``np.add.reduce`` on float64: the result starts from the identity 0.0
  and adds numpy's pairwise sum of the values (numpy ``pairwise_sum``: a plain loop below 8
  values, eight interleaved partial sums up to 128, halves above that, split at a multiple of 8).
  Python's ``sum`` adds left to right, which differs from the ninth value on.
* :func:`np_clip` follows ``np.clip`` on a float (NaN passes through; ``-0.0`` clipped at 0.0
  stays ``-0.0``).

Transcendental functions are *not* replaced: numpy's SIMD ``exp``/``log`` and ``math.exp``/``log``
differ in the last bit for a fraction of arguments on this machine (measured), so the code keeps
whichever it used. The test module checks every function against numpy on random data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt


def _pairwise(a: Sequence[float], lo: int, n: int) -> float:
    """numpy's ``pairwise_sum`` of ``a[lo:lo + n]`` (numpy/_core/src/umath/loops_utils.h)."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[lo:lo + 8]
        i = lo + 8
        end = lo + n - (n % 8)
        while i < end:
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for j in range(end, lo + n):
            res += a[j]
        return res
    half = n // 2
    half -= half % 8
    return _pairwise(a, lo, half) + _pairwise(a, lo + half, n - half)


def np_sum(values: Sequence[float]) -> float:
    """``float(np.sum(np.asarray(values, dtype=np.float64)))`` for a sequence of floats."""
    if not isinstance(values, (list, tuple)):
        values = list(values)
    return 0.0 + _pairwise(values, 0, len(values))


def np_mean(values: Sequence[float]) -> float:
    """``float(np.mean(values))`` for a non-empty sequence of floats."""
    if not isinstance(values, (list, tuple)):
        values = list(values)
    return np_sum(values) / len(values)


def array_mean(x: npt.NDArray[np.floating]) -> float:
    """``float(np.mean(x))`` of a 1-D array, skipping ``np.mean``'s Python-level wrapper."""
    if x.dtype == np.float64 and x.ndim == 1 and x.size:
        return float(np.add.reduce(x)) / x.size
    return float(np.mean(x))


def np_clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for floats with ``lo <= hi``.

    numpy: ``min(max(x, lo), hi)`` with NaN kept, and ``x`` kept where it equals a bound.
    """
    if math.isnan(x):
        return x
    y = lo if x < lo else x
    return hi if y > hi else y
