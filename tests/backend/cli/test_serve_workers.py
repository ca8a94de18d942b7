"""``adhesion serve --ingest-workers 2``: serve's own worker and a child share the vehicles."""

import os
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
from sqlalchemy import create_engine, func, select, text

from backend.ingest.runtime import YOUNG_COLLECTION_AFTER
from backend.storage.models import FrameLedgerEntry, Vehicle

from ..ports import free_port
from .runner import ADHESION, run_adhesion

DEMO = Path(__file__).resolve().parents[3] / "backend" / "data" / "demo_network.geojson"


def test_two_ingest_workers_share_the_fleet_and_store_every_frame_once(tmp_path: Path) -> None:
    assert run_adhesion("db", "upgrade", cwd=tmp_path).returncode == 0
    assert run_adhesion("network", "import", str(DEMO), cwd=tmp_path).returncode == 0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env["ADHESION_ZENOH_LISTEN"] = endpoint
    latency = tmp_path / "latency.tsv"
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        port = free_port()
        server = subprocess.Popen([str(ADHESION), "serve", "--port", str(port), "--ingest-workers", "2",
                                   "--latency-log", str(latency)], cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while "ingesting " not in log.read_text():  # the child prints it once it has joined the group
            assert server.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.3)
        fleet = run_adhesion("fleet", "--vehicles", "6", "--duration", "25", "--prerecorded", "--connect", endpoint,
                             "--publish-log", str(tmp_path / "published.npz"), cwd=tmp_path, env=env, timeout=240)
        assert fleet.returncode == 0, fleet.stdout + fleet.stderr
        published = int(np.load(tmp_path / "published.npz")["seq"].size)
        engine = create_engine(f"sqlite:///{tmp_path / 'adhesion.db'}")
        try:
            deadline = time.monotonic() + 60
            while True:
                with engine.connect() as connection:
                    stored = connection.scalar(select(func.count()).select_from(FrameLedgerEntry))
                    accepted = connection.scalar(select(func.sum(Vehicle.frames_accepted)))
                if stored >= published or time.monotonic() > deadline:
                    break
                time.sleep(1)
            with engine.connect() as connection:
                estimates = connection.scalar(text("SELECT count(*) FROM estimates"))
        finally:
            engine.dispose()
        assert published >= 6 * 20
        assert stored == published and accepted == published  # every frame once, none twice
        assert estimates > 0
        # serve's /metrics covers both workers, each sample labelled with its worker
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as response:
            metrics = response.read().decode()
        group = f"serve-{port}"
        assert f'adhesion_ingest_worker_up{{worker="{group}-1"}} 1' in metrics
        counted = {w: sum(float(line.rsplit(" ", 1)[1]) for line in metrics.splitlines()
                          if line.startswith(f'adhesion_frames_total{{worker="{group}-{w}",outcome="accepted"}}')) for w in ("0", "1")}
        assert counted["0"] > 0 and counted["1"] > 0 and counted["0"] + counted["1"] == published
        for worker in ("0", "1"):  # serve and the `adhesion ingest` child both collect garbage less often
            assert f'adhesion_gc_threshold{{worker="{group}-{worker}",generation="0"}} {YOUNG_COLLECTION_AFTER}' in metrics
    finally:
        server.terminate()
        server.wait(timeout=90)
    # both workers estimated: each wrote latency lines for the frames of its own vehicles
    child_log = Path(f"{latency}.1")
    assert latency.exists() and latency.read_text().strip(), log.read_text()[-4000:]
    assert child_log.exists() and child_log.read_text().strip(), log.read_text()[-4000:]
    own = {line.split("\t")[1] for line in latency.read_text().splitlines()}
    child = {line.split("\t")[1] for line in child_log.read_text().splitlines()}
    assert own and child and not own & child  # the vehicles are shared out, each to one worker
    assert server.returncode == 0


def test_a_child_worker_stops_when_its_serve_is_gone(tmp_path: Path) -> None:
    """``--exit-with-parent``: a worker whose parent was killed (no SIGTERM to pass on) stops by itself."""
    assert run_adhesion("db", "upgrade", cwd=tmp_path).returncode == 0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env.update(ADHESION_ZENOH_LISTEN=endpoint, ADHESION_ZENOH_CONNECT=endpoint)
    router = subprocess.Popen([str(ADHESION), "router"], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    pid_file = tmp_path / "worker.pid"
    try:
        time.sleep(2)
        # A parent shell starts the worker in the background and is then killed (its child is reparented).
        parent = subprocess.Popen(["sh", "-c", f'"{ADHESION}" ingest --exit-with-parent $$ > worker.log 2>&1 & echo $! > {pid_file}; sleep 600'],
                                  cwd=tmp_path, env=env)
        deadline = time.monotonic() + 60
        while "ingesting " not in ((tmp_path / "worker.log").read_text() if (tmp_path / "worker.log").exists() else ""):
            assert time.monotonic() < deadline, (tmp_path / "worker.log").read_text()
            time.sleep(0.3)
        worker = int(pid_file.read_text())
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 30
        while Path(f"/proc/{worker}").exists() and Path(f"/proc/{worker}/stat").read_text().split()[2] != "Z":
            assert time.monotonic() < deadline, "the orphaned worker is still running"
            time.sleep(0.3)
        assert "is gone; this ingest worker stops" in (tmp_path / "worker.log").read_text()
    finally:
        router.terminate()
        router.wait(30)
