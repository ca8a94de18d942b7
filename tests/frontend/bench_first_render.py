"""Benchmark: first render of the daily map for the whole demo network in headless Chromium.

Run: ``.venv/bin/python -m tests.frontend.bench_first_render [--runs 5]``

Times, with Python's clock, navigation → ``<html data-first-paint="true">`` (every segment drawn
in its band's colour on the preview canvas, frontend/preview.js) and → ``<html
data-rendered="true">`` (the interactive Plotly figure has replaced it: hover, zoom, click), in a
fresh browser context each run (no HTTP cache: cold), then once more in the same context (warm:
cached plotly.js, the network layer revalidated by ETag). Prints each figure against the issue's
target of 2 s for the first render, and the machine's load average, since the machine is shared.

The first paint's figure of record is the in-page clock (``window.adhesionMap.firstPaintMs``:
navigation start → the frame after the one that showed the canvas has begun). Python's clock
sees the attribute late: Playwright's check runs on the page's main thread, which plotly.js takes
over right after the paint, so that figure includes most of plotly.js's evaluation.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

from tests.frontend import map_data
from tests.frontend.conftest import CHROMIUM, CHROMIUM_ARGS, VIEWPORT
from tests.frontend.server import running_server

TARGET_S = 2.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args(argv)
    if not CHROMIUM.exists():
        print(f"bench: {CHROMIUM} is missing (bash .ci/ensure-chromium.sh)", file=sys.stderr)
        return 1
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{folder}/adhesion.db"
        data = map_data.build(url, hours=(5, 6, 7, 8, 9, 12, 16, 19), history_days=(7,), last_year_hours=(6,))
        with running_server(url) as (base, _server), sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            cold, warm, in_page, plotly_ready, paint, paint_warm, paint_in_page = [], [], [], [], [], [], []
            for _ in range(args.runs):
                context = browser.new_context(viewport=VIEWPORT)
                page = context.new_page()
                for figures, painted in ((cold, paint), (warm, paint_warm)):
                    started = time.perf_counter()
                    page.goto(f"{base}/?view=daily&date={data.day}")
                    page.wait_for_selector("html[data-first-paint='true']", state="attached", timeout=60_000)
                    painted.append(time.perf_counter() - started)
                    page.wait_for_selector("html[data-rendered='true']", state="attached", timeout=60_000)
                    figures.append(time.perf_counter() - started)
                    if figures is cold:
                        in_page.append(page.evaluate("window.adhesionMap.firstRenderMs") / 1000)
                        paint_in_page.append(page.evaluate("window.adhesionMap.firstPaintMs") / 1000)
                        plotly_ready.append(page.evaluate("window.adhesionMap.startedMs") / 1000)
                context.close()
            browser.close()
    load = os.getloadavg()
    print(f"daily map, {data.segments_total} segments, 1366x768, headless Chromium ({args.runs} runs; "
          f"load average {load[0]:.1f} on {os.cpu_count()} cores)")
    print(f"{'  module started':20s} median {statistics.median(plotly_ready):.2f} s after navigation (cold)")
    for name, figures in (("first paint, cold", paint), ("  in-page clock", paint_in_page), ("first paint, warm", paint_warm), ("interactive, cold", cold),
                          ("  in-page clock", in_page), ("interactive, warm", warm)):
        print(f"{name:20s} median {statistics.median(figures):.2f} s  min {min(figures):.2f} s  max {max(figures):.2f} s"
              f"  (target {TARGET_S:.1f} s: {'met' if statistics.median(figures) <= TARGET_S else 'NOT met'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
