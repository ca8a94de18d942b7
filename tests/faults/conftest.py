"""Fixtures of the fault tests: the prerecorded runs, a rig on a fresh database, a private PostgreSQL cluster."""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from ..backend.ports import free_port
from .harness import Rig, prepare_database, prerecorded_runs


@pytest.fixture(scope="session")
def runs_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the fleet's prerecorded runs are simulated once for the whole session."""
    folder = tmp_path_factory.mktemp("prerecorded")
    prerecorded_runs(folder)  # here, not in scenarios running side by side (they would write the same files)
    return folder


@pytest.fixture
def sqlite_rigs(tmp_path: Path) -> Iterator[Callable[[str], Rig]]:
    """Makes rigs on fresh SQLite files (several, for faults run side by side); all closed at the end."""
    rigs: list[Rig] = []

    def make(name: str) -> Rig:
        folder = tmp_path / name
        folder.mkdir()
        url = f"sqlite:///{folder / 'adhesion.db'}"
        prepare_database(url)
        rigs.append(Rig(url, folder))
        return rigs[-1]

    try:
        yield make
    finally:
        for rig in rigs:
            rig.close()


@pytest.fixture
def sqlite_rig(sqlite_rigs: Callable[[str], Rig]) -> Rig:
    return sqlite_rigs("rig")


def _unavailable(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"the PostgreSQL fault test needs initdb and pg_ctl under CI=true: {reason}")
    pytest.skip(f"no PostgreSQL binaries for a private cluster: {reason}")


class PrivatePostgres:
    """A PostgreSQL cluster of the test's own (initdb in a temporary folder, its own port).

    Only this cluster is ever stopped: the machine's shared server is never touched. As root,
    the server programs run as the ``postgres`` user (PostgreSQL refuses to run as root).
    """

    def __init__(self, bindir: Path, root: Path, as_user: list[str]) -> None:
        self.bindir = bindir
        self.root = root
        self.data = root / "data"
        self.port = free_port()
        self._as_user = as_user
        self.url = f"postgresql://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, program: str, *args: str, timeout: float = 120.0) -> None:
        done = subprocess.run([*self._as_user, str(self.bindir / program), *args], capture_output=True, text=True, timeout=timeout,
                              check=False)
        assert done.returncode == 0, f"{program} {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"

    def init(self) -> None:
        self._run("initdb", "-D", str(self.data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync", "--no-instructions")

    def start(self) -> None:
        options = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50"
        self._run("pg_ctl", "-D", str(self.data), "-l", str(self.root / "server.log"), "-o", options, "-w", "-t", "60", "start")

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "-t", "60", "stop")

    def running(self) -> bool:
        return (self.data / "postmaster.pid").exists()


@pytest.fixture
def private_postgres() -> Iterator[PrivatePostgres]:
    bindirs = sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name) if Path(p).parent.name.isdigit() else 0)
    found = shutil.which("initdb")
    bindir = Path(bindirs[-1]) if bindirs else (Path(found).parent if found else None)
    if bindir is None or not (bindir / "pg_ctl").exists():
        _unavailable("initdb/pg_ctl not found under /usr/lib/postgresql/*/bin or on PATH")
    as_user: list[str] = []
    root = Path(tempfile.mkdtemp(prefix="adhesion-faults-pg-"))
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            _unavailable("running as root without runuser to start the server as postgres")
        try:
            shutil.chown(root, "postgres", "postgres")
        except (LookupError, PermissionError) as exc:
            shutil.rmtree(root, ignore_errors=True)
            _unavailable(f"cannot hand the cluster folder to the postgres user: {exc}")
        as_user = ["runuser", "-u", "postgres", "--"]
    cluster = PrivatePostgres(bindir, root, as_user)  # type: ignore[arg-type]
    try:
        cluster.init()
        cluster.start()
        yield cluster
    finally:
        if cluster.running():
            try:
                cluster.stop()
            except AssertionError:
                pass
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def postgres_rig(private_postgres: PrivatePostgres, tmp_path: Path) -> Iterator[tuple[Rig, PrivatePostgres]]:
    prepare_database(private_postgres.url)
    rig = Rig(private_postgres.url, tmp_path)
    try:
        yield rig, private_postgres
    finally:
        rig.close()
