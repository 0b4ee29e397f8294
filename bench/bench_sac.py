"""Canary SAC vs Stable-Baselines3 SAC on Pendulum-v1: training wall time to a deterministic eval return.

Both sides run in this one process, one after the other per seed, on one torch thread, with the same target
(mean return of 10 deterministic episodes ≥ −200) checked at the same cadence (every --eval-every env steps).
Training wall time is rollout + update time up to the first evaluation that reaches the target; evaluation
time is excluded on both sides:
- Canary: time/rollout_time + time/update_time logged with that evaluation (rl.timing.TrainClock).
- SB3 (rl-baselines3-zoo Pendulum-v1 hyperparameters: lr 1e-3, otherwise SAC defaults, 20k steps): the time
  of `learn()` minus the time spent inside the evaluation callback.
A side that never reaches the target within the budget is reported as such (its time counts as the budget's).

    python bench/bench_sac.py [--seeds 1 2 3] [--config configs/pendulum_sac.yaml] [--budget 20000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rl import sac  # noqa: E402
from rl.config import RunConfig, load_config  # noqa: E402
from rl.sink import StopReason  # noqa: E402

TARGET = -200.0
EVAL_EPISODES = 10


@dataclass
class Outcome:
    """One side's figures for one seed."""

    seed: int
    reached: bool
    steps: int
    train_time: float
    eval_return: float


class _TargetSink:
    """Stops Canary's training at the first evaluation that reaches the target, noting the training time."""

    def __init__(self, target: float) -> None:
        self.target = target
        self.hit: tuple[int, float, float] | None = None
        self.last: tuple[int, float, float] = (0, 0.0, float("-inf"))

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        if "eval/return" not in metrics:
            return
        train_time = metrics["time/rollout_time"] + metrics["time/update_time"]
        self.last = (step, train_time, metrics["eval/return"])
        if self.hit is None and metrics["eval/return"] >= self.target:
            self.hit = self.last

    def save_checkpoint(self, state: dict[str, Any], *, step: int, metrics: Mapping[str, float]) -> None:
        pass

    def should_stop(self) -> StopReason | None:
        return "stop" if self.hit is not None else None


def run_canary(config: RunConfig, seed: int, budget: int, eval_every: int) -> Outcome:
    """Canary SAC with `config` (seed, budget and eval cadence overridden)."""
    config = config.model_copy(
        update={
            "seed": seed,
            "total_timesteps": budget,
            "eval": config.eval.model_copy(update={"every_steps": eval_every, "episodes": EVAL_EPISODES}),
            "torch_threads": 1,
        }
    )
    sink = _TargetSink(TARGET)
    result = sac.train(config, sink)
    if sink.hit is not None:
        step, train_time, value = sink.hit
        return Outcome(seed, True, step, train_time, value)
    return Outcome(seed, False, result.final_step, result.train_time, sink.last[2])


def run_sb3(seed: int, budget: int, eval_every: int) -> Outcome:
    """SB3 SAC with the zoo's Pendulum-v1 hyperparameters, stopped at the first evaluation that reaches the target."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    eval_env = gym.make("Pendulum-v1")

    class TargetCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.eval_time = 0.0
            self.hit: tuple[int, float] | None = None
            self.last_return = float("-inf")

        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every != 0:
                return True
            started = time.perf_counter()
            mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=EVAL_EPISODES, deterministic=True)
            self.eval_time += time.perf_counter() - started
            self.last_return = float(np.mean(mean))
            if self.last_return >= TARGET:
                self.hit = (self.num_timesteps, self.last_return)
                return False
            return True

    model = SAC("MlpPolicy", "Pendulum-v1", learning_rate=1e-3, seed=seed, verbose=0, device="cpu")
    eval_env.reset(seed=seed + 10_000)
    callback = TargetCallback()
    started = time.perf_counter()
    model.learn(total_timesteps=budget, callback=callback)
    train_time = time.perf_counter() - started - callback.eval_time
    eval_env.close()
    if callback.hit is not None:
        return Outcome(seed, True, callback.hit[0], train_time, callback.hit[1])
    return Outcome(seed, False, model.num_timesteps, train_time, callback.last_return)


def _print(side: str, outcome: Outcome) -> None:
    status = "reached" if outcome.reached else "NOT reached"
    print(
        f"  {side:<7} seed {outcome.seed}: {status} at {outcome.steps:>6} steps, "
        f"train time {outcome.train_time:7.2f} s, eval return {outcome.eval_return:8.1f}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "pendulum_sac.yaml")
    parser.add_argument("--budget", type=int, default=20_000, help="env steps per run (the zoo's 20k)")
    parser.add_argument(
        "--eval-every", type=int, default=1000, help="env steps between evaluations, both sides"
    )
    parser.add_argument("--only", choices=["canary", "sb3"], help="run one side only (tuning)")
    args = parser.parse_args(argv)

    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    config = load_config(args.config)
    if config.algo != "sac" or config.sac is None or config.env.id != "Pendulum-v1":
        parser.error(f"{args.config} must be a SAC config for Pendulum-v1")
    print(
        f"SAC Pendulum-v1 to eval return >= {TARGET} ({EVAL_EPISODES} deterministic episodes, "
        f"checked every {args.eval_every} steps, budget {args.budget}); torch threads 1"
    )
    print(
        f"Canary config: {args.config.name}: {config.env.num_envs} envs, {config.sac.model_dump(exclude={'replay'})}"
    )
    canary: list[Outcome] = []
    sb3: list[Outcome] = []
    for seed in args.seeds:
        print(f"seed {seed}", flush=True)
        if args.only != "sb3":
            canary.append(run_canary(config, seed, args.budget, args.eval_every))
            _print("canary", canary[-1])
        if args.only != "canary":
            sb3.append(run_sb3(seed, args.budget, args.eval_every))
            _print("sb3", sb3[-1])

    def median(outcomes: list[Outcome]) -> float:
        return statistics.median(o.train_time for o in outcomes)

    print("summary")
    for side, outcomes in (("canary", canary), ("sb3", sb3)):
        if outcomes:
            reached = sum(o.reached for o in outcomes)
            steps = np.median([o.steps for o in outcomes])
            print(
                f"  {side:<7} median train time {median(outcomes):7.2f} s, median steps {steps:>7.0f}, "
                f"reached {reached}/{len(outcomes)}"
            )
    if canary and sb3:
        ratio = median(canary) / median(sb3)
        print(f"  ratio canary/sb3 = {ratio:.3f} (goal <= 0.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
