"""Read-only overlays for the web map: traction-gel sites, line and place labels, mileposts."""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from typing import Annotated, Any

from fastapi import APIRouter, Query

from backend.api.deps import SessionDep
from backend.network.chainage import format_miles_chains
from backend.storage.network_labels import network_labels

router = APIRouter(prefix="/api/v1/network", tags=["network"])


@lru_cache(maxsize=1)
def _gel_document() -> dict[str, Any]:
    return json.loads(resources.files("backend.data").joinpath("tga_sites.json").read_text(encoding="utf-8"))


@router.get("/gel-sites", summary="Traction-gel applicator sites (treated sites) with their place on the network")
def gel_sites() -> dict[str, Any]:
    document = _gel_document()
    sites = [
        {
            "id": s["id"], "line_id": s["elr"], "chainage_m": s["chainage_m"], "miles_chains": format_miles_chains(s["chainage_m"]),
            "track": s["line"], "status": s["status"], "type": s["type"], "location": s["location"],
            "lon": s["lon"], "lat": s["lat"],
        }
        for s in document["sites"]
    ]
    return {"sites": sites, "attribution": document.get("attribution", "")}


@router.get("/labels", summary="Line labels, named places at line ends and mileposts, for drawing the network offline")
def labels(
    session: SessionDep,
    milepost_every_miles: Annotated[int, Query(ge=1, le=50, description="a milepost every N whole miles")] = 1,
) -> dict[str, Any]:
    found = network_labels(session, milepost_every_miles)
    return {
        "lines": [{"line_id": l.line_id, "name": l.name, "lon": l.lon, "lat": l.lat} for l in found.lines],
        "places": [{"name": p.name, "line_id": p.line_id, "lon": p.lon, "lat": p.lat} for p in found.places],
        "mileposts": [
            {"line_id": m.line_id, "miles": m.miles, "chainage_m": m.chainage_m, "miles_chains": format_miles_chains(m.chainage_m),
             "lon": m.lon, "lat": m.lat}
            for m in found.mileposts
        ],
    }
