"""A day row's vehicles: kept in the row and added to per batch, they count what a recount from the passes counts."""

from __future__ import annotations

import datetime as dt
import math
import random
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.network.files import parse_network
from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import migrate, network_store, rollup_writes
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.estimates_store import store_passes
from backend.storage.models import SegmentDayRollup
from backend.storage.vehicles_store import vehicle_pk

from ..network.geometry import ORIGIN, feature, straight

LONDON = ZoneInfo("Europe/London")
THRESHOLD = 0.09
SEGMENTS = ("BAT1:0000000-0000200", "BAT1:0000200-0000400", "BAT1:0000400-0000600")
DAY = dt.date(2026, 11, 2)

Batch = list[tuple[str, Pass]]


def _pass(vehicle: str, segment: int, start_local: dt.datetime, mus: Sequence[float], direction: str = "increasing") -> tuple[str, Pass]:
    start = start_local.replace(tzinfo=LONDON).astimezone(dt.UTC)
    records = [EstimateRecord(
        time_ns=int((start + dt.timedelta(seconds=i)).timestamp() * 1e9), fleet="bat", vehicle_id=vehicle, line_id="BAT1",
        chainage_m=segment * 200.0 + 5 + i, direction=direction, speed_mps=30.0, mu=mu, confidence=0.7, band=None,
        per_estimator={"model": mu, "direct": math.nan, "mm": mu}, calibration_id="test",
    ) for i, mu in enumerate(mus)]
    return vehicle, Pass(SEGMENTS[segment], direction, records)


def _random_batches(seed: int) -> list[Batch]:
    """Passes of six vehicles over three segments and three local days, in batches of 1 to 8. Many
    cross midnight, some with no valid estimate after it (on that day without adding to its row)."""
    rng = random.Random(seed)
    passes = []
    for _ in range(90):
        day = DAY + dt.timedelta(days=rng.randint(0, 2))
        hour, minute = rng.choice([(6, 10), (12, 0), (23, 59), (23, 59), (0, 0)])
        start = dt.datetime.combine(day, dt.time(hour, minute, rng.choice([10, 40, 50])))
        n = rng.randint(5, 40)
        valid_until = rng.choice([n, n, rng.randint(1, n)])  # the rest invalid: the pass may leave on a day it has no μ on
        mus = [0.25 * rng.uniform(0.8, 1.2) if i < valid_until else math.nan for i in range(n)]
        passes.append(_pass(f"V{rng.randint(1, 6)}", rng.randrange(3), start, mus, rng.choice(["increasing", "decreasing"])))
    passes.sort(key=lambda vp: vp[1].left_ns)  # a pass is stored when it ends
    batches, i = [], 0
    while i < len(passes):
        size = rng.randint(1, 8)
        batches.append(passes[i:i + size])
        i += size
    return batches


@contextmanager
def _database(url: str) -> Iterator[tuple[sessionmaker[Session], dict[str, int]]]:
    migrate.upgrade(url)
    engine = make_engine(url)
    factory = session_factory(engine)
    lines = parse_network({"type": "FeatureCollection", "features": [feature("BAT1", straight(ORIGIN, 0.0, 600.0))]}).lines
    try:
        with transaction(factory) as session:
            network_store.import_lines(session, lines, 200.0, dt.datetime(2026, 9, 1, tzinfo=dt.UTC))
            pks = {f"V{k}": vehicle_pk(session, "bat", f"V{k}", "mbv1", dt.datetime(2026, 11, 1, tzinfo=dt.UTC)) for k in range(1, 7)}
        yield factory, pks
    finally:
        engine.dispose()


def _store(factory: sessionmaker[Session], pks: dict[str, int], batches: list[Batch]) -> None:
    for batch in batches:
        with transaction(factory) as session:
            store_passes(session, [(pks[v], p) for v, p in batch], LONDON, THRESHOLD)


def _day_rows(factory: sessionmaker[Session]) -> dict[tuple, tuple[int, bytes | None]]:
    d = SegmentDayRollup
    with factory() as session:
        return {(s, day, r): (n, blob) for s, day, r, n, blob in session.execute(
            select(d.segment_id, d.local_day, d.direction, d.n_vehicles, d.vehicle_pks))}


def _always_recount(session: Session, rows, added, zone):  # type: ignore[no-untyped-def]
    """What every batch did before the rows kept their vehicles: recount each row from the passes."""
    return rollup_writes._vehicles_of_days(session, [(r.segment_id, r.local_day, r.direction) for r in rows], zone)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kept_vehicle_sets_count_what_recounting_every_batch_counted(database_url: str, seed: int, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    batches = _random_batches(seed)
    with _database(database_url) as (factory, pks):
        _store(factory, pks, batches)
        kept = _day_rows(factory)
        with factory() as session:  # every set still kept is what the passes hold now
            recount = rollup_writes._vehicles_of_days(session, list(kept), LONDON)
    with _database(f"sqlite:///{tmp_path / 'recounted.db'}") as (factory, pks):  # the same batches, every row recounted each time
        monkeypatch.setattr(rollup_writes, "_vehicles_after", _always_recount)
        _store(factory, pks, batches)
        recounted = _day_rows(factory)
    assert {k: n for k, (n, _) in kept.items()} == {k: n for k, (n, _) in recounted.items()}
    known = {k: set(rollup_writes.decode_vehicles(blob).tolist()) for k, (_, blob) in kept.items() if blob is not None}
    assert len(known) > len(kept) // 2  # most rows keep their set
    assert known == {k: recount[k] for k in known}
    assert all(kept[k][0] == len(v) for k, v in known.items())


def test_a_pass_across_midnight_without_an_estimate_after_it_is_counted_at_the_next_update(database_url: str) -> None:
    """The day row after midnight exists with its set; the pass that is on that day only by its
    exit cannot add to it in its batch, so the row recounts when it is next written."""
    day2 = DAY + dt.timedelta(days=1)
    batches = [
        [_pass("V1", 0, dt.datetime.combine(day2, dt.time(6, 0)), [0.3] * 10)],
        [_pass("V2", 0, dt.datetime.combine(DAY, dt.time(23, 59, 50)), [0.3] * 9 + [math.nan] * 12)],  # leaves at 00:00:10
        [_pass("V3", 0, dt.datetime.combine(day2, dt.time(7, 0)), [0.3] * 10)],
    ]
    with _database(database_url) as (factory, pks):
        _store(factory, pks, batches[:2])
        n, blob = _day_rows(factory)[(SEGMENTS[0], day2, "increasing")]
        assert (n, blob) == (1, None)  # V2 is not added yet: the set is forgotten
        _store(factory, pks, batches[2:])
        rows = _day_rows(factory)
    for direction in ("increasing", "both"):
        n, blob = rows[(SEGMENTS[0], day2, direction)]
        assert blob is not None
        assert n == 3 and rollup_writes.decode_vehicles(blob).tolist() == sorted([pks["V1"], pks["V2"], pks["V3"]])
    assert rows[(SEGMENTS[0], DAY, "increasing")][0] == 1


def test_a_batch_on_rows_that_know_their_vehicles_does_not_read_the_passes(sqlite_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    recounted: list[list] = []
    original = rollup_writes._vehicles_of_days

    def recording(session, keys, zone):  # type: ignore[no-untyped-def]
        recounted.append(sorted(keys))
        return original(session, keys, zone)

    monkeypatch.setattr(rollup_writes, "_vehicles_of_days", recording)
    with _database(sqlite_url) as (factory, pks):
        _store(factory, pks, [[_pass("V1", 1, dt.datetime.combine(DAY, dt.time(8, 0)), [0.3] * 10)]])
        assert recounted == [[(SEGMENTS[1], DAY, "both"), (SEGMENTS[1], DAY, "increasing")]]  # new rows: counted once
        recounted.clear()
        _store(factory, pks, [[_pass(v, 1, dt.datetime.combine(DAY, dt.time(9, k)), [0.3] * 10)] for k, v in enumerate(["V2", "V1", "V3"])])
        rows = _day_rows(factory)
    assert recounted == []
    assert rows[(SEGMENTS[1], DAY, "both")][0] == 3


def test_vehicle_sets_encode_and_decode() -> None:
    pks = [7, 1, 2**32 - 1, 300, 7]
    blob = rollup_writes.encode_vehicles(pks)
    assert len(blob) == 4 * 4
    assert rollup_writes.decode_vehicles(blob).tolist() == [1, 7, 300, 2**32 - 1]
    assert rollup_writes.decode_vehicles(rollup_writes.encode_vehicles(set())).tolist() == []
    for bad in ([2**32], [-1]):
        with pytest.raises(ValueError, match="do not fit in 32 bits"):
            rollup_writes.encode_vehicles(bad)
