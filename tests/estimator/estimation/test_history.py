"""The nearest-entry history gives exactly what min() over the same entries gives."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from estimator.estimation.history import NearestHistory


def _by_min(entries: deque[tuple[float, int]], when: float) -> tuple[float, int] | None:
    return min(entries, key=lambda e: abs(e[0] - when), default=None)


@pytest.mark.parametrize("maxlen", [1, 2, 5, 24])
@pytest.mark.parametrize("kind", ["ordered", "ties", "coarse", "disordered", "nonfinite"])
def test_nearest_is_min_over_the_history(maxlen: int, kind: str) -> None:
    rng = np.random.default_rng(maxlen * 31 + len(kind))
    history: NearestHistory[tuple[float, int]] = NearestHistory(maxlen, lambda e: e[0])
    reference: deque[tuple[float, int]] = deque(maxlen=maxlen)
    t = 1000.0
    for step in range(3000):
        if kind == "ordered":
            t += float(rng.uniform(0.0, 2.0))
        elif kind == "ties":
            t += float(rng.choice([0.0, 0.5, 1.0]))  # equal times, and queries midway between two
        elif kind == "coarse":
            t = 1e16 + float(rng.integers(0, 4)) * 2.0 + step * 8.0  # distances that round alike
        elif kind == "disordered":
            t += float(rng.uniform(-3.0, 2.0))
        else:
            t = float(rng.choice([t + 1.0, math.nan, math.inf, -math.inf])) if step % 7 == 0 else abs(t) % 1e6 + 1.0
        entry = (t, step)
        history.append(entry)
        reference.append(entry)
        if step % 50 == 0 and rng.random() < 0.2:
            history.clear()
            reference.clear()
        assert list(history) == list(reference)
        last = reference[-1][0] if reference else 0.0
        base = last if math.isfinite(last) else 1000.0
        for when in (base, base - 0.5, base + 0.25, base - float(rng.uniform(0, 30)), base + 1e-9, -math.inf, math.inf,
                     base - 0.75, float(rng.choice([e[0] for e in reference])) if reference else base):
            assert history.nearest(when) == _by_min(reference, when), (kind, step, when)


def test_an_empty_history_has_no_nearest_entry() -> None:
    history: NearestHistory[float] = NearestHistory(3, float)
    assert history.nearest(1.0) is None
    with pytest.raises(ValueError):
        NearestHistory(0, float)
