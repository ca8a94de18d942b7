"""Daily and seasonal low-adhesion maps (interfaces.md §3).

The two maps are GeoJSON of every observed segment: 20 000 features nationally. Their bodies are
written here as JSON text rather than as dicts for FastAPI to serialise: the part of a feature
that depends only on the segment (id, geometry, chainage, miles and chains) is built once per
process and segment from the segment's stored GeoJSON text (``_feature_head``), and only the
day's numbers are formatted per request (docs/scale_out.md, national scale). The JSON is the
one the dicts gave (keys in the same order, NaN and infinities as ``null`` as FastAPI writes
them): tests/backend/api/test_maps_geojson_body.py.
"""

from __future__ import annotations

import datetime as dt
import gc
import json
import math
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Response
from sqlalchemy.orm import Session

from backend.api.deps import SessionDep, SettingsDep
from backend.api.params import DirectionParam, local_days, rollup_direction
from backend.core.config import Settings
from backend.network.chainage import format_miles_chains
from backend.storage import hourly_map, maps_store
from backend.storage.maps_store import EXPECTED_LOW_FRACTION
from backend.storage.models import Segment
from estimator.estimation.bands import BANDS, band_of

router = APIRouter(prefix="/api/v1/adhesion", tags=["adhesion maps"])

DirectionQuery = Annotated[DirectionParam | None, Query(description="running direction; both when absent")]


def segment_properties(segment: Segment) -> dict[str, Any]:
    return _segment_properties(segment.segment_id, segment.line_id, segment.from_m, segment.to_m)


def _segment_properties(segment_id: str, line_id: str, from_m: float, to_m: float) -> dict[str, Any]:
    return {
        "segment_id": segment_id, "line_id": line_id, "from_m": round(from_m, 1), "to_m": round(to_m, 1),
        "from_miles_chains": format_miles_chains(from_m), "to_miles_chains": format_miles_chains(to_m),
    }


_string = json.encoder.encode_basestring  # type: ignore[attr-defined]  # a str as a JSON string (C accelerated)


def _number(value: float, _finite: Callable[[float], bool] = math.isfinite) -> str:
    """A float as JSON; NaN and ±inf as null, as FastAPI's serialiser writes them."""
    return repr(value) if _finite(value) else "null"


def _ints(values: Iterable[int]) -> str:
    return f'[{",".join(map(str, values))}]'


def _json(value: object) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


# Heads by the segment's columns (segment_id, line_id, from_m, to_m, geometry_json), the tuple the
# store returns: looked up with that very tuple, a hit allocates nothing (an lru_cache builds a key
# tuple per call: 20 000 objects a request for the garbage collector). Emptied when it outgrows the
# national network (30 000 segments), e.g. after many re-imports.
_HEADS: dict[tuple[str, str, float, float, str], str] = {}
_HEADS_LIMIT = 1 << 16


def _feature_head(segment_id: str, line_id: str, from_m: float, to_m: float, geometry_json: str) -> str:
    """:func:`_head` of these columns, cached."""
    return _HEADS.get((segment_id, line_id, from_m, to_m, geometry_json)) or _cached_head((segment_id, line_id, from_m, to_m, geometry_json))


def _cached_head(segment: tuple[str, str, float, float, str]) -> str:
    if len(_HEADS) >= _HEADS_LIMIT:
        _HEADS.clear()
    head = _HEADS[segment] = _head(*segment)
    return head


def _head(segment_id: str, line_id: str, from_m: float, to_m: float, geometry_json: str) -> str:
    """``{"type":"Feature","id":…,"geometry":…,"properties":{<segment_properties>`` (left open: the
    map's own properties follow). A pure function of the segment's columns, so the cache is never
    stale: a re-imported segment has other columns, hence another entry."""
    # The stored text re-written compactly, non-finite numbers as null (as FastAPI wrote the parsed
    # geometry): once per segment and process, not once per request.
    geometry = _json(json.loads(geometry_json, parse_constant=lambda _name: None))
    properties = _json(_segment_properties(segment_id, line_id, from_m, to_m))
    return f'{{"type":"Feature","id":{_string(segment_id)},"geometry":{geometry},"properties":{properties[:-1]}'


def feature_head(segment: Any) -> str:
    """:func:`_feature_head` of a ``maps_store.SegmentView`` (geometry as stored text) or an ORM ``Segment``."""
    geometry_json = getattr(segment, "geometry_json", None)
    if geometry_json is None:
        geometry_json = json.dumps(segment.geometry)  # NaN written as NaN: the head makes it null
    return _feature_head(segment.segment_id, segment.line_id, segment.from_m, segment.to_m, geometry_json)


def collection(header: dict[str, Any], features: Iterable[str]) -> Response:
    """A FeatureCollection: ``header``'s members, then ``features`` (JSON texts)."""
    head = _json({"type": "FeatureCollection", **header})
    return Response(f'{head[:-1]},"features":[{",".join(features)}]}}'.encode(), media_type="application/json")


_PAUSES = 0  # maps being built now, in any thread
_PAUSE_LOCK = threading.Lock()
_PAUSED_STATE = [True]  # whether the collector was enabled when the first current pause began


@contextmanager
def collector_paused() -> Iterator[None]:
    """No automatic garbage collection while a national map is built (the collector is enabled
    again when the last map being built is done, if it was enabled before the first).

    A map holds 20–40 000 fresh rows until its body is written; the collections their allocation
    triggers find them all alive, move them to the older generations, and every other request
    set off a full collection of the whole heap: 75–80 ms of a 130 ms request, measured on the
    national benchmark (tests/bench/bench_rollups_scale.py). Deferred to the end, they find the
    rows gone. Nothing here makes reference cycles; those other threads make meanwhile wait for
    the next collection."""
    global _PAUSES
    with _PAUSE_LOCK:
        if _PAUSES == 0:
            _PAUSED_STATE[0] = gc.isenabled()
            gc.disable()
        _PAUSES += 1
    try:
        yield
    finally:
        with _PAUSE_LOCK:
            _PAUSES -= 1
            if _PAUSES == 0 and _PAUSED_STATE[0]:
                gc.enable()


def status(p10: float, threshold: float, baseline_days: int, baseline_low: int) -> str:
    """Good / Expected / Reportable, as the GB Rule Book's driver reports say it."""
    if p10 >= threshold:
        return "good"
    if baseline_days >= 3 and baseline_low / baseline_days >= EXPECTED_LOW_FRACTION:
        return "expected"
    return "reportable"


@router.get("/daily", summary="Segments observed on one local day, with their μ statistics and status",
            response_model=dict[str, Any])
def daily(
    session: SessionDep, settings: SettingsDep,
    date: Annotated[str, Query(description="local day, YYYY-MM-DD", pattern=r"^\d{4}-\d{2}-\d{2}$")],
    direction: DirectionQuery = None,
    hour: Annotated[int | None, Query(ge=0, le=23, description="only this local hour (0-23); the whole day when absent")] = None,
) -> Response:
    try:
        day = dt.date.fromisoformat(date)
    except ValueError:
        raise HTTPException(422, f"date must be a calendar date, got {date!r}") from None
    with collector_paused():
        return _daily_map(session, settings, day, direction, hour)


def _daily_map(session: Session, settings: Settings, day: dt.date, direction: DirectionParam | None, hour: int | None) -> Response:
    threshold = settings.low_adhesion_threshold
    if hour is None:
        features = _day_features(maps_store.daily_parts(session, day, rollup_direction(direction), threshold), threshold)
    else:
        rows = hourly_map.daily_hour(session, day, hour, rollup_direction(direction), threshold, settings.zone)
        features = [_daily_feature(feature_head(row.segment), row.mu_min, row.mu_p10, row.mu_median, row.n_obs, row.n_passes,
                                   row.n_vehicles, _ints(row.low_hours), threshold, row.baseline_days, row.baseline_low_days)
                    for row in rows]
    return collection({"date": day.isoformat(), "timezone": settings.timezone, "direction": direction.value if direction else "both",
                       "hour": hour, "low_threshold": threshold}, features)


def _daily_feature(head: str, mu_min: float, mu_p10: float, mu_median: float, n_obs: int, n_passes: int, n_vehicles: int,
                   low_hours_json: str, threshold: float, baseline_days: int, baseline_low: int) -> str:
    """One feature of the daily map: the segment's head, then these properties in this order."""
    return (f'{head},"mu_min":{_number(round(mu_min, 4))},"mu_p10":{_number(round(mu_p10, 4))},'
            f'"mu_median":{_number(round(mu_median, 4))},"n_obs":{n_obs},"n_passes":{n_passes},"n_vehicles":{n_vehicles},'
            f'"band":{_band(mu_p10)},"low_hours":{low_hours_json},"status":"{status(mu_p10, threshold, baseline_days, baseline_low)}",'
            f'"baseline_days_observed":{baseline_days},"baseline_days_low":{baseline_low}}}}}')


def _day_features(parts: maps_store.DayParts, threshold: float) -> list[str]:
    """The whole day's features straight from the store's columns: no row objects, the numbers
    formatted column by column (:func:`_fixed4_texts`, :func:`_band_texts`), and one f-string per
    feature with its names bound locally (20 000 row objects and per-value helper calls cost as
    much as the rest of the request)."""
    stats_get = parts.stats.get
    segments, rows = [], []
    for segment in parts.segments:
        row = stats_get(segment[0])
        if row is not None:
            segments.append(segment)
            rows.append(row)
    if not rows:
        return []
    _, mu_min, p10, median, n_obs, n_passes, n_vehicles, low_hours = zip(*rows)
    p10_values = np.array(p10, dtype=np.float64)
    columns = (_fixed4_texts(np.array(mu_min, dtype=np.float64)), _fixed4_texts(p10_values),
               _fixed4_texts(np.array(median, dtype=np.float64)), _band_texts(p10_values))
    out: list[str] = []
    append, baseline_get, head_get, hours, none = out.append, parts.baseline.get, _HEADS.get, _hours_json, (0, 0)
    # The same text as _daily_feature() (tests/backend/api/test_maps_geojson_body.py).
    for segment, a, b, c, band, p, obs, passes, vehicles, mask in zip(segments, *columns, p10, n_obs, n_passes, n_vehicles, low_hours):
        days, low = baseline_get(segment[0], none)
        append(f'{head_get(segment) or _cached_head(segment)},"mu_min":{a},"mu_p10":{b},"mu_median":{c},'
               f'"n_obs":{obs},"n_passes":{passes},"n_vehicles":{vehicles},"band":{band},"low_hours":{hours(mask)},'
               f'"status":"{status(p, threshold, days, low)}","baseline_days_observed":{days},"baseline_days_low":{low}}}}}')
    return out


_TABLE_MAX = 20_000  # μ up to 2 from the table below; anything else (NaN, ±inf, < 0, larger) one by one


def _fixed4(value: float) -> str:
    """``repr(round(value, 4))`` for 0 ≤ value < 1e9 (both are the correctly rounded decimal of
    the same dtoa call; repr then drops the trailing zeros)."""
    text = f"{value:.4f}".rstrip("0")
    return text + "0" if text[-1] == "." else text


_FIXED4 = [_fixed4(k / 1e4) for k in range(_TABLE_MAX + 1)]  # "0.0", "0.0001", …, "2.0"


def _fixed4_texts(values: np.ndarray) -> list[str]:
    """``_number(round(v, 4))`` of each value: 60 000 values per national map, looked up by
    ``k = rint(v × 10⁴)`` in a table of the texts of k / 10⁴.

    The product is within 2⁻³⁶ of the exact v × 10⁴ for v < 2, so its nearest integer is the
    correctly rounded one unless the fraction is within 10⁻⁶ of one half: those values, negative
    ones (-0.0 is written "-0.0"), NaN, infinities and values over 2 take the exact path.
    """
    scaled = values * 1e4
    nearest = np.rint(scaled)
    with np.errstate(invalid="ignore"):
        table = (nearest >= 0.0) & (nearest <= _TABLE_MAX) & ~np.signbit(values) & (np.abs(scaled - np.floor(scaled) - 0.5) > 1e-6)
    texts_of = _FIXED4
    if table.all():
        return [texts_of[k] for k in nearest.astype(np.int64).tolist()]
    keys = np.where(table, nearest, 0.0).astype(np.int64).tolist()
    return [texts_of[k] if plain else _number(round(v, 4)) for k, plain, v in zip(keys, table.tolist(), values.tolist())]


_BAND_BOUNDS = np.array([lower for lower, _ in reversed(BANDS[:-1])])  # ascending: 0.03, 0.05, 0.08, 0.10, 0.15
_BAND_TEXTS = [_string(name) for _, name in reversed(BANDS)]  # "extreme" below 0.03 … "excellent" from 0.15


def _band_texts(values: np.ndarray) -> list[str]:
    """:func:`_band` of each value: how many lower bounds it reaches, "null" when not finite."""
    reached = np.searchsorted(_BAND_BOUNDS, values, side="right").tolist()
    texts = _BAND_TEXTS
    if np.isfinite(values).all():
        return [texts[k] for k in reached]
    return [texts[k] if finite else "null" for k, finite in zip(reached, np.isfinite(values).tolist())]


@lru_cache(maxsize=4096)
def _hours_json(low_hours: int) -> str:
    return _ints(maps_store.hours_of(low_hours))


def _band(mu: float) -> str:
    band = band_of(mu)
    return "null" if band is None else _string(band)


@router.get("/seasonal", summary="Segments over a period: how often adhesion was low", response_model=dict[str, Any])
def seasonal(
    session: SessionDep, settings: SettingsDep,
    start: Annotated[str, Query(alias="from", description="first day (ISO date or date-time)")],
    stop: Annotated[str, Query(alias="to", description="last day, included")],
    direction: DirectionQuery = None,
) -> Response:
    first, last = local_days(start, stop, settings.zone)
    threshold = settings.low_adhesion_threshold
    with collector_paused():
        features = _season_features(maps_store.seasonal_parts(session, first, last, rollup_direction(direction), threshold))
        return collection({"from": first.isoformat(), "to": last.isoformat(), "timezone": settings.timezone,
                           "direction": direction.value if direction else "both", "low_threshold": threshold}, features)


def _season_features(parts: maps_store.SeasonParts) -> list[str]:
    """The seasonal map's features, numbers formatted column by column as the daily map's."""
    if not parts.segments:
        return []
    index = parts.index
    order = [index[segment[0]] for segment in parts.segments]
    days_observed = np.array(parts.days_observed, dtype=np.int64)[order]
    days_low = np.array(parts.days_low, dtype=np.int64)[order]
    p10 = np.array(parts.mu_p10, dtype=np.float64)[order]
    if (days_observed > 0).all():
        fractions = _fixed4_texts(days_low / days_observed)  # int / int as Python divides them: both exact doubles, one division
    else:  # no day observed: Python's division raised, as it did before
        fractions = [_number(round(low / days, 4)) for low, days in zip(days_low.tolist(), days_observed.tolist())]
    features = []
    append, head_get = features.append, _HEADS.get
    for segment, days, low, fraction, mu, band in zip(parts.segments, days_observed.tolist(), days_low.tolist(), fractions,
                                                      _fixed4_texts(p10), _band_texts(p10)):
        append(f'{head_get(segment) or _cached_head(segment)},"days_observed":{days},"days_low":{low},'
               f'"low_fraction":{fraction},"mu_p10":{mu},"band":{band}}}}}')
    return features
