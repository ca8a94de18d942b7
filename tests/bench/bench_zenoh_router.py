"""Sizing the secured router: its start-up time and the puts per second one vehicle gets through it.

    .venv/bin/python -m tests.bench.bench_zenoh_router --vehicles 50 5000 --puts 20000

For each fleet size, writes a fleet config (test CA) in a temporary directory, opens a router with
it on loopback, one ingest worker and the last vehicle of the fleet (the ACL's last rules), and
times ``--puts`` puts of a 4 kB payload (a typical frame) until the worker has received them all;
then the same without TLS, credentials or access control, for comparison. Prints one line per case.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


from backend.transport.zenoh_config import load_config, write_fleet_config
from backend.transport.zenoh_transport import ZenohTransport

PAYLOAD = b"x" * 4000


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _pump(router: ZenohTransport, worker: ZenohTransport, vehicle: ZenohTransport, key: str, puts: int) -> float:
    received = [0]
    subscription = worker.subscribe("adhesion/v1/**/imu", lambda _: received.__setitem__(0, received[0] + 1))
    token = worker.declare_token("adhesion/v1/_workers/bench/w1")
    deadline = time.monotonic() + 10
    while not router.alive("adhesion/v1/_workers/**") and time.monotonic() < deadline:
        time.sleep(0.01)  # the router knows the subscriber once it knows the later token
    try:
        vehicle.publish(key, PAYLOAD)
        while received[0] < 1 and time.monotonic() < deadline:
            time.sleep(0.001)
        started = time.perf_counter()
        for _ in range(puts):
            vehicle.publish(key, PAYLOAD)
        while received[0] < puts + 1 and time.perf_counter() - started < 60:
            time.sleep(0.001)
        if received[0] < puts + 1:
            raise SystemExit(f"only {received[0] - 1} of {puts} puts arrived")
        return puts / (time.perf_counter() - started)
    finally:
        token.close()
        subscription.close()


def secured(vehicles: int, puts: int) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch)
        ids = [f"v{n:05d}" for n in range(1, vehicles + 1)]
        started = time.perf_counter()
        write_fleet_config(out, "bench", ids, self_signed_names=["localhost"])
        written_s = time.perf_counter() - started
        port = _free_port()
        started = time.perf_counter()
        router = ZenohTransport("router", listen=[f"tls/127.0.0.1:{port}"], config=load_config(out / "router.json5"))
        open_s = time.perf_counter() - started
        connect = [f"tls/localhost:{port}"]
        worker = ZenohTransport("client", connect=connect, config=load_config(out / "clients" / "ingest-ingest.json5"))
        vehicle = ZenohTransport("client", connect=connect, config=load_config(out / "clients" / f"vehicle-bench-{ids[-1]}.json5"))
        try:
            rate = _pump(router, worker, vehicle, f"adhesion/v1/bench/{ids[-1]}/imu", puts)
        finally:
            for session in (vehicle, worker, router):
                session.close()
    print(f"secured, {vehicles:5d} vehicles: config written in {written_s:.2f} s, router open in {open_s:.2f} s, "
          f"{rate:,.0f} puts/s of 4 kB through TLS + access control")


def plain(puts: int) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = ZenohTransport("router", listen=[endpoint])
    worker = ZenohTransport("client", connect=[endpoint])
    vehicle = ZenohTransport("client", connect=[endpoint])
    try:
        rate = _pump(router, worker, vehicle, "adhesion/v1/bench/v1/imu", puts)
    finally:
        for session in (vehicle, worker, router):
            session.close()
    print(f"plain tcp, no credentials, no access control: {rate:,.0f} puts/s of 4 kB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[50, 5000])
    parser.add_argument("--puts", type=int, default=20000)
    args = parser.parse_args()
    for count in args.vehicles:
        secured(count, args.puts)
    plain(args.puts)


if __name__ == "__main__":
    main()
