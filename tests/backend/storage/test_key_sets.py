"""Keys bound as one value (backend/storage/key_sets.py) find what an IN list finds; the batched
arithmetic of the write path gives the floats of the per-row code it replaced."""

import datetime as dt

import numpy as np
from sqlalchemy import select, tuple_

from backend.storage import histogram, rollup_cumulative
from backend.storage.db import transaction
from backend.storage.key_sets import key_join, key_params
from backend.storage.models import FrameLedgerEntry, Line, Pass, Segment, SegmentDayRollup
from backend.storage.vehicles_store import vehicle_pk

T0 = dt.datetime(2026, 11, 2, 6, 0, tzinfo=dt.UTC)


def test_keys_find_the_rows_an_in_list_finds(factory) -> None:
    E = FrameLedgerEntry.__table__
    boots = ["b-1", "12", 'quo"te\\é']  # text that looks like a number, JSON escapes, non-ASCII
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168001", "mbv1", T0)
        rows = [{"vehicle_pk": pk, "boot_id": boot, "seq": seq, "t0_ns": seq, "digest": bytes(16), "received_at": T0}
                for boot in boots for seq in (0, 1, 7, 2**63 - 1)]
        session.execute(E.insert(), rows)
    dialect = factory.kw["bind"].dialect.name
    wanted = [(pk, boot, seq) for boot in boots for seq in (1, 2**63 - 1, 3)] + [(pk + 1, "b-1", 0), (pk, "b-1", 1)]  # absent, repeated
    columns = (E.c.vehicle_pk, E.c.boot_id, E.c.seq)
    with transaction(factory) as session:
        joined = session.execute(select(*columns).select_from(key_join(dialect, E, columns, ("int", "str", "int"))),
                                 key_params(dialect, wanted, ("int", "str", "int"))).all()
        listed = session.execute(select(*columns).where(tuple_(*columns).in_(wanted))).all()
    assert sorted(map(tuple, joined)) == sorted(map(tuple, listed)) == sorted({(pk, b, s) for b in boots for s in (1, 2**63 - 1)})


def test_dates_and_time_bounds_match_as_stored(factory) -> None:
    with transaction(factory) as session:
        session.add(Line(line_id="L1", name="L1", from_m=0.0, to_m=200.0, length_m=200.0, geometry={}, vertex_chainage_m=[],
                         content_hash="x", imported_at=T0))
        session.flush()
        session.add(Segment(segment_id="S1", line_id="L1", from_m=0.0, to_m=200.0, geometry={}, retired=False))
        session.flush()
        pk = vehicle_pk(session, "chiltern", "168001", "mbv1", T0)
        for hours in (-30, 0, 20):
            entered = T0 + dt.timedelta(hours=hours)
            session.add(Pass(vehicle_pk=pk, segment_id="S1", direction="increasing", entered_at=entered, left_at=entered,
                             local_day=entered.date(), n_obs=1, mu_median=0.1, mu_min=0.1, confidence=1.0, speed_mps=10.0,
                             calibration_id="c"))
        session.add(SegmentDayRollup(segment_id="S1", local_day=T0.date(), direction="both", n_obs=0, n_passes=0, n_vehicles=0,
                                     mu_min=1.0, mu_p10=0.0, mu_median=0.0, low_hours=0, mu_hist=b"", updated_at=T0,
                                     observed_hours=0, hour_stats=b""))
    dialect = factory.kw["bind"].dialect.name
    P, D = Pass.__table__, SegmentDayRollup.__table__
    kinds = ("str", "date", "datetime", "datetime")
    query = select(P.c.entered_at).select_from(key_join(dialect, P, (P.c.segment_id, P.c.local_day), kinds, within=P.c.entered_at))
    day = T0.date()
    with transaction(factory) as session:
        found = session.execute(query, key_params(dialect, [("S1", day, T0 - dt.timedelta(hours=1), T0 + dt.timedelta(hours=1))],
                                                  kinds)).scalars().all()
        day_rows = session.execute(select(D.c.segment_id).select_from(key_join(dialect, D, (D.c.segment_id, D.c.local_day, D.c.direction),
                                                                               ("str", "date", "str"))),
                                   key_params(dialect, [("S1", day, "both"), ("S1", day, "up")], ("str", "date", "str"))).all()
    assert [t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t for t in found] == [T0]
    assert [tuple(r) for r in day_rows] == [("S1",)]


def test_batched_quantiles_are_histogram_quantile() -> None:
    rng = np.random.default_rng(3)
    counts = np.zeros((200, histogram.N_BINS), dtype=np.int64)
    for row in counts[1:]:  # row 0 empty: NaN
        row += histogram.counts_of(rng.lognormal(-2.5, 0.8, int(rng.integers(1, 400))))
    counts[-1] *= 100_003
    for q in (0.1, 0.5):
        expected = [histogram.quantile(row, q) for row in counts]
        got = rollup_cumulative.quantile_rows(counts, q).tolist()
        assert np.isnan(got[0]) and np.isnan(expected[0])
        assert got[1:] == expected[1:]
