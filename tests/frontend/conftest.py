"""Fixtures of the web map's tests: a database with known data, a real server, Debian's Chromium.

The browser is /usr/bin/chromium from Debian (``.ci/ensure-chromium.sh`` installs it when it is
missing), driven by Playwright for Python; no browser is ever downloaded. Without it the browser
tests skip with the reason, and fail under CI=true.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.frontend import map_data
from tests.frontend.server import running_server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu"]
VIEWPORT = {"width": 1366, "height": 768}
# The hours the fixture fills: dawn, the morning, midday (enough for the slider and the drill-down).
TEST_HOURS = (6, 7, 9, 12)


def _browser_unavailable(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"the web map's browser tests need Debian's Chromium under CI=true: {reason}")
    pytest.skip(f"no browser for the web map's tests: {reason}")


@pytest.fixture(scope="session")
def map_db(tmp_path_factory: pytest.TempPathFactory) -> map_data.MapData:
    """The demo network with ``KNOWN`` passes today, bulk rollups for ``TEST_HOURS`` today and for
    the same day last week (no bulk baseline: the known segments carry their own)."""
    url = f"sqlite:///{tmp_path_factory.mktemp('map') / 'adhesion.db'}"
    return map_data.build(url, hours=TEST_HOURS, history_days=(7,), last_year=False)


@pytest.fixture(scope="module")
def server(map_db: map_data.MapData) -> Iterator[str]:
    with running_server(map_db.database_url) as (base, _server):
        yield base


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        _browser_unavailable(f"{CHROMIUM} is missing (bash .ci/ensure-chromium.sh installs it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        _browser_unavailable(f"the playwright package is not installed ({exc})")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()
