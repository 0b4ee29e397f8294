"""Stable-Baselines3 → Canary: every value SB3's logger records, under SB3's own names, plus episode statistics.

    from canary.integrations.sb3 import CanaryCallback
    model.learn(total_timesteps=100_000, callback=CanaryCallback(project="pendulum"))

The callback adds a writer to the model's logger, so each `logger.dump()` sends every recorded scalar
(`train/actor_loss`, `train/ent_coef`, `rollout/ep_rew_mean`, `time/fps`, …) at step `num_timesteps`, exactly
as SB3's TensorBoard and CSV outputs see them. Finished episodes (the `"episode"` entry SB3's Monitor wrapper
puts in `infos`) are logged as `episode/return` and `episode/length` at the step they ended; the collapse
detectors read SB3's smoothed `rollout/ep_rew_mean` instead, so single noisy episodes raise no alarm.

With `on_collapse="stop"` (or a run whose config says `collapse: {on_collapse: stop}`), the callback asks the
server for the run's alerts every `poll_every_s` seconds and ends `learn()` cleanly (its `_on_step` returns
False) once an alert of at least `min_severity` is there.
"""

from __future__ import annotations

import logging
import numbers
import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter

import canary
from canary.client import CanaryClient
from canary.errors import CanaryError
from canary.sdk import DEFAULT_SERVER, Run

log = logging.getLogger("canary")

SEVERITY_RANK = {"info": 0, "warning": 1, "critical": 2}
# SB3's logger excludes keys per output format by these names; a key excluded from all of them is dropped.
_CANARY_FORMAT = "canary"
_HYPERPARAMETERS = (
    "learning_rate",
    "gamma",
    "batch_size",
    "buffer_size",
    "learning_starts",
    "tau",
    "train_freq",
    "gradient_steps",
    "ent_coef",
    "target_entropy",
    "n_steps",
    "n_epochs",
    "gae_lambda",
    "clip_range",
    "vf_coef",
    "max_grad_norm",
    "use_sde",
)


def scalar_value(value: Any) -> float | None:
    """The value as a float when it is a plain number (Python or NumPy, 0-d arrays too); None otherwise."""
    if isinstance(value, bool | np.bool_):
        return float(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, np.ndarray) and value.size == 1 and np.issubdtype(value.dtype, np.number):
        return float(value.reshape(-1)[0])
    return None  # strings, videos, figures, images, hparams, tensors: not scalars


class CanaryWriter(KVWriter):
    """An SB3 logger output that logs each dump's scalars to a Canary run at the dump's step."""

    def __init__(self, run: Run) -> None:
        self.run = run
        self.dumps = 0

    def write(
        self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0
    ) -> None:
        """Log every scalar SB3 recorded since the last dump (keys excluded for "canary" are left out)."""
        metrics: dict[str, float] = {}
        for key, value in key_values.items():
            excluded = key_excluded.get(key) or ()
            if _CANARY_FORMAT in excluded:
                continue
            number = scalar_value(value)
            if number is not None:
                metrics[key] = number
        if metrics and not self.run.finished:
            self.run.log(metrics, step=int(step))
            self.dumps += 1

    def close(self) -> None:
        """Nothing to release: the callback owns the run."""


def model_config(model: Any) -> dict[str, Any]:
    """What a Canary run should know about an SB3 model: algo, env, hyperparameters, seed, length."""
    algo = type(model).__name__.lower()
    config: dict[str, Any] = {"algo": algo, "library": "stable-baselines3"}
    env = model.get_env()
    env_id = None
    if env is not None:
        try:
            spec = env.get_attr("spec", [0])[0]
            env_id = getattr(spec, "id", None)
        except Exception:  # a custom VecEnv without get_attr: the id is only a label
            env_id = None
        config["env"] = {"id": env_id or type(env).__name__, "num_envs": int(env.num_envs)}
    hyper: dict[str, Any] = {"policy": type(model.policy).__name__}
    for name in _HYPERPARAMETERS:
        if not hasattr(model, name):
            continue
        value = getattr(model, name)
        number = scalar_value(value)
        if number is not None:
            hyper[name] = int(value) if isinstance(value, numbers.Integral) else number
        elif isinstance(value, str):
            hyper[name] = value
        elif callable(value):
            hyper[name] = "schedule"
        elif value is not None:
            hyper[name] = str(value)
    config[algo] = hyper
    if isinstance(model.seed, int):
        config["seed"] = model.seed
    total = getattr(model, "_total_timesteps", None)
    if isinstance(total, int) and total > 0:
        config["total_timesteps"] = total
    return config


class CanaryCallback(BaseCallback):
    """Log an SB3 training to Canary; optionally stop it when the run's collapse policy says so.

    `run` is a run you started yourself with `canary.init(...)`; without it the callback starts one in
    `project` when training starts (with the model's algo, env and hyperparameters as config, merged with
    `config`) and finishes it when training ends. A run it starts is announced once on stderr (its id and
    dashboard URL); `quiet=True` or CANARY_QUIET=1 says nothing.
    """

    def __init__(
        self,
        project: str = "sb3",
        run: Run | None = None,
        *,
        name: str | None = None,
        group: str | None = None,
        config: Mapping[str, Any] | None = None,
        tags: list[str] | None = None,
        server: str | None = None,
        token: str | None = None,
        on_collapse: str | None = None,
        min_severity: str | None = None,
        poll_every_s: float = 10.0,
        log_episodes: bool = True,
        finish: bool | None = None,
        verbose: int = 0,
        quiet: bool | None = None,
        **init_kwargs: Any,
    ) -> None:
        super().__init__(verbose)
        if on_collapse not in (None, "notify", "stop", "rollback"):
            raise CanaryError(f"on_collapse must be notify, stop or rollback, got {on_collapse!r}")
        if min_severity not in (None, "warning", "critical"):
            raise CanaryError(f"min_severity must be warning or critical, got {min_severity!r}")
        if poll_every_s < 0:
            raise CanaryError(f"poll_every_s must be >= 0, got {poll_every_s}")
        self.project = project
        self.run = run
        self.name = name
        self.group = group
        self.extra_config = dict(config or {})
        self.tags = tags
        self.server = server
        self.token = token
        self.on_collapse = on_collapse
        self.min_severity = min_severity
        self.poll_every_s = poll_every_s
        self.log_episodes = log_episodes
        self.finish = run is None if finish is None else finish
        self.init_kwargs = {"quiet": quiet, **init_kwargs}
        self.writer: CanaryWriter | None = None
        self.stopped_by: dict[str, Any] | None = None  # the alert that ended training, if one did
        self._client: CanaryClient | None = None
        self._policy = "notify"
        self._threshold = "critical"
        self._next_poll = 0.0

    # -- SB3 hooks --

    def _init_callback(self) -> None:
        if self.run is None:
            config = {**model_config(self.model), **self.extra_config}
            if self.on_collapse is not None:
                collapse = dict(config.get("collapse") or {})
                collapse["on_collapse"] = self.on_collapse
                config["collapse"] = collapse
            self.run = canary.init(
                self.project,
                name=self.name,
                group=self.group,
                config=config,
                server=self.server,
                token=self.token,
                tags=self.tags,
                **self.init_kwargs,
            )
        if self.writer is None or self.writer not in self.model.logger.output_formats:
            self.writer = CanaryWriter(self.run)
            self.model.logger.output_formats.append(self.writer)
        self._resolve_policy()

    def _on_step(self) -> bool:
        if self.log_episodes:
            self._log_episodes()
        return not self._collapse_says_stop()

    def _on_training_end(self) -> None:
        if self.writer is not None:
            self.model.logger.output_formats.remove(self.writer)
            self.writer = None
        if self.run is not None and self.finish and not self.run.finished:
            if self.stopped_by:
                # Stopped by its collapse policy: a result cut short, as a Canary job's stop is.
                signature = self.stopped_by["signature"]
                stop = {
                    "stopped_by_alert": signature,
                    "stop_reason": f"collapse policy: {signature}; stopping",
                }
                self.run.finish(status="stopped", summary=stop)
            else:
                self.run.finish()
        if self._client is not None:
            self._client.close()
            self._client = None

    # -- inside --

    def _log_episodes(self) -> None:
        assert self.run is not None
        for info in self.locals.get("infos") or ():
            episode = info.get("episode") if isinstance(info, dict) else None
            if not episode:
                continue
            metrics = {}
            if "r" in episode:
                metrics["episode/return"] = float(episode["r"])
            if "l" in episode:
                metrics["episode/length"] = float(episode["l"])
            if "is_success" in info:
                metrics["episode/success"] = float(bool(info["is_success"]))
            if metrics and not self.run.finished:
                self.run.log(metrics, step=int(self.num_timesteps))

    def _resolve_policy(self) -> None:
        """Pick the collapse policy: the callback's own argument, else the run's config on the server."""
        assert self.run is not None
        self._policy = self.on_collapse or "notify"
        self._threshold = self.min_severity or "critical"
        if self.run.id is None or self.run.mode != "online":
            return
        if self.on_collapse is not None and self.min_severity is not None:
            return
        try:
            config = self._alerts_client().get_run(self.run.id).get("config") or {}
        except CanaryError as exc:  # the server is away: the run's logs are spooled; keep the defaults
            log.warning("canary: could not read run %s's collapse policy: %s", self.run.id, exc)
            return
        raw = config.get("collapse")
        collapse: dict[str, Any] = raw if isinstance(raw, dict) else {}
        if self.on_collapse is None and collapse.get("on_collapse") in ("notify", "stop", "rollback"):
            self._policy = collapse["on_collapse"]
        if self.min_severity is None and collapse.get("min_severity") in ("warning", "critical"):
            self._threshold = collapse["min_severity"]

    def _alerts_client(self) -> CanaryClient:
        if self._client is None:
            server = self.server or os.environ.get("CANARY_SERVER") or DEFAULT_SERVER
            token = self.token if self.token is not None else os.environ.get("CANARY_TOKEN")
            self._client = CanaryClient(server, token)
        return self._client

    def _collapse_says_stop(self) -> bool:
        """True once the run has an alert the stop policy acts on (asked at most every poll_every_s)."""
        if self._policy != "stop" or self.stopped_by is not None:
            return self.stopped_by is not None
        now = time.monotonic()
        if now < self._next_poll:
            return False
        self._next_poll = now + self.poll_every_s
        assert self.run is not None
        assert self.run.id is not None
        try:
            alerts = self._alerts_client().list_alerts(self.run.id)
        except CanaryError as exc:
            log.warning("canary: could not read run %s's alerts: %s", self.run.id, exc)
            return False
        from rl.collapse.alerts import INFRASTRUCTURE

        floor = SEVERITY_RANK[self._threshold]
        for alert in alerts:
            if alert.get("signature") in INFRASTRUCTURE:
                continue  # a slow machine is no reason to stop learning
            if SEVERITY_RANK.get(str(alert.get("severity")), 0) >= floor:
                self.stopped_by = alert
                log.warning(
                    "canary: run %s raised %s (%s) at step %s; stopping training (on_collapse=stop)",
                    self.run.id,
                    alert.get("signature"),
                    alert.get("severity"),
                    alert.get("onset_step"),
                )
                return True
        return False
