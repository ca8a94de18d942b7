"""Template libraries (a tiny real one, built once per test session, and an ideal one), the demo lines."""

from __future__ import annotations

import datetime as dt
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from backend.fleet.backfill.library import ESTIMATOR_COLUMNS, LibrarySpec, TemplateLibrary, build
from backend.network.files import read_network_file
from backend.network.model import TrackLine

LONDON = ZoneInfo("Europe/London")
TODAY = dt.date(2026, 11, 5)  # leaf-fall season
TINY_SPEC = LibrarySpec(speeds_kmh=(90.0,), mu_levels=(0.04, 0.3), run_s=45.0, integrator_rate_hz=400.0)


@pytest.fixture(scope="session")
def tiny_library() -> TemplateLibrary:
    """Four real runs (two classes × two μ levels), simulated and estimated in this process."""
    return build(TINY_SPEC, workers=1)


@pytest.fixture(scope="session")
def ideal_library() -> TemplateLibrary:
    """Unbiased estimators with 10 % noise (ln μ, N(0, 0.1²)): what the synthesis and rollups
    make of the conditions alone, whatever the real estimators' errors (those are measured by
    the library itself, docs/backfill.md)."""
    rng = np.random.default_rng(7)
    shape = (len(TINY_SPEC.vehicle_classes), len(TINY_SPEC.speeds_kmh), len(TINY_SPEC.mu_levels), 60)
    errors = {name: rng.normal(0.0, 0.1, shape).astype(np.float32) for name in ("mu", *ESTIMATOR_COLUMNS)}
    return TemplateLibrary(TINY_SPEC, ("mbv1-ideal", "mk3-bt10-ideal"), errors, np.full(shape, 0.9, dtype=np.float32))


@pytest.fixture(scope="session")
def demo_lines() -> list[TrackLine]:
    return read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines


@pytest.fixture(scope="session")
def library_file(tiny_library: TemplateLibrary, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("library") / "tiny.npz"
    tiny_library.save(path)
    return path
