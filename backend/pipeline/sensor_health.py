"""Sensor health per vehicle, against its own history and its fleet, for the ingest process.

:class:`VehicleHealthTracker` feeds each accepted frame to the vehicle's
:class:`~estimator.health.ChannelHealthMonitor` and answers which channels, in travel order,
the estimators must not use. Channels are tracked by their physical names (the frame's own end-A
numbering), so a vehicle that reverses keeps the flags of its sensors, and the travel-order names
the estimators read are mapped from them frame by frame.

:class:`FleetHealthReference` is the fleet's view, kept in memory by the ingest process: per
vehicle class and channel, the robust median and spread (MAD) over the vehicles reporting in the
last minutes of each channel's offset from its siblings and of its running noise level. A
channel then counts as biased only beyond what is normal for that channel on that class (a body
accelerometer that always reads some roll, say), and as dead when it goes quiet while the same
channel on the rest of the fleet is not. With fewer than :attr:`FleetHealthReference.min_vehicles`
vehicles the monitor falls back on the vehicle's own history.

The flags are persisted in ``vehicles.health`` (JSON) through
:func:`backend.storage.vehicles_store.store_health`, in the batch's transaction, and shown by
``GET /api/v1/vehicles``.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.codec import Frame
from estimator.health import (DEFAULT_THRESHOLDS, FAULTS, ChannelHealthMonitor, ChannelLevels, ChannelReference, HealthThresholds,
                              ReferenceTable)

NS = 1_000_000_000
INT16_MAX = 32767

# End B first: the frame's body that plays each travel-order role (wire-format.md); an involution.
_B_BODY = {"w1": "w4", "w2": "w3", "w3": "w2", "w4": "w1", "b1": "b2", "b2": "b1", "c": "c"}


def travel_name(channel: str, leading_end: str) -> str:
    """The travel-order name the estimators read for a physical (end-A) channel name."""
    if leading_end != "B":
        return channel
    body, quantity = channel.split(".", 1)
    return f"{_B_BODY.get(body, body)}.{quantity}"


def full_scale_of(frame: Frame) -> np.ndarray | None:
    """Largest value each channel of an int16 frame can carry (32767 × scale); None for float32."""
    if frame.dtype != "i2" or frame.scale is None:
        return None
    return INT16_MAX * np.asarray(frame.scale, dtype=np.float64)


@dataclass(slots=True)
class _Report:
    time_s: float
    offset: float
    moving_std: float


@dataclass
class FleetHealthReference:
    """Robust per-channel references over a fleet's online vehicles (one per ingest process).

    Parameters
    ----------
    min_vehicles : int
        Vehicles reporting a channel before the fleet's reference is used for it.
    max_age_s : float
        A vehicle's report older than this (frames' time) no longer counts [s].
    refresh_s : float
        References are recomputed at most this often per class [s], so the cost stays per fleet,
        not per frame.
    """

    min_vehicles: int = 5
    max_age_s: float = 300.0
    refresh_s: float = 10.0
    _reports: dict[str, dict[str, dict[tuple[str, str], _Report]]] = field(default_factory=dict)
    _cache: dict[str, tuple[float, ReferenceTable]] = field(default_factory=dict)
    # per vehicle, (class, channels) → its reports in the channels' order: the objects _reports
    # holds, so the per-frame update skips three lookups per channel (dropped with the reports)
    _own: dict[tuple[str, str], dict[tuple[str, tuple[str, ...]], list[_Report]]] = field(default_factory=dict)

    def report(self, vehicle_class: str, vehicle: tuple[str, str], levels: ChannelLevels, time_s: float) -> None:
        """Record a vehicle's latest levels (NaN entries leave its previous report in place)."""
        own = self._own.setdefault(vehicle, {})
        reports = own.get((vehicle_class, levels.channels))
        if reports is None:
            self._report_new(vehicle_class, vehicle, levels, time_s)
            per_channel = self._reports[vehicle_class]
            own[(vehicle_class, levels.channels)] = [per_channel[name][vehicle] for name in levels.channels]
            return
        for old, offset, moving_std in zip(reports, levels.offset.tolist(), levels.moving_std.tolist()):
            # keep the last valid value of each figure, refreshed in time
            old.time_s = time_s
            if math.isfinite(offset):
                old.offset = offset
            if math.isfinite(moving_std):
                old.moving_std = moving_std

    def _report_new(self, vehicle_class: str, vehicle: tuple[str, str], levels: ChannelLevels, time_s: float) -> None:
        """:meth:`report` through the dictionaries, for channels it may not have seen from this vehicle."""
        per_channel = self._reports.setdefault(vehicle_class, {})
        for name, offset, moving_std in zip(levels.channels, levels.offset.tolist(), levels.moving_std.tolist()):
            reports = per_channel.setdefault(name, {})
            old = reports.get(vehicle)
            if old is None:
                reports[vehicle] = _Report(time_s, offset, moving_std)
                continue
            old.time_s = time_s
            if math.isfinite(offset):
                old.offset = offset
            if math.isfinite(moving_std):
                old.moving_std = moving_std

    def forget(self, vehicle: tuple[str, str]) -> None:
        """Drop a vehicle's reports (it went offline)."""
        self._own.pop(vehicle, None)
        for per_channel in self._reports.values():
            for reports in per_channel.values():
                reports.pop(vehicle, None)

    def reference(self, vehicle_class: str, now_s: float) -> Mapping[str, ChannelReference]:
        """The fleet's reference per channel of one class (channels with too few vehicles absent).

        The vehicle asking is part of it: with ``min_vehicles`` of 5 or more, one faulty vehicle
        moves a median by one rank at most, which is what makes the median the right statistic.
        """
        cached = self._cache.get(vehicle_class)
        if cached is not None and 0.0 <= now_s - cached[0] < self.refresh_s:
            return cached[1]  # a read-only table: its per-channel arrays are built once for all vehicles
        out: dict[str, ChannelReference] = {}
        for name, reports in self._reports.get(vehicle_class, {}).items():
            fresh = [r for r in reports.values() if now_s - r.time_s <= self.max_age_s]
            offsets = np.array([r.offset for r in fresh if math.isfinite(r.offset)])
            stds = np.array([r.moving_std for r in fresh if math.isfinite(r.moving_std)])
            if offsets.size < self.min_vehicles and stds.size < self.min_vehicles:
                continue
            centre, spread = 0.0, 0.0
            if offsets.size >= self.min_vehicles:
                centre = _median(offsets)
                spread = 1.4826 * _median(np.abs(offsets - centre))
            moving_std = _median(stds) if stds.size >= self.min_vehicles else math.nan
            out[name] = ChannelReference(centre, spread, moving_std)
        table = ReferenceTable(out)
        self._cache[vehicle_class] = (now_s, table)
        return table


class VehicleHealthTracker:
    """One vehicle's sensor health: feed it every accepted frame, in order.

    Parameters
    ----------
    vehicle_class : str
        The class whose fleet reference applies.
    vehicle : tuple of (str, str)
        ``(fleet, vehicle_id)``.
    fleet : FleetHealthReference or None
        Shared by every vehicle of the ingest process; None: the vehicle's own history only.
    thresholds : HealthThresholds
    """

    def __init__(self, vehicle_class: str, vehicle: tuple[str, str], fleet: FleetHealthReference | None = None,
                 thresholds: HealthThresholds = DEFAULT_THRESHOLDS) -> None:
        self.vehicle_class = vehicle_class
        self.vehicle = vehicle
        self.fleet = fleet
        self.monitor = ChannelHealthMonitor(thresholds)
        self._persisted: dict[str, Any] | None = None
        self._full_scale: tuple[str, tuple[float, ...] | None, np.ndarray | None] = ("", None, None)

    def update(self, frame: Frame) -> frozenset[str]:
        """Take one frame; return the travel-order channels the estimators must not use for it."""
        time_s = frame.t0_ns / NS
        reference = self.fleet.reference(self.vehicle_class, time_s) if self.fleet is not None else None
        unhealthy = self.monitor.update(time_s, frame.channels, frame.samples, frame.rate_hz, frame.speed_mps,
                                        self._full_scale_of(frame), reference)
        if self.fleet is not None:
            self.fleet.report(self.vehicle_class, self.vehicle, self.monitor.levels, time_s)
        if not unhealthy:
            return frozenset()
        return frozenset(travel_name(name, frame.leading_end) for name in unhealthy)

    def _full_scale_of(self, frame: Frame) -> np.ndarray | None:
        """:func:`full_scale_of`, kept while the frames' scales stay the same (a unit's usually do)."""
        dtype, scale, full_scale = self._full_scale
        if frame.dtype != dtype or frame.scale != scale:
            full_scale = full_scale_of(frame)
            if full_scale is not None:
                full_scale.flags.writeable = False
            self._full_scale = (frame.dtype, frame.scale, full_scale)
        return full_scale

    def restore(self, health: Mapping[str, Any] | None) -> None:
        """Start from flags stored earlier (a restarted worker keeps abstaining on a bad sensor)."""
        channels = (health or {}).get("channels") or {}
        flags: dict[str, tuple[str, float, str]] = {}
        for name, entry in channels.items():
            if not isinstance(entry, Mapping) or entry.get("fault") not in FAULTS:
                continue  # written by another version: ignore rather than fail the vehicle
            since = _parse_time(entry.get("since"))
            flags[str(name)] = (entry["fault"], since if since is not None else math.nan, str(entry.get("detail") or ""))
        self.monitor.restore(flags)
        self._persisted = dict(health) if health else None  # what the database holds ("never assessed": written)

    def as_json(self) -> dict[str, Any]:
        """The flags as stored in ``vehicles.health``: the status and each unhealthy channel."""
        channels = {s.channel: {"fault": s.fault, "since": _iso(s.since_s), "detail": s.detail} for s in self.monitor.faults()}
        return {"status": "degraded" if channels else "ok", "channels": dict(sorted(channels.items()))}

    def pending(self) -> dict[str, Any] | None:
        """The flags to store if they changed since the last :meth:`persisted` (else None)."""
        current = self.as_json()
        return None if current == self._persisted else current

    def persisted(self, health: dict[str, Any]) -> None:
        """Note that ``health`` is now what the database holds."""
        self._persisted = health


def _median(values: np.ndarray) -> float:
    """``float(np.median(values))`` of a 1-D array of finite floats, by the same steps.

    The same partition (same ``kth``, so ties such as 0.0 and -0.0 land alike) and the same mean
    of the middle one or two values, without np.median's general-purpose layers, which cost more
    than the work at a fleet's size.
    """
    size = values.size
    if size == 0:
        return float(np.median(values))  # NaN, with numpy's warning
    half = size // 2
    if size % 2:
        part = np.partition(values, [half, -1])  # -1: where np.median looks for NaN (there is none)
        middle = part[half:half + 1]
    else:
        part = np.partition(values, [half - 1, half, -1])
        middle = part[half - 1:half + 1]
    return float(np.add.reduce(middle, axis=0) / middle.size)


def _iso(time_s: float | None) -> str | None:
    if time_s is None or not math.isfinite(time_s):
        return None
    return dt.datetime.fromtimestamp(time_s, tz=dt.UTC).isoformat().replace("+00:00", "Z")


def _parse_time(value: object) -> float | None:
    if not isinstance(value, str):
        return None
    try:
        return dt.datetime.fromisoformat(value.replace("Z", "+00:00")).timestamp()
    except ValueError:
        return None
