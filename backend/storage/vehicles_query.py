"""Vehicle listing for the API: identity, last frame and position, counters, sensor health."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.storage.models import Vehicle, VehicleRejection
from backend.storage.vehicles_store import frames_missing_of


@dataclass(frozen=True, slots=True)
class VehicleRow:
    """One vehicle as the API lists it.

    Attributes
    ----------
    vehicle
        The stored row (counters, last position, ``health`` flags).
    rejected_by_reason
        Rejected frames per reason, over every worker and restart.
    frames_missing
        Frames lost in sequence gaps, derived from the boots and the ledger when read (see
        :func:`backend.storage.vehicles_store.frames_missing_of`).
    """

    vehicle: Vehicle
    rejected_by_reason: dict[str, int]
    frames_missing: int


def list_vehicles(session: Session, limit: int, offset: int) -> list[VehicleRow]:
    """A page of vehicles ordered by (fleet, vehicle_id)."""
    missing = frames_missing_of(session.get_bind().dialect.name, Vehicle.id)
    rows = session.execute(
        select(Vehicle, missing).order_by(Vehicle.fleet, Vehicle.vehicle_id).limit(limit).offset(offset)
    ).all()
    reasons: dict[int, dict[str, int]] = defaultdict(dict)
    if rows:
        for (rejection,) in session.execute(select(VehicleRejection).where(VehicleRejection.vehicle_pk.in_([v.id for v, _ in rows]))):
            reasons[rejection.vehicle_pk][rejection.reason] = rejection.count
    return [VehicleRow(v, reasons.get(v.id, {}), int(m or 0)) for v, m in rows]
