"""The map on a deployment that requires tokens: it asks once, keeps the token in localStorage,
sends it with every API call (and on the live stream's URL) and draws the map."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Iterator
from typing import Any

import pytest

from backend.storage import tokens_store
from backend.storage.db import make_engine, session_factory, transaction
from tests.frontend import map_data
from tests.frontend.conftest import VIEWPORT
from tests.frontend.server import running_server


@pytest.fixture(scope="module")
def closed_server(map_db: map_data.MapData) -> Iterator[tuple[str, str]]:
    engine = make_engine(map_db.database_url)
    try:
        with transaction(session_factory(engine)) as session:
            _info, secret = tokens_store.create(session, f"map-{dt.datetime.now(dt.UTC).timestamp()}",
                                                tokens_store.Scope.READ, dt.datetime.now(dt.UTC))
    finally:
        engine.dispose()
    with running_server(map_db.database_url, api_auth="required") as (base, _server):
        yield base, secret


def _page(browser: Any) -> tuple[Any, Any, list[tuple[str, str | None]]]:
    context = browser.new_context(viewport=VIEWPORT, timezone_id="Europe/London")
    page = context.new_page()
    page.set_default_timeout(30_000)
    seen: list[tuple[str, str | None]] = []
    page.on("request", lambda r: seen.append((r.url, r.headers.get("authorization"))) if "/api/" in r.url else None)
    return context, page, seen


def test_the_map_asks_for_a_token_once_then_sends_it(browser: Any, closed_server: tuple[str, str], map_db: map_data.MapData) -> None:
    base, secret = closed_server
    context, page, seen = _page(browser)
    prompts: list[str] = []

    def answer(dialog: Any) -> None:
        prompts.append(dialog.message)
        dialog.accept(secret)

    page.on("dialog", answer)
    try:
        page.goto(f"{base}/?view=daily&date={map_db.day}")
        page.wait_for_selector("html[data-rendered='true']")
        assert len(prompts) == 1 and "API token" in prompts[0]
        assert page.evaluate("localStorage.getItem('adhesion.apiToken')") == secret
        assert page.evaluate("document.getElementById('map').data.length") > 0
        authorised = [url for url, header in seen if header == f"Bearer {secret}"]
        assert any("/api/v1/map/daily" in url for url in authorised)
    finally:
        context.close()


def test_a_stored_token_is_used_without_asking(browser: Any, closed_server: tuple[str, str], map_db: map_data.MapData) -> None:
    base, secret = closed_server
    context, page, seen = _page(browser)
    context.add_init_script(f"localStorage.setItem('adhesion.apiToken', {secret!r});")
    prompts: list[str] = []
    page.on("dialog", lambda dialog: (prompts.append(dialog.message), dialog.dismiss()))
    try:
        page.goto(f"{base}/?view=live&date={map_db.day}")
        page.wait_for_selector("html[data-rendered='true']")
        deadline = time.monotonic() + 30
        while not any("/api/v1/live" in url for url, _ in seen) and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert prompts == []
        assert all(header == f"Bearer {secret}" for url, header in seen if "/api/v1/live" not in url)
        live = [url for url, _ in seen if "/api/v1/live" in url]
        assert live and all(f"access_token={secret}" in url for url in live)
    finally:
        context.close()
