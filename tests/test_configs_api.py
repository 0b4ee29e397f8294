"""GET /api/configs: the repository's example configs, listed and read by name, and nothing outside the folder."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient

from rl.config import RunConfig
from server.routers.configs import configs_dir
from server.services.configs import REPO_CONFIGS

# The run configs kept there (each names its algo); other YAML there, like a sweep spec, is not one.
RUN_CONFIGS = sorted(p.name for p in REPO_CONFIGS.glob("*.yaml") if "algo" in yaml.safe_load(p.read_text()))


def test_every_repository_config_is_listed_with_its_algo_env_and_comment(client: TestClient) -> None:
    listed = {c["name"]: c for c in client.get("/api/configs").json()["configs"]}
    assert set(listed) == set(RUN_CONFIGS)
    sac = listed["pendulum_sac.yaml"]
    assert (sac["algo"], sac["env_id"]) == ("sac", "Pendulum-v1")
    assert sac["description"].startswith("SAC on Pendulum-v1, tuned for training wall time")


def test_a_config_comes_as_written_and_as_the_mapping_it_holds(client: TestClient) -> None:
    answer = client.get("/api/configs/pendulum_sac.yaml")
    assert answer.status_code == 200, answer.text
    body = answer.json()
    text = (REPO_CONFIGS / "pendulum_sac.yaml").read_text()
    assert body["text"] == text  # comments kept, for the editor
    assert body["config"] == yaml.safe_load(text)
    assert body["config"]["sac"]["batch_size"] == 512  # the tuned value, not the schema's default


@pytest.mark.parametrize("name", RUN_CONFIGS)
def test_each_listed_config_is_a_valid_run_config(client: TestClient, name: str) -> None:
    RunConfig.model_validate(client.get(f"/api/configs/{name}").json()["config"])


@pytest.mark.parametrize(
    "name",
    [
        ".env",
        "%2e%2e",
        "..%2Fpyproject.toml",
        "%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
        "pyproject.toml",
        "a%00.yaml",
        "pendulum_sac.yaml%2F..",
        "..%5Cpendulum_sac.yaml",
        "%20pendulum_sac.yaml",
        "nope.yaml",
    ],
)
def test_a_name_that_is_not_a_listed_config_is_a_4xx_that_reads_nothing(
    client: TestClient, name: str
) -> None:
    answer = client.get(f"/api/configs/{name}")
    assert answer.status_code in (404, 422), answer.text
    assert "[tool" not in answer.text
    assert "root:" not in answer.text


@pytest.fixture
def folder(client: TestClient, tmp_path: Path) -> Iterator[Path]:
    """The configs endpoint pointed at an empty folder of the test's own."""
    directory = tmp_path / "configs"
    directory.mkdir()
    client.app.dependency_overrides[configs_dir] = lambda: directory  # type: ignore[attr-defined]
    yield directory
    client.app.dependency_overrides.clear()  # type: ignore[attr-defined]


def test_a_symlink_out_of_the_folder_is_not_served(client: TestClient, folder: Path, tmp_path: Path) -> None:
    secret = tmp_path / "secret.yaml"
    secret.write_text("token: hunter2\n")
    (folder / "leak.yaml").symlink_to(secret)
    (folder / "ok.yaml").write_text("algo: sac\n")
    assert [c["name"] for c in client.get("/api/configs").json()["configs"]] == ["ok.yaml"]
    answer = client.get("/api/configs/leak.yaml")
    assert answer.status_code == 404
    assert "hunter2" not in answer.text


def test_yaml_that_is_not_a_run_config_is_not_listed(client: TestClient, folder: Path) -> None:
    (folder / "run.yaml").write_text("algo: sac\n")
    (folder / "sweep.yaml").write_text("base: run.yaml\nparameters: {sac.batch_size: {values: [64, 256]}}\n")
    assert [c["name"] for c in client.get("/api/configs").json()["configs"]] == ["run.yaml"]
    assert (
        client.get("/api/configs/sweep.yaml").json()["config"]["base"] == "run.yaml"
    )  # still readable by name


def test_a_config_that_is_not_yaml_is_a_422_naming_the_file(client: TestClient, folder: Path) -> None:
    (folder / "broken.yaml").write_text("algo: [sac\n")
    (folder / "list.yaml").write_text("- 1\n- 2\n")
    assert client.get("/api/configs").json()["configs"] == []  # left out of the list
    broken = client.get("/api/configs/broken.yaml")
    assert broken.status_code == 422
    assert "broken.yaml is not valid YAML" in broken.text
    listed = client.get("/api/configs/list.yaml")
    assert listed.status_code == 422
    assert "not a mapping" in listed.text


def test_no_configs_folder_lists_none(client: TestClient, folder: Path) -> None:
    folder.rmdir()
    assert client.get("/api/configs").json() == {"configs": []}
    assert client.get("/api/configs/pendulum_sac.yaml").status_code == 404
