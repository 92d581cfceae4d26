"""docker/compose.secure.yaml: generated from swarmspec, and every container finds what it is
told to read among the secrets it mounts, read-only, and nothing more than it needs.

The secrets are made as the file's header says (`keys init --config-root /secrets --listen
0.0.0.0:7447 --connect router:7447`), then each service's mounts are resolved against them.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path, PurePosixPath

import pytest

from groundstation.keys import Endpoint, SecretsLayout, SwarmSecretsSpec, init_secrets
from groundstation.swarmspec import COMPOSE_SECRETS_ROOT, demo_compose

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker" / "compose.secure.yaml"
N = 11

yaml = pytest.importorskip("yaml", reason="PyYAML is not installed")


def test_secure_compose_file_is_what_swarmspec_renders():
    assert COMPOSE.read_text() == demo_compose(secure=True), (
        "docker/compose.secure.yaml is out of date: "
        "python -m groundstation.swarmspec --secure > docker/compose.secure.yaml")


@pytest.fixture(scope="module")
def host_secrets(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("docker") / "secrets"
    init_secrets(root, SwarmSecretsSpec(
        vehicles=N, swarm="default", config_root=COMPOSE_SECRETS_ROOT,
        listen=Endpoint("0.0.0.0", 7447), connect=Endpoint("router", 7447)))
    return root


def _mounts(service: dict, host_secrets: Path) -> dict[PurePosixPath, Path]:
    """container path -> host path of a service's secrets mounts (all read-only)."""
    mounts = {}
    for volume in service.get("volumes", []):
        host, container, *mode = volume.split(":")
        if not container.startswith(str(COMPOSE_SECRETS_ROOT)):
            continue
        assert mode == ["ro"], volume
        assert host.startswith("./secrets/"), volume
        mounts[PurePosixPath(container)] = host_secrets / host.removeprefix("./secrets/")
    return mounts


def _visible(path: str, mounts: dict[PurePosixPath, Path]) -> Path | None:
    """The host file a container sees at ``path``, if one of the mounts covers it."""
    p = PurePosixPath(path)
    for container, host in mounts.items():
        if p == container or container in p.parents:
            return host / p.relative_to(container)
    return None


def _config_paths(config_file: Path) -> list[str]:
    """Every secrets path a Zenoh config made by `keys init` names."""
    text = "".join(line for line in config_file.read_text().splitlines(keepends=True)
                   if not line.lstrip().startswith("//"))
    found = []

    def walk(node) -> None:
        if isinstance(node, dict):
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)
        elif isinstance(node, str) and node.startswith(str(COMPOSE_SECRETS_ROOT) + "/"):
            found.append(node)

    walk(json.loads(text))
    return found


def test_every_container_finds_its_secrets_and_only_its_own(host_secrets):
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    assert set(services) == {"router", "groundstation", *(f"vehicle-{i}" for i in range(1, N + 1)),
                             *(f"agent-{i}" for i in range(1, N + 1))}
    for name, service in services.items():
        mounts = _mounts(service, host_secrets)
        assert mounts, f"{name} mounts no secrets"
        assert all(host.exists() for host in mounts.values()), (name, mounts)
        # the CA's key signs new identities: no container gets it
        assert not any(host == host_secrets or host.name == "ca.key" for host in mounts.values())
        argv = [*service["command"], *service.get("healthcheck", {}).get("test", [])]
        named = [a for a in argv if a.startswith(str(COMPOSE_SECRETS_ROOT))]
        assert named, f"{name} is told of no secrets"
        if str(COMPOSE_SECRETS_ROOT) in named:  # `up --secrets DIR`: what it and its recorder read
            seen = SecretsLayout(COMPOSE_SECRETS_ROOT)
            named.remove(str(COMPOSE_SECRETS_ROOT))
            named += [str(seen.manifest), str(seen.groundstation_config),
                      *(str(seen.signing_key(i)) for i in range(1, N + 1))]
        for path in named:
            host = _visible(path, mounts)
            assert host is not None and host.exists(), f"{name}: {path} is not mounted"
            configs = [host] if host.suffix == ".json5" else []
            for config in configs:
                for inner in _config_paths(config):
                    seen = _visible(inner, mounts)
                    assert seen is not None and seen.is_file(), f"{name}: {config.name} names {inner}"
    for i in range(1, N + 1):
        for role in ("agent", "vehicle"):
            hosts = _mounts(services[f"{role}-{i}"], host_secrets).values()
            others = {f"uav-{j}" for j in range(1, N + 1)} - {f"uav-{i}"}
            assert not any(part in others or part.removesuffix(".key") in others
                           for host in hosts for part in host.relative_to(host_secrets).parts)
    assert "--secrets" in services["groundstation"]["command"]


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed")
def test_docker_compose_accepts_the_secure_file():
    done = subprocess.run(["docker-compose", "-f", COMPOSE.name, "config", "-q"], cwd=COMPOSE.parent,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
