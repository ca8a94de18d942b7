"""The persistent frame ledger: each frame is stored once, whatever is resent or replayed.

A frame is identified by (vehicle, boot_id, seq) (wire-format.md). Claiming is a single
``INSERT … ON CONFLICT DO NOTHING … RETURNING``, so two workers that receive the same frame
(a resend during a hand-over) cannot both accept it: the database decides, not the workers.

Past the raw retention, :func:`compact` folds per-frame entries into runs of seq per boot
(``frame_ledger_ranges``), a chunk per transaction. A claim checks the ranges *after* its
insert, so a resend that races a compaction still finds the range the compaction committed
(on PostgreSQL the insert waits for the compaction's delete of the same key; the next statement
sees its ranges) and is counted as a duplicate, never accepted twice.
"""

from __future__ import annotations

import datetime as dt
import enum
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import bindparam, delete, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.storage.key_sets import key_join, key_params, per_dialect
from backend.storage.models import FrameLedgerEntry, FrameLedgerRange, Vehicle


class Claim(enum.StrEnum):
    ACCEPTED = "accepted"  # first copy: process it
    RECLAIMED = "reclaimed"  # process it: the first copy was rejected (its seq is already counted as seen)
    DUPLICATE = "duplicate"  # seen before with the same content
    CONFLICT = "conflict"  # seen before with different content: the first copy wins


# The entry of a seq whose first copy was rejected for its content (a real digest is never all
# zeros): the seq is accounted for (rejected, not missing), and a valid copy still takes it over.
REJECTED_DIGEST = bytes(16)


@dataclass(frozen=True, slots=True)
class FrameRef:
    boot_id: str
    seq: int
    t0_ns: int
    digest: bytes  # backend.codec.frame_digest


def _insert(session: Session):  # type: ignore[no-untyped-def]
    return postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert


_ENTRIES = FrameLedgerEntry.__table__
_RANGES = FrameLedgerRange.__table__
_KEY_KINDS = ("int", "str", "int")  # vehicle_pk, boot_id, seq
_BOOT_KINDS = ("int", "str")  # vehicle_pk, boot_id


class _Statements:
    """The ledger's per-batch statements on one dialect, built once (each keeps its compiled form
    in SQLAlchemy's cache; the keys are bound as one value, ``key_sets``)."""

    def __init__(self, dialect: str) -> None:
        E, R = _ENTRIES.c, _RANGES.c
        # Core, not the ORM entity: the ORM's bulk insert would add per-row bookkeeping.
        self.claim = (
            (postgresql.insert if dialect == "postgresql" else sqlite.insert)(_ENTRIES)
            .on_conflict_do_nothing(index_elements=["vehicle_pk", "boot_id", "seq"])
            .returning(E.vehicle_pk, E.boot_id, E.seq)
        )
        self.digests = select(E.vehicle_pk, E.boot_id, E.seq, E.digest).select_from(
            key_join(dialect, _ENTRIES, (E.vehicle_pk, E.boot_id, E.seq), _KEY_KINDS))
        self.ranges = select(R.vehicle_pk, R.boot_id, R.seq_first, R.seq_last).select_from(
            key_join(dialect, _RANGES, (R.vehicle_pk, R.boot_id), _BOOT_KINDS))
        # run over the keys (executemany): each a primary-key probe, where a row-value IN list
        # is a scan of the whole table on SQLite
        self.forget = delete(_ENTRIES).where(E.vehicle_pk == bindparam("k_pk"), E.boot_id == bindparam("k_boot"),
                                             E.seq == bindparam("k_seq"))


_statements = per_dialect(_Statements)


Key = tuple[int, str, int]  # vehicle_pk, boot_id, seq


def claim_frames(session: Session, vehicle_pk: int, frames: Sequence[FrameRef], now: dt.datetime) -> list[Claim]:
    """Record a batch of one vehicle's frames; returns, per frame, whether it is new.

    Frames repeated within the batch count as duplicates (or conflicts) of their first copy.
    """
    return claim_many(session, {vehicle_pk: frames}, now)[vehicle_pk]


def claim_many(session: Session, frames: dict[int, Sequence[FrameRef]], now: dt.datetime) -> dict[int, list[Claim]]:
    """:func:`claim_frames` for several vehicles at once (vehicle_pk → its frames, in the order
    their rows are to be locked): one insert for all, and one read each for the rarer cases
    (frames seen before, or folded into ranges)."""
    first_index, unique = _firsts(frames)
    # One prepared statement run over the rows (a multi-VALUES literal would be compiled every time).
    rows = [{"vehicle_pk": key[0], "boot_id": ref.boot_id, "seq": ref.seq, "t0_ns": ref.t0_ns, "digest": ref.digest, "received_at": now}
            for key, ref in unique.items()]
    claimed: set[Key] = set()
    if rows:
        claimed = {(row.vehicle_pk, row.boot_id, row.seq) for row in session.execute(_statements(session)[1].claim, rows)}
    compacted = _compacted(session, sorted(claimed))
    if compacted:
        # Seen long ago: its entry was folded into a range; the new entry goes again.
        _forget(session, sorted(compacted))
        claimed -= compacted
    stored = _stored_digests(session, sorted(key for key in unique if key not in claimed and key not in compacted))
    reclaimed = _reclaim(session, [(key, unique[key]) for key in sorted(unique)
                                   if stored.get(key) == REJECTED_DIGEST and unique[key].digest != REJECTED_DIGEST])
    return _outcomes(frames, first_index, unique, claimed, reclaimed, stored)


def peek_many(session: Session, frames: dict[int, Sequence[FrameRef]]) -> dict[int, list[Claim]]:
    """What :func:`claim_many` would answer now, read without writing (no lock taken).

    A worker runs its estimators on the frames this predicts are new *before* it opens its
    write transaction, so the estimation does not hold the database's write lock (SQLite has
    one for the whole file). The claim itself still decides: where it differs (another worker
    stored one of the frames in between), the vehicle's estimators start again on what the
    claim accepted.
    """
    first_index, unique = _firsts(frames)
    keys = sorted(unique)
    stored = _stored_digests(session, keys)
    compacted = _compacted(session, [key for key in keys if key not in stored])
    claimed = {key for key in keys if key not in stored and key not in compacted}
    reclaimed = {key for key in keys if stored.get(key) == REJECTED_DIGEST and unique[key].digest != REJECTED_DIGEST}
    return _outcomes(frames, first_index, unique, claimed, reclaimed, stored)


def peek_unknown(refs: Sequence[FrameRef]) -> list[Claim]:
    """:func:`peek_many` for a vehicle the database has never seen: every first copy is new."""
    frames = {0: refs}
    first_index, unique = _firsts(frames)
    return _outcomes(frames, first_index, unique, set(unique), set(), {})[0]


def _firsts(frames: dict[int, Sequence[FrameRef]]) -> tuple[dict[Key, tuple[int, int]], dict[Key, FrameRef]]:
    """Where each key's first copy is in the batch, (vehicle_pk, index), and that copy."""
    first_index: dict[Key, tuple[int, int]] = {}
    for pk, refs in frames.items():
        for index, ref in enumerate(refs):
            first_index.setdefault((pk, ref.boot_id, ref.seq), (pk, index))
    return first_index, {key: frames[pk][index] for key, (pk, index) in first_index.items()}


def _outcomes(frames: dict[int, Sequence[FrameRef]], first_index: dict[Key, tuple[int, int]], unique: dict[Key, FrameRef],
              claimed: set[Key], reclaimed: set[Key], stored: dict[Key, bytes]) -> dict[int, list[Claim]]:
    out: dict[int, list[Claim]] = {}
    for pk, refs in frames.items():
        outcomes = out[pk] = []
        for index, ref in enumerate(refs):
            key = (pk, ref.boot_id, ref.seq)
            first = first_index[key] == (pk, index)
            if first and key in claimed:
                outcomes.append(Claim.ACCEPTED)
            elif first and key in reclaimed:
                outcomes.append(Claim.RECLAIMED)
            elif key in reclaimed:
                outcomes.append(Claim.DUPLICATE if ref.digest == unique[key].digest else Claim.CONFLICT)
            else:
                original = unique[key].digest if key in claimed else stored.get(key)
                # Past the per-frame retention only the range is known: content cannot be compared.
                outcomes.append(Claim.DUPLICATE if original in (None, ref.digest) else Claim.CONFLICT)
    return out


def unclaim(session: Session, vehicle_pk: int, accepted: Sequence[FrameRef], reclaimed: Sequence[FrameRef]) -> None:
    """Undo this transaction's claims of frames that could not be processed after all.

    ``accepted``: claimed as new (their entries go, so a resend is accepted); ``reclaimed``: taken
    over from a rejected first copy (their entries are marked rejected again).
    """
    E = FrameLedgerEntry
    _forget(session, sorted((vehicle_pk, r.boot_id, r.seq) for r in accepted))
    for ref in reclaimed:
        session.execute(update(E).where(E.vehicle_pk == vehicle_pk, E.boot_id == ref.boot_id, E.seq == ref.seq)
                        .values(digest=REJECTED_DIGEST, t0_ns=0))


def _forget(session: Session, keys: Sequence[Key]) -> None:
    """Delete the entries of ``keys``."""
    if keys:
        session.execute(_statements(session)[1].forget, [{"k_pk": pk, "k_boot": boot, "k_seq": seq} for pk, boot, seq in keys])


def _reclaim(session: Session, refs: Sequence[tuple[Key, FrameRef]]) -> set[Key]:
    """Valid copies of seqs whose first copy was rejected: each entry is taken over once (the
    ``WHERE`` on the mark decides between two workers, as the insert does for new frames)."""
    won = set()
    for key, ref in refs:
        result = session.execute(
            update(FrameLedgerEntry)
            .where(FrameLedgerEntry.vehicle_pk == key[0], FrameLedgerEntry.boot_id == ref.boot_id,
                   FrameLedgerEntry.seq == ref.seq, FrameLedgerEntry.digest == REJECTED_DIGEST)
            .values(digest=ref.digest, t0_ns=ref.t0_ns)
        )
        if result.rowcount:
            won.add(key)
    return won


def _stored_digests(session: Session, keys: Sequence[Key]) -> dict[Key, bytes]:
    if not keys:
        return {}
    dialect, statements = _statements(session)
    rows = session.execute(statements.digests, key_params(dialect, keys, _KEY_KINDS))
    return {(row.vehicle_pk, row.boot_id, row.seq): row.digest for row in rows}


def _compacted(session: Session, keys: Sequence[Key]) -> set[Key]:
    """Which of these frames fall in a compacted range (seen long ago)."""
    if not keys:
        return set()
    boots = sorted({(pk, boot_id) for pk, boot_id, _ in keys})
    dialect, statements = _statements(session)
    ranges: dict[tuple[int, str], list[tuple[int, int]]] = {}
    for row in session.execute(statements.ranges, key_params(dialect, boots, _BOOT_KINDS)):
        ranges.setdefault((row.vehicle_pk, row.boot_id), []).append((row.seq_first, row.seq_last))
    if not ranges:
        return set()
    return {key for key in keys for first, last in ranges.get(key[:2], ()) if first <= key[2] <= last}


def stored_frames(session: Session, fleet: str, vehicle_id: str, ids: Sequence[tuple[str, int]]) -> set[tuple[str, int]]:
    """Which of a vehicle's frames, by (boot_id, seq), the ledger holds (per-frame rows or compacted ranges).

    A worker taking a vehicle over asks this of the frames it buffered, to replay only those the
    old owner did not store (backend/ingest/sharding.py).
    """
    pk = session.scalar(select(Vehicle.id).where(Vehicle.fleet == fleet, Vehicle.vehicle_id == vehicle_id))
    if pk is None or not ids:
        return set()
    keys = sorted({(int(pk), boot_id, seq) for boot_id, seq in ids})
    return {key[1:] for key in _stored_digests(session, keys)} | {key[1:] for key in _compacted(session, keys)}


def compact(session: Session, older_than: dt.datetime, *, limit: int | None = None) -> int:
    """Fold per-frame entries received before ``older_than`` into seq ranges; returns rows folded.

    Keeps duplicate detection for old frames forever at a few rows per boot, while the per-frame
    table (with digests, for conflict detection) stays as small as the raw retention. ``limit``
    folds at most that many entries (the oldest keys first), so that a retention job can work
    in short transactions; call again until it returns 0. A run that meets an existing range of
    its boot (the previous chunk, or an earlier compaction) extends it instead of adding a row.
    """
    query = (
        select(FrameLedgerEntry.vehicle_pk, FrameLedgerEntry.boot_id, FrameLedgerEntry.seq)
        .where(FrameLedgerEntry.received_at < older_than)
        .order_by(FrameLedgerEntry.vehicle_pk, FrameLedgerEntry.boot_id, FrameLedgerEntry.seq)
    )
    rows = session.execute(query.limit(limit) if limit is not None else query).all()
    if not rows:
        return 0
    runs: list[list] = []
    for row in rows:
        if runs and runs[-1][0] == row.vehicle_pk and runs[-1][1] == row.boot_id and runs[-1][3] == row.seq - 1:
            runs[-1][3] = row.seq
        else:
            runs.append([row.vehicle_pk, row.boot_id, row.seq, row.seq])
    for vehicle_pk, boot_id, first, last in runs:
        _add_range(session, vehicle_pk, boot_id, first, last)
    entries = FrameLedgerEntry.__table__  # Core: one DELETE executed over the runs
    session.connection().execute(
        entries.delete().where(
            entries.c.vehicle_pk == bindparam("v"), entries.c.boot_id == bindparam("b"),
            entries.c.seq.between(bindparam("f"), bindparam("l")),
        ),
        [{"v": v, "b": b, "f": f, "l": l} for v, b, f, l in runs],
    )
    return len(rows)


def _add_range(session: Session, vehicle_pk: int, boot_id: str, first: int, last: int) -> None:
    """Record seq ``first..last`` of a boot as seen, merged with a range it touches."""
    R = FrameLedgerRange
    mine = (R.vehicle_pk == vehicle_pk, R.boot_id == boot_id)
    before = session.execute(select(R.seq_first).where(*mine, R.seq_last == first - 1)).scalar()
    after = session.execute(select(R.seq_first, R.seq_last).where(*mine, R.seq_first == last + 1)).first()
    if after is not None:
        session.execute(delete(R).where(*mine, R.seq_first == after.seq_first))
        last = after.seq_last
    if before is not None:
        session.execute(update(R).where(*mine, R.seq_first == before).values(seq_last=last))
    else:
        session.execute(_insert(session)(R).values(vehicle_pk=vehicle_pk, boot_id=boot_id, seq_first=first, seq_last=last))
