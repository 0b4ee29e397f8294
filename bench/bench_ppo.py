"""PPO benchmarks: Canary vs Stable-Baselines3 on CartPole-v1 wall time, and rollout throughput on Pendulum-v1.

1. CartPole-v1 to a deterministic 10-episode eval return >= 475, 3 seeds each side, evaluation time excluded on
   both sides. Canary: configs/cartpole_ppo.yaml, training time = time/rollout_time + time/update_time at the
   first evaluation that reaches the threshold. SB3: PPO with the rl-baselines3-zoo CartPole-v1 hyperparameters
   (8 envs, n_steps 32, batch 256, gae_lambda 0.8, gamma 0.98, n_epochs 20, ent_coef 0, lr lin_1e-3,
   clip lin_0.2, 1e5 steps), time = learn() wall time minus the time spent inside the eval callback.
   Goal: Canary median <= 0.5 x SB3 median.
2. Pendulum-v1, 64 envs: Canary PPO's env steps / time/rollout_time vs the same vector env stepped with random
   actions. Goal: >= 80%.

Usage: python bench/bench_ppo.py [--seeds 1,2,3] [--only cartpole|rollout] [--eval-every 5000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rl.config import EnvConfig, RunConfig, load_config
from rl.envs import make_envs
from rl.sink import MemorySink, StopReason
from rl.train import train

THRESHOLD = 475.0
CONFIG = Path(__file__).resolve().parent.parent / "configs" / "cartpole_ppo.yaml"


class _UntilSolved(MemorySink):
    """Stops at the first evaluation reaching the threshold and records the training time at that moment."""

    def __init__(self) -> None:
        super().__init__()
        self.solved_step: int | None = None
        self.train_time: float | None = None
        self.split = (0.0, 0.0)
        self._split = (0.0, 0.0)

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        """Keep the latest rollout/update seconds; at the first eval >= THRESHOLD, freeze them."""
        if "time/rollout_time" in metrics:
            self._split = (metrics["time/rollout_time"], metrics["time/update_time"])
        if self.solved_step is None and metrics.get("eval/return", float("-inf")) >= THRESHOLD:
            self.solved_step, self.split = step, self._split
            self.train_time = sum(self._split)

    def should_stop(self) -> StopReason | None:
        """Stop once solved."""
        return "stop" if self.solved_step is not None else None


Outcome = tuple[float | None, int | None, str]  # training seconds (None: not solved), solved step, detail


def canary_cartpole(seed: int, eval_every: int) -> Outcome:
    """Canary PPO with configs/cartpole_ppo.yaml; time = time/rollout_time + time/update_time when solved."""
    config = load_config(CONFIG).with_seed(seed)
    config = config.model_copy(update={"eval": config.eval.model_copy(update={"every_steps": eval_every})})
    sink = _UntilSolved()
    result = train(config, sink)
    rollout, update = sink.split
    outside = result.wall_time - result.rollout_time - result.update_time
    detail = (
        f"rollout {rollout:.2f} + update {update:.2f} s; eval/logging/setup outside the clock {outside:.2f} s"
    )
    return sink.train_time, sink.solved_step, detail


def sb3_cartpole(seed: int, eval_every: int) -> Outcome:
    """SB3 PPO, zoo hyperparameters; time = learn() wall time minus the eval callback's evaluations."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    def linear(start: float):  # the zoo's lin_<x> schedules
        return lambda progress: progress * start

    env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=seed + 1000)

    class Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.eval_time = 0.0
            self.next_eval = eval_every
            self.solved_step: int | None = None

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next_eval:
                return True
            self.next_eval += eval_every
            start = time.perf_counter()
            mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=10, deterministic=True)
            self.eval_time += time.perf_counter() - start
            if mean >= THRESHOLD:
                self.solved_step = self.num_timesteps
                return False
            return True

    model = PPO(
        "MlpPolicy",
        env,
        n_steps=32,
        batch_size=256,
        gae_lambda=0.8,
        gamma=0.98,
        n_epochs=20,
        ent_coef=0.0,
        learning_rate=linear(1e-3),
        clip_range=linear(0.2),
        seed=seed,
        device="cpu",
        verbose=0,
    )
    callback = Eval()
    start = time.perf_counter()
    model.learn(total_timesteps=100_000, callback=callback)
    learn_time = time.perf_counter() - start
    elapsed = learn_time - callback.eval_time
    env.close()
    eval_env.close()
    detail = f"learn() {learn_time:.2f} s minus eval {callback.eval_time:.2f} s"
    return (elapsed if callback.solved_step is not None else None), callback.solved_step, detail


def _median(values: list[float | None]) -> float:
    finite = [v for v in values if v is not None]
    return statistics.median(finite) if finite else float("nan")


def bench_cartpole(seeds: list[int], eval_every: int) -> None:
    """Canary vs SB3 training seconds to eval return >= THRESHOLD, per seed, medians and their ratio."""
    print(f"== PPO CartPole-v1 to eval return >= {THRESHOLD:.0f} (training time, evaluation excluded)")
    print(f"   both sides: 10 deterministic eval episodes every {eval_every} env steps, 1 torch thread")
    rows: dict[str, list[float | None]] = {"canary": [], "sb3": []}
    for seed in seeds:
        for name, fn in (("canary", canary_cartpole), ("sb3", sb3_cartpole)):
            seconds, step, detail = fn(seed, eval_every)
            rows[name].append(seconds)
            shown = (
                f"{seconds:7.2f} s at step {step:6d}" if seconds is not None else "not solved in 1e5 steps"
            )
            print(f"  seed {seed}  {name:6s} {shown}  ({detail})", flush=True)
        pair = rows["canary"][-1], rows["sb3"][-1]
        if pair[0] is not None and pair[1] is not None:
            print(f"  seed {seed}  ratio canary/sb3 {pair[0] / pair[1]:.2f}", flush=True)
    canary, sb3 = _median(rows["canary"]), _median(rows["sb3"])
    print(
        f"  median canary {canary:.2f} s, sb3 {sb3:.2f} s, ratio canary/sb3 = {canary / sb3:.2f} (goal <= 0.50)"
    )


def _random_sps(seed: int, steps: int) -> float:
    """Steps per second of the Pendulum-v1 x 64 vector env driven by uniform random actions."""
    envs = make_envs(EnvConfig(id="Pendulum-v1"), num_envs=64, seed=seed, device="cpu")
    envs.reset()
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(torch.rand(64, 1) * 2 - 1)
    sps = steps * 64 / (time.perf_counter() - start)
    envs.close()
    return sps


def bench_rollout(seeds: list[int], steps_per_env: int = 256, iterations: int = 8) -> None:
    print(
        "== PPO rollout throughput, Pendulum-v1 x 64 envs (env steps / time/rollout_time vs random actions)"
    )
    ratios = []
    for seed in seeds:
        total = steps_per_env * iterations
        before = _random_sps(seed, total)
        config = RunConfig.model_validate(
            {
                "algo": "ppo",
                "env": {"id": "Pendulum-v1", "num_envs": 64},
                "total_timesteps": total * 64,
                "seed": seed,
                "ppo": {"num_steps": steps_per_env, "num_minibatches": 32, "update_epochs": 1},
                "eval": {"every_steps": 10**9, "episodes": 1},
            }
        )
        result = train(config, MemorySink())
        ppo_sps = result.final_step / result.rollout_time
        # The random-action baseline runs right before and right after, so a load change on a shared machine
        # during the PPO run shows up on both sides.
        random_sps = (before + _random_sps(seed, total)) / 2
        ratios.append(ppo_sps / random_sps)
        print(
            f"  seed {seed}  random {random_sps:9,.0f} sps  ppo rollout {ppo_sps:9,.0f} sps  ratio {ratios[-1]:.2f}"
        )
    print(f"  median ratio {float(np.median(ratios)):.2f} (goal >= 0.80)")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument("--only", choices=["cartpole", "rollout"], default=None)
    parser.add_argument("--eval-every", type=int, default=5000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.only in (None, "cartpole"):
        bench_cartpole(seeds, args.eval_every)
    if args.only in (None, "rollout"):
        bench_rollout(seeds)


if __name__ == "__main__":
    main()
