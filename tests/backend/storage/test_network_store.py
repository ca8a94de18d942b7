import datetime as dt

import pytest
from sqlalchemy import select

from backend.network.files import parse_network
from backend.storage import network_store
from backend.storage.db import transaction
from backend.storage.models import Segment

from ..network.geometry import ORIGIN, feature, straight

NOW = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)


def network(length_m: float = 3000.0):
    return parse_network(
        {"type": "FeatureCollection", "features": [feature("NAJ2", straight(ORIGIN, 0.0, length_m)), feature("OXD", straight(ORIGIN, 90.0, 1000.0))]}
    ).lines


def test_import_then_reimport_changes_nothing(factory) -> None:
    with transaction(factory) as session:
        first = network_store.import_lines(session, network(), 200.0, NOW)
    assert (first.lines_added, first.segments_added) == (2, 15 + 5)
    with transaction(factory) as session:
        ids_before = [s.segment_id for s in network_store.list_segments(session)]
    with transaction(factory) as session:
        again = network_store.import_lines(session, network(), 200.0, NOW + dt.timedelta(days=1))
    assert (again.lines_added, again.lines_updated, again.lines_unchanged, again.segments_added) == (0, 0, 2, 0)
    with transaction(factory) as session:
        assert [s.segment_id for s in network_store.list_segments(session)] == ids_before
        assert network_store.count_segments(session) == 20


def test_changed_line_keeps_old_segments_as_retired(factory) -> None:
    with transaction(factory) as session:
        network_store.import_lines(session, network(3000.0), 200.0, NOW)
    with transaction(factory) as session:
        report = network_store.import_lines(session, network(2000.0), 200.0, NOW)
    assert (report.lines_updated, report.segments_retired) == (1, 5)
    with transaction(factory) as session:
        active = network_store.list_segments(session, line_id="NAJ2")
        assert [s.to_m for s in active][-1] == pytest.approx(2000.0, abs=0.5)
        retired = session.scalars(select(Segment).where(Segment.retired.is_(True))).all()
        assert len(retired) == 5
    # Extending it again brings the same ids back into use.
    with transaction(factory) as session:
        back = network_store.import_lines(session, network(3000.0), 200.0, NOW)
    assert back.segments_added == 0 and back.segments_total == 20


def test_stored_lines_load_back_for_map_matching(factory) -> None:
    with transaction(factory) as session:
        network_store.import_lines(session, network(), 200.0, NOW)
    with factory() as session:
        lines = network_store.load_lines(session)
    assert [l.line_id for l in lines] == ["NAJ2", "OXD"]
    assert lines[0].to_m == pytest.approx(3000.0, abs=0.01)


def test_list_segments_pages(factory) -> None:
    with transaction(factory) as session:
        network_store.import_lines(session, network(), 200.0, NOW)
    with factory() as session:
        page = network_store.list_segments(session, limit=7, offset=14)
        assert len(page) == 6 and page[0].line_id == "NAJ2" and page[-1].line_id == "OXD"
