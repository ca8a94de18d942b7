"""``adhesion serve`` (API + web map + Zenoh ingest in one process), ``adhesion ingest`` (a
scale-out worker) and ``adhesion router`` (a Zenoh router for machines without zenohd)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from importlib import resources
from pathlib import Path

import uvicorn
from sqlalchemy import Engine

from backend.api.app import create_app
from backend.api.routes.health import ingest_problems
from backend.api.security.startup import announce as announce_access
from backend.cli.errors import CliError
from backend.codec import FRAMES_ALL_KEYEXPR
from backend.core.config import Settings
from backend.fleet.publisher import FleetPublisher, make_fleet
from backend.ingest.runtime import IngestSetupError, build_ingest, collect_garbage_less_often
from backend.ingest.service import IngestService
from backend.ingest.sharding import default_worker_id, shard_transport
from backend.ingest.worker_status import WorkerStatus
from backend.ingest.workers import IngestWorkers
from backend.ingest.status_server import StatusServer
from backend.network.files import read_network_file
from backend.pipeline.estimators import production_specs
from backend.storage import health as storage_health
from backend.storage.db import make_engine, session_factory, sqlite_writers_take_turns
from backend.storage.retention import RetentionJob
from backend.transport.sharded import worker_key
from backend.transport.zenoh_config import SessionSpec, ZenohConfigError, session_spec
from backend.transport.zenoh_transport import TransportError, ZenohTransport

log = logging.getLogger(__name__)


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    serve = commands.add_parser("serve", help="run the API, the web map and Zenoh ingest (embedded router)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--no-ingest", action="store_true", help="API and map only (ingest runs elsewhere)")
    serve.add_argument("--demo-fleet", type=int, default=0, metavar="N", help="also run N simulated vehicles on the demo network (the demo)")
    serve.add_argument("--ingest-workers", type=int, default=1, metavar="N",
                       help="ingest processes sharing the vehicles (default 1: in this process; N > 1 adds N-1 'adhesion ingest' children)")
    serve.add_argument("--latency-log", type=Path, default=None, metavar="FILE", help=argparse.SUPPRESS)  # load tests only
    _add_zenoh_config(serve)
    serve.set_defaults(handler=run_serve)

    ingest = commands.add_parser("ingest", help="run Zenoh ingest + estimation + storage alone (a scale-out worker)")
    ingest.add_argument("--key-expr", default=FRAMES_ALL_KEYEXPR, help="frames to take, e.g. adhesion/v1/chiltern/*/imu")
    ingest.add_argument("--latency-log", type=Path, default=None, metavar="FILE", help=argparse.SUPPRESS)  # load tests only
    ingest.add_argument("--shard-group", default=None, metavar="NAME", help="share the vehicles with the other workers of this group (docs/scale_out.md)")
    ingest.add_argument("--worker-id", default=None, metavar="ID", help="this worker's id in its shard group (default: HOST-PID)")
    ingest.add_argument("--buffer-seconds", type=float, default=15.0, metavar="B", help="seconds of other workers' frames kept for a takeover (default 15)")
    ingest.add_argument("--status-port", type=int, default=None, metavar="P", help="serve this worker's /healthz, /readyz and /metrics on port P (health checks, Prometheus)")
    ingest.add_argument("--status-host", default="0.0.0.0", metavar="H", help="address of the status endpoint (default 0.0.0.0: reachable by the orchestrator)")
    # serve --ingest-workers passes its pid: a child whose serve is gone (even before the child
    # started looking) stops instead of running on as an orphan.
    ingest.add_argument("--exit-with-parent", type=int, default=None, metavar="PID", help=argparse.SUPPRESS)
    _add_zenoh_config(ingest)
    ingest.set_defaults(handler=run_ingest)

    router = commands.add_parser("router", help="a Zenoh router (router-mode session) listening on ADHESION_ZENOH_LISTEN")
    _add_zenoh_config(router)
    router.set_defaults(handler=run_router)


def _add_zenoh_config(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="Zenoh config file: TLS, credentials, access control (default: ADHESION_ZENOH_CONFIG)")


def _session(mode: str, settings: Settings, args: argparse.Namespace, *, listen: bool) -> SessionSpec:
    """Endpoints set in the environment win over the config file's, which win over the defaults."""
    explicit = settings.model_fields_set
    try:
        return session_spec(
            mode, config_file=args.config or settings.zenoh_config or None,  # type: ignore[arg-type]
            listen=settings.zenoh_listen_endpoints if listen and "zenoh_listen" in explicit else (),
            connect=settings.zenoh_connect_endpoints if "zenoh_connect" in explicit else (),
            default_listen=settings.zenoh_listen_endpoints if listen else (), default_connect=settings.zenoh_connect_endpoints,
        )
    except ZenohConfigError as exc:
        raise CliError(str(exc)) from None


def _open(spec: SessionSpec) -> ZenohTransport:
    try:
        return spec.open()
    except (TransportError, ZenohConfigError) as exc:
        raise CliError(str(exc)) from None


def run_serve(args: argparse.Namespace, settings: Settings) -> int:
    # Options first: once the router, ingest and fleet threads run, an error can no longer just exit.
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port must be between 0 and 65535 (got {args.port})")
    if args.demo_fleet and not 1 <= args.demo_fleet <= 200:
        raise CliError("--demo-fleet must be between 1 and 200 (use 'adhesion fleet' for load tests)")
    if not 1 <= args.ingest_workers <= 64:
        raise CliError(f"--ingest-workers must be between 1 and 64 (got {args.ingest_workers})")
    app = create_app(settings, bind_host=args.host)  # ADHESION_API_AUTH=auto: open on loopback only
    service = transport = retention = sharded = workers = None
    if not args.no_ingest:
        if args.demo_fleet and (args.config or settings.zenoh_config):
            raise CliError("--demo-fleet runs unauthenticated vehicles: not with a secured router (--config)")
        spec = _session("router", settings, args, listen=True)
        if args.ingest_workers > 1 and not any(e.startswith("tcp/") for e in spec.listen):
            raise CliError("--ingest-workers > 1 needs a tcp/ endpoint in ADHESION_ZENOH_LISTEN (the workers connect to it)")
        transport = _open(spec)
        engine = make_engine(settings.database_url)
        sqlite_writers_take_turns(engine)  # several ingest processes may share one SQLite file
        try:
            if args.ingest_workers > 1:
                group = f"serve-{args.port}"
                sharded = shard_transport(transport, session_factory(engine), production_specs(), group=group,
                                          worker_id=f"{group}-0")
            service = build_ingest(settings, engine, sharded or transport, FRAMES_ALL_KEYEXPR, latency_log=args.latency_log)
            collect_garbage_less_often()  # this process runs the estimators of every vehicle
        except IngestSetupError as exc:
            transport.close()
            raise CliError(str(exc)) from None
        except BaseException:
            transport.close()
            raise
        if sharded is not None:
            service.metrics.extra_sources.append(sharded.prometheus)
            sharded.start()
            workers = IngestWorkers(args.ingest_workers - 1, group, spec, args).start()
            status = WorkerStatus(f"{group}-0", service.metrics.prometheus, workers.status_urls)
            app.state.worker_status = status
            app.state.readiness_checks.append(status.problems)
        service.start()
        app.state.ingest = service
        retention = RetentionJob(session_factory(engine), settings.raw_retention_days).start()  # hourly, in chunks
    fleet = _start_demo_fleet(args.demo_fleet, settings) if args.demo_fleet and service is not None else None
    announce_access(app.state.auth_mode, args.host, app.state.engine)
    # uvicorn shuts down gracefully on SIGTERM (docker stop, systemd) and then raises it again
    # with the handler it found: the default one would end the process before the ingest below
    # stores what it has queued and the child workers are stopped.
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        # access_log off: ours (backend.api.access, at --log-level INFO) hides ?access_token=.
        uvicorn.run(app, host=args.host, port=args.port, log_level="info", access_log=False)
    except _Terminated:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        if retention is not None:
            retention.stop()
        if fleet is not None:
            fleet.stop()
        if workers is not None:
            workers.stop()
            app.state.worker_status.close()
        if service is not None:
            service.stop()
        if sharded is not None:
            sharded.close()
        if transport is not None:
            transport.close()
    return 0


class _Terminated(Exception):
    """SIGTERM after uvicorn's graceful shutdown: stop the rest, then exit 0."""


def _terminated(_signum: int, _frame: object) -> None:
    raise _Terminated


def _start_demo_fleet(count: int, settings: Settings) -> FleetPublisher:
    """Simulated vehicles in a thread of this process, talking to its embedded router over loopback."""
    if not 1 <= count <= 200:
        raise CliError("--demo-fleet must be between 1 and 200 (use 'adhesion fleet' for load tests)")
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    endpoint = next((e for e in settings.zenoh_listen_endpoints if e.startswith("tcp/")), None)
    if endpoint is None:
        raise CliError("--demo-fleet needs a tcp/ endpoint in ADHESION_ZENOH_LISTEN")
    publisher = FleetPublisher(ZenohTransport("client", connect=[endpoint]), make_fleet(lines, count, settings.zone))
    thread = threading.Thread(target=_run_fleet, args=(publisher,), name="demo-fleet", daemon=True)
    thread.start()
    return publisher


def _run_fleet(publisher: FleetPublisher) -> None:
    try:
        publisher.run(None)
    finally:
        publisher.transport.close()


class _StopSignal:
    """SIGINT and SIGTERM set an event instead of killing the process: installed first thing, so a
    signal during start-up still lets the worker store what it has queued."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.event.set())

    def wait(self, *, parent: int | None = None) -> None:
        """Until a signal (or, with ``parent``, until that process is no longer this one's parent:
        a child of ``serve --ingest-workers`` whose serve was killed must not run on alone)."""
        while True:
            if parent is not None and os.getppid() != parent:
                log.warning("the parent process %d is gone; this ingest worker stops", parent, extra={"event": "parent_gone"})
                return
            if self.event.wait(1.0):
                return


def _wait_for_signal() -> None:
    _StopSignal().wait()


def run_ingest(args: argparse.Namespace, settings: Settings) -> int:
    stop = _StopSignal()
    spec = _session("client", settings, args, listen=False)
    if not spec.connect:
        raise CliError("adhesion ingest connects to a router: set ADHESION_ZENOH_CONNECT (e.g. tcp/127.0.0.1:7447)")
    if args.buffer_seconds <= 0:
        raise CliError("--buffer-seconds must be positive")
    if args.status_port is not None and not 0 <= args.status_port <= 65535:
        raise CliError("--status-port must be between 0 and 65535")
    worker_id = args.worker_id or default_worker_id()
    if args.shard_group is not None:
        try:
            worker_key(args.shard_group, worker_id)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    transport = _open(spec)
    engine = make_engine(settings.database_url)
    sqlite_writers_take_turns(engine)  # several ingest processes may share one SQLite file
    sharded = None
    try:
        if args.shard_group is not None:
            sharded = shard_transport(transport, session_factory(engine), production_specs(), group=args.shard_group,
                                      worker_id=worker_id, buffer_s=args.buffer_seconds)
        try:
            service = build_ingest(settings, engine, sharded or transport, args.key_expr, latency_log=args.latency_log)
        except IngestSetupError as exc:
            raise CliError(str(exc)) from None
        collect_garbage_less_often()
        if sharded is not None:
            service.metrics.extra_sources.append(sharded.prometheus)  # adhesion_shard_* beside the ingest metrics
            sharded.start()
        service.start()
        retention = RetentionJob(session_factory(engine), settings.raw_retention_days).start()  # hourly, in chunks
        status = _start_status_server(args, settings, service, engine)
        share = f" as worker {sharded.worker_id} of shard group {sharded.group}" if sharded is not None else ""
        print(f"ingesting {args.key_expr} from {', '.join(spec.connect)}{share}", flush=True)
        stop.wait(parent=args.exit_with_parent)
        if status is not None:
            status.stop()
        retention.stop()
        service.stop()  # stores what is queued; only then leave the group (the others replay the rest)
        if sharded is not None:
            print(sharded.summary(), flush=True)
    finally:
        if sharded is not None:
            sharded.close()
        transport.close()
        engine.dispose()
    return 0


def _start_status_server(args: argparse.Namespace, settings: Settings, service: IngestService, engine: Engine) -> StatusServer | None:
    """The worker's own /healthz, /readyz and /metrics (it has no API), when --status-port is set."""
    if args.status_port is None:
        return None
    # A probe only reads: on SQLite it must not queue for the write lock (BEGIN IMMEDIATE) behind ingest.
    factory = session_factory(make_engine(settings.database_url) if engine.dialect.name == "sqlite" else engine)

    def problems() -> list[str]:
        with factory() as session:
            reasons = storage_health.problems(session)
        return reasons + ingest_problems(service, settings.ready_no_frames_minutes * 60.0)

    try:
        server = StatusServer(args.status_host, args.status_port, metrics=service.metrics.prometheus, problems=problems)
    except OSError as exc:
        raise CliError(f"--status-port {args.status_port}: {exc.strerror or exc}") from None
    server.start()
    print(f"status on http://{args.status_host}:{server.port}/readyz and /metrics", flush=True)
    return server


def run_router(args: argparse.Namespace, settings: Settings) -> int:
    spec = _session("router", settings, args, listen=True)
    transport = _open(spec)
    print(f"zenoh router listening on {', '.join(spec.listen)}", flush=True)
    try:
        _wait_for_signal()
    finally:
        transport.close()
    return 0
