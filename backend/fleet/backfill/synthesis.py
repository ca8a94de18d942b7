"""From a vehicle's day to per-second estimates: the live fleet's conditions, the templates' errors.

1. True μ each second: :func:`backend.fleet.conditions.conditions` for the line, direction and
   local hour (the same deterministic railhead the live fleet meets), with the gel-site patches
   applied at the vehicle's chainage.
2. What the estimators would see: ln μ averaged over ``RESPONSE_S`` seconds centred on the second
   (the estimator windows are 5–10 s, so a 400 m patch passed in 13 s is seen less deep at its ends).
3. The estimate: that μ times ``exp(template error)``, the error taken second by second from the
   template of the vehicle's class at the nearest speed and μ level, starting at a random second
   of the template on each trip, plus one offset per vehicle and day (``DAY_OFFSET_SIGMA``).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from zoneinfo import ZoneInfo

import numpy as np
import numpy.typing as npt

from backend.fleet.backfill.diagram import VehicleDay
from backend.fleet.backfill.library import ESTIMATOR_COLUMNS, TemplateLibrary
from backend.fleet.conditions import conditions
from estimator.estimation.bands import BANDS

RESPONSE_S = 5
DAY_OFFSET_SIGMA = 0.05  # ln μ: a vehicle's calibration drift and railhead differences from day to day

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class SecondEstimates:
    """Per-second fused μ, confidence, band index (into BANDS) and each kept estimator's μ."""

    mu: FloatArray
    confidence: FloatArray
    band: npt.NDArray[np.int8]
    per_estimator: dict[str, FloatArray]


def true_mu(line_id: str, day: dt.date, zone: ZoneInfo, track: VehicleDay) -> FloatArray:
    """The railhead μ under the vehicle each second of its day."""
    mu = np.empty(track.time_ns.size)
    for increasing in (True, False):
        direction = "increasing" if increasing else "decreasing"
        for hour in np.unique(track.local_hour):
            where = (track.local_hour == hour) & (track.increasing == increasing)
            if not where.any():
                continue
            # conditions() changes at most hourly: ask once per hour, at its middle.
            when = dt.datetime.combine(day, dt.time(int(hour), 30), tzinfo=zone)
            background, patches = conditions(line_id, direction, when, zone)
            values = np.full(int(where.sum()), background)
            chainage = track.chainage_m[where]
            for patch in patches:
                values[(chainage >= patch.from_m) & (chainage < patch.to_m)] = patch.mu
            mu[where] = values
    return mu


def seen_mu(mu: FloatArray, trip_starts: tuple[int, ...]) -> FloatArray:
    """ln μ averaged over RESPONSE_S seconds centred on each second, within each trip."""
    out = np.empty_like(mu)
    bounds = (*trip_starts, mu.size)
    kernel = np.ones(RESPONSE_S)
    for a, b in zip(bounds[:-1], bounds[1:]):
        log_mu = np.log(mu[a:b])
        total = np.convolve(log_mu, kernel, mode="same")
        count = np.convolve(np.ones(b - a), kernel, mode="same")
        out[a:b] = np.exp(total / count)
    return out


def band_index(mu: FloatArray) -> npt.NDArray[np.int8]:
    """Index into ``BANDS`` of each μ (the same bands as :func:`estimator.estimation.bands.band_of`)."""
    lowers = np.array([lower for lower, _ in BANDS])  # descending
    return np.clip(np.sum(mu[:, None] < lowers[None, :], axis=1), 0, len(BANDS) - 1).astype(np.int8)


def estimates(library: TemplateLibrary, vehicle_class: str, track: VehicleDay, mu_seen: FloatArray, rng: np.random.Generator) -> SecondEstimates:
    spec = library.spec
    c = library.class_index(vehicle_class)
    speeds = np.asarray(spec.speeds_kmh) / 3.6
    s = np.abs(track.speed_mps[:, None] - speeds[None, :]).argmin(axis=1)
    m = np.abs(np.log(mu_seen)[:, None] - np.log(np.asarray(spec.mu_levels))[None, :]).argmin(axis=1)
    second = np.empty(track.time_ns.size, dtype=np.int64)
    bounds = (*track.trip_starts, track.time_ns.size)
    for a, b in zip(bounds[:-1], bounds[1:]):
        second[a:b] = (int(rng.integers(library.seconds)) + np.arange(b - a)) % library.seconds
    offset = float(rng.normal(0.0, DAY_OFFSET_SIGMA))
    log_seen = np.log(mu_seen) + offset

    def value(name: str) -> FloatArray:
        return np.exp(log_seen + library.log_error[name][c, s, m, second].astype(np.float64))

    mu = value("mu")
    return SecondEstimates(mu, library.confidence[c, s, m, second].astype(np.float64), band_index(mu),
                           {name: value(name) for name in ESTIMATOR_COLUMNS})
