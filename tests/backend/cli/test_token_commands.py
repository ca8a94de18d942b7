"""``adhesion token create|list|revoke`` as a user runs them."""

from __future__ import annotations

import os
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

from sqlalchemy import create_engine, text

from ..ports import free_port
from .runner import ADHESION, assert_one_line_error, run_adhesion


def test_create_prints_the_secret_once_list_never_shows_it_revoke_marks_it(sqlite_url: str, tmp_path: Path) -> None:
    env = {"ADHESION_DATABASE_URL": sqlite_url}
    assert run_adhesion("db", "upgrade", cwd=tmp_path, env=env).returncode == 0
    created = run_adhesion("token", "create", "--name", "timetabling", "--scope", "read", "--expires-days", "90", cwd=tmp_path, env=env)
    assert created.returncode == 0, created.stderr
    secret, note = created.stdout.strip().splitlines()
    assert secret.startswith("adh_") and len(secret) >= 40 and "shown only now" in note and "expires" in note
    admin = run_adhesion("token", "create", "--name", "ops", "--scope", "admin", cwd=tmp_path, env=env)
    assert admin.returncode == 0 and "admin read" in admin.stdout

    listed = run_adhesion("token", "list", cwd=tmp_path, env=env)
    assert listed.returncode == 0
    rows = {line.split()[0]: line for line in listed.stdout.splitlines()[1:]}
    assert set(rows) == {"timetabling", "ops"} and " valid " in rows["timetabling"]
    assert secret not in listed.stdout

    revoked = run_adhesion("token", "revoke", "timetabling", cwd=tmp_path, env=env)
    assert revoked.returncode == 0 and "revoked" in revoked.stdout
    after = run_adhesion("token", "list", cwd=tmp_path, env=env).stdout
    assert " revoked " in next(line for line in after.splitlines() if line.startswith("timetabling"))

    engine = create_engine(sqlite_url)
    try:
        with engine.connect() as connection:
            stored = repr(connection.execute(text("SELECT * FROM api_tokens")).all())
    finally:
        engine.dispose()
    assert secret not in stored and "timetabling" in stored


def test_token_commands_fail_with_one_line(sqlite_url: str, tmp_path: Path) -> None:
    env = {"ADHESION_DATABASE_URL": sqlite_url}
    assert_one_line_error(run_adhesion("token", "list", cwd=tmp_path, env=env), "adhesion db upgrade")  # not migrated
    assert run_adhesion("db", "upgrade", cwd=tmp_path, env=env).returncode == 0
    assert_one_line_error(run_adhesion("token", "create", "--name", "x", "--scope", "write", cwd=tmp_path, env=env), "invalid choice")
    assert_one_line_error(run_adhesion("token", "create", "--scope", "read", cwd=tmp_path, env=env), "--name")
    assert_one_line_error(run_adhesion("token", "create", "--name", "bad name", "--scope", "read", cwd=tmp_path, env=env), "token name")
    assert_one_line_error(run_adhesion("token", "create", "--name", "x", "--scope", "read", "--expires-days", "-1", cwd=tmp_path, env=env),
                          "expiry")
    assert run_adhesion("token", "create", "--name", "x", "--scope", "read", cwd=tmp_path, env=env).returncode == 0
    assert_one_line_error(run_adhesion("token", "create", "--name", "x", "--scope", "admin", cwd=tmp_path, env=env), "exists already")
    assert_one_line_error(run_adhesion("token", "revoke", "nobody", cwd=tmp_path, env=env), "no token named 'nobody'")


def _get(url: str, token: str | None = None) -> int:
    request = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code


def test_serve_on_every_address_without_tokens_refuses_api_calls_and_says_so(tmp_path: Path) -> None:
    assert run_adhesion("db", "upgrade", cwd=tmp_path).returncode == 0
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    server = subprocess.Popen([str(ADHESION), "serve", "--host", "0.0.0.0", "--port", str(port), "--no-ingest"],
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while not (_listening(port) and _get(f"{base}/healthz") == 200):
            assert server.poll() is None, server.communicate()[1]
            assert time.monotonic() < deadline, "server did not answer within 60 s"
            time.sleep(0.3)
        assert _get(f"{base}/api/v1/network/segments") == 401
        created = run_adhesion("token", "create", "--name", "map", "--scope", "read", cwd=tmp_path)
        secret = created.stdout.splitlines()[0]
        assert _get(f"{base}/api/v1/network/segments", secret) == 200  # taken at once, no restart
        assert _get(f"{base}/api/v1/network/segments", secret + "x") == 401
    finally:
        server.terminate()
        _, stderr = server.communicate(timeout=20)
    notice = next(line for line in stderr.splitlines() if line.startswith("adhesion: "))
    assert "requires tokens and none is active" in notice, stderr


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False
