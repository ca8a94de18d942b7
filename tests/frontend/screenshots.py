"""Screenshots of each view of the web map for the README: ``docs/img/map-*.png``.

Run: ``.venv/bin/python -m tests.frontend.screenshots [--out docs/img]``

Builds a database with representative data (tests/frontend/map_data.py: the demo network, every
service hour of today, two weeks and the autumn behind it, last year's baseline; lows at the
traction-gel sites at dawn), adds two weeks of real passes over one segment at a gel site for the
drill-down, starts a server on a free loopback port and photographs the page at 1366×768 in
Debian's headless Chromium.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import select

from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Segment
from tests.frontend import map_data
from tests.frontend.conftest import CHROMIUM, CHROMIUM_ARGS, VIEWPORT
from tests.frontend.server import running_server

DRILL_SEGMENT = "NAJ2:0012000-0012200"  # beside the Gerrards Cross gel site (PR-9, Up line)


def add_history(database_url: str, segment_id: str, day: dt.date, days: int = 14) -> None:
    """Passes over one segment: five a day for ``days`` days, low at dawn, better by noon."""
    rng = np.random.default_rng(3)
    engine = make_engine(database_url)
    with transaction(session_factory(engine)) as session:
        segment = session.scalar(select(Segment).where(Segment.segment_id == segment_id))
        for back in range(days):
            when = day - dt.timedelta(days=back)
            leaf = 0.3 + 0.7 * rng.random()
            for k, hour in enumerate((6, 7, 8, 12, 17)):
                dawn = hour <= 8
                mu = (0.035 if dawn else 0.11) * (1.6 - leaf) * float(np.exp(0.15 * rng.standard_normal()))
                mus = tuple(float(np.clip(mu * np.exp(0.1 * rng.standard_normal()), 0.012, 0.6)) for _ in range(6))
                start = map_data.local(when, hour, int(rng.integers(0, 50)))
                vehicle = f"V{201 + (back + k) % 6}"
                map_data._known_pass(session, segment, vehicle, start, mus, "decreasing" if k % 2 else "increasing")
    engine.dispose()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img"))
    args = parser.parse_args(argv)
    if not CHROMIUM.exists():
        print(f"screenshots: {CHROMIUM} is missing (bash .ci/ensure-chromium.sh)", file=sys.stderr)
        return 1
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{folder}/adhesion.db"
        started = time.perf_counter()
        today = dt.datetime.now(dt.UTC).astimezone(map_data.LONDON).date()
        autumn = tuple(sorted({b for b in range(1, 14)} | {(today - d).days for d in _autumn_days(today)}))
        data = map_data.build(url, day=today, history_days=autumn)
        add_history(url, DRILL_SEGMENT, today)
        print(f"database built in {time.perf_counter() - started:.1f} s: {data.segments_total} segments, "
              f"{len(autumn)} earlier days", flush=True)
        map_data.refresh_activity(url, week_ago=True)
        with running_server(url) as (base, _server), sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT, timezone_id="Europe/London")
            shots = [
                ("map-daily.png", f"view=daily&date={today}", None),
                ("map-daily-dawn.png", f"view=daily&date={today}&hour=7", None),
                ("map-seasonal.png", "view=seasonal", None),
                ("map-worse.png", f"view=worse&date={today}&hour=7", None),
                ("map-live.png", f"view=live&date={today}", "live"),
                ("map-drilldown.png", f"view=daily&date={today}&line=NAJ2", DRILL_SEGMENT),
            ]
            for name, query, extra in shots:
                page.goto(f"{base}/?{query}")
                page.wait_for_selector("html[data-rendered='true']", timeout=60_000)
                if extra == "live":
                    page.wait_for_function("() => document.getElementById('live-state').textContent.includes('updated')", timeout=30_000)
                elif extra is not None:
                    page.evaluate("(text) => window.adhesionMap.search(text)", "NAJ2 7.40")  # 7m 40ch: in DRILL_SEGMENT
                    page.wait_for_selector(f"html[data-drill='{extra}']", timeout=30_000)
                page.wait_for_timeout(600)
                page.screenshot(path=str(args.out / name))
                print(f"wrote {args.out / name}", flush=True)
            browser.close()
    return 0


def _autumn_days(today: dt.date) -> list[dt.date]:
    """Every fourth day of the latest autumn (1 September – 30 November) before ``today``."""
    year = today.year if today >= dt.date(today.year, 9, 1) else today.year - 1
    first, last = dt.date(year, 9, 1), min(dt.date(year, 11, 30), today - dt.timedelta(days=1))
    return [first + dt.timedelta(days=d) for d in range(0, (last - first).days + 1, 4)]


if __name__ == "__main__":
    raise SystemExit(main())
