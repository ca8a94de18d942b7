"""Filter designs are computed once per process, and no caller can spoil the shared result."""

from __future__ import annotations

import numpy as np
from scipy import signal

from estimator.estimation.signals import bandpass_integrator_sos, bandpass_sos, unit_steady_state


def test_a_cached_design_equals_a_fresh_one_and_each_caller_gets_its_own_copy() -> None:
    first = bandpass_sos(200.0, 1.0, 20.0)
    expected = np.asarray(signal.butter(2, [1.0, 20.0], "bandpass", fs=200.0, output="sos"), dtype=np.float64)
    np.testing.assert_array_equal(first, expected)
    first[:] = 0.0  # a caller that changes its copy in place
    np.testing.assert_array_equal(bandpass_sos(200.0, 1.0, 20.0), expected)
    assert bandpass_sos.cache_info().hits >= 1  # type: ignore[attr-defined]


def test_the_steady_state_of_a_filter_is_scipys_and_cannot_be_spoiled() -> None:
    sos = bandpass_integrator_sos(200.0, 0.2, 20.0)
    zi = unit_steady_state(sos)
    np.testing.assert_array_equal(zi, signal.sosfilt_zi(sos))
    zi += 1.0
    np.testing.assert_array_equal(unit_steady_state(sos), signal.sosfilt_zi(sos))
