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
import json
import math
from collections.abc import Callable, Iterable
from functools import lru_cache
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Response

from backend.api.deps import SessionDep, SettingsDep
from backend.api.params import DirectionParam, local_days, rollup_direction
from backend.network.chainage import format_miles_chains
from backend.storage import hourly_map, maps_store
from backend.storage.maps_store import EXPECTED_LOW_FRACTION
from backend.storage.models import Segment
from estimator.estimation.bands import band_of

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
    """The whole day's features straight from the store's columns: no row objects, and one
    f-string per feature with its names bound locally (20 000 rows objects and per-value helper
    calls cost as much as the rest of the request)."""
    out: list[str] = []
    append, stats_get, baseline_get, head_get, hours, band = out.append, parts.stats.get, parts.baseline.get, _HEADS.get, _hours_json, _band
    fixed4 = _fixed4
    none = (0, 0)
    for segment in parts.segments:
        row = stats_get(segment[0])
        if row is None:
            continue
        days, low = baseline_get(segment[0], none)
        _, mu_min, p10, median, n_obs, n_passes, n_vehicles, low_hours = row
        head = head_get(segment) or _cached_head(segment)
        if not (0.0 <= mu_min < _PLAIN and 0.0 <= p10 < _PLAIN and 0.0 <= median < _PLAIN):  # NaN, ±inf, < 0, huge
            append(_daily_feature(head, mu_min, p10, median, n_obs, n_passes, n_vehicles, hours(low_hours), threshold, days, low))
            continue
        # The same text as _daily_feature() (tests/backend/api/test_maps_geojson_body.py).
        append(f'{head},"mu_min":{fixed4(mu_min)},"mu_p10":{fixed4(p10)},"mu_median":{fixed4(median)},'
               f'"n_obs":{n_obs},"n_passes":{n_passes},"n_vehicles":{n_vehicles},"band":{band(p10)},"low_hours":{hours(low_hours)},'
               f'"status":"{status(p10, threshold, days, low)}","baseline_days_observed":{days},"baseline_days_low":{low}}}}}')
    return out


_PLAIN = 1e9  # below this 4 decimals are at most 13 significant digits: the decimal is the shortest repr


def _fixed4(value: float) -> str:
    """``repr(round(value, 4))`` for 0 ≤ value < 1e9, at half the cost (both are the correctly
    rounded decimal of the same dtoa call; repr then drops the trailing zeros): 60 000 values
    per national map."""
    text = f"{value:.4f}".rstrip("0")
    return text + "0" if text[-1] == "." else text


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
    parts = maps_store.seasonal_parts(session, first, last, rollup_direction(direction), threshold)
    index, days_observed, days_low, mu_p10 = parts.index, parts.days_observed, parts.days_low, parts.mu_p10
    features = []
    head_get = _HEADS.get
    for segment in parts.segments:
        i = index[segment[0]]
        days, low, p10 = days_observed[i], days_low[i], mu_p10[i]
        features.append(f'{head_get(segment) or _cached_head(segment)},"days_observed":{days},"days_low":{low},'
                        f'"low_fraction":{_number(round(low / days, 4))},"mu_p10":{_number(round(p10, 4))},"band":{_band(p10)}}}}}')
    return collection({"from": first.isoformat(), "to": last.isoformat(), "timezone": settings.timezone,
                       "direction": direction.value if direction else "both", "low_threshold": threshold}, features)
