"""A drop-in for TensorBoard's `SummaryWriter` that logs to Canary, for CleanRL-style scripts.

Change one import and a script's metrics go to a Canary run:

    from canary.integrations.tensorboard import SummaryWriter   # was: from torch.utils.tensorboard import …
    writer = SummaryWriter(f"runs/{run_name}")
    writer.add_text("hyperparameters", "|param|value|\\n|-|-|\\n" + …)   # becomes the run's config
    writer.add_scalar("charts/episodic_return", ret, global_step)

The run is created at the first scalar, so the hyperparameters a script writes first (CleanRL's markdown
table, or `add_hparams`) become its config; `env_id`, `seed`, `total_timesteps` and the algorithm named in
`exp_name` are lifted to Canary's own config fields. When TensorBoard's writer is importable the event file is
written as well (pass `tensorboard=False` to skip it); anything else the script calls (`add_histogram`,
`add_image`, …) goes to that writer only. Set the project with `project=` or `CANARY_PROJECT`. The run's id
and dashboard URL are written to stderr once, when it is created (`quiet=True` or CANARY_QUIET=1: nothing).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import canary
from canary.errors import CanaryError
from canary.logreaders import parse_markdown_table
from canary.sdk import Run

_ALGOS = ("sac", "ppo", "td3", "ddpg", "dqn", "c51", "qdagger", "rpo")


def canary_config(hparams: Mapping[str, Any]) -> dict[str, Any]:
    """A run config from a script's hyperparameters: Canary's own fields where they are known, all kept raw."""
    config: dict[str, Any] = {"hparams": dict(hparams)}
    env_id = hparams.get("env_id") or hparams.get("env")
    if isinstance(env_id, str) and env_id:
        env: dict[str, Any] = {"id": env_id}
        if isinstance(hparams.get("num_envs"), int):
            env["num_envs"] = hparams["num_envs"]
        config["env"] = env
    for key in ("seed", "total_timesteps"):
        value = hparams.get(key)
        if isinstance(value, int) and not isinstance(value, bool):
            config[key] = value
    algo = hparams.get("algo")
    if not isinstance(algo, str):
        exp_name = str(hparams.get("exp_name") or "").lower()
        algo = next((a for a in _ALGOS if exp_name.startswith(a)), None)
    if isinstance(algo, str):
        config["algo"] = algo.lower()
    return config


def _tensorboard_writer(log_dir: str | None, enabled: bool | None, kwargs: dict[str, Any]) -> Any | None:
    if enabled is False:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter as TorchSummaryWriter
    except ImportError:
        if enabled:
            raise CanaryError("tensorboard=True needs torch and tensorboard installed") from None
        return None
    return TorchSummaryWriter(log_dir=log_dir, **kwargs)


def _number(value: Any, tag: str) -> float:
    if hasattr(value, "item"):
        value = value.item()  # a 0-d tensor or NumPy scalar
    try:
        return float(value)
    except (TypeError, ValueError):
        raise CanaryError(
            f"add_scalar({tag!r}): value must be a number, got {type(value).__name__}"
        ) from None


class SummaryWriter:
    """TensorBoard's writer interface (`add_scalar`, `add_scalars`, `add_text`, `add_hparams`, …) over a Canary run."""

    def __init__(
        self,
        log_dir: str | os.PathLike[str] | None = None,
        comment: str = "",
        *,
        project: str | None = None,
        name: str | None = None,
        group: str | None = None,
        config: Mapping[str, Any] | None = None,
        tags: list[str] | None = None,
        run: Run | None = None,
        tensorboard: bool | None = None,
        server: str | None = None,
        token: str | None = None,
        mode: str = "online",
        quiet: bool | None = None,
        **writer_kwargs: Any,
    ) -> None:
        self.log_dir = str(log_dir) if log_dir is not None else None
        self.project = project or os.environ.get("CANARY_PROJECT") or "tensorboard"
        self.name = name or (Path(self.log_dir).name if self.log_dir else None) or (comment or None)
        self.group = group
        self.tags = tags
        self.server = server
        self.token = token
        self.mode = mode
        self.quiet = quiet
        self.hparams: dict[str, Any] = {}
        self.extra_config = dict(config or {})
        self.run = run
        self.closed = False
        if comment:
            writer_kwargs["comment"] = comment
        self.tb = _tensorboard_writer(self.log_dir, tensorboard, writer_kwargs)

    # -- the run --

    def _ensure_run(self) -> Run:
        if self.run is None:
            config = (
                {**canary_config(self.hparams), **self.extra_config} if self.hparams else self.extra_config
            )
            self.run = canary.init(
                self.project,
                name=self.name,
                group=self.group,
                config=config or None,
                tags=self.tags,
                server=self.server,
                token=self.token,
                mode=self.mode,  # type: ignore[arg-type]
                quiet=self.quiet,
            )
        return self.run

    # -- TensorBoard's interface --

    def add_scalar(
        self,
        tag: str,
        scalar_value: Any,
        global_step: int | None = None,
        walltime: float | None = None,
        **kwargs: Any,
    ) -> None:
        """Log one scalar at `global_step` (Canary stamps its own wall time; `walltime` goes to the event file)."""
        value = _number(scalar_value, tag)
        self._ensure_run().log({tag: value}, step=None if global_step is None else int(global_step))
        if self.tb is not None:
            self.tb.add_scalar(tag, scalar_value, global_step, walltime, **kwargs)

    def add_scalars(
        self,
        main_tag: str,
        tag_scalar_dict: Mapping[str, Any],
        global_step: int | None = None,
        walltime: float | None = None,
    ) -> None:
        """Log several scalars at once, each as `main_tag/tag`."""
        metrics = {f"{main_tag}/{tag}": _number(v, f"{main_tag}/{tag}") for tag, v in tag_scalar_dict.items()}
        self._ensure_run().log(metrics, step=None if global_step is None else int(global_step))
        if self.tb is not None:
            self.tb.add_scalars(main_tag, dict(tag_scalar_dict), global_step, walltime)

    def add_text(
        self, tag: str, text_string: str, global_step: int | None = None, walltime: float | None = None
    ) -> None:
        """Text goes to the event file; a hyperparameters table written before the first scalar becomes the config."""
        if tag.startswith("hyperparameters") and self.run is None:
            self.hparams.update(parse_markdown_table(text_string))
        if self.tb is not None:
            self.tb.add_text(tag, text_string, global_step, walltime)

    def add_hparams(
        self, hparam_dict: Mapping[str, Any], metric_dict: Mapping[str, Any], *args: Any, **kwargs: Any
    ) -> None:
        """Hyperparameters become the config (before the first scalar); the metrics are logged as scalars."""
        if self.run is None:
            self.hparams.update(hparam_dict)
        metrics = {k: _number(v, k) for k, v in metric_dict.items()}
        if metrics:
            self._ensure_run().log(metrics)
        if self.tb is not None:
            self.tb.add_hparams(dict(hparam_dict), dict(metric_dict), *args, **kwargs)

    def flush(self) -> None:
        """Send what was logged so far."""
        if self.run is not None and not self.closed:
            self.run.flush()
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        """Finish the run (everything logged is delivered first) and close the event file."""
        if self.closed:
            return
        self.closed = True
        if self.run is not None:
            if self.run.attached:
                self.run.close()
            else:
                self.run.finish()
        if self.tb is not None:
            self.tb.close()

    def __enter__(self) -> SummaryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getattr__(self, name: str) -> Callable[..., Any]:
        # add_histogram, add_image, add_video, …: the event file's business; without one, quietly nothing.
        if name.startswith("__"):
            raise AttributeError(name)
        tb = self.__dict__.get("tb")
        if tb is not None:
            return getattr(tb, name)
        if name.startswith("add_"):
            return lambda *args, **kwargs: None
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")
