"""Structured logs: JSON records with the fields passed as ``extra=``, and text lines with them appended."""

from __future__ import annotations

import json
import logging
import sys

import pytest

from backend.core.logging import JsonFormatter, TextFormatter, configure_logging


def _record(**extra: object) -> logging.LogRecord:
    logger = logging.getLogger("backend.ingest.service")
    return logger.makeRecord(logger.name, logging.WARNING, __file__, 1, "frame rejected: %s", ("bad_id",), None, extra=extra)


def test_json_record_has_the_message_and_the_vehicle_and_frame_ids() -> None:
    entry = json.loads(JsonFormatter().format(_record(fleet="chiltern", vehicle_id="168001", boot_id="b1", seq=42, reason="bad_id")))
    assert entry["message"] == "frame rejected: bad_id" and entry["level"] == "WARNING"
    assert entry["logger"] == "backend.ingest.service" and entry["time"].endswith("Z")
    assert (entry["fleet"], entry["vehicle_id"], entry["boot_id"], entry["seq"], entry["reason"]) == ("chiltern", "168001", "b1", 42, "bad_id")


def test_json_record_keeps_a_traceback_in_one_field() -> None:
    try:
        raise ValueError("boom")
    except ValueError:
        record = logging.getLogger("x").makeRecord("x", logging.ERROR, __file__, 1, "failed", (), sys.exc_info())
    line = JsonFormatter().format(record)
    assert "\n" not in line and "ValueError: boom" in json.loads(line)["exception"]


def test_text_line_appends_the_fields() -> None:
    line = TextFormatter().format(_record(fleet="chiltern", seq=7))
    assert line.endswith("frame rejected: bad_id [fleet=chiltern seq=7]")


@pytest.mark.parametrize(("log_format", "formatter"), [("json", JsonFormatter), ("text", TextFormatter)])
def test_configure_installs_one_handler(log_format: str, formatter: type, monkeypatch: pytest.MonkeyPatch) -> None:
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", list(root.handlers))  # restored after the test
    level = root.level
    try:
        configure_logging("INFO", log_format)
        configure_logging("INFO", log_format)
        mine = [h for h in root.handlers if isinstance(h.formatter, (JsonFormatter, TextFormatter))]
        assert len(mine) == 1 and isinstance(mine[0].formatter, formatter) and root.level == logging.INFO
    finally:
        root.setLevel(level)
