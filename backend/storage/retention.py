"""Retention of raw data (docs/storage.md): per-second estimates and per-frame ledger entries.

Past ``ADHESION_RAW_RETENTION_DAYS`` the per-second estimates are deleted and the frame
ledger's per-frame entries are folded into seq ranges (duplicates stay detectable forever).
Nothing else is touched: passes, rollups and baselines are what the maps are built from.

Work is done in chunks of a few thousand rows, each in its own short transaction, so that the
ingest writer (SQLite has one writer at a time) never waits long; on PostgreSQL a transaction
advisory lock keeps two processes from pruning at the same moment. Where ``estimates`` is
partitioned by day (PostgreSQL, backend/storage/partitions.py) each run first creates the
partitions of the coming week (so live rows do not pile up in the default partition once the
days the migration created have passed), then drops whole days before the cut-off; only the rest
of the cut-off's own day is deleted row by row.
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import delete, func, select, text
from sqlalchemy.orm import Session, sessionmaker

from backend.storage.db import transaction
from backend.storage.ledger import compact
from backend.storage.models import Estimate, FrameLedgerEntry
from backend.storage.partitions import DEFAULT_PARTITION, drop_partitions_before, ensure_day_partitions, is_partitioned

log = logging.getLogger(__name__)

CHUNK_ROWS = 5_000
RUN_EVERY_S = 3_600.0
FIRST_RUN_AFTER_S = 60.0  # not while a service is still starting up
DAYS_AHEAD = 7  # day partitions kept ready beyond today (a week of the job being down loses nothing)
_ADVISORY_LOCK = 0x6164_6865  # "adhe": one pruner at a time on PostgreSQL


@dataclass(frozen=True, slots=True)
class PruneReport:
    cutoff: dt.datetime
    estimates_deleted: int  # with ``dry_run``: would be deleted (rows of days to drop included)
    ledger_entries_folded: int  # with ``dry_run``: would be folded
    dry_run: bool = False
    partitions_dropped: int = 0  # whole days of estimates (not counted in estimates_deleted)
    partitions_created: int = 0  # days ahead made ready (PostgreSQL)


def cutoff_for(now: dt.datetime, raw_retention_days: int) -> dt.datetime:
    return now - dt.timedelta(days=raw_retention_days)


def _locked(session: Session) -> bool:
    """Take the pruner's lock for this transaction (always granted on SQLite: one writer)."""
    if session.get_bind().dialect.name != "postgresql":
        return True
    return bool(session.execute(text("SELECT pg_try_advisory_xact_lock(:key)"), {"key": _ADVISORY_LOCK}).scalar())


def _delete_estimates_chunk(session: Session, cutoff: dt.datetime, chunk_rows: int) -> int:
    oldest = select(Estimate.id).where(Estimate.time < cutoff).order_by(Estimate.time).limit(chunk_rows)  # ix_estimates_time
    ids = list(session.scalars(oldest))
    if ids:
        # The time bound again: a partitioned table then looks only in the partitions before the cut-off.
        session.execute(delete(Estimate).where(Estimate.id.in_(ids), Estimate.time < cutoff))
    return len(ids)


def _create_days_ahead(session: Session, today: dt.date) -> int:
    """PostgreSQL day partitions of today … today + DAYS_AHEAD that are missing; 0 where not partitioned."""
    connection = session.connection()
    if not is_partitioned(connection):
        return 0
    # Creating a day moves its rows out of the default partition and then attaches the day, which
    # fails if a row of that day reached the default partition in between: hold inserts there
    # (the days created are normally still empty, so for milliseconds). Ingest locks the parent
    # first and this never waits for the parent in a mode ingest holds, so no deadlock.
    connection.execute(text(f"LOCK TABLE {DEFAULT_PARTITION} IN SHARE ROW EXCLUSIVE MODE"))
    return len(ensure_day_partitions(connection, today, today + dt.timedelta(days=DAYS_AHEAD)))


def _drop_days_before(session: Session, cutoff: dt.datetime) -> tuple[int, int]:
    """(day partitions dropped, default-partition rows deleted) before the cut-off; (0, 0) where not partitioned.

    Its own transaction: a DROP waits for the ingest transactions under way on the parent (and
    holds new ones for as long as the drop takes), so it must hold no lock ingest could want.
    """
    dropped, deleted = drop_partitions_before(session.connection(), cutoff)
    return len(dropped), deleted


def prune(sessions: sessionmaker[Session], *, raw_retention_days: int, now: dt.datetime | None = None,
          chunk_rows: int = CHUNK_ROWS, dry_run: bool = False, stop: threading.Event | None = None) -> PruneReport:
    """Delete estimates and fold ledger entries older than the raw retention, chunk by chunk."""
    now = now or dt.datetime.now(dt.UTC)
    cutoff = cutoff_for(now, raw_retention_days)
    if dry_run:
        with sessions() as session:
            estimates = session.scalar(select(func.count()).select_from(Estimate).where(Estimate.time < cutoff)) or 0
            entries = session.scalar(
                select(func.count()).select_from(FrameLedgerEntry).where(FrameLedgerEntry.received_at < cutoff)
            ) or 0
        return PruneReport(cutoff, int(estimates), int(entries), dry_run=True)
    created = dropped = deleted = 0
    with transaction(sessions) as session:
        if _locked(session):
            dropped, deleted = _drop_days_before(session, cutoff)
    with transaction(sessions) as session:
        if _locked(session):
            created = _create_days_ahead(session, now.astimezone(dt.UTC).date())
    deleted += _chunked(sessions, lambda s: _delete_estimates_chunk(s, cutoff, chunk_rows), stop)
    folded = _chunked(sessions, lambda s: compact(s, cutoff, limit=chunk_rows), stop)
    return PruneReport(cutoff, deleted, folded, partitions_dropped=dropped, partitions_created=created)


def _chunked(sessions: sessionmaker[Session], step: Callable[[Session], int], stop: threading.Event | None) -> int:
    total = 0
    while stop is None or not stop.is_set():
        with transaction(sessions) as session:
            if not _locked(session):
                log.info("another process is pruning; this one skips its turn")
                return total
            done = step(session)
        total += done
        if done == 0:
            break
    return total


class RetentionJob:
    """Runs :func:`prune` in a background thread, soon after start and then every hour."""

    def __init__(self, sessions: sessionmaker[Session], raw_retention_days: int, *, every_s: float = RUN_EVERY_S,
                 first_after_s: float = FIRST_RUN_AFTER_S) -> None:
        self._sessions = sessions
        self._days = raw_retention_days
        self._every_s = every_s
        self._first_after_s = first_after_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_report: PruneReport | None = None

    def start(self) -> RetentionJob:
        self._thread = threading.Thread(target=self._run, name="retention", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        wait = self._first_after_s
        while not self._stop.wait(wait):
            wait = self._every_s
            try:
                self.last_report = report = prune(self._sessions, raw_retention_days=self._days, stop=self._stop)
            except Exception:  # the database may be away for a while: try again next hour
                log.exception("retention run failed")
                continue
            if report.estimates_deleted or report.ledger_entries_folded:
                log.info("retention: %d estimates deleted, %d ledger entries folded (older than %s)",
                         report.estimates_deleted, report.ledger_entries_folded, report.cutoff.isoformat())
