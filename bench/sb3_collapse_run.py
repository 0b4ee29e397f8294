"""Train one Stable-Baselines3 run of the labelled collapse set, with its intervention, and write its log.

SB3 runs log through SB3's own logger: JSON Lines points {"step", "wall_time", "key", "value"} (gzip) through a
small output format, SB3's TensorBoard format for the runs marked `tb`, CSV points for the runs marked `csv`, or
SB3's own writers for the runs marked `native` (progress.csv, progress.json, its text log.txt); a `native =
"monitor"` run's log is a folder of the Monitor wrapper's per-env files instead, as `make_vec_env(monitor_dir=...)`
and the RL Zoo leave them.
SAC runs add a callback that measures what SB3 does not log (policy entropy and mean Q on a replay batch, action
saturation) under Canary's metric names, as a user's own callback would; a `default_keys` run keeps SB3's own
keys only and writes those measurements to a sidecar truth file that the labelling rule reads and the detectors
are never given.
"""

from __future__ import annotations

import copy
import functools
import gzip
import importlib.util
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from collapse_log_writers import PointsWriter
from collapse_runs import RunSpec
from stable_baselines3.common.logger import KVWriter


class _Points(KVWriter):
    """An SB3 logger output format that writes every scalar as one point (JSON Lines or CSV, gzip)."""

    def __init__(self, writer: PointsWriter) -> None:
        self.writer = writer

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        now = time.time()
        for key, value in key_values.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                try:
                    value = float(value)  # numpy scalars
                except (TypeError, ValueError):
                    continue
            self.writer.write(int(step), now, key, float(value))

    def close(self) -> None:
        self.writer.close()


@functools.cache
def _lunar_lander_class() -> Any:
    """Gymnasium's LunarLander, loaded from its own file.

    Importing it as gymnasium.envs.box2d.lunar_lander runs that package's __init__, which imports CarRacing,
    and CarRacing needs pygame even unrendered; LunarLander itself needs only Box2D (box2d==2.3.10).
    """
    import gymnasium as gym

    path = Path(gym.__file__).parent / "envs" / "box2d" / "lunar_lander.py"
    spec = importlib.util.spec_from_file_location("gymnasium_lunar_lander", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.LunarLander


def _gym_make(env_id: str) -> Any:
    """gym.make(env_id), with the registered spec (time limit, kwargs) kept for the Box2D landers."""
    import gymnasium as gym

    if env_id.startswith("LunarLander"):
        return gym.make(replace(gym.spec(env_id), entry_point=_lunar_lander_class()))
    return gym.make(env_id)


def _make_env(spec: RunSpec, switch: dict[str, Any], monitor_file: str | None = None) -> Any:
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.monitor import Monitor

    class Intervened(gym.Wrapper):
        """What the agent sees and does once `switch["on"]`: its reward changed (Monitor inside keeps the
        original), its observations corrupted by noise (a failing sensor, a normalisation bug), or its actions
        mirrored before they reach the env (a sign or mapping bug in the action path)."""

        def __init__(self, env: Any) -> None:
            super().__init__(env)
            self.rng = np.random.default_rng(spec.seed + 7919)

        def _observe(self, obs: Any) -> Any:
            if switch["on"] and switch["kind"] == "obs_noise":
                noisy = obs + self.rng.normal(0.0, switch["value"], size=np.shape(obs))
                return noisy.astype(np.asarray(obs).dtype)
            return obs

        def reset(self, **kwargs: Any) -> Any:
            obs, info = self.env.reset(**kwargs)
            return self._observe(obs), info

        def step(self, action: Any) -> Any:
            if switch["on"] and switch["kind"] == "action_flip":
                space = self.env.action_space
                if isinstance(space, gym.spaces.Discrete):
                    # the mirrored actions swapped: CartPole's pushes, Acrobot's torques, LunarLander's side engines
                    pair = {2: {0: 1, 1: 0}, 3: {0: 2, 2: 0}, 4: {1: 3, 3: 1}}[int(space.n)]
                    action = pair.get(int(action), int(action))
                else:
                    action = -np.asarray(action)
            obs, reward, terminated, truncated, info = self.env.step(action)
            if switch["on"]:
                kind = switch["kind"]
                if kind == "reward_scale":
                    reward = float(reward) * switch["value"]
                elif kind == "reward_alive_penalty":
                    reward = switch["value"]
                elif kind == "nan_reward" and not switch.get("fired"):
                    reward = float("nan")
                    switch["fired"] = True
            return self._observe(obs), reward, terminated, truncated, info

    def factory() -> Any:
        env = _gym_make(spec.env_id)
        env = Monitor(env, filename=monitor_file)  # a file only for a run logged by its Monitor files
        env = Intervened(env)
        return env

    return factory


def _sac_diagnostics(model: Any) -> dict[str, float]:
    """Policy entropy, mean Q and action saturation on a replay batch (what SB3's SAC does not log)."""
    import torch as th

    if model.replay_buffer.size() < 256:
        return {}
    batch = model.replay_buffer.sample(256, env=model._vec_normalize_env)
    with th.no_grad():
        actions, log_prob = model.actor.action_log_prob(batch.observations)
        q = th.cat(model.critic(batch.observations, actions), dim=1)
    return {
        "losses/entropy": float(-log_prob.mean()),
        "losses/qf_mean_values": float(q.mean()),
        "train/action_saturation": float((actions.abs() > 0.99).float().mean()),
    }


def train_sb3(spec: RunSpec, out_dir: Path) -> tuple[Path, str | None]:
    """Train `spec` with SB3, apply its intervention, and write its log (and truth file) into `out_dir`."""
    import numpy as np
    import torch as th
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import (
        CSVOutputFormat,
        HumanOutputFormat,
        JSONOutputFormat,
        Logger,
        TensorBoardOutputFormat,
    )
    from stable_baselines3.common.vec_env import DummyVecEnv

    th.set_num_threads(1)
    # With argument validation on (the default), a NaN reaching the policy raises inside SB3 and kills training
    # before the next log dump, so the log never shows it; off, training goes on with NaN losses, as in
    # libraries that do not validate (and as python -O runs do).
    th.distributions.Distribution.set_default_validate_args(
        not (spec.nan_tolerant or (spec.intervention and spec.intervention.kind == "nan_reward"))
    )
    switch: dict[str, Any] = {"on": False, "kind": spec.intervention.kind if spec.intervention else ""}
    if spec.intervention:
        switch.update(spec.intervention.params)
    tmp = Path(tempfile.mkdtemp(prefix="collapse_log_"))
    # A "monitor" run's log is what SB3's Monitor wrapper writes, one file per env ({i}.monitor.csv)
    monitors = [str(tmp / str(i)) if spec.native == "monitor" else None for i in range(spec.n_envs)]
    venv = DummyVecEnv([_make_env(spec, switch, monitors[i]) for i in range(spec.n_envs)])
    cls = SAC if spec.algo == "sac" else PPO
    # SB3 writes into the policy_kwargs it is given (use_sde); a copy keeps the specs, which share those dicts
    # and whose MANIFEST entries are rebuilt from them, as they were written
    hparams = copy.deepcopy(spec.hparams)
    model: Any = cls(  # SAC or PPO: the intervention reaches into whichever it is
        "MlpPolicy", venv, seed=spec.seed, verbose=0, stats_window_size=spec.stats_window, **hparams
    )

    log_name = f"{spec.name}.csv.gz" if spec.csv else f"{spec.name}.jsonl.gz"
    formats: list[Any] = []
    if spec.native == "monitor":
        log_name = spec.name  # a folder of the Monitor files; SB3's logger writes nowhere
    elif spec.native == "log":
        log_name = f"{spec.name}.log.txt.gz"
        native_file = tmp / "log.txt"
        formats = [HumanOutputFormat(str(native_file))]  # SB3's text log, as its "log" format writes it
    elif spec.native:
        log_name = f"{spec.name}.progress.{spec.native}.gz"
        native_file = tmp / f"progress.{spec.native}"
        formats = [(CSVOutputFormat if spec.native == "csv" else JSONOutputFormat)(str(native_file))]
    elif spec.tb:
        formats = [TensorBoardOutputFormat(str(tmp))]
    else:
        formats = [_Points(PointsWriter(tmp / log_name, "csv" if spec.csv else spec.encoding))]
    model.set_logger(Logger(str(tmp), formats))
    # A default-keys run's diagnostics: measured as for every SAC run, kept out of the log
    truth = PointsWriter(tmp / f"{spec.name}.truth.jsonl.gz") if spec.default_keys else None

    class Driver(BaseCallback):
        """Applies the intervention at its step and, for SAC, logs at a fixed env-step cadence."""

        def __init__(self) -> None:
            super().__init__()
            self.next_log = spec.log_every
            self.start = time.time()
            self.saved: dict[str, Any] = {}
            self.reverted = False

        def _intervene(self) -> None:
            iv = spec.intervention
            assert iv is not None
            switch["on"] = True
            # what a transient intervention (params["until"]) puts back when it ends
            self.saved = {
                "target_entropy": getattr(model, "target_entropy", None),
                "tau": getattr(model, "tau", None),
                "n_epochs": getattr(model, "n_epochs", None),
                "learning_rate": model.learning_rate,
                "lr_schedule": model.lr_schedule,
            }
            new_lr = iv.params.get("lr") if iv.kind != "lr" else iv.params["value"]
            if iv.kind == "target_entropy":
                model.target_entropy = float(iv.params["value"])
            if iv.kind == "tau":
                model.tau = float(iv.params["value"])
            if iv.params.get("reset_buffer"):
                model.replay_buffer.reset()  # what a resume without the saved buffer starts from
            if iv.kind == "n_epochs":
                model.n_epochs = int(iv.params["value"])
            if new_lr is not None:
                lr = float(new_lr)
                model.learning_rate = lr
                model.lr_schedule = lambda _progress: lr  # SB3 resets optimizer lrs from this every update
                for opt in (
                    [model.policy.optimizer]
                    if spec.algo == "ppo"
                    else [
                        model.actor.optimizer,
                        model.critic.optimizer,
                        model.ent_coef_optimizer,
                    ]
                ):
                    if opt is not None:
                        for group in opt.param_groups:
                            group["lr"] = lr

        def _revert(self) -> None:
            """End a transient intervention: the reward, tau, target entropy, epochs and learning rate as before."""
            switch["on"] = False
            saved = self.saved
            if saved["target_entropy"] is not None:
                model.target_entropy = saved["target_entropy"]
            if saved["tau"] is not None:
                model.tau = saved["tau"]
            if saved["n_epochs"] is not None:
                model.n_epochs = saved["n_epochs"]
            model.learning_rate = saved["learning_rate"]
            # SB3 sets the optimizers' learning rates from the schedule at the next update
            model.lr_schedule = saved["lr_schedule"]
            self.reverted = True

        def _on_training_start(self) -> None:
            if spec.intervention and spec.intervention.at_step == 0:
                self._intervene()  # active from the first step: before any transition or update

        def _on_step(self) -> bool:
            iv = spec.intervention
            if iv and not switch["on"] and not self.reverted and self.num_timesteps >= iv.at_step:
                self._intervene()
            if iv and switch["on"] and "until" in iv.params and self.num_timesteps >= iv.params["until"]:
                self._revert()
            if iv and iv.kind == "slowdown" and switch["on"]:
                time.sleep(iv.params["sleep_s"])
            if spec.algo == "sac" and self.num_timesteps >= self.next_log:
                self.next_log += spec.log_every
                diagnostics = _sac_diagnostics(model)
                if truth is not None:
                    now = time.time()
                    for key, value in diagnostics.items():
                        truth.write(self.num_timesteps, now, key, value)
                    # a progress.csv/json log dumps when SB3 does; a text log at the harness's cadence (SB3's
                    # own, every 4 episodes, leaves 3 to 4 tables in a 12,000-step MuJoCo run); a Monitor-file
                    # run has no logger output
                    if spec.native in ("", "log"):
                        model.dump_logs()  # SB3's own dump: time/*, rollout/* and the train/* it recorded
                    return True
                for key, value in diagnostics.items():
                    self.logger.record(key, value)
                infos = list(model.ep_info_buffer)
                if infos:
                    self.logger.record("rollout/ep_rew_mean", float(np.mean([e["r"] for e in infos])))
                    self.logger.record("rollout/ep_len_mean", float(np.mean([e["l"] for e in infos])))
                elapsed = max(time.time() - self.start, 1e-9)
                self.logger.record(
                    "time/fps", int(self.num_timesteps / elapsed)
                )  # SB3's own (cumulative) fps
                self.logger.dump(self.num_timesteps)
            return True

    # SAC: the callback dumps every log_every steps; PPO: SB3 dumps after every rollout.
    log_interval = 10**9 if spec.algo == "sac" else 1
    if spec.native:
        log_interval = 4 if spec.algo == "sac" else 1  # SB3's own defaults
    if spec.native == "log" and spec.algo == "sac":
        log_interval = 10**9  # the callback dumps
    ended: str | None = None
    try:
        model.learn(total_timesteps=spec.total_timesteps, callback=Driver(), log_interval=log_interval)
    except (ValueError, RuntimeError) as exc:
        # A NaN that reached the policy: SB3's distribution refuses it (ValueError), or a discrete policy's
        # sampler does (torch.multinomial's RuntimeError); training dies there, as a user's run would.
        if isinstance(exc, RuntimeError) and "nan" not in str(exc).lower():
            raise
        ended = f"training stopped at step {model.num_timesteps}: {str(exc).splitlines()[0][:120]}"
    except AssertionError as exc:
        # NaN actions that reached a Box2D world after the NaN reward: its ray casts assert a non-zero length
        # (BipedalWalker's lidar) and the run dies there. Any other failed assertion is a bug of ours.
        if not switch.get("fired"):
            raise
        ended = f"training stopped at step {model.num_timesteps}: the env asserted {str(exc)[:100]!r}"
    model.logger.close()
    if truth is not None:
        truth.close()
    venv.close()

    out_dir.mkdir(parents=True, exist_ok=True)
    if spec.tb:
        target = out_dir / spec.name
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir()
        for f in tmp.glob("events.out.tfevents.*"):
            shutil.copy(f, target / f.name)
    elif spec.native == "monitor":
        target = out_dir / log_name
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir()
        for f in sorted(tmp.glob("*.monitor.csv")):
            with f.open("rb") as src, gzip.open(target / f"{f.name}.gz", "wb") as dst:
                shutil.copyfileobj(src, dst)
    elif spec.native:
        target = out_dir / log_name
        with native_file.open("rb") as src, gzip.open(target, "wb") as dst:
            shutil.copyfileobj(src, dst)
    else:
        target = out_dir / log_name
        shutil.copy(tmp / log_name, target)
    if truth is not None:
        shutil.copy(tmp / f"{spec.name}.truth.jsonl.gz", out_dir / f"{spec.name}.truth.jsonl.gz")
    shutil.rmtree(tmp, ignore_errors=True)
    return target, ended
