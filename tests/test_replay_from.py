"""`warm_start.replay_from` for SAC (issue 16): offline data in a buffer of its own, mixed into every batch.

Guards: the config's validation; a recorded demos file reaching the trainer's offline buffer exactly, and
staying exactly so while the online ring wraps around several times; the symmetric sampler taking half of
every batch offline (and `preload` sampling both buffers as one); a run's saved replay as a source.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from rl import sac
from rl.config import RunConfig
from rl.demo_recorder import record_demos
from rl.demos import Demos, DemosError, save_demos
from rl.offline_replay import MixedSampler, OfflineReplay, load_offline_replay
from rl.replay import ReplayBuffer
from rl.sink import MemorySink

torch.set_num_threads(1)


def sac_config(**top: Any) -> dict[str, Any]:
    config: dict[str, Any] = {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 2, "max_episode_steps": 20},
        "total_timesteps": 120,
        "seed": 2,
        "sac": {"batch_size": 16, "buffer_size": 40, "learning_starts": 20, "hidden_sizes": [16, 16]},
        "eval": {"every_steps": 120, "episodes": 1},
    }
    config.update(top)
    return config


# -- the config ------------------------------------------------------------------------------------------


def test_replay_from_takes_demos_files_and_run_ids_with_symmetric_mixing_by_default() -> None:
    config = RunConfig.model_validate(sac_config(warm_start={"replay_from": ["demos:/d/a.npz", "run:12"]}))
    assert config.warm_start.replay_from == ["demos:/d/a.npz", "run:12"]
    assert config.warm_start.replay_mix == "symmetric"
    assert RunConfig.model_validate(sac_config()).warm_start.replay_from == []


@pytest.mark.parametrize(
    ("warm_start", "top", "message"),
    [
        ({"replay_from": ["a.npz"]}, {}, "not a replay source: write demos:FILE"),
        ({"replay_from": ["run:twelve"]}, {}, "run:ID takes a run id"),
        ({"replay_from": ["demos:"]}, {}, "demos: needs a file path"),
        ({"replay_from": ["run:3", "run:3"]}, {}, "'run:3' is listed twice"),
        ({"replay_mix": "interleave"}, {}, "replay_mix"),
        ({"replay_from": ["run:3"]}, {"sac": {"replay": {"kind": "her"}}}, "kind 'her' is not supported"),
    ],
)
def test_a_bad_replay_from_is_refused_naming_it(
    warm_start: dict[str, Any], top: dict[str, Any], message: str
) -> None:
    raw = sac_config(warm_start=warm_start)
    if "sac" in top:
        raw["sac"] = {**raw["sac"], **top["sac"]}
    with pytest.raises(ValidationError, match=message):
        RunConfig.model_validate(raw)


def test_the_issue_spellings_point_at_the_warm_start_fields() -> None:
    with pytest.raises(ValidationError, match=r"did you mean 'warm_start\.replay_from'"):
        RunConfig.model_validate(sac_config(replay_from=["run:1"]))
    with pytest.raises(ValidationError, match=r"did you mean 'warm_start\.replay_mix'"):
        RunConfig.model_validate(sac_config(warm_start={"mix": "preload"}))


def test_replay_from_is_refused_for_ppo() -> None:
    raw = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 100}
    with pytest.raises(ValidationError, match="replay_from is for SAC"):
        RunConfig.model_validate({**raw, "warm_start": {"replay_from": ["run:1"]}})


# -- the sampler -----------------------------------------------------------------------------------------


def marked_buffers(online_rows: int = 30, offline_rows: int = 10) -> tuple[ReplayBuffer, OfflineReplay]:
    """An online buffer whose rewards are 0 and an offline one whose rewards are 1, to tell them apart."""
    online = ReplayBuffer(obs_dim=2, action_shape=(1,), capacity=60, num_envs=2)
    for _ in range(online_rows):
        online.add(torch.zeros(2, 2), torch.zeros(2, 1), torch.zeros(2), torch.zeros(2, 2), torch.zeros(2))
    offline = OfflineReplay(
        obs=torch.ones(offline_rows, 2),
        actions=torch.ones(offline_rows, 1),
        rewards=torch.ones(offline_rows),
        next_obs=torch.ones(offline_rows, 2),
        stop_bootstrap=torch.zeros(offline_rows),
    )
    return online, offline


@pytest.mark.parametrize("batch_size", [256, 255, 2, 1])
def test_symmetric_sampling_takes_half_of_every_batch_offline(batch_size: int) -> None:
    online, offline = marked_buffers()
    sampler = MixedSampler(online, offline, "symmetric")
    for _ in range(5):
        batch = sampler.sample(batch_size)
        assert batch.rewards.shape == (batch_size,)
        assert int(batch.rewards.sum()) == batch_size // 2  # whatever the buffers' sizes (10 vs 60)
        assert (batch.indices[batch.rewards == 1] < 0).all()  # offline indices never address the ring


def test_symmetric_sampling_draws_offline_only_while_the_online_buffer_is_empty() -> None:
    online, offline = marked_buffers(online_rows=0)
    batch = MixedSampler(online, offline, "symmetric").sample(8)
    assert batch.rewards.tolist() == [1.0] * 8


def test_preload_samples_both_buffers_as_one_in_proportion_to_their_sizes() -> None:
    online, offline = marked_buffers(online_rows=15, offline_rows=10)  # 30 online, 10 offline transitions
    sampler = MixedSampler(online, offline, "preload")
    generator = torch.Generator().manual_seed(0)
    draws = 200 * 256
    offline_drawn = sum(int(sampler.sample(256, generator=generator).rewards.sum()) for _ in range(200))
    # Binomial(51,200, 1/4): the standard deviation is about 98 draws; 6 of them bound it.
    assert abs(offline_drawn - draws / 4) < 6 * (draws * 0.25 * 0.75) ** 0.5


def test_the_offline_buffer_is_never_written_while_the_online_ring_wraps() -> None:
    online, offline = marked_buffers(online_rows=0)
    before = {name: getattr(offline, name).clone() for name in ("obs", "actions", "rewards", "next_obs")}
    sampler = MixedSampler(online, offline, "symmetric")
    for step in range(200):  # 200 rows into a ring of 30
        value = torch.full((2,), float(step + 2))
        online.add(value[:, None].expand(2, 2), value[:, None], value, value[:, None].expand(2, 2), value * 0)
        sampler.sample(16)
    for name, tensor in before.items():
        assert torch.equal(getattr(offline, name), tensor)


# -- the trainer -----------------------------------------------------------------------------------------


class Spy:
    """Captures the offline buffer the trainer builds and the offline share of every batch it draws."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.offline: OfflineReplay | None = None
        self.shares: list[tuple[int, int]] = []
        spy = self
        real_load = sac.load_offline_replay

        def load(*args: Any, **kwargs: Any) -> OfflineReplay | None:
            spy.offline = real_load(*args, **kwargs)
            return spy.offline

        class CountingSampler(MixedSampler):
            def offline_count(self, batch_size: int, generator: torch.Generator | None = None) -> int:
                count = super().offline_count(batch_size, generator)
                spy.shares.append((count, batch_size))
                return count

        monkeypatch.setattr(sac, "load_offline_replay", load)
        monkeypatch.setattr(sac, "MixedSampler", CountingSampler)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Demos, Path]:
    """Demos of a briefly trained SAC policy on Pendulum (20-step episodes), recorded to a file."""
    sink = MemorySink()
    sac.train(RunConfig.model_validate(sac_config()), sink, device=torch.device("cpu"))
    demos = record_demos(sink.checkpoints[-1][1], episodes=3, seed=9)
    path = save_demos(demos, tmp_path_factory.mktemp("demos") / "pendulum.npz")
    return demos, path


def test_recorded_demos_reach_the_offline_buffer_exactly_and_stay_so_while_the_ring_wraps(
    recorded: tuple[Demos, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    demos, path = recorded
    spy = Spy(monkeypatch)
    config = RunConfig.model_validate(
        sac_config(env={"id": "Pendulum-v1", "num_envs": 2, "max_episode_steps": 20, "reward_scale": 0.5},
                   warm_start={"replay_from": [f"demos:{path}"]})
    )  # fmt: skip
    sink = MemorySink()
    sac.train(config, sink, device=torch.device("cpu"))  # 60 rows into a ring of 20: it wraps 3 times
    assert spy.offline is not None
    steps = demos.transitions()
    assert len(spy.offline) == demos.num_transitions == 60
    np.testing.assert_array_equal(spy.offline.obs.numpy(), steps["obs"])
    np.testing.assert_array_equal(spy.offline.next_obs.numpy(), steps["next_obs"])
    np.testing.assert_array_equal(spy.offline.actions.numpy(), steps["actions"])
    np.testing.assert_array_equal(spy.offline.rewards.numpy(), steps["rewards"] * np.float32(0.5))
    # Pendulum only truncates: truncated bootstraps by default, so no transition cuts the bootstrap.
    assert not spy.offline.stop_bootstrap.any()
    assert spy.shares
    assert {share for share in spy.shares} == {(8, 16)}  # half of every training batch offline
    assert sink.checkpoints[-1][1]["sac"]["offline_sources"] == [
        {"source": f"demos:{path}", "transitions": 60}
    ]


def test_terminations_in_demos_cut_the_bootstrap_per_bootstrap_at_done(
    recorded: tuple[Demos, Path], tmp_path: Path
) -> None:
    demos, _ = recorded
    ended = Demos(
        **{**vars(demos), "terminations": demos.truncations.copy(), "truncations": demos.terminations}
    )
    path = save_demos(ended, tmp_path / "terminating.npz")
    for mode, cut in (("truncated", 3), ("always", 0), ("never", 3)):
        raw = sac_config(warm_start={"replay_from": [f"demos:{path}"]})
        raw["sac"]["bootstrap_at_done"] = mode
        offline = load_offline_replay(
            RunConfig.model_validate(raw),
            obs_dim=3,
            action_shape=(1,),
            discrete=False,
            device=torch.device("cpu"),
        )
        assert offline is not None
        assert int(offline.stop_bootstrap.sum()) == cut


def test_demos_whose_shapes_do_not_fit_the_env_are_refused_naming_both(recorded: tuple[Demos, Path]) -> None:
    _, path = recorded
    config = RunConfig.model_validate(sac_config(warm_start={"replay_from": [f"demos:{path}"]}))
    with pytest.raises(DemosError, match=r"the file holds observations \[3\] and actions \[1\], the env has "
                       r"observations \[4\] and actions \[\]"):  # fmt: skip
        load_offline_replay(config, obs_dim=4, action_shape=(), discrete=True, device=torch.device("cpu"))


def test_a_runs_saved_replay_becomes_offline_data(monkeypatch: pytest.MonkeyPatch) -> None:
    sink = MemorySink()
    source = sac_config(checkpoint={"save_replay": True})
    sac.train(RunConfig.model_validate(source), sink, device=torch.device("cpu"))
    replay = sink.checkpoints[-1][1]["replay"]
    asked: list[int] = []

    def run_replay(run_id: int) -> dict[str, Any]:
        asked.append(run_id)
        return {**replay, "from_checkpoint": {"id": 4, "step": 120}}

    spy = Spy(monkeypatch)
    config = RunConfig.model_validate(sac_config(total_timesteps=40, warm_start={"replay_from": ["run:7"]}))
    warm = MemorySink()
    sac.train(config, warm, device=torch.device("cpu"), run_replay=run_replay)
    assert asked == [7]
    assert spy.offline is not None
    assert len(spy.offline) == 40  # the source's whole ring: 20 rows x 2 envs
    np.testing.assert_array_equal(spy.offline.obs.numpy(), replay["obs"].flatten(0, 1).numpy())
    np.testing.assert_array_equal(spy.offline.rewards.numpy(), replay["rewards"].flatten(0, 1).numpy())
    sources = warm.checkpoints[-1][1]["sac"]["offline_sources"]
    assert sources == [{"source": "run:7", "transitions": 40, "checkpoint": {"id": 4, "step": 120}}]


def test_a_run_source_with_other_shapes_or_without_a_server_is_refused() -> None:
    config = RunConfig.model_validate(sac_config(warm_start={"replay_from": ["run:7"]}))
    cpu = torch.device("cpu")
    with pytest.raises(ValueError, match="only a worker of the server that holds it"):
        load_offline_replay(config, obs_dim=3, action_shape=(1,), discrete=False, device=cpu)
    other = ReplayBuffer(obs_dim=4, action_shape=(), capacity=4, num_envs=1, action_dtype=torch.long)
    other.add(
        torch.zeros(1, 4), torch.zeros(1, dtype=torch.long), torch.zeros(1), torch.zeros(1, 4), torch.zeros(1)
    )
    with pytest.raises(
        ValueError, match=r"its replay holds observations \[4\] and actions \[\], the env has"
    ):
        load_offline_replay(
            config,
            obs_dim=3,
            action_shape=(1,),
            discrete=False,
            device=cpu,
            run_replay=lambda _: other.state_dict(),
        )
