"""The docker-compose.yml topology without Docker, on loopback: a Zenoh router, the API, N sharded
ingest workers and the simulated fleet, each its own process, as in production.

    .venv/bin/python deploy/run_local.py --workers 2 --vehicles 20 \
        --database-url postgresql://postgres@127.0.0.1:5432/adhesion_local

``adhesion router`` stands in for zenohd (zenohd is in none of this machine's registries). The
database is migrated and the demo network imported first (the compose ``migrate`` job). Stops
every process on Ctrl-C, on SIGTERM or after ``--duration`` seconds; exits non-zero when a process
dies on its own.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ADHESION = str(Path(sys.executable).parent / "adhesion")
DEMO_NETWORK = ROOT / "backend" / "data" / "demo_network.geojson"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_for_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise SystemExit(f"run_local: nothing listens on port {port} after {timeout_s:.0f} s")


class Topology:
    """The processes of one local deployment; ``stop()`` ends them in reverse start order."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.processes: list[tuple[str, subprocess.Popen[bytes]]] = []

    def run_once(self, *args: str) -> None:
        done = subprocess.run([ADHESION, *args], env=self.env, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"run_local: adhesion {' '.join(args)} failed: {done.stderr.strip()}")

    def start(self, name: str, *args: str) -> None:
        log = (self.log_dir / f"{name}.log").open("wb")
        process = subprocess.Popen([ADHESION, *args], env=self.env, stdout=log, stderr=subprocess.STDOUT)
        self.processes.append((name, process))
        print(f"started {name} (pid {process.pid}): adhesion {' '.join(args)}", flush=True)

    def dead(self) -> list[str]:
        return [f"{name} (exit {p.returncode})" for name, p in self.processes if p.poll() is not None]

    def stop(self) -> None:
        for _name, process in reversed(self.processes):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for _name, process in reversed(self.processes):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2, help="ingest workers in the shard group")
    parser.add_argument("--vehicles", type=int, default=20, help="simulated vehicles")
    parser.add_argument("--database-url", default=os.environ.get("ADHESION_DATABASE_URL", "sqlite:///adhesion-local.db"))
    parser.add_argument("--zenoh-port", type=int, default=0, help="router port (default: a free one)")
    parser.add_argument("--api-port", type=int, default=8000)
    parser.add_argument("--duration", type=float, default=None, help="seconds to run (default: until stopped)")
    parser.add_argument("--log-dir", type=Path, default=Path("run-local-logs"))
    args = parser.parse_args(argv)
    if args.workers < 1 or args.vehicles < 1:
        parser.error("--workers and --vehicles must be at least 1")

    zenoh_port = args.zenoh_port or _free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env.update(ADHESION_DATABASE_URL=args.database_url, ADHESION_ZENOH_LISTEN=endpoint, ADHESION_ZENOH_CONNECT=endpoint)
    args.log_dir.mkdir(parents=True, exist_ok=True)
    topology = Topology(env, args.log_dir)

    topology.run_once("db", "upgrade")  # the compose `migrate` job
    topology.run_once("network", "import", str(DEMO_NETWORK))
    stop = {"requested": False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.update(requested=True))
    try:
        topology.start("router", "router")
        _wait_for_port(zenoh_port, 30)
        topology.start("api", "serve", "--no-ingest", "--port", str(args.api_port))
        for index in range(args.workers):  # each with its status endpoint, as the compose health check uses
            status_port = _free_port()
            topology.start(f"ingest-{index + 1}", "ingest", "--shard-group", "main", "--status-port", str(status_port),
                           "--status-host", "127.0.0.1")
        topology.start("fleet", "fleet", "--vehicles", str(args.vehicles), "--connect", endpoint)
        _wait_for_port(args.api_port, 60)
        print(f"API and map on http://127.0.0.1:{args.api_port}, router on {endpoint}, logs in {args.log_dir}", flush=True)
        started = time.monotonic()
        while not stop["requested"]:
            if args.duration is not None and time.monotonic() - started >= args.duration:
                break
            if dead := topology.dead():
                print(f"run_local: stopped by itself: {', '.join(dead)}", file=sys.stderr)
                return 1
            time.sleep(0.5)
    finally:
        topology.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
