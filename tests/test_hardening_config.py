"""Submitted run configs are bounded, import only allowed modules and name assets the workers have.

Issue 12: item 6 (`env.id: "os:system"` was accepted, so a worker would import any module), item 7 (configs
no machine could run were accepted with 201; a ManiSkill task whose assets are missing was queued to fail),
and the JSON-nesting part of item 11 (a body nested 100,000 deep was a 500). Every refusal is a 422 that
names the field, and nothing is stored.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi.testclient import TestClient

from rl.config import RunConfig, load_config
from rl.env_catalog import MANISKILL_ASSET_PATHS, MANISKILL_TASKS
from server.app import create_app
from server.services import jobs as jobs_service
from server.settings import Settings
from tests.conftest import TEST_TOKEN

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CONFIG: dict[str, Any] = {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 2000}
AUTH = {"Authorization": f"Bearer {TEST_TOKEN}"}


def stored(client: TestClient) -> tuple[int, int]:
    return client.get("/api/runs").json()["total"], client.get("/api/jobs").json()["total"]


def submit(client: TestClient, config: dict[str, Any]) -> Any:
    return client.post("/api/jobs", json={"config": config}, headers=AUTH)


def locs(response: Any) -> list[list[Any]]:
    return [err["loc"] for err in response.json()["detail"]]


@pytest.fixture
def make_client(tmp_path: Path) -> Iterator[Any]:
    """Clients on apps with extra settings (each its own data dir); closed at teardown."""
    opened: list[TestClient] = []

    def make(**settings: Any) -> TestClient:
        app = create_app(
            Settings(
                data_dir=tmp_path / f"data{len(opened)}", token=TEST_TOKEN, reaper_interval_s=3600, **settings
            )
        )
        client = TestClient(app)
        client.__enter__()
        opened.append(client)
        return client

    yield make
    for client in opened:
        client.__exit__(None, None, None)


def test_every_example_config_validates() -> None:
    # sweep_*.yaml are sweep specs, not run configs (tests/test_sweep_spec.py validates them)
    paths = sorted(p for p in CONFIGS.glob("*.yaml") if not p.name.startswith("sweep_"))
    assert len(paths) >= 10
    for path in paths:
        load_config(path)
    gpu = load_config(CONFIGS / "pushcube_ppo.yaml")
    assert gpu.env.num_envs == 4096
    assert gpu.algo_config.hidden_sizes == [256, 256, 256]


def test_large_but_real_settings_still_validate() -> None:
    RunConfig.model_validate(
        {
            **CONFIG,
            "env": {"id": "Pendulum-v1", "num_envs": 4096},
            "total_timesteps": 10**10,
            "seed": 2**31 - 1,
            "torch_threads": 64,
            "sac": {
                "batch_size": 8192,
                "buffer_size": 10**7,
                "hidden_sizes": [4096, 4096, 4096],
                "q_lr": 1.0,
            },
            "eval": {"episodes": 1000},
            "tags": ["t" * 100] * 100,
        }
    )


@pytest.mark.parametrize(
    ("patch", "loc"),
    [
        ({"sac": {"batch_size": 10**12}}, ["body", "config", "sac", "batch_size"]),
        ({"sac": {"buffer_size": 10**12}}, ["body", "config", "sac", "buffer_size"]),
        ({"sac": {"hidden_sizes": [10**9, 10**9]}}, ["body", "config", "sac", "hidden_sizes", 0]),
        ({"sac": {"hidden_sizes": [65536, 65536]}}, ["body", "config", "sac", "hidden_sizes"]),
        ({"sac": {"hidden_sizes": [8] * 17}}, ["body", "config", "sac", "hidden_sizes"]),
        ({"sac": {"q_lr": 2.0}}, ["body", "config", "sac", "q_lr"]),
        ({"sac": {"q_lr": "Infinity"}}, ["body", "config", "sac", "q_lr"]),
        ({"sac": {"gamma": "NaN"}}, ["body", "config", "sac", "gamma"]),
        ({"sac": {"target_entropy": "-Infinity"}}, ["body", "config", "sac", "target_entropy"]),
        ({"eval": {"episodes": 10**9}}, ["body", "config", "eval", "episodes"]),
        ({"torch_threads": 10**6}, ["body", "config", "torch_threads"]),
        ({"total_timesteps": 10**13}, ["body", "config", "total_timesteps"]),
        ({"seed": 2**31}, ["body", "config", "seed"]),
        ({"tags": [f"t{i}" for i in range(10_000)]}, ["body", "config", "tags"]),
        ({"tags": ["x" * 1_000_000]}, ["body", "config", "tags", 0]),
        ({"tags": [""]}, ["body", "config", "tags", 0]),
        (
            {"collapse": {"webhooks": ["http://example.com/"] * 21}},
            ["body", "config", "collapse", "webhooks"],
        ),
        (
            {"env": {"id": "Pendulum-v1", "kwargs": {"a": [[[[0]]]] * 3000}}},
            ["body", "config", "env", "kwargs"],
        ),
        (
            {"algo": "ppo", "env": {"id": "Pendulum-v1", "num_envs": 65536}, "ppo": {"num_steps": 4096}},
            ["body", "config", "ppo"],
        ),
    ],
)
def test_unbounded_configs_are_a_422_naming_the_field(
    client: TestClient, patch: dict[str, Any], loc: list[Any]
) -> None:
    r = submit(client, {**CONFIG, **patch})
    assert r.status_code == 422, r.text[:300]
    assert loc in locs(r), r.text[:500]
    assert len(r.content) < 10_000  # the answer does not echo a megabyte back
    assert stored(client) == (0, 0)


def test_a_literal_infinity_token_is_a_422(client: TestClient) -> None:
    body = '{"config": {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 2000, "sac": {"q_lr": Infinity}}}'
    r = client.post("/api/jobs", content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert ["body", "config", "sac", "q_lr"] in locs(r), r.text
    assert stored(client) == (0, 0)


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        (
            "/api/jobs",
            '{"config": {"algo": "sac", "env": {"id": "Pendulum-v1", "kwargs": {"a": ' + nested(40) + "}}, "
            '"total_timesteps": 2000}}',
            ["body", "config", "env", "kwargs"],
        ),
        ("/api/jobs", '{"config": {"env": ' + nested(100_000) + "}}", ["body"]),
        ("/api/runs", '{"project": "p", "config": {"a": ' + nested(100) + "}}", ["body", "config"]),
        ("/api/runs", '{"project": "p", "config": {"a": ' + nested(100_000) + "}}", ["body"]),
        ("/api/runs/1/metrics", '{"keys": ' + nested(100_000) + "}", ["body"]),
        ("/api/runs/1/finish", '{"summary": {"a": ' + nested(500) + "}}", ["body", "summary"]),
        ("/ui/parse-config", '{"text": ' + nested(100_000) + "}", ["body"]),
    ],
)
def test_deeply_nested_json_is_a_422_not_a_500(
    client: TestClient, path: str, body: str, loc: list[Any]
) -> None:
    if path.startswith("/api/runs/1/"):
        assert client.post("/api/runs", json={"project": "p"}, headers=AUTH).status_code == 201
    before = stored(client)
    r = client.post(path, content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text[:300]
    assert loc in locs(r), r.text[:300]
    assert stored(client) == before


@pytest.mark.parametrize(
    "env_id", ["os:system", "subprocess:Popen-v0", "antigravity:Fly-v0", "gymnasiumx:Foo-v0"]
)
def test_an_env_id_importing_an_unlisted_module_is_refused(client: TestClient, env_id: str) -> None:
    r = submit(client, {**CONFIG, "env": {"id": env_id}})
    assert r.status_code == 422, r.text
    assert ["body", "config", "env", "id"] in locs(r)
    assert "does not allow" in r.text
    assert "CANARY_ENV_MODULES" in r.text
    assert stored(client) == (0, 0)


def test_gymnasium_and_maniskill_modules_are_allowed(client: TestClient) -> None:
    for env_id in ("gymnasium.envs.classic_control:CartPole-v1", "mani_skill.envs:PickCube-v1"):
        r = submit(client, {**CONFIG, "env": {"id": env_id}})
        assert r.status_code == 201, (env_id, r.text)


def test_a_module_the_settings_allow_is_accepted(make_client: Any) -> None:
    client = make_client(env_modules=["my_lab_envs"])
    assert submit(client, {**CONFIG, "env": {"id": "my_lab_envs.arm:Reach-v0"}}).status_code == 201
    assert submit(client, {**CONFIG, "env": {"id": "my_lab_envsx:Reach-v0"}}).status_code == 422


def test_an_installed_gymnasium_plugin_is_allowed(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    plugin = SimpleNamespace(module="lab_plugin.registration", value="lab_plugin.registration:register")
    monkeypatch.setattr(
        jobs_service, "entry_points", lambda group: [plugin] if group == "gymnasium.envs" else []
    )
    assert submit(client, {**CONFIG, "env": {"id": "lab_plugin.envs:Reach-v0"}}).status_code == 201


def test_a_maniskill_task_without_its_assets_is_refused_at_submission(
    make_client: Any, tmp_path: Path
) -> None:
    data = tmp_path / "maniskill-data"
    client = make_client(maniskill_asset_dir=data)
    config = {**CONFIG, "env": {"id": "PickSingleYCB-v1"}}
    r = submit(client, config)
    assert r.status_code == 422, r.text
    assert ["body", "config", "env", "id"] in locs(r), r.text
    assert "'ycb'" in r.text
    assert "download_asset ycb" in r.text
    assert stored(client) == (0, 0)
    assert submit(client, {**CONFIG, "env": {"id": "PickCube-v1"}}).status_code == 201  # bundles its assets
    (data / MANISKILL_ASSET_PATHS["ycb"]).mkdir(parents=True)
    assert submit(client, config).status_code == 201


def test_the_asset_check_can_be_turned_off(make_client: Any, tmp_path: Path) -> None:
    client = make_client(maniskill_asset_dir=tmp_path / "empty", maniskill_asset_check=False)
    assert submit(client, {**CONFIG, "env": {"id": "PickSingleYCB-v1"}}).status_code == 201


def test_every_maniskill_asset_has_a_path_to_check() -> None:
    needed = {asset for assets in MANISKILL_TASKS.values() for asset in assets}
    assert needed <= set(MANISKILL_ASSET_PATHS), needed - set(MANISKILL_ASSET_PATHS)


def test_the_asset_paths_agree_with_maniskill() -> None:
    assets = pytest.importorskip("mani_skill.utils.assets")
    from mani_skill import ASSET_DIR

    for asset, relative in MANISKILL_ASSET_PATHS.items():
        if asset in assets.DATA_GROUPS:
            sources = assets.expand_data_group_into_individual_data_source_ids(asset)
        else:
            sources = [asset]
        for source in sources:
            target = Path(assets.DATA_SOURCES[source].output_dir) / assets.DATA_SOURCES[source].target_path
            assert target == ASSET_DIR / relative or (ASSET_DIR / relative) in target.parents, (asset, target)


def test_the_schema_says_the_bounds(client: TestClient) -> None:
    schema = client.get("/api/schema/run-config").json()
    sac = schema["$defs"]["SACConfig"]["properties"]
    assert sac["batch_size"]["maximum"] == 2**20
    assert json.dumps(schema).count('"maximum"') > 20
