"""A simulated vehicle's working day: trips end to end along its line at line speed, with layovers.

The live fleet (:mod:`backend.fleet.vehicles`) shuttles along its line between the ends less
``END_MARGIN_M``; a backfilled day does the same from a first departure shortly after 05:00
local to a last arrival before 23:30 local, turning round at each end after a layover. Speed is
the permitted line speed, reached and shed at ``ACCELERATION_MPS2`` at the two ends.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from zoneinfo import ZoneInfo

import numpy as np
import numpy.typing as npt

from backend.fleet.vehicles import END_MARGIN_M
from backend.network.model import TrackLine
from backend.simulate.line_speeds import speed_profile

ACCELERATION_MPS2 = 0.5  # as the simulator's speed profile
CREEP_MPS = 3.0  # lowest speed of the profile (leaving and entering the terminus)
FIRST_DEPARTURE = dt.time(5, 0)
FIRST_DEPARTURE_SPREAD_S = 45 * 60
LAST_ARRIVAL = dt.time(23, 30)
LAYOVER_S = (180.0, 480.0)  # turn-round time at a terminus, uniform


@dataclass(frozen=True, eq=False)
class TripProfile:
    """One end-to-end trip, sampled once a second from departure."""

    chainage_m: npt.NDArray[np.float64]
    speed_mps: npt.NDArray[np.float64]

    @property
    def duration_s(self) -> int:
        return int(self.chainage_m.size)


_PROFILES: dict[tuple[str, float, float, str], TripProfile] = {}


def trip_profile(line: TrackLine, direction: str) -> TripProfile:
    """The trip along the line's first part in ``direction`` (every trip of the line is the same)."""
    part = line.parts[0]
    key = (line.line_id, part.from_m, part.to_m, direction)
    if key not in _PROFILES:
        _PROFILES[key] = _trip_profile(line, part.from_m, part.to_m, direction)
    return _PROFILES[key]


def _trip_profile(line: TrackLine, from_m: float, to_m: float, direction: str) -> TripProfile:
    part_from, part_to = from_m, to_m
    lo, hi = part_from + END_MARGIN_M, part_to - END_MARGIN_M
    chainage = np.arange(lo, hi, 1.0)
    limit = speed_profile(line.line_id).at(chainage)
    speed = np.minimum.reduce([limit, np.sqrt(2 * ACCELERATION_MPS2 * (chainage - lo)), np.sqrt(2 * ACCELERATION_MPS2 * (hi - chainage))])
    speed = np.maximum(speed, CREEP_MPS)
    if direction == "decreasing":
        chainage, speed = chainage[::-1], speed[::-1]
    elapsed = np.concatenate(([0.0], np.cumsum(2.0 / (speed[1:] + speed[:-1]))))  # 1 m steps
    seconds = np.arange(0.0, elapsed[-1], 1.0)
    return TripProfile(np.interp(seconds, elapsed, chainage), np.interp(seconds, elapsed, speed))


@dataclass(frozen=True, eq=False)
class VehicleDay:
    """Every second a vehicle ran one local day (trips concatenated, layovers left out)."""

    time_ns: npt.NDArray[np.int64]
    local_hour: npt.NDArray[np.int8]
    chainage_m: npt.NDArray[np.float64]
    speed_mps: npt.NDArray[np.float64]
    increasing: npt.NDArray[np.bool_]
    trip: npt.NDArray[np.int32]
    trip_starts: tuple[int, ...]  # index of each trip's first second


def vehicle_day(line: TrackLine, first_direction: str, day: dt.date, zone: ZoneInfo, rng: np.random.Generator) -> VehicleDay:
    """The vehicle's diagram for ``day``: departures from shortly after 05:00, back and forth."""
    start = dt.datetime.combine(day, FIRST_DEPARTURE, tzinfo=zone) + dt.timedelta(seconds=float(rng.uniform(0, FIRST_DEPARTURE_SPREAD_S)))
    end_of_day = dt.datetime.combine(day, LAST_ARRIVAL, tzinfo=zone)
    # No DST change happens between 05:00 and 23:30, so local time moves with UTC all day.
    day_start_s = start.timestamp() - (start.replace(tzinfo=None) - dt.datetime.combine(day, dt.time())).total_seconds()
    direction = first_direction
    departure = start.timestamp()
    pieces: list[tuple[float, str, TripProfile]] = []
    while True:
        profile = trip_profile(line, direction)
        if departure + profile.duration_s > end_of_day.timestamp():
            break
        pieces.append((departure, direction, profile))
        departure += profile.duration_s + float(rng.uniform(*LAYOVER_S))
        direction = "decreasing" if direction == "increasing" else "increasing"
    if not pieces:
        empty = np.zeros(0)
        return VehicleDay(empty.astype(np.int64), empty.astype(np.int8), empty, empty, empty.astype(bool), empty.astype(np.int32), ())
    times, chainages, speeds, increasing, trips, starts = [], [], [], [], [], []
    offset = 0
    for index, (departure, direction, profile) in enumerate(pieces):
        n = profile.duration_s
        times.append(np.int64(round(departure * 1e9)) + np.arange(n, dtype=np.int64) * 1_000_000_000)
        chainages.append(profile.chainage_m)
        speeds.append(profile.speed_mps)
        increasing.append(np.full(n, direction == "increasing"))
        trips.append(np.full(n, index, dtype=np.int32))
        starts.append(offset)
        offset += n
    time_ns = np.concatenate(times)
    local_hour = ((time_ns / 1e9 - day_start_s) // 3600).astype(np.int8)
    return VehicleDay(time_ns, local_hour, np.concatenate(chainages), np.concatenate(speeds), np.concatenate(increasing),
                      np.concatenate(trips), tuple(starts))
