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

from sqlalchemy import bindparam, delete, select, tuple_, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.storage.models import FrameLedgerEntry, FrameLedgerRange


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


_CLAIMS: dict[str, object] = {}  # per dialect: the claim statement, built once (it runs per vehicle per batch)


def _claim_statement(session: Session):  # type: ignore[no-untyped-def]
    dialect = session.get_bind().dialect.name
    statement = _CLAIMS.get(dialect)
    if statement is None:
        statement = _CLAIMS[dialect] = (
            _insert(session)(FrameLedgerEntry)
            .on_conflict_do_nothing(index_elements=["vehicle_pk", "boot_id", "seq"])
            .returning(FrameLedgerEntry.boot_id, FrameLedgerEntry.seq)
        )
    return statement


_RANGES_OF_BOOTS = select(FrameLedgerRange.boot_id, FrameLedgerRange.seq_first, FrameLedgerRange.seq_last).where(
    FrameLedgerRange.vehicle_pk == bindparam("vehicle_pk"), FrameLedgerRange.boot_id.in_(bindparam("boots", expanding=True))
)


def claim_frames(session: Session, vehicle_pk: int, frames: Sequence[FrameRef], now: dt.datetime) -> list[Claim]:
    """Record a batch of one vehicle's frames; returns, per frame, whether it is new.

    Frames repeated within the batch count as duplicates (or conflicts) of their first copy.
    """
    first_index: dict[tuple[str, int], int] = {}
    for index, ref in enumerate(frames):
        first_index.setdefault((ref.boot_id, ref.seq), index)
    unique = [frames[i] for i in sorted(first_index.values())]
    # One prepared statement run over the rows (a multi-VALUES literal would be compiled every time).
    statement = _claim_statement(session)
    rows = [{"vehicle_pk": vehicle_pk, "boot_id": r.boot_id, "seq": r.seq, "t0_ns": r.t0_ns, "digest": r.digest, "received_at": now}
            for r in unique]
    claimed = {(row.boot_id, row.seq) for row in session.execute(statement, rows)}
    compacted = _compacted(session, vehicle_pk, [r for r in unique if (r.boot_id, r.seq) in claimed])
    if compacted:
        # Seen long ago: its entry was folded into a range; the new entry goes again.
        session.execute(
            delete(FrameLedgerEntry).where(FrameLedgerEntry.vehicle_pk == vehicle_pk,
                                           tuple_(FrameLedgerEntry.boot_id, FrameLedgerEntry.seq).in_(sorted(compacted)))
        )
        claimed -= compacted
    stored = _stored_digests(session, vehicle_pk, [r for r in unique if (r.boot_id, r.seq) not in claimed and (r.boot_id, r.seq) not in compacted])
    reclaimed = _reclaim(session, vehicle_pk, [r for r in unique if stored.get((r.boot_id, r.seq)) == REJECTED_DIGEST
                                               and r.digest != REJECTED_DIGEST])
    outcomes = []
    for index, ref in enumerate(frames):
        key = (ref.boot_id, ref.seq)
        if first_index[key] == index and key in claimed:
            outcomes.append(Claim.ACCEPTED)
            continue
        if first_index[key] == index and key in reclaimed:
            outcomes.append(Claim.RECLAIMED)
            continue
        if key in reclaimed:
            outcomes.append(Claim.DUPLICATE if ref.digest == frames[first_index[key]].digest else Claim.CONFLICT)
            continue
        original = frames[first_index[key]].digest if key in claimed else stored.get(key)
        # Past the per-frame retention only the range is known: content cannot be compared.
        outcomes.append(Claim.DUPLICATE if original in (None, ref.digest) else Claim.CONFLICT)
    return outcomes


def _reclaim(session: Session, vehicle_pk: int, refs: Sequence[FrameRef]) -> set[tuple[str, int]]:
    """Valid copies of seqs whose first copy was rejected: each entry is taken over once (the
    ``WHERE`` on the mark decides between two workers, as the insert does for new frames)."""
    won = set()
    for ref in refs:
        result = session.execute(
            update(FrameLedgerEntry)
            .where(FrameLedgerEntry.vehicle_pk == vehicle_pk, FrameLedgerEntry.boot_id == ref.boot_id,
                   FrameLedgerEntry.seq == ref.seq, FrameLedgerEntry.digest == REJECTED_DIGEST)
            .values(digest=ref.digest, t0_ns=ref.t0_ns)
        )
        if result.rowcount:
            won.add((ref.boot_id, ref.seq))
    return won


def _stored_digests(session: Session, vehicle_pk: int, refs: Sequence[FrameRef]) -> dict[tuple[str, int], bytes]:
    if not refs:
        return {}
    keys = [(r.boot_id, r.seq) for r in refs]
    rows = session.execute(
        select(FrameLedgerEntry.boot_id, FrameLedgerEntry.seq, FrameLedgerEntry.digest).where(
            FrameLedgerEntry.vehicle_pk == vehicle_pk, tuple_(FrameLedgerEntry.boot_id, FrameLedgerEntry.seq).in_(keys)
        )
    )
    return {(row.boot_id, row.seq): row.digest for row in rows}


def _compacted(session: Session, vehicle_pk: int, refs: Sequence[FrameRef]) -> set[tuple[str, int]]:
    """Which of these frames fall in a compacted range (seen long ago)."""
    if not refs:
        return set()
    boots = sorted({r.boot_id for r in refs})
    ranges = session.execute(_RANGES_OF_BOOTS, {"vehicle_pk": vehicle_pk, "boots": boots}).all()
    if not ranges:
        return set()
    return {
        (r.boot_id, r.seq) for r in refs for g in ranges if g.boot_id == r.boot_id and g.seq_first <= r.seq <= g.seq_last
    }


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
