"""Prometheus metrics: the ingest's (frames by outcome, every rejection reason, faults) and the API's
(refusals by reason, responses, database errors)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse

router = APIRouter(tags=["health"])


@router.get("/metrics", summary="Prometheus text format", response_class=PlainTextResponse)
def metrics(request: Request) -> PlainTextResponse:
    ingest = getattr(request.app.state, "ingest", None)
    workers = getattr(request.app.state, "worker_status", None)  # serve --ingest-workers: all of them, by worker
    if workers is not None:
        body = workers.metrics()
    else:
        body = ingest.metrics.prometheus() if ingest is not None else "# no ingest in this process\n"
    api_metrics = getattr(request.app.state, "api_metrics", None)
    if api_metrics is not None:
        body += api_metrics.prometheus()
    return PlainTextResponse(body, media_type="text/plain; version=0.0.4")
