"""Train one run of the labelled collapse set with Canary's own trainers (`canary train --log-jsonl`).

A Canary collapse resumes the run from its own checkpoint at the onset with a changed setting; the run's log is
the first run up to the checkpoint, then the resumed run.
"""

from __future__ import annotations

import gzip
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from collapse_runs import RunSpec


def _canary_train(config: dict[str, Any], workdir: Path, name: str, checkpoints: bool) -> Path:
    """One `canary train` process; returns its JSON Lines log."""
    import subprocess

    import yaml

    cfg_path = workdir / f"{name}.yaml"
    cfg_path.write_text(yaml.safe_dump(config))
    log = workdir / f"{name}.jsonl"
    cmd = [sys.executable, "-m", "canary.cli", "train", str(cfg_path), "--log-jsonl", str(log), "--quiet"]
    if checkpoints:
        cmd += ["--checkpoint-dir", str(workdir / "checkpoints")]
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parent.parent)
    return log


def train_canary(spec: RunSpec, out_dir: Path) -> tuple[Path, str | None]:
    """A Canary run; a collapse resumes the same run's checkpoint at the onset with the changed settings."""
    tmp = Path(tempfile.mkdtemp(prefix="collapse_log_"))
    algo = spec.algo.removeprefix("canary_")
    base: dict[str, Any] = {
        "algo": algo,
        "env": {"id": spec.env_id, "num_envs": spec.n_envs},
        "total_timesteps": spec.total_timesteps,
        "seed": spec.seed,
        "torch_threads": 1,
        "device": "cpu",
        "log_every_steps": spec.log_every,
        algo: dict(spec.hparams),
        "eval": {"every_steps": 1000 if algo == "sac" else 5000, "episodes": 3},
    }
    iv = spec.intervention
    if iv is None:
        lines = _canary_train(base, tmp, spec.name, checkpoints=False).read_text().splitlines()
    else:
        first = {**base, "checkpoint": {"every_steps": iv.at_step, "keep_last": 5}}
        first_log = _canary_train(first, tmp, spec.name + "_a", checkpoints=True)
        ckpts = sorted((tmp / "checkpoints").glob("*.pt"))
        at = [c for c in ckpts if int(c.stem.split("_")[-1]) == iv.at_step]
        if not at:
            raise RuntimeError(f"no checkpoint at step {iv.at_step} (have {[c.name for c in ckpts]})")
        second = {**base, "resume_from": str(at[0]), algo: {**base[algo], **iv.params}}
        second_log = _canary_train(second, tmp, spec.name + "_b", checkpoints=False)
        # The run's history is the first run up to the checkpoint, then the resumed run.
        lines = [ln for ln in first_log.read_text().splitlines() if json.loads(ln)["step"] <= iv.at_step]
        lines += [ln for ln in second_log.read_text().splitlines() if json.loads(ln)["step"] > iv.at_step]
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{spec.name}.jsonl.gz"
    with gzip.open(target, "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return target, None
