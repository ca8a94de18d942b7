"""``adhesion fleet --backfill DAYS`` as a user runs it: success with a cached library, and its one-line errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from backend.fleet.backfill.library import LibrarySpec, cache_path

from ..cli.runner import assert_one_line_error, run_adhesion

DEMO_NETWORK = Path(__file__).resolve().parents[3] / "backend" / "data" / "demo_network.geojson"


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    return tmp_path


def env_for(workdir: Path) -> dict[str, str]:
    return {"ADHESION_DATABASE_URL": f"sqlite:///{workdir / 'adhesion.db'}", "XDG_CACHE_HOME": str(workdir / "cache")}


@pytest.mark.parametrize(("args", "fragment"), [
    (["--backfill", "0"], "--backfill DAYS must be between 1 and 400 (got 0)"),
    (["--backfill", "401"], "--backfill DAYS must be between 1 and 400"),
    (["--backfill", "ten"], "argument --backfill: invalid int value: 'ten'"),
    (["--backfill", "3", "--duration", "5"], "does not combine with --duration"),
    (["--backfill", "3", "--workers", "0"], "--workers must be between 1 and 64"),
])
def test_bad_arguments_are_one_line(workdir: Path, args: list[str], fragment: str) -> None:
    assert_one_line_error(run_adhesion("fleet", "--vehicles", "2", *args, cwd=workdir, env=env_for(workdir)), fragment)


def test_an_unmigrated_database_is_refused(workdir: Path) -> None:
    result = run_adhesion("fleet", "--vehicles", "2", "--backfill", "2", cwd=workdir, env=env_for(workdir))
    assert_one_line_error(result, "run 'adhesion db upgrade' first")


def test_backfill_then_rerun(workdir: Path, library_file: Path) -> None:
    env = env_for(workdir)
    assert run_adhesion("db", "upgrade", cwd=workdir, env=env).returncode == 0
    # Refused before any template is built (no library in the folder yet).
    assert_one_line_error(run_adhesion("fleet", "--vehicles", "2", "--backfill", "2", "--library-dir", str(workdir / "lib"), "--workers", "1",
                                       cwd=workdir, env=env, timeout=120), "no segments on line", "adhesion network import")
    assert not (workdir / "lib").exists()
    assert run_adhesion("network", "import", str(DEMO_NETWORK), cwd=workdir, env=env).returncode == 0
    # A library in the cache under the default spec's name stands in for the 72-run build.
    target = cache_path(LibrarySpec(), workdir / "lib")
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(library_file, target)
    first = run_adhesion("fleet", "--vehicles", "2", "--backfill", "2", "--library-dir", str(workdir / "lib"), "--workers", "1",
                         cwd=workdir, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    assert "templates: cached" in first.stdout
    summary = first.stdout.strip().splitlines()[-1]
    assert summary.startswith("backfilled 2 days (") and "for 2 vehicles" in summary and "0 days skipped" in summary
    again = run_adhesion("fleet", "--vehicles", "2", "--backfill", "2", "--library-dir", str(workdir / "lib"), "--workers", "1",
                         cwd=workdir, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert again.stdout.count("already has data, skipped") == 2
    assert "backfilled 0 days" in again.stdout and "2 days skipped" in again.stdout
