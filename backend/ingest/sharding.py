"""An ingest worker's place in a shard group: the transport wrapper wired to the frame ledger.

The ledger is the one the sink claims frames in (backend/storage/ledger.py): a takeover asks it
which of the frames it buffered the old owner already stored, and replays only the others.
"""

from __future__ import annotations

import os
import re
import socket
from collections.abc import Sequence

from sqlalchemy.orm import Session, sessionmaker

from backend.storage.db import read_session_factory
from backend.storage.ledger import stored_frames
from backend.transport.base import Transport
from backend.transport.sharded import FrameId, ShardedTransport, StoredLookup
from estimator.estimation.vehicle import EstimatorSpec

def default_worker_id() -> str:
    """``<host>-<pid>``, reduced to the characters a key chunk may hold."""
    host = re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname())[:48] or "host"
    return f"{host}-{os.getpid()}"


def ledger_lookup(sessions: sessionmaker[Session]) -> StoredLookup:
    """:data:`StoredLookup` on the database (one short read transaction per takeover; on a shared
    SQLite file a deferred one, so that it does not queue for the write lock behind ingest)."""
    sessions = read_session_factory(sessions)

    def lookup(fleet: str, vehicle_id: str, ids: Sequence[FrameId]) -> set[FrameId]:
        with sessions() as session:
            return stored_frames(session, fleet, vehicle_id, ids)

    return lookup


def warmup_per_takeover(specs: Sequence[EstimatorSpec]) -> float:
    """Estimate-seconds one hand-over costs, s: one longest window.

    The fused estimate of a second needs the longest window centred on it: the old owner's
    last half-window never completes, and the new owner's first estimate waits half a window.
    """
    return max((spec.window_s for spec in specs), default=0.0)


def shard_transport(
    upstream: Transport,
    sessions: sessionmaker[Session],
    specs: Sequence[EstimatorSpec],
    *,
    group: str,
    worker_id: str | None = None,
    buffer_s: float = 15.0,
    handover_delay_s: float = 1.0,
) -> ShardedTransport:
    """The transport an ingest worker of ``group`` hands to its :class:`IngestService`."""
    return ShardedTransport(
        upstream, group, worker_id or default_worker_id(), buffer_s=buffer_s, handover_delay_s=handover_delay_s,
        already_stored=ledger_lookup(sessions), warmup_s_per_takeover=warmup_per_takeover(specs),
    )
