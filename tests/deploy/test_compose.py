"""docker-compose.yml checked against the code it runs: Docker cannot run here, so every service's
command must parse with the real ``adhesion`` parser, every ``ADHESION_*`` variable must be a
setting that validates, and every file, volume and dependency it names must exist."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from backend.cli.main import build_parser
from backend.core.config import Settings

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
LONG_RUNNING = {"zenohd", "postgres", "api", "ingest"}
ONE_SHOT = {"migrate"}


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))


def _adhesion_commands(service: dict[str, Any]) -> list[list[str]]:
    """The ``adhesion`` argument vectors a service of our image runs (entrypoint ``adhesion``)."""
    entrypoint = service.get("entrypoint")
    if entrypoint is None:
        return [list(service.get("command", []))]
    assert entrypoint[:2] == ["sh", "-c"], f"unexpected entrypoint {entrypoint}"
    commands = [shlex.split(part) for part in entrypoint[2].split("&&")]
    assert all(argv[0] == "adhesion" for argv in commands), commands
    return [argv[1:] for argv in commands]


def _our_services(compose: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {name: svc for name, svc in compose["services"].items() if svc.get("build") == "."}


def test_the_topology_is_complete(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert {"zenohd", "postgres", "migrate", "api", "ingest", "fleet"} <= set(services)
    assert services["zenohd"]["image"].startswith("eclipse/zenoh:")
    assert "postgis" in services["postgres"]["image"]
    for name in LONG_RUNNING:
        assert "healthcheck" in services[name], f"{name} has no health check"
        assert services[name]["healthcheck"]["test"][0] in {"CMD", "CMD-SHELL"}


def test_every_command_parses_with_the_real_cli(compose: dict[str, Any]) -> None:
    parser = build_parser()
    checked = 0
    for name, service in _our_services(compose).items():
        for argv in _adhesion_commands(service):
            args = parser.parse_args(argv)  # raises CliError (one line) on an unknown option
            assert callable(args.handler), name
            checked += 1
    assert checked >= 5


def test_network_file_named_by_the_migration_job_is_in_the_image(compose: dict[str, Any]) -> None:
    (argv,) = [a for a in _adhesion_commands(compose["services"]["migrate"]) if a[:2] == ["network", "import"]]
    assert (ROOT / argv[2]).is_file()


def test_every_variable_is_a_setting_that_validates(compose: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    fields = set(Settings.model_fields)
    for name, service in _our_services(compose).items():
        environment = service.get("environment", {})
        assert environment, f"{name} has no environment"
        for key, value in environment.items():
            assert key.startswith("ADHESION_"), key
            field = key.removeprefix("ADHESION_").lower()
            assert field in fields, f"{name}: {key} is not a setting"
            monkeypatch.setenv(key, str(value))
        Settings(_env_file=None)  # type: ignore[call-arg]
        for key in environment:
            monkeypatch.delenv(key)


def test_the_router_is_the_secured_config_and_clients_use_their_own(compose: dict[str, Any]) -> None:
    router = compose["services"]["zenohd"]
    source, target = router["volumes"][0].split(":")[:2]
    config_file = ROOT / source / "router.json5"
    assert router["working_dir"] == target  # zenohd reads relative paths from its working directory
    assert router["command"] == ["-c", f"{target}/router.json5"]
    config = zenoh.Config.from_file(str(config_file))  # the same json5 zenohd reads
    assert config.get_json("access_control/enabled") == "true"
    assert config.get_json("access_control/default_permission") == '"deny"'
    (endpoint,) = json.loads(config.get_json("listen/endpoints"))
    assert endpoint.startswith("tls/")
    port = endpoint.rsplit(":", 1)[1]
    assert f"{port}:{port}" in router["ports"]
    # No plain-TCP endpoint may override the clients' TLS configs.
    assert "ADHESION_ZENOH_CONNECT" not in compose["x-adhesion-env"]
    ingest = compose["services"]["ingest"]
    mounts = dict(volume.split(":")[:2][::-1] for volume in ingest["volumes"])
    client_config = Path(ingest["environment"]["ADHESION_ZENOH_CONFIG"])
    assert str(client_config.parent) in mounts
    fleet = compose["services"]["fleet"]
    assert fleet["command"][fleet["command"].index("--config") + 1] in {v.split(":")[1] for v in fleet["volumes"]}


def test_volumes_and_dependencies_exist(compose: dict[str, Any]) -> None:
    services = compose["services"]
    declared = set(compose.get("volumes", {}))
    for name, service in services.items():
        for volume in service.get("volumes", []):
            source = volume.split(":")[0]
            if source.startswith("./deploy/zenoh/clients"):
                continue  # written by `adhesion zenoh-config` (secrets, git-ignored)
            if source.startswith("."):
                assert (ROOT / source).exists(), f"{name}: {source} missing"
            else:
                assert source in declared, f"{name}: volume {source} not declared"
        for dependency, spec in service.get("depends_on", {}).items():
            assert dependency in services, f"{name} depends on unknown {dependency}"
            condition = spec["condition"]
            assert condition in {"service_healthy", "service_started", "service_completed_successfully"}
            if condition == "service_healthy":
                assert "healthcheck" in services[dependency], f"{dependency} has no health check"
            if condition == "service_completed_successfully":
                assert dependency in ONE_SHOT
    assert "pgdata" in declared


def test_dockerfile_copies_what_exists_and_runs_adhesion() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text(encoding="utf-8").splitlines()
    copies = [line.split()[1:-1] for line in dockerfile if line.startswith("COPY ")]
    for sources in copies:
        for source in sources:
            assert (ROOT / source).exists(), source
    assert 'ENTRYPOINT ["adhesion"]' in dockerfile
