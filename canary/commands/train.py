"""`canary train CONFIG.yaml`: one training in the foreground, no server; progress on stderr."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from canary.errors import CanaryError
from canary.nonfinite import to_text


def _format_validation_error(exc: Any) -> str:
    """One line naming each bad field of a pydantic ValidationError."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ())) or "config"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)


def _load(path: str, seed: int | None) -> Any:
    import yaml
    from pydantic import ValidationError

    from rl.config import load_config
    from rl.yaml_load import YAMLBudgetError, syntax_error_text

    if not Path(path).is_file():
        raise CanaryError(f"config file not found: {path}")
    try:
        config = load_config(path)
    except yaml.YAMLError as exc:
        if isinstance(exc, YAMLBudgetError):
            raise CanaryError(f"{path}: too much YAML for a run config: {exc}") from None
        raise CanaryError(f"{path}: {syntax_error_text(exc)}") from None
    except ValidationError as exc:
        raise CanaryError(f"{path}: {_format_validation_error(exc)}") from None
    except ValueError as exc:
        raise CanaryError(f"{path}: {exc}") from None
    except Exception as exc:  # YAML syntax errors and the like
        raise CanaryError(f"{path}: cannot parse: {exc}") from None
    if seed is not None:
        if seed < 0:
            raise CanaryError(f"--seed must be non-negative, got {seed}")
        config = config.with_seed(seed)
    return config


class ForegroundSink:
    """Writes points to a JSON Lines file, checkpoints to a directory, and draws a progress line."""

    def __init__(
        self,
        *,
        total_steps: int,
        jsonl: IO[str] | None,
        checkpoint_dir: Path | None,
        keep_last: int,
        progress: IO[str] | None,
    ) -> None:
        self.total_steps = total_steps
        self.jsonl = jsonl
        self.checkpoint_dir = checkpoint_dir
        self.keep_last = keep_last
        self.progress = progress
        self.step = 0
        self.sps = 0.0
        self.last_eval: str = ""
        self.saved: list[Path] = []
        self._last_draw = 0.0

    def log(self, metrics: Mapping[str, float], *, step: int) -> None:
        now = time.time()
        self.step = step
        if self.jsonl is not None:
            for key, value in metrics.items():
                point = {"step": step, "wall_time": now, "key": key, "value": float(value)}
                self.jsonl.write(to_text(point) + "\n")
            self.jsonl.flush()
        if "time/sps" in metrics:
            self.sps = float(metrics["time/sps"])
        if "eval/return" in metrics:
            text = f"eval/return {metrics['eval/return']:.1f}"
            if "eval/success_once" in metrics:
                text += f" success {metrics['eval/success_once']:.2f}"
            self.last_eval = text
            self._draw(force=True)
        else:
            self._draw()

    def _draw(self, force: bool = False) -> None:
        if self.progress is None:
            return
        now = time.monotonic()
        if not force and now - self._last_draw < 0.2:
            return
        self._last_draw = now
        frac = min(1.0, self.step / max(1, self.total_steps))
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        line = f"\r[{bar}] {self.step:,}/{self.total_steps:,} steps  {self.sps:,.0f} sps"
        if self.last_eval:
            line += f"  {self.last_eval}"
        self.progress.write(line.ljust(100))
        self.progress.flush()

    def save_checkpoint(self, state: dict[str, Any], *, step: int, metrics: Mapping[str, float]) -> None:
        if self.checkpoint_dir is None:
            return
        from rl.checkpoint import save_checkpoint

        path = save_checkpoint(state, self.checkpoint_dir / f"step_{step:012d}.pt")
        self.saved.append(path)
        while len(self.saved) > self.keep_last:
            self.saved.pop(0).unlink(missing_ok=True)

    def should_stop(self) -> None:
        return None

    def finish(self) -> None:
        if self.progress is not None:
            self._draw(force=True)
            self.progress.write("\n")
            self.progress.flush()


def run(args: argparse.Namespace) -> int:
    config = _load(args.config, args.seed)
    resume = None
    if config.resume_from:
        from rl.checkpoint import CheckpointError, load_checkpoint

        try:
            resume = load_checkpoint(config.resume_from)
        except CheckpointError as exc:
            raise CanaryError(f"resume_from: {exc}") from None

    from rl.envs import EnvSetupError
    from rl.train import train

    checkpoint_dir = Path(args.checkpoint_dir) if args.checkpoint_dir else None
    jsonl = None
    if args.log_jsonl:
        try:
            Path(args.log_jsonl).parent.mkdir(parents=True, exist_ok=True)
            jsonl = open(args.log_jsonl, "w", encoding="utf-8")  # noqa: SIM115 - closed in finally
        except OSError as exc:
            raise CanaryError(f"--log-jsonl: cannot write {args.log_jsonl}: {exc.strerror}") from None
    sink = ForegroundSink(
        total_steps=config.steps_to_run(),  # whole rollouts: where training really ends
        jsonl=jsonl,
        checkpoint_dir=checkpoint_dir,
        keep_last=config.checkpoint.keep_last,
        progress=None if args.quiet else sys.stderr,
    )
    try:
        result = train(config, sink, resume=resume)
    except EnvSetupError as exc:
        raise CanaryError(str(exc)) from None
    except ValueError as exc:
        raise CanaryError(str(exc)) from None
    finally:
        sink.finish()
        if jsonl is not None:
            jsonl.close()
    summary = ", ".join(f"{k} {v:.3g}" for k, v in result.eval_metrics.items())
    if not args.quiet:
        print(
            f"done: {result.final_step:,} steps, training time {result.train_time:.1f} s "
            f"(rollout {result.rollout_time:.1f} s, update {result.update_time:.1f} s); {summary}",
            file=sys.stderr,
        )
    return 0
