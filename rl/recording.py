"""Evaluation episodes recorded to Rerun `.rrd` files, offline (a file sink; no viewer is ever spawned).

A trainer asks for a recorder at each evaluation and hands it to `rl.evaluation.evaluate`:

    last_eval = evaluate(policy, eval_envs, n, seed=s, recorder=eval_recorder(config, sink, step=global_step))

`eval_recorder` returns None (nothing recorded) unless `config.eval.record` is set or the sink asks for one
recording (`sink.take_recording_request()`, e.g. right after a collapse alert). Files go to
`<artifact dir>/recordings/` (the sink's `recording_dir`, else `checkpoint_dir`), where the server lists them.

One file per evaluation holds, for each recorded eval env (the first `max_envs`) and its first episode(s):
`env_<i>/action`, `env_<i>/reward`, `env_<i>/observation` as scalar series, `env_<i>/return` (running),
`env_<i>/success` (at the episode's end, where the env reports success) and `env_<i>/frame` (rendered images,
where the env renders `rgb_array`), on the timeline `step` (steps within the episode) and `episode`.
A JSON file beside it notes the evaluation's step, reason, episodes, frames and metrics.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rl.config import RunConfig
from rl.envs import StepResult, VecEnv
from rl.evaluation import PolicyFn, evaluate

log = logging.getLogger("canary.rl")

RECORDINGS = "recordings"
APPLICATION_ID = "canary-eval"
FrameFn = Callable[[int], np.ndarray | None]


def recording_dir(sink: Any) -> Path | None:
    """Where a sink's recordings go: its `recording_dir`, else `<checkpoint_dir>/recordings`; None if it has neither."""
    direct = getattr(sink, "recording_dir", None)
    if direct:
        return Path(direct)
    checkpoints = getattr(sink, "checkpoint_dir", None)
    return Path(checkpoints) / RECORDINGS if checkpoints else None


def _frame_source(envs: VecEnv) -> FrameFn | None:
    """A function giving env i's rendered rgb frame, when the eval envs render `rgb_array`; else None."""
    render = getattr(envs, "render_env", None)  # a VecEnv that renders one env on request
    if callable(render):
        return render
    vec = getattr(envs, "_vec", None)
    subenvs = getattr(vec, "envs", None)  # Gymnasium's SyncVectorEnv keeps its sub-envs in .envs
    if not subenvs or getattr(subenvs[0], "render_mode", None) != "rgb_array":
        return None

    missing: list[str] = []  # set once the renderer proves unavailable, so frames are skipped from then on

    def frame(i: int) -> np.ndarray | None:
        if missing:
            return None
        try:
            image = subenvs[i].render()
        except gym.error.DependencyNotInstalled as exc:
            # A recording without frames still holds the actions, rewards and observations; a missing
            # renderer (pygame for classic control) must not end a training run at its first evaluation.
            missing.append(str(exc))
            log.warning("recording without frames: %s", exc)
            return None
        return None if image is None else np.asarray(image)

    return frame


class EpisodeRecorder:
    """Records what `evaluate` sees for the first `max_envs` eval envs, `episodes` episodes each, to one .rrd.

    It is the rl.evaluation.Recorder that evaluate() calls: start, on_step per step, close.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        step: int | None = None,
        reason: str = "evaluation",
        max_envs: int = 1,
        episodes: int = 1,
        frames: bool = True,
        jpeg_quality: int | None = 80,
    ) -> None:
        if max_envs < 1 or episodes < 1:
            raise ValueError(f"max_envs and episodes must be at least 1, got {max_envs} and {episodes}")
        self.path = Path(path)
        self.step = step
        self.reason = reason
        self.max_envs = max_envs
        self.episodes = episodes
        self.frames = frames
        self.jpeg_quality = jpeg_quality
        self.frame_count = 0
        self.steps_recorded = 0
        self.finished: list[dict[str, float]] = []
        self._rec: Any = None
        self._frame: FrameFn | None = None
        self._t: list[int] = []
        self._episode: list[int] = []
        self._return: list[float] = []
        self._envs = 0

    # -- what evaluate() calls --

    def start(self, envs: VecEnv, obs: torch.Tensor) -> None:
        """Open the file and log the first observation (and frame) of each recorded env."""
        import rerun as rr

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
        self._rec.save(self.path)
        self._envs = min(self.max_envs, envs.num_envs)
        self._frame = _frame_source(envs) if self.frames else None
        self._t = [0] * self._envs
        self._episode = [0] * self._envs
        self._return = [0.0] * self._envs
        values = obs.detach().cpu().numpy()
        for i in range(self._envs):
            self._at(i)
            self._rec.log(f"env_{i}/observation", rr.Scalars(values[i].astype(np.float64).reshape(-1)))
            self._log_frame(i)

    def on_step(self, actions: torch.Tensor, result: StepResult) -> None:
        """Log one evaluation step: each recorded env's action, reward, next observation and frame."""
        import rerun as rr

        if self._rec is None:
            return
        act = actions.detach().cpu().numpy()
        reward = result.reward.detach().cpu().numpy().reshape(-1)
        final = result.final_obs.detach().cpu().numpy()
        done = (result.terminated | result.truncated).detach().cpu().numpy().reshape(-1)
        ended = iter(result.episodes)
        records: dict[int, dict[str, float]] = {}
        for i in np.flatnonzero(done).tolist():
            record = next(ended, None)
            if record is not None:
                records[i] = record
        for i in range(self._envs):
            if self._episode[i] >= self.episodes:
                continue
            self._t[i] += 1
            self._return[i] += float(reward[i])
            self._at(i)
            self._rec.log(f"env_{i}/action", rr.Scalars(np.asarray(act[i], dtype=np.float64).reshape(-1)))
            self._rec.log(f"env_{i}/reward", rr.Scalars([float(reward[i])]))
            self._rec.log(f"env_{i}/return", rr.Scalars([self._return[i]]))
            self._rec.log(f"env_{i}/observation", rr.Scalars(final[i].astype(np.float64).reshape(-1)))
            self.steps_recorded += 1
            if done[i]:
                record = records.get(i, {})
                if "success_once" in record:
                    self._rec.log(f"env_{i}/success", rr.Scalars([float(record["success_once"])]))
                self._rec.log(
                    f"env_{i}/episode_end",
                    rr.TextLog(
                        f"episode {self._episode[i]} ended: return {self._return[i]:.4g}, {self._t[i]} steps"
                    ),
                )
                self.finished.append({"env": i, "return": self._return[i], "length": self._t[i], **record})
                self._episode[i] += 1
                self._t[i] = 0
                self._return[i] = 0.0
            else:
                self._log_frame(i)

    def close(self, metrics: Mapping[str, float] | None = None) -> Path | None:
        """Finish the file, write the notes beside it, and return its path (None if nothing was recorded)."""
        if self._rec is None:
            return None
        self._rec.flush()
        self._rec.disconnect()  # closes the file sink, writing the footer
        self._rec = None
        notes = {
            "step": self.step,
            "reason": self.reason,
            "episodes": len(self.finished),
            "steps": self.steps_recorded,
            "frames": self.frame_count,
            "metrics": {k: float(v) for k, v in (metrics or {}).items()},
            "finished": self.finished,
        }
        self.path.with_suffix(".json").write_text(json.dumps(notes, default=float), encoding="utf-8")
        return self.path

    # -- inside --

    def _at(self, i: int) -> None:
        self._rec.set_time("step", sequence=self._t[i])
        self._rec.set_time("episode", sequence=self._episode[i])

    def _log_frame(self, i: int) -> None:
        import rerun as rr

        if self._frame is None:
            return
        try:
            image = self._frame(i)
        except Exception as exc:  # a renderer that fails must not fail the evaluation
            log.warning("recording: rendering eval env %d failed (%s); no more frames", i, exc)
            self._frame = None
            return
        if image is None or image.ndim != 3:
            return
        archetype: Any = rr.Image(image)
        if self.jpeg_quality is not None and image.shape[-1] == 3:
            archetype = archetype.compress(jpeg_quality=self.jpeg_quality)
        self._rec.log(f"env_{i}/frame", archetype)
        self.frame_count += 1


def recording_path(directory: Path, *, step: int | None, reason: str = "evaluation") -> Path:
    """The file for a recording at `step`: sortable by step, with the reason where it is not a plain evaluation."""
    stem = f"eval_step{step:012d}" if step is not None else "eval"
    if reason != "evaluation":
        stem += "_" + "".join(c if c.isalnum() else "-" for c in reason)[:40]
    path = directory / f"{stem}.rrd"
    n = 1
    while path.exists():
        n += 1
        path = directory / f"{stem}_{n}.rrd"
    return path


def eval_recorder(config: RunConfig, sink: Any, *, step: int) -> EpisodeRecorder | None:
    """A recorder for this evaluation when the config or the sink asks for one and there is a place to write."""
    take = getattr(sink, "take_recording_request", None)
    requested = take() if callable(take) else None
    if not config.eval.record and not requested:
        return None
    directory = recording_dir(sink)
    if directory is None:
        log.warning("recording: the sink has no artifact directory; evaluation at step %d not recorded", step)
        return None
    reason = requested if isinstance(requested, str) else "evaluation"
    return EpisodeRecorder(recording_path(directory, step=step, reason=reason), step=step, reason=reason)


def record_evaluation(
    policy_fn: PolicyFn,
    eval_envs: VecEnv,
    directory: str | os.PathLike[str],
    *,
    step: int,
    reason: str = "on-demand",
    episodes: int = 1,
    seed: int | None = None,
) -> Path | None:
    """Run and record one evaluation now (e.g. right after a collapse alert); returns the .rrd written."""
    recorder = EpisodeRecorder(
        recording_path(Path(directory), step=step, reason=reason), step=step, reason=reason, episodes=1
    )
    evaluate(policy_fn, eval_envs, episodes, seed=seed, recorder=recorder)
    return recorder.path if recorder.path.exists() else None
