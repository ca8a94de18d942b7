"""Where the ingest sink's per-vehicle estimator streams live: in its own process, or in others.

The sink (``sink.py``) decides which frames a vehicle's estimators see and stores what they
give; a :class:`StreamHost` holds the streams and runs them. :class:`LocalStreams` runs them in
the sink's own thread (the default, and ``adhesion replay --store``).
:class:`~backend.ingest.stream_processes.StreamProcesses` runs them in child processes, so that
one ingest worker uses more than one core (the estimators are three quarters of its CPU, and
one Python thread cannot use a second core).

A handle is what :meth:`StreamHost.new_stream` returns for one vehicle. The sink reads its
``health`` (:meth:`pending` / :meth:`persisted` of the flags to store) and its ``counters``
(frames missing, restarts, late), and hands it back to :meth:`StreamHost.push_many`, or to
:meth:`StreamHost.submit` and later :meth:`StreamHost.collect` where the work overlaps the
caller's (``overlaps``: the live worker stores one batch while the next is estimated).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from backend.codec import Frame
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.sensor_health import FleetHealthReference, VehicleHealthTracker
from backend.pipeline.vehicle_stream import EstimateRecord, StreamCounters, VehicleStream
from estimator.estimation.vehicle import EstimatorSpec, VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES

#: Per frame of one vehicle's push, the estimates it completed; or why the vehicle's push failed.
PushOutcome = list[list[EstimateRecord]] | BaseException


class HealthFlags(Protocol):
    def pending(self) -> dict[str, Any] | None: ...

    def persisted(self, health: dict[str, Any]) -> None: ...


class StreamHandle(Protocol):
    @property
    def health(self) -> HealthFlags | None: ...

    @property
    def counters(self) -> StreamCounters: ...


class StreamHost(Protocol):
    """Makes, runs and forgets vehicles' estimator streams."""

    def new_stream(self, fleet: str, vehicle_id: str, vehicle_class: str, health_flags: Mapping[str, Any]) -> StreamHandle:
        """A fresh stream (empty windows) for a vehicle, its sensor-health flags restored from ``health_flags``."""
        ...

    def push_many(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> list[PushOutcome]:
        """Each vehicle's frames, in order, through its stream; one outcome per item, in order.

        A failure is one vehicle's (its outcome is the exception); the others' results stand.
        """
        ...

    def submit(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> object:
        """:meth:`push_many` in two halves: hand the work out (a ticket), and :meth:`collect` it."""
        ...

    def collect(self, ticket: Any) -> list[PushOutcome]: ...

    @property
    def overlaps(self) -> bool:
        """Whether work submitted runs while the caller does something else (worth submitting early)."""
        ...

    def discard(self, stream: StreamHandle) -> None:
        """Forget a stream the sink dropped (its frames ran ahead of the database, or the vehicle left)."""
        ...

    def forget_vehicle(self, vehicle: tuple[str, str]) -> None:
        """The vehicle went offline: its share of the fleet's sensor-health reference goes too."""
        ...

    def close(self) -> None: ...


class LocalStreams:
    """Streams in this process: each vehicle's frames pushed one after another, in the caller's thread.

    Parameters
    ----------
    calibrations : Calibrations
    specs : tuple of EstimatorSpec
        The estimators every vehicle runs.
    matcher : MapMatcher or None
        The network the streams place estimates on.
    max_gap_s : float
        Longest gap a stream bridges (``VehicleStream.max_gap_s``).
    """

    def __init__(self, calibrations: Calibrations, specs: tuple[EstimatorSpec, ...], matcher: MapMatcher | None,
                 max_gap_s: float = 2.0) -> None:
        self._calibrations, self._specs, self._matcher, self._max_gap_s = calibrations, specs, matcher, max_gap_s
        self._fleet_health = FleetHealthReference()  # sensor health: what is normal over the fleet

    def new_stream(self, fleet: str, vehicle_id: str, vehicle_class: str, health_flags: Mapping[str, Any]) -> VehicleStream:
        health = VehicleHealthTracker(vehicle_class, (fleet, vehicle_id), self._fleet_health)
        health.restore(health_flags)  # a restarted worker keeps the flags it had
        estimators = VehicleEstimators(VEHICLE_CLASSES[vehicle_class], self._calibrations.for_class(vehicle_class), self._specs)
        return VehicleStream(fleet, vehicle_id, estimators, self._matcher, self._max_gap_s, health)

    def push_many(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> list[PushOutcome]:
        return [push_frames(stream, frames) for stream, frames in work]  # type: ignore[arg-type]

    def submit(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> list[PushOutcome]:
        return self.push_many(work)  # done at once: the ticket is the outcomes

    def collect(self, ticket: list[PushOutcome]) -> list[PushOutcome]:
        return ticket

    @property
    def overlaps(self) -> bool:
        return False

    def discard(self, stream: StreamHandle) -> None:
        pass  # nothing refers to it once the sink lets go

    def forget_vehicle(self, vehicle: tuple[str, str]) -> None:
        self._fleet_health.forget(vehicle)

    def close(self) -> None:
        pass


def push_frames(stream: VehicleStream, frames: Sequence[Frame]) -> PushOutcome:
    """One vehicle's frames through its stream: the estimates of each frame, or the exception that stopped it."""
    try:
        return [stream.push(frame) for frame in frames]
    except Exception as error:  # one vehicle's bad data (or a bug its data triggers) costs that vehicle only
        return error
