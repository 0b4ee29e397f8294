"""`warm_start.bc` (issue 16): behaviour-cloning pre-training of the actor, and the BC term kept during RL.

The demos are synthetic episodes whose actions are a fixed function of the observation, so a policy can fit
them; the trainings are tiny real runs on Pendulum (continuous) and CartPole (discrete). A learning_starts past
the budget keeps SAC from updating, so its checkpoint holds the pre-trained actor as BC left it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from canary.commands.submit import with_demos_paths_from
from rl import ppo, sac
from rl.bc import BCData, kept_weight, sac_actor_nll, squashed_gaussian_nll
from rl.config import BCKeepConfig, RunConfig
from rl.demos import Demos, DemosError, save_demos
from rl.networks import SquashedGaussianActor
from rl.sink import MemorySink

torch.set_num_threads(1)


def demos_file(
    path: Path, *, obs_dim: int = 3, discrete: bool = False, episodes: int = 4, length: int = 50
) -> Path:
    """Episodes of random observations whose action is a smooth function of the observation (or its sign),
    with a reward of 1 a step and the time into the episode as the third observation (so returns-to-go are a
    function of the observation too)."""
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(episodes * (length + 1), obs_dim)).astype(np.float32)
    observations[:, 2] = np.tile(np.arange(length + 1) / length, episodes)
    rows = np.concatenate([np.arange(e * (length + 1), e * (length + 1) + length) for e in range(episodes)])
    if discrete:
        actions: np.ndarray = (observations[rows, 0] > 0).astype(np.int64)
    else:
        actions = np.tanh(observations[rows, :1] - 0.5 * observations[rows, 1:2]).astype(np.float32)
    truncations = np.zeros(episodes * length, dtype=bool)
    truncations[length - 1 :: length] = True
    return save_demos(
        Demos(
            observations=observations,
            actions=actions,
            rewards=np.ones(episodes * length, dtype=np.float32),
            terminations=np.zeros(episodes * length, dtype=bool),
            truncations=truncations,
            episode_lengths=np.full(episodes, length),
            metadata={"env": {"id": "Recorded-v0"}},
        ),
        path,
    )


def config(algo: str = "sac", env_id: str = "Pendulum-v1", **overrides: Any) -> RunConfig:
    base: dict[str, Any] = {
        "algo": algo,
        "env": {"id": env_id, "num_envs": 2},
        "total_timesteps": 100,
        "seed": 1,
        "log_every_steps": 50 if algo == "sac" else 1,
        "eval": {"every_steps": 1000, "episodes": 1},
    }
    if algo == "sac":
        base["sac"] = {
            "batch_size": 32,
            "learning_starts": 1000,
            "buffer_size": 1000,
            "hidden_sizes": [32, 32],
        }
    else:
        base["ppo"] = {"num_steps": 50, "hidden_sizes": [32, 32], "num_minibatches": 2, "update_epochs": 1}
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return RunConfig.model_validate(base)


def bc_section(path: Path, **extra: Any) -> dict[str, Any]:
    return {"bc": {"demos": [f"demos:{path}"], "steps": 300, "lr": 3e-3, "batch_size": 64, **extra}}


@pytest.mark.parametrize(
    ("algo", "env_id", "discrete"),
    [("sac", "Pendulum-v1", False), ("sac", "CartPole-v1", True), ("ppo", "Pendulum-v1", False)],
)
def test_a_bc_pre_train_that_lowers_the_demo_actions_negative_log_likelihood(
    tmp_path: Path, algo: str, env_id: str, discrete: bool
) -> None:
    path = demos_file(tmp_path / "demos.npz", obs_dim=4 if discrete else 3, discrete=discrete)
    run = config(algo, env_id, warm_start=bc_section(path))
    sink = MemorySink()
    (sac if algo == "sac" else ppo).train(run, sink)
    record = sink.checkpoints[-1][1]["warm_start"]["bc"]
    assert record["steps"] == 300
    assert record["transitions"] == 200
    assert record["demos"] == [{"source": f"demos:{path}", "transitions": 200}]
    # Of all 200 demo actions: the NLL falls by more than a nat per action (or, discrete, below half of log 2).
    if discrete:
        assert record["nll_before"] == pytest.approx(np.log(2), abs=0.05)
        assert record["nll_after"] < 0.5 * record["nll_before"], record
    else:
        assert record["nll_after"] < record["nll_before"] - 1.0, record
    curve = [value for _, value in sink.series("bc/nll")]
    assert len(curve) == 50
    assert curve[-1] < curve[0]
    assert [step for step, _ in sink.series("bc/nll")][:2] == [6, 12]  # logged at BC steps, every 300 // 50


def test_the_pre_trained_actor_in_the_checkpoint_is_the_one_that_fits(tmp_path: Path) -> None:
    # Measured independently of the trainer's record: the checkpoint's actor against a fresh one.
    path = demos_file(tmp_path / "demos.npz")
    sink = MemorySink()
    sac.train(config(warm_start=bc_section(path)), sink)
    actor = SquashedGaussianActor(3, 1, [32, 32])
    data = np.load(path)
    obs = torch.as_tensor(data["observations"])
    keep = torch.ones(obs.shape[0], dtype=torch.bool)
    keep[50::51] = False  # each episode's final observation takes no action
    obs, actions = obs[keep], torch.as_tensor(data["actions"])
    with torch.no_grad():
        fresh = float(sac_actor_nll(actor, obs, actions).mean())
        actor.load_state_dict(sink.checkpoints[-1][1]["models"]["actor"])
        fitted = float(sac_actor_nll(actor, obs, actions).mean())
    assert fitted < fresh - 1.0
    assert fitted == pytest.approx(sink.checkpoints[-1][1]["warm_start"]["bc"]["nll_after"], rel=1e-4)


def test_ppo_fits_its_value_head_to_the_demos_discounted_returns(tmp_path: Path) -> None:
    path = demos_file(tmp_path / "demos.npz")
    run = config("ppo", total_timesteps=100, warm_start=bc_section(path, steps=400))
    cold = config("ppo", total_timesteps=100)
    fitted, fresh = MemorySink(), MemorySink()
    ppo.train(run, fitted)
    ppo.train(cold, fresh)
    data = np.load(path)
    rows = np.concatenate([np.arange(e * 51, e * 51 + 50) for e in range(4)])
    obs = torch.as_tensor(data["observations"][rows])
    bc = BCData(
        obs=obs,
        actions=torch.as_tensor(data["actions"]),
        rewards=torch.as_tensor(data["rewards"]),
        episode_lengths=np.full(4, 50),
    )
    returns = bc.returns_to_go(0.99)

    def value_error(sink: MemorySink) -> float:
        agent = ppo.PPOAgent(3, 1, discrete=False, cfg=run.ppo)  # type: ignore[arg-type]
        # One PPO iteration ran after pre-training: its small update leaves the fit.
        agent.load_state_dict(sink.checkpoints[-1][1]["models"]["agent"])
        with torch.no_grad():
            return float((agent.value(obs) - returns).square().mean())

    assert value_error(fitted) < 0.5 * value_error(fresh)


def test_returns_to_go_are_discounted_within_each_episode() -> None:
    data = BCData(
        obs=torch.zeros(5, 1),
        actions=torch.zeros(5, 1),
        rewards=torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]),
        episode_lengths=np.asarray([3, 2]),
    )
    assert data.returns_to_go(0.5).tolist() == [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3.0, 4 + 0.5 * 5, 5.0]
    assert data.running_returns(0.5).tolist() == [1.0, 2.5, 4.25, 4.0, 7.0]


def test_the_squashed_gaussian_nll_clips_actions_at_the_bounds() -> None:
    mean, log_std = torch.zeros(2, 1), torch.zeros(2, 1)
    at_bound = squashed_gaussian_nll(mean, log_std, torch.tensor([[1.0], [-1.0]]))
    assert torch.isfinite(at_bound).all()
    inside = squashed_gaussian_nll(mean, log_std, torch.tensor([[0.999], [-0.999]]))
    torch.testing.assert_close(at_bound, inside)
    # At a = 0 the tanh Jacobian is 1: the plain Gaussian's NLL, ½ log 2π.
    centre = squashed_gaussian_nll(torch.zeros(1, 1), torch.zeros(1, 1), torch.zeros(1, 1))
    assert float(centre[0]) == pytest.approx(0.5 * np.log(2 * np.pi))


def test_the_kept_weight_decays_linearly_to_zero() -> None:
    keep = BCKeepConfig(weight=2.0, decay_steps=100)
    assert [kept_weight(keep, s) for s in (0, 25, 100, 150)] == [2.0, 1.5, 0.0, 0.0]
    assert kept_weight(None, 0) == 0.0


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_the_kept_term_is_logged_as_it_decays(tmp_path: Path, algo: str) -> None:
    path = demos_file(tmp_path / "demos.npz")
    keep = {"weight": 1.0, "decay_steps": 200}
    overrides: dict[str, Any] = {"total_timesteps": 300, "warm_start": bc_section(path, steps=10, keep=keep)}
    if algo == "sac":
        overrides["sac"] = {"learning_starts": 50}
    sink = MemorySink()
    (sac if algo == "sac" else ppo).train(config(algo, **overrides), sink)
    logged = sink.series("bc/weight")
    assert logged, sink.points
    if algo == "sac":
        assert logged == [(s, max(0.0, 1.0 - s / 200)) for s in (50, 100, 150, 200, 250, 300)]
    else:
        # PPO's weight is the one at the start of each rollout of 2 envs x 50 steps.
        assert logged == [(100, 1.0), (200, 0.5), (300, 0.0)]


def test_the_kept_term_pulls_sacs_actor_toward_the_demos(tmp_path: Path) -> None:
    # The same actor updates with and without the term: with it, the demo actions grow more likely.
    torch.manual_seed(0)
    cfg = config().sac
    assert cfg is not None
    obs = torch.randn(64, 3)
    demo_obs = torch.randn(64, 3)
    demo_actions = 0.8 * torch.tanh(demo_obs[:, :1])

    def after(weight: float | None) -> float:
        torch.manual_seed(1)
        agent = sac.SACAgent(cfg, obs_dim=3, action_dim=1, discrete=False, device=torch.device("cpu"))
        for _ in range(200):
            if weight is None:
                agent.actor_step(obs)
            else:
                agent.actor_step(obs, demo_obs, demo_actions, torch.tensor(weight))
        with torch.no_grad():
            return float(sac_actor_nll(agent.actor, demo_obs, demo_actions).mean())

    assert after(10.0) < after(None) - 0.5


def test_demo_observations_update_the_observation_statistics_first(tmp_path: Path) -> None:
    path = demos_file(tmp_path / "demos.npz")
    sink = MemorySink()
    sac.train(config(sac={"obs_normalization": True}, warm_start=bc_section(path, steps=5)), sink)
    rms = sink.checkpoints[-1][1]["normalizers"]["obs"]["rms"]
    assert rms["count"] == pytest.approx(1e-4 + 200 + 100)  # the prior, 200 demo transitions, 100 env steps


def test_a_resumed_run_does_not_pre_train_again(tmp_path: Path) -> None:
    path = demos_file(tmp_path / "demos.npz")
    run = config(total_timesteps=200, warm_start=bc_section(path, steps=20))
    first = MemorySink(stop_at_step=100)
    sac.train(run, first)
    assert first.checkpoints[-1][0] == 100
    second = MemorySink()
    sac.train(run, second, resume=first.checkpoints[-1][1])
    assert second.series("bc/nll") == []
    assert second.checkpoints[-1][1]["warm_start"] == first.checkpoints[-1][1]["warm_start"]


def test_demos_of_other_shapes_are_refused_when_training_starts(tmp_path: Path) -> None:
    path = demos_file(tmp_path / "cart.npz", obs_dim=4)
    with pytest.raises(
        DemosError,
        match=r"bc 'demos:.*cart.npz' does not fit the run's env: the file holds observations \[4\]",
    ):
        sac.train(config(warm_start=bc_section(path)), MemorySink())


def test_bad_bc_sections_are_refused_naming_the_field() -> None:
    for section, where in (
        ({"demos": []}, "warm_start.bc.demos"),
        ({"demos": ["pendulum.npz"]}, "warm_start.bc.demos.0"),
        ({"demos": ["demos:/a.npz"], "steps": 0}, "warm_start.bc.steps"),
        ({"demos": ["demos:/a.npz", "demos:/a.npz"]}, "warm_start.bc.demos"),
        ({"demos": ["demos:/a.npz"], "keep": {"weight": 1.0}}, "warm_start.bc.keep.decay_steps"),
        ({"demos": ["demos:/a.npz"], "keep": {"weight": 0, "decay_steps": 10}}, "warm_start.bc.keep.weight"),
    ):
        with pytest.raises(ValueError, match=where.replace(".", r"\.")):
            config(warm_start={"bc": section})


# At submission ---------------------------------------------------------------------------------------------


def submit(client: TestClient, body: dict[str, Any]) -> Any:
    return client.post("/api/jobs", json={"config": body}, headers=client.auth_headers)  # type: ignore[attr-defined]


def pendulum(**warm: Any) -> dict[str, Any]:
    return {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 1000, "warm_start": warm}


def test_submission_refuses_bc_demos_of_other_shapes_naming_both(client: TestClient, tmp_path: Path) -> None:
    path = demos_file(tmp_path / "cart.npz", obs_dim=4)
    answer = submit(client, pendulum(bc={"demos": [f"demos:{path}"]}))
    assert answer.status_code == 422, answer.text
    text = str(answer.json())
    assert f"bc 'demos:{path}' (recorded on Recorded-v0) does not fit the run's env" in text
    assert "observation shape [4] in the file, [3] in the env" in text
    assert "'warm_start', 'bc', 'demos', 0" in text
    answer = submit(client, pendulum(bc={"demos": ["demos:relative.npz"]}))
    assert answer.status_code == 422
    assert "give the file's absolute path" in answer.text
    answer = submit(client, pendulum(bc={"demos": [f"demos:{path}"], "steps": 0}))
    assert answer.status_code == 422
    assert "warm_start" in answer.text
    assert "steps" in answer.text


def test_submission_takes_bc_demos_that_fit_and_the_run_records_them(
    client: TestClient, tmp_path: Path
) -> None:
    path = demos_file(tmp_path / "pendulum.npz")
    bc = {"demos": [f"demos:{path}"], "steps": 50, "keep": {"weight": 0.5, "decay_steps": 1000}}
    answer = submit(client, pendulum(bc=bc))
    assert answer.status_code == 201, answer.text
    run = client.get(f"/api/runs/{answer.json()['jobs'][0]['run_id']}").json()
    assert run["config"]["warm_start"]["bc"] == {**bc, "lr": 1e-3, "batch_size": 256}
    assert run["config"]["warm_start"]["warmup"] == "policy"


def test_canary_submit_sends_relative_bc_demos_paths_as_absolute_ones(tmp_path: Path) -> None:
    body: dict[str, Any] = {
        "algo": "sac",
        "warm_start": {"bc": {"demos": ["demos:data/p.npz", "demos:/abs/d.npz"], "steps": 5}},
    }
    sent = with_demos_paths_from(body, tmp_path / "configs")
    assert sent["warm_start"]["bc"] == {
        "demos": [f"demos:{(tmp_path / 'configs' / 'data' / 'p.npz').resolve()}", "demos:/abs/d.npz"],
        "steps": 5,
    }
    assert body["warm_start"]["bc"]["demos"][0] == "demos:data/p.npz"  # the loaded config is left as it was
