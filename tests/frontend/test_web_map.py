"""The web map in a real browser (Debian's Chromium via Playwright) against a real server.

Checks that known segments are drawn in their band's colour and unobserved ones as "no data",
that the views switch, that a click on a segment opens its drill-down with data, and that no
request leaves localhost. The first render of the whole demo network is timed and printed.
"""

from __future__ import annotations

import json
import time
import urllib.request
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import pytest

from tests.frontend import map_data
from tests.frontend.conftest import VIEWPORT

pytestmark = pytest.mark.slow

FIRST_RENDER_TARGET_S = 2.0  # the figure, printed (not asserted: a shared machine is noisy)
FIRST_RENDER_BOUND_S = 15.0  # a generous bound that only a broken page exceeds
#: palette.js, repeated here so that a wrong colour in the page is caught.
BAND_COLOURS = {"excellent": "#364B9A", "good": "#6EA6CD", "moderate": "#FDB366", "poor": "#F67E4B",
                "very_poor": "#DD3D2D", "extreme": "#A50026"}
STATUS_COLOURS = {"good": "#4A7BB7", "expected": "#FDB366", "reportable": "#A50026"}
NO_DATA_COLOUR = "#8C8C8C"
PLOT_BACKGROUND = "#F4F5F2"
LOCAL_HOSTS = {"127.0.0.1", "localhost", "[::1]", "::1"}

DRAWN_SEGMENTS_JS = """() => {
  const out = {};
  for (const t of document.getElementById('map').data) {
    if (!t.meta || t.meta.kind !== 'segments') continue;
    for (const id of t.customdata) if (id) out[id] = {category: t.meta.category, color: t.line.color, dash: t.line.dash};
  }
  return out;
}"""


PREVIEW_COLOURS_JS = """() => {
  const canvas = document.querySelector('canvas.map-preview');
  if (!canvas) return null;
  const data = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
  const seen = {};
  for (let k = 0; k < data.length; k += 4) {
    if (data[k + 3] !== 255) continue;  // fully covered pixels only: no anti-aliased blends
    const hex = '#' + [data[k], data[k + 1], data[k + 2]].map((v) => v.toString(16).padStart(2, '0')).join('').toUpperCase();
    seen[hex] = (seen[hex] || 0) + 1;
  }
  return seen;
}"""


@pytest.fixture
def page(browser: Any, server: str) -> Iterator[Any]:
    """A 1366×768 page whose every request is recorded; any request off this machine is aborted."""
    context = browser.new_context(viewport=VIEWPORT, timezone_id="Europe/London")
    requested: list[str] = []
    errors: list[str] = []

    def guard(route: Any) -> None:
        url = route.request.url
        requested.append(url)
        if urlsplit(url).hostname in LOCAL_HOSTS or url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            route.abort()

    context.route("**/*", guard)
    page = context.new_page()
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.set_default_timeout(20_000)
    yield page
    context.close()
    outside = [u for u in requested if not u.startswith(("data:", "blob:")) and urlsplit(u).hostname not in LOCAL_HOSTS]
    assert requested, "the page made no request at all"
    assert outside == [], f"requests left localhost: {outside}"
    assert errors == [], f"errors in the page: {errors}"


def open_map(page: Any, server: str, query: str) -> float:
    started = time.perf_counter()
    page.goto(f"{server}/?{query}")
    page.wait_for_selector("html[data-rendered='true']")
    return time.perf_counter() - started


def wait_for_view(page: Any, view: str, renders_before: int) -> None:
    page.wait_for_function(
        "([view, n]) => document.documentElement.dataset.renderedView === view && Number(document.documentElement.dataset.renders) > n",
        arg=[view, renders_before],
    )


def renders(page: Any) -> int:
    return int(page.evaluate("Number(document.documentElement.dataset.renders || 0)"))


def test_first_paint_shows_the_bands_before_plotly_js_is_ready(page: Any, server: str, map_db: map_data.MapData) -> None:
    """With plotly.js held back, the canvas preview alone shows the day's bands; then the figure replaces it."""
    held: list[Any] = []
    page.route("**/static/plotly.min.js", lambda route: held.append(route))  # not answered yet: no plotly.js
    page.goto(f"{server}/?view=daily&date={map_db.day}")
    page.wait_for_selector("html[data-first-paint='true']", state="attached")
    colours = page.evaluate(PREVIEW_COLOURS_JS)
    assert colours is not None, "no preview canvas"
    for band in {known.band for known in map_db.known}:
        assert colours.get(BAND_COLOURS[band], 0) > 0, f"{band} ({BAND_COLOURS[band]}) not on the preview"
    colours.pop(PLOT_BACKGROUND, None)
    palette = set(BAND_COLOURS.values()) | {NO_DATA_COLOUR}
    commonest = sorted(colours, key=colours.get, reverse=True)[:3]  # the rest: blends at edges and crossings
    assert set(commonest) <= palette, f"the preview's commonest colours {commonest} are not the palette's"
    assert page.evaluate("document.documentElement.dataset.rendered") is None  # Plotly has not drawn
    for route in held:
        route.continue_()
    page.wait_for_selector("html[data-rendered='true']", state="attached")
    assert page.evaluate("document.querySelector('canvas.map-preview')") is None
    assert page.evaluate("window.adhesionMap.firstPaintMs < window.adhesionMap.firstRenderMs")


def test_first_render_draws_known_bands_and_no_data(page: Any, server: str, map_db: map_data.MapData) -> None:
    elapsed = open_map(page, server, f"view=daily&date={map_db.day}")
    in_page_ms = page.evaluate("window.adhesionMap.firstRenderMs")
    print(f"\nfirst render of the daily map, {map_db.segments_total} segments: {elapsed:.2f} s from navigation "
          f"({in_page_ms / 1000:.2f} s in the page; target {FIRST_RENDER_TARGET_S} s)")
    assert elapsed < FIRST_RENDER_BOUND_S
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    assert len(drawn) == map_db.segments_total  # every segment drawn, each exactly once
    for known in map_db.known:
        assert drawn[known.segment_id]["category"] == known.band, known.segment_id
        assert drawn[known.segment_id]["color"] == BAND_COLOURS[known.band]
    unobserved = drawn[map_data.UNOBSERVED]
    assert unobserved == {"category": "nodata", "color": NO_DATA_COLOUR, "dash": "dot"}
    assert set(BAND_COLOURS.values()).isdisjoint({NO_DATA_COLOUR})
    legend = page.inner_text("#legend")
    for label in ("Excellent", "Very poor", "Extreme", "No data", "μ < 0.03", "0.10–0.15"):
        assert label in legend
    hover = page.evaluate("(id) => { const t = document.getElementById('map').data.find(t => t.meta && t.meta.category === 'extreme');"
                          " return t.text[t.customdata.indexOf(id)]; }", map_db.known[0].segment_id)
    assert "NAJ2" in hover and "6m 17ch" in hover and "2 vehicles" in hover and "2 passes" in hover


def test_hour_slider_shows_one_hour(page: Any, server: str, map_db: map_data.MapData) -> None:
    extreme, poor, _excellent = map_db.known
    open_map(page, server, f"view=daily&date={map_db.day}&hour=6")
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    assert drawn[extreme.segment_id]["category"] == "extreme" and drawn[poor.segment_id]["category"] == "poor"
    before = renders(page)
    page.fill("#hour", "12")  # a range input: fill sets the value and fires input
    page.wait_for_function("(n) => Number(document.documentElement.dataset.renders) > n && window.adhesionMap.state.hour === 12", arg=before)
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    assert drawn[extreme.segment_id]["category"] == "nodata"  # its passes were at 06 and 07 h
    assert drawn[poor.segment_id]["category"] == "poor"  # V103 at 12:40, μ 0.065
    assert "12:00–12:59" in page.inner_text("#status")


def test_views_seasonal_worse_and_live(page: Any, server: str, map_db: map_data.MapData) -> None:
    extreme, poor, excellent = map_db.known
    map_data.refresh_activity(map_db.database_url)  # the vehicles that report keep reporting
    open_map(page, server, f"view=daily&date={map_db.day}")
    before = renders(page)
    page.check("input[name='view'][value='seasonal']")
    wait_for_view(page, "seasonal", before)
    before = renders(page)
    page.select_option("#preset", "last-7")
    page.wait_for_function("(n) => Number(document.documentElement.dataset.renders) > n", arg=before)
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    # By default the seasonal map says how often a segment was low: the known low ones every day.
    assert drawn[extreme.segment_id]["category"] == drawn[poor.segment_id]["category"] == "usually"
    assert drawn[excellent.segment_id]["category"] == "never" and drawn[map_data.UNOBSERVED]["category"] == "nodata"
    before = renders(page)
    page.select_option("#by", "band")
    page.wait_for_function("(n) => Number(document.documentElement.dataset.renders) > n", arg=before)
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    assert drawn[extreme.segment_id]["category"] == "extreme" and drawn[map_data.UNOBSERVED]["category"] == "nodata"
    assert "low on 1 of 1 days" in page.evaluate(
        "(id) => { const t = document.getElementById('map').data.find(t => t.meta && t.meta.category === 'extreme');"
        " return t.text[t.customdata.indexOf(id)]; }", extreme.segment_id)

    before = renders(page)
    page.check("input[name='view'][value='worse']")
    wait_for_view(page, "worse", before)
    drawn = page.evaluate(DRAWN_SEGMENTS_JS)
    for known in (extreme, poor, excellent):
        assert drawn[known.segment_id]["category"] == known.status, known.segment_id
        assert drawn[known.segment_id]["color"] == STATUS_COLOURS[known.status]
    assert "Reportable" in page.inner_text("#legend")

    before = renders(page)
    page.check("input[name='view'][value='live']")
    wait_for_view(page, "live", before)
    page.wait_for_function("() => (document.getElementById('map').data.find(t => t.meta && t.meta.kind === 'vehicles') || {x: []}).x.length > 0")
    vehicles = page.evaluate("() => document.getElementById('map').data.find(t => t.meta.kind === 'vehicles')")
    assert len(vehicles["x"]) == 8
    assert vehicles["marker"]["symbol"].count("circle") == 5  # reporting: filled; the others open
    page.wait_for_function("() => document.getElementById('live-state').textContent.includes('updated')")
    summary = json.loads(urllib.request.urlopen(f"{server}/api/v1/summary", timeout=10).read())
    assert page.inner_text("#kpi-low .kpi-value") == str(summary["segments_low"]["today"])
    assert page.inner_text("#kpi-vehicles .kpi-value") == "5"
    assert "vs last week" in page.inner_text("#kpi-fps")


def test_click_on_a_segment_opens_its_drill_down(page: Any, server: str, map_db: map_data.MapData) -> None:
    extreme = map_db.known[0]
    open_map(page, server, f"view=daily&date={map_db.day}&line=NAJ2")
    page.wait_for_timeout(300)  # the zoom to the line
    # Zoom right in on the segment, so that a click at its middle cannot hit a neighbour.
    page.evaluate("""(id) => { const a = window.adhesionMap.app, i = a.net.index.get(id);
        const x = a.net.x[i][1], y = a.net.y[i][1];
        return Plotly.relayout('map', {'xaxis.range': [x - 0.004, x + 0.004], 'yaxis.range': [y - 0.0025, y + 0.0025]}); }""", extreme.segment_id)
    point = page.evaluate("""(id) => { const gd = document.getElementById('map'), a = window.adhesionMap.app, i = a.net.index.get(id);
        const L = gd._fullLayout, box = gd.getBoundingClientRect();
        return [box.left + L._size.l + L.xaxis.l2p(a.net.x[i][1]), box.top + L._size.t + L.yaxis.l2p(a.net.y[i][1])]; }""",
                          extreme.segment_id)
    page.mouse.move(point[0], point[1])
    page.wait_for_timeout(150)
    page.mouse.click(point[0], point[1])
    page.wait_for_selector(f"html[data-drill='{extreme.segment_id}']")
    assert page.is_visible("#drill")
    history = page.evaluate("() => document.getElementById('chart-history').data.map(t => [t.name, t.y.filter(v => v !== null).length])")
    assert ["fused", 2] in history and ["model-based", 2] in history
    hours = page.evaluate("() => document.getElementById('chart-hours').data[0].y")
    assert hours[6] == pytest.approx(0.022, abs=0.002) and hours[7] == pytest.approx(0.024, abs=0.002) and hours[12] is None
    csv_link = page.get_attribute("#drill-export a", "href")
    assert "/api/v1/observations?" in csv_link and "format=csv" in csv_link and "line_id=NAJ2" in csv_link
    csv_text = urllib.request.urlopen(f"{server}{csv_link}", timeout=10).read().decode()
    assert csv_text.count("\n") == 1 + 6 + 4  # header + both passes' estimates
    page.keyboard.press("Escape")
    assert not page.is_visible("#drill")


def test_search_by_line_and_mileage(page: Any, server: str, map_db: map_data.MapData) -> None:
    open_map(page, server, f"view=daily&date={map_db.day}")
    page.fill("#search-text", "NAJ2 6.18")  # 6 miles 18 chains = 10 018 m
    page.press("#search-text", "Enter")
    page.wait_for_selector(f"html[data-drill='{map_db.known[0].segment_id}']")
    assert "NAJ2 6m 17ch – 6m 27ch" in page.inner_text("#drill-title")
    page.fill("#search-text", "NOPE 1.00")
    page.press("#search-text", "Enter")
    assert "no line NOPE" in page.inner_text("#search-error")
