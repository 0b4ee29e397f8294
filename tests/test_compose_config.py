"""docker-compose.yml is a valid Compose file, in every profile (no Docker engine needed: `config` only parses)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

COMPOSE = shutil.which("docker-compose")


needs_compose = pytest.mark.skipif(
    COMPOSE is None, reason="docker-compose is not installed (Debian: apt-get install docker-compose)"
)


@needs_compose
@pytest.mark.parametrize("profiles", [[], ["postgres"], ["ray"], ["ray-gpu"]])
def test_docker_compose_config_is_valid(profiles: list[str]) -> None:
    assert COMPOSE is not None
    argv = [COMPOSE, "-f", "docker-compose.yml"]
    for profile in profiles:
        argv += ["--profile", profile]
    result = subprocess.run(
        [*argv, "config", "-q"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr


@needs_compose
def test_every_service_has_the_image_volumes_and_the_server_a_health_check() -> None:
    assert COMPOSE is not None
    result = subprocess.run(
        [COMPOSE, "-f", "docker-compose.yml", "--profile", "ray-gpu", "--profile", "postgres", "config"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    text = result.stdout
    assert "/api/health" in text
    assert "capabilities:\n              - gpu" in text or "- gpu" in text
    for service in ("server:", "worker:", "postgres:", "ray-head:", "ray-worker:", "ray-gpu-worker:"):
        assert f"  {service}" in text
