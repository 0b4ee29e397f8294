"""`warm_start.init_from: run:ID` in the trainers (issue 16): another run's weights and observation statistics,
with a fresh optimizer, under a config that differs in what may differ; refused, naming both sides, where the
weights cannot cross (algo, env shapes, network sizes, normaliser on/off).

The source runs are tiny real trainings; `run_weights` stands in for the worker's reader (tests/test_init_from_api.py
drives the worker's own).
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

from rl import ppo, sac
from rl.config import RunConfig
from rl.init_from import InitFromError
from rl.sink import MemorySink

torch.set_num_threads(1)


def config(algo: str = "sac", **overrides: Any) -> RunConfig:
    """A tiny Pendulum run; `overrides` merge one level into its sections."""
    base: dict[str, Any] = {
        "algo": algo,
        "env": {"id": "Pendulum-v1", "num_envs": 2},
        "total_timesteps": 400,
        "seed": 1,
        "eval": {"every_steps": 400, "episodes": 1},
    }
    if algo == "sac":
        base["sac"] = {
            "batch_size": 32,
            "learning_starts": 100,
            "buffer_size": 1000,
            "hidden_sizes": [16, 16],
        }
    else:
        base["ppo"] = {"num_steps": 50, "hidden_sizes": [16, 16], "num_minibatches": 2, "update_epochs": 1}
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return RunConfig.model_validate(base)


def trained(cfg: RunConfig) -> dict[str, Any]:
    """The final checkpoint of a tiny training of `cfg`, as the worker's reader returns it."""
    sink = MemorySink()
    (sac if cfg.algo == "sac" else ppo).train(cfg, sink)
    step, state, _ = sink.checkpoints[-1]
    return {**state, "from_checkpoint": {"id": 7, "step": step, "kept_reason": "latest,best"}}


def reader(state: dict[str, Any]) -> Any:
    calls: list[int] = []

    def read(run_id: int) -> dict[str, Any]:
        calls.append(run_id)
        return state

    read.calls = calls  # type: ignore[attr-defined]
    return read


@pytest.fixture(scope="module")
def sac_source() -> dict[str, Any]:
    return trained(config(sac={"obs_normalization": True}))


def test_sac_starts_from_the_source_weights_and_statistics_under_a_config_that_differs(
    sac_source: dict[str, Any],
) -> None:
    # Learning rates, buffer, seed, budget and entropy settings all differ; learning_starts past the budget
    # means no update runs, so the run's checkpoint holds exactly what it started from.
    warm = config(
        seed=9,
        total_timesteps=200,
        sac={
            "obs_normalization": True,
            "policy_lr": 1e-4,
            "q_lr": 5e-4,
            "buffer_size": 5000,
            "learning_starts": 1000,
            "alpha": 0.05,
            "autotune": False,
        },
        warm_start={"init_from": "run:7"},
    )
    read = reader(sac_source)
    sink = MemorySink()
    sac.train(warm, sink, run_weights=read)
    assert read.calls == [7]
    state = sink.checkpoints[-1][1]
    for name in ("actor", "critic", "critic_target"):
        for key, tensor in sac_source["models"][name].items():
            assert torch.equal(state["models"][name][key], tensor), f"{name}.{key}"
    # The statistics went on from the source's: its count plus this run's 200 observations.
    source_count = sac_source["normalizers"]["obs"]["rms"]["count"]
    assert state["normalizers"]["obs"]["rms"]["count"] == pytest.approx(source_count + 200)
    # The entropy temperature is this run's own setting, not the source's learnt one.
    assert float(state["models"]["log_alpha"].exp()) == pytest.approx(0.05)
    assert state["warm_start"]["init_from"] == {
        "source": "run:7",
        "step": sac_source["step"],
        "checkpoint": {"id": 7, "step": sac_source["step"], "kept_reason": "latest,best"},
    }


def test_sac_init_from_gives_a_fresh_optimizer(sac_source: dict[str, Any]) -> None:
    warm = config(
        total_timesteps=200,
        sac={"obs_normalization": True, "learning_starts": 1000},
        warm_start={"init_from": "run:7"},
    )
    sink = MemorySink()
    sac.train(warm, sink, run_weights=reader(sac_source))
    assert sac_source["optimizers"]["actor"]["state"]  # the source's Adam had moments...
    assert not sink.checkpoints[-1][1]["optimizers"]["actor"]["state"]  # ...the new run's has none yet


def test_a_warm_start_from_a_run_with_a_different_observation_normaliser_is_refused_with_a_clear_message(
    sac_source: dict[str, Any],
) -> None:
    cold = config(warm_start={"init_from": "run:7"})  # obs_normalization off, the source's on
    with pytest.raises(InitFromError) as caught:
        sac.train(cold, MemorySink(), run_weights=reader(sac_source))
    assert str(caught.value) == (
        "init_from 'run:7' was trained with sac.obs_normalization true, this run has sac.obs_normalization "
        "false: the loaded policy would see observations on another scale than it learnt on; set "
        "sac.obs_normalization: true"
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"sac": {"hidden_sizes": [32, 32]}},
            "init_from 'run:7' has sac.hidden_sizes [16, 16], this run has sac.hidden_sizes [32, 32]",
        ),
        ({"sac": {"num_q": 3}}, "init_from 'run:7' has sac.num_q 2, this run has sac.num_q 3"),
        (
            {"env": {"id": "MountainCarContinuous-v0"}},
            "init_from 'run:7' trained on Pendulum-v1 with observations [3] and actions [1], this run's env "
            "MountainCarContinuous-v0 has observations [2] and actions [1]",
        ),
    ],
)
def test_what_cannot_differ_is_refused_naming_both_sides(
    sac_source: dict[str, Any], overrides: dict[str, Any], message: str
) -> None:
    base: dict[str, Any] = {"sac": {"obs_normalization": True}, "warm_start": {"init_from": "run:7"}}
    for key, value in overrides.items():
        base[key] = {**base.get(key, {}), **value}
    with pytest.raises(InitFromError, match=message.replace("[", r"\[").replace("]", r"\]")):
        sac.train(config(**base), MemorySink(), run_weights=reader(sac_source))


def test_a_source_of_another_algo_is_refused(sac_source: dict[str, Any]) -> None:
    with pytest.raises(InitFromError, match="init_from 'run:7' is a SAC run, this run is PPO"):
        ppo.train(
            config("ppo", warm_start={"init_from": "run:7"}), MemorySink(), run_weights=reader(sac_source)
        )


def test_weights_of_other_shapes_are_refused_at_load_where_the_config_cannot_tell(
    sac_source: dict[str, Any],
) -> None:
    # A checkpoint whose config says Pendulum but whose actor was built for 5 observations (as a ManiSkill
    # task's shapes are only known at load): the first tensor that differs is named with both shapes.
    odd = {**sac_source, "models": {**sac_source["models"]}}
    odd["models"]["actor"] = {**odd["models"]["actor"], "net.0.weight": torch.zeros(16, 5)}
    warm = config(sac={"obs_normalization": True}, warm_start={"init_from": "run:7"})
    with pytest.raises(
        InitFromError, match=r"its actor weight net.0.weight is \[16, 5\], this run's is \[16, 3\]"
    ):
        sac.train(warm, MemorySink(), run_weights=reader(odd))


def test_a_training_without_a_server_cannot_read_a_run() -> None:
    with pytest.raises(
        InitFromError, match="only a worker of the server that holds it can read its checkpoints"
    ):
        sac.train(config(warm_start={"init_from": "run:7"}), MemorySink())


def test_ppo_starts_from_the_source_weights_and_both_normalisers_statistics() -> None:
    source = trained(config("ppo", ppo={"obs_normalization": True, "reward_normalization": True}))
    warm = config(
        "ppo",
        seed=4,
        total_timesteps=100,
        env={
            "num_envs": 1
        },  # another number of envs: the reward normaliser's statistics carry, not its returns
        ppo={
            "obs_normalization": True,
            "reward_normalization": True,
            "learning_rate": 1e-9,  # Adam moves each weight by about the learning rate: the weights stay put
            "num_steps": 100,
            "ent_coef": 0.01,
        },
        warm_start={"init_from": "run:7"},
    )
    sink = MemorySink()
    ppo.train(warm, sink, run_weights=reader(source))
    state = sink.checkpoints[-1][1]
    for key, tensor in source["models"]["agent"].items():
        torch.testing.assert_close(state["models"]["agent"][key], tensor, atol=1e-6, rtol=0)
    for name in ("obs", "reward"):
        before = source["normalizers"][name]["rms"]["count"]
        assert state["normalizers"][name]["rms"]["count"] == pytest.approx(before + 100)
    assert state["optimizers"]["agent"]["state"][0]["step"] == 2  # a fresh Adam: this run's 2 minibatch steps
    assert state["warm_start"]["init_from"]["source"] == "run:7"


def test_ppo_refuses_a_source_without_its_reward_normaliser() -> None:
    source = trained(config("ppo"))
    warm = config("ppo", ppo={"reward_normalization": True}, warm_start={"init_from": "run:7"})
    with pytest.raises(
        InitFromError,
        match=r"trained with ppo\.reward_normalization false, this run has ppo\.reward_normalization true",
    ):
        ppo.train(warm, MemorySink(), run_weights=reader(source))


def test_a_resumed_run_keeps_its_own_weights_and_does_not_read_the_source_again(
    sac_source: dict[str, Any],
) -> None:
    warm = config(log_every_steps=100, sac={"obs_normalization": True}, warm_start={"init_from": "run:7"})
    first = MemorySink(stop_at_step=200)
    sac.train(warm, first, run_weights=reader(sac_source))
    checkpoint = first.checkpoints[-1][1]
    again = reader(sac_source)
    second = MemorySink()
    sac.train(warm, second, resume=checkpoint, run_weights=again)
    assert first.checkpoints[-1][0] == 200
    assert again.calls == []
    assert second.checkpoints[-1][0] == 400
    assert second.checkpoints[-1][1]["warm_start"] == checkpoint["warm_start"]


def test_init_from_and_resume_from_together_are_refused() -> None:
    with pytest.raises(ValueError, match=r"warm_start.init_from \(run:7\) and resume_from \(12\) both say"):
        config(resume_from="12", warm_start={"init_from": "run:7"})
