"""SAC's replay size checked against what the run asks of it (issue 16's review of the GPU config).

A buffer smaller than learning_starts overwrites its own warm-up before the first update: refused with the
two numbers. A ring of under three episodes per env is legal but rarely meant (1,024 envs over 100,000
transitions is 97 steps each, under two 50-step episodes): the submission goes on and its answer says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from rl.config import RunConfig, load_config

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _sac(**sac: Any) -> dict[str, Any]:
    return {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 4, "max_episode_steps": 200},
        "total_timesteps": 4000,
        "sac": sac,
    }


def test_a_buffer_smaller_than_learning_starts_is_refused_naming_both() -> None:
    with pytest.raises(
        ValidationError, match=r"buffer_size \(1,000\) is smaller than learning_starts \(2,000\)"
    ):
        RunConfig.model_validate(_sac(buffer_size=1000, learning_starts=2000))
    RunConfig.model_validate(_sac(buffer_size=2000, learning_starts=2000))  # exactly enough is fine


def test_a_ring_under_three_episodes_per_env_is_a_warning_not_an_error() -> None:
    small = RunConfig.model_validate(_sac(buffer_size=2000, learning_starts=500))  # 500 steps per env < 600
    [warning] = small.config_warnings()
    assert warning["code"] == "small_replay"
    assert "ring of 500 steps per env, under 3 episodes of 200 steps" in warning["message"]
    assert RunConfig.model_validate(_sac(buffer_size=2400, learning_starts=500)).config_warnings() == []
    unknown_horizon = _sac(buffer_size=2000, learning_starts=500)
    del unknown_horizon["env"]["max_episode_steps"]
    assert RunConfig.model_validate(unknown_horizon).config_warnings() == []  # nothing to compare with


def test_the_gpu_pickcube_config_holds_its_warm_up_and_several_episodes_per_env() -> None:
    config = load_config(CONFIGS / "pickcube_sac_gpu.yaml")
    assert config.sac is not None
    assert config.sac.buffer_size >= config.sac.learning_starts
    assert config.config_warnings() == []


def test_the_api_refuses_the_small_buffer_with_a_422_and_warns_of_the_short_ring(client: TestClient) -> None:
    refused = client.post(
        "/api/jobs",
        json={"config": _sac(buffer_size=1000, learning_starts=2000)},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert refused.status_code == 422
    assert "smaller than learning_starts" in refused.text
    accepted = client.post(
        "/api/jobs",
        json={"config": _sac(buffer_size=2000, learning_starts=500)},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert accepted.status_code in (200, 201), accepted.text
    assert [w["code"] for w in accepted.json()["warnings"]] == ["small_replay"]
