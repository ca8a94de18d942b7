"""The live ingest path on an in-memory transport and a real database, fed a fuzzed stream.

:func:`run_stream` assembles the service exactly as ``adhesion serve`` does
(:func:`backend.ingest.runtime.build_ingest`: migrated database, network, map matcher,
calibrations, estimators), publishes payloads on a :class:`~backend.transport.memory.MemoryTransport`,
stops the service (which drains its queue and stores the open passes) and reads back what the
database holds. :func:`fuzzed_stream` interleaves the valid frames of some vehicles with damaged
ones, and predicts from the decoder alone what the counters must say.
"""

from __future__ import annotations

import collections
import datetime as dt
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select

from backend.calibration_runs import calibration_line
from backend.codec import FRAMES_ALL_KEYEXPR, Frame, Rejection, decode_frame, frame_digest, frame_key
from backend.core.clock import ManualClock
from backend.core.config import Settings
from backend.ingest.metrics import IngestMetrics
from backend.ingest.runtime import build_ingest
from backend.storage import migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Estimate, Pass, Vehicle, VehicleRejection
from backend.transport.keyexpr import matches
from backend.transport.memory import MemoryNetwork, MemoryTransport
from estimator.vehicles import VEHICLE_CLASSES

from .mutations import mutants
from .valid_frames import START


@dataclass
class StreamOutcome:
    """What the service counted and the database holds after a stream."""

    metrics: IngestMetrics
    estimates: dict[str, list[tuple[Any, ...]]]  # per vehicle id, in time order
    passes: dict[str, list[tuple[Any, ...]]]
    vehicles: dict[str, dict[str, int]]  # per vehicle id: frames_* counters
    rejections: dict[str, dict[str, int]]  # per vehicle id: reason → count


@dataclass
class Prediction:
    """What the decoder and the ledger's rule (first copy wins) say the service must count."""

    received: int = 0
    accepted: int = 0
    duplicate: int = 0
    conflict: int = 0
    rejected: collections.Counter[str] = field(default_factory=collections.Counter)
    rejected_by_vehicle: dict[str, collections.Counter[str]] = field(default_factory=lambda: collections.defaultdict(collections.Counter))
    skipped_still_valid: int = 0  # mutants of the clean vehicles' frames that still decode: not sent


def outcome_counts(metrics: IngestMetrics) -> tuple[int, int]:
    """Frames failed (their transaction rolled back) and dropped on overload, where the metrics count them."""
    return getattr(metrics, "frames_failed", 0), getattr(metrics, "frames_dropped_overload", 0)


def clock_at(now_ns: int) -> ManualClock:
    return ManualClock(dt.datetime.fromtimestamp(now_ns // 1_000_000_000, tz=dt.UTC))


def run_stream(url: str, publications: Iterable[tuple[str, bytes]], now_ns: int) -> StreamOutcome:
    """Publish ``(key, payload)`` pairs to a freshly assembled ingest service on ``url``."""
    migrate.upgrade(url)
    engine = make_engine(url)
    try:
        sessions = session_factory(engine)
        with transaction(sessions) as session:
            network_store.import_lines(session, [calibration_line(9_000.0, line_id="FUZZ")], 200.0, START)
        network = MemoryNetwork()
        service = build_ingest(Settings(database_url=url), engine, MemoryTransport(network), FRAMES_ALL_KEYEXPR)
        service.clock = clock_at(now_ns)  # the decoder's future-timestamp check must match the prediction
        service.batch_interval_s = 0.05
        # Back-pressure without a time limit: this rig measures bad input, not overload (a frame the
        # bounded queue drops after overload_block_s would break the prediction; that path has its own tests).
        service.overload_block_s = 3600.0
        service.start()
        publisher = MemoryTransport(network)
        try:
            for key, payload in publications:
                publisher.publish(key, payload)
        finally:
            publisher.close()
            service.stop(timeout_s=600.0)
        return _read_back(sessions, service.metrics)
    finally:
        engine.dispose()


def _read_back(sessions: Any, metrics: IngestMetrics) -> StreamOutcome:
    with sessions() as session:
        ids = {v.id: v for v in session.scalars(select(Vehicle))}
        estimates: dict[str, list[tuple[Any, ...]]] = collections.defaultdict(list)
        for e in session.scalars(select(Estimate).order_by(Estimate.vehicle_pk, Estimate.time)):
            estimates[ids[e.vehicle_pk].vehicle_id].append(
                (e.time, e.segment_id, e.line_id, e.chainage_m, e.direction, e.speed_mps, e.mu, e.confidence,
                 e.mu_model, e.mu_direct, e.mu_mm, e.band, e.calibration_id))
        passes: dict[str, list[tuple[Any, ...]]] = collections.defaultdict(list)
        for p in session.scalars(select(Pass).order_by(Pass.vehicle_pk, Pass.entered_at)):
            passes[ids[p.vehicle_pk].vehicle_id].append(
                (p.segment_id, p.direction, p.entered_at, p.left_at, p.n_obs, p.mu_median, p.mu_min, p.confidence))
        vehicles = {v.vehicle_id: {"accepted": v.frames_accepted, "duplicate": v.frames_duplicate, "conflict": v.frames_conflict,
                                   "rejected": v.frames_rejected, "missing": v.frames_missing} for v in ids.values()}
        rejections: dict[str, dict[str, int]] = collections.defaultdict(dict)
        for r in session.scalars(select(VehicleRejection)):
            rejections[ids[r.vehicle_pk].vehicle_id][r.reason] = r.count
    return StreamOutcome(metrics, dict(estimates), dict(passes), vehicles, dict(rejections))


def fuzzed_stream(
    seed: int,
    clean: Sequence[Sequence[bytes]],
    sacrificial: Sequence[bytes],
    n_mutants: int,
    now_ns: int,
) -> tuple[list[tuple[str, bytes]], Prediction]:
    """Valid frames of the ``clean`` vehicles, in order, with damaged frames between them.

    Half of the damaged frames are mutants of the clean vehicles' own frames, sent on their own
    keys; only those the decoder rejects are sent (a mutant that still decodes is a valid frame,
    which would rightly change that vehicle's estimates). The other half are mutants of the
    ``sacrificial`` vehicle's frames, all sent: some still decode and are accepted, duplicates or
    conflicts. A few exact resends of clean frames are sent too (duplicates).
    """
    rng = random.Random(seed)
    clean_cases = mutants(seed, [p for vehicle in clean for p in vehicle], n_mutants // 2, now_ns=now_ns)
    sacrificial_cases = mutants(seed + 1, sacrificial, n_mutants - n_mutants // 2, now_ns=now_ns)
    damaged: list[tuple[str, bytes]] = []
    prediction = Prediction()
    for mutant in clean_cases:
        result = decode_frame(mutant.payload, key=mutant.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns)
        if isinstance(result, Frame):
            prediction.skipped_still_valid += 1
        elif mutant.key is not None and matches(FRAMES_ALL_KEYEXPR, mutant.key):
            damaged.append((mutant.key, mutant.payload))
    for mutant in sacrificial_cases:
        if mutant.key is not None and matches(FRAMES_ALL_KEYEXPR, mutant.key):
            damaged.append((mutant.key, mutant.payload))
    valid = [(_key(p), p) for vehicle in clean for p in vehicle]
    # Clean frames keep their order per vehicle; they are interleaved by time, as a fleet would send them.
    valid.sort(key=lambda kp: (_t0(kp[1]), kp[0]))
    slots: list[list[tuple[str, bytes]]] = [[]] + [[item] for item in valid]  # slot 0: before any valid frame
    for item in damaged:
        slots[rng.randrange(len(slots))].append(item)
    for _ in range(max(1, len(valid) // 20)):
        original = rng.randrange(1, len(slots))
        slots[rng.randrange(original, len(slots))].append(slots[original][0])  # a resend, after its original
    stream = [item for slot in slots for item in slot]
    _predict(stream, now_ns, prediction)
    return stream, prediction


def _key(payload: bytes) -> str:
    decoded = decode_frame(payload, key=None, vehicle_classes=VEHICLE_CLASSES, now_ns=2**63 - 1)
    assert isinstance(decoded, Frame), decoded
    return frame_key(decoded.fleet, decoded.vehicle_id)


def _t0(payload: bytes) -> int:
    decoded = decode_frame(payload, key=None, vehicle_classes=VEHICLE_CLASSES, now_ns=2**63 - 1)
    return decoded.t0_ns if isinstance(decoded, Frame) else -1


def _predict(stream: Sequence[tuple[str, bytes]], now_ns: int, prediction: Prediction) -> None:
    ledger: dict[tuple[str, str, str, int], bytes] = {}
    for key, payload in stream:
        prediction.received += 1
        result = decode_frame(payload, key=key, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns)
        if isinstance(result, Rejection):
            prediction.rejected[result.reason.value] += 1
            if result.vehicle_id is not None:
                prediction.rejected_by_vehicle[result.vehicle_id][result.reason.value] += 1
            continue
        digest = frame_digest(result)
        first = ledger.get(result.frame_id)
        if first is None:
            ledger[result.frame_id] = digest
            prediction.accepted += 1
        elif first == digest:
            prediction.duplicate += 1
        else:
            prediction.conflict += 1
