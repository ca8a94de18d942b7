"""The network: segments as GeoJSON (interfaces.md §3)."""

from __future__ import annotations

import datetime as dt
import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from backend.api.deps import AdminDep, SessionDep, SettingsDep
from backend.network.chainage import format_miles_chains
from backend.network.files import NetworkFileError, parse_network
from backend.storage import network_store
from backend.storage.db import transaction

router = APIRouter(prefix="/api/v1/network", tags=["network"])

LineIdQuery = Annotated[str | None, Query(pattern=r"^[A-Za-z0-9_.-]{1,32}$", description="only this line (ELR)")]


@router.get("/segments", summary="Segments of the network as a GeoJSON FeatureCollection")
def segments(
    session: SessionDep,
    line_id: LineIdQuery = None,
    limit: Annotated[int | None, Query(ge=1, le=100_000, description="page size (default: all)")] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,  # bounded: a larger one overflows SQLite's INTEGER (500)
) -> dict[str, Any]:
    rows = network_store.list_segments(session, line_id=line_id, limit=limit, offset=offset)
    features = [
        {
            "type": "Feature",
            "id": row.segment_id,
            "geometry": row.geometry,
            "properties": {
                "segment_id": row.segment_id,
                "line_id": row.line_id,
                "from_m": round(row.from_m, 1),
                "to_m": round(row.to_m, 1),
                "from_miles_chains": format_miles_chains(row.from_m),
                "to_miles_chains": format_miles_chains(row.to_m),
            },
        }
        for row in rows
    ]
    collection: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if limit is not None:
        total = network_store.count_segments(session, line_id=line_id)
        collection["pagination"] = {"offset": offset, "limit": limit, "total": total}
    return collection


NETWORK_MEDIA_TYPES = ("application/json", "application/geo+json")


@router.post("/import", dependencies=[AdminDep],
             summary="Load a network file (admin): the GeoJSON of `adhesion network import`, as the request body")
async def import_network(
    request: Request, settings: SettingsDep,
    segment_length_m: Annotated[float | None, Query(gt=10.0, le=5000.0, description="default ADHESION_SEGMENT_LENGTH_M")] = None,
) -> dict[str, Any]:
    # A JSON media type makes a cross-site form post impossible (it needs a CORS preflight).
    media_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media_type not in NETWORK_MEDIA_TYPES:
        raise HTTPException(415, f"send the network as {' or '.join(NETWORK_MEDIA_TYPES)}, not {media_type or 'no content type'}")
    body = await request.body()  # its size is capped by ADHESION_MAX_UPLOAD_BYTES before this point
    length = segment_length_m if segment_length_m is not None else settings.segment_length_m
    return await run_in_threadpool(_import_document, request.app.state.session_factory, body, length)


def _import_document(sessions: sessionmaker[Session], body: bytes, segment_length_m: float) -> dict[str, Any]:
    """What ``adhesion network import`` does with a file, on a request body (one transaction)."""
    try:
        parsed = parse_network(json.loads(body))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HTTPException(422, f"the body is not valid JSON ({exc})") from None
    except RecursionError:  # the parser recurses per level: a hostile body can nest deeper than the stack (was a 500)
        raise HTTPException(422, "the body is JSON nested too deeply for a network file") from None
    except NetworkFileError as exc:
        raise HTTPException(422, str(exc)) from None
    with transaction(sessions) as session:
        report = network_store.import_lines(session, parsed.lines, segment_length_m, dt.datetime.now(dt.UTC))
    return {
        "shape": parsed.shape, "lines": len(parsed.lines), "skipped": list(parsed.skipped),
        "lines_added": report.lines_added, "lines_updated": report.lines_updated, "lines_unchanged": report.lines_unchanged,
        "segments_added": report.segments_added, "segments_retired": report.segments_retired,
        "segments_total": report.segments_total,
        # The running ingest matches against the network it loaded at start: restart it to use this one.
        "note": "ingest processes use the new network after a restart",
    }
