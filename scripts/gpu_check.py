"""The GPU path, run for real: CUDA tests, then SAC and PPO on ManiSkill PickCube-v1 (GPU backend, state
observations) until evaluation success_once reaches 0.9, and one JSON line with both training wall times.

    bash scripts/gpu-check.sh                 # on a machine with one NVIDIA GPU; about 8 minutes at most
    python scripts/gpu_check.py --dry-run     # the exact commands and configs, without running them

Each training is `canary train` on the shipped GPU config (configs/pickcube_sac_gpu.yaml, configs/pickcube_ppo.yaml)
with its budget cut to fit (`--sac-seconds`, `--ppo-seconds` of wall time each) and evaluation often enough to
see the threshold crossed; the time reported is the training wall time (rollout + update, evaluation left out,
as Compare measures it) at the first evaluation whose success_once reaches the threshold, interpolated from
the logged `time/rollout_time` and `time/update_time`. The fast-SAC study found PPO about 50% faster than SAC
to solve PickCube; `sac_over_ppo` below 1.5 beats that gap, below 1.0 reverses it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
THRESHOLD = 0.9
# Evaluations every this many env steps: often enough that the crossing is placed within a few percent.
EVAL_EVERY = {"sac": 51_200, "ppo": 204_800}
# Env steps each training may take at most (the wall-time cap usually ends it first).
MAX_STEPS = {"sac": 3_000_000, "ppo": 20_000_000}


def config_for(algo: str) -> dict[str, Any]:
    """The shipped GPU config of `algo`, with the evaluation cadence and step cap of this check."""
    path = CONFIGS / ("pickcube_sac_gpu.yaml" if algo == "sac" else "pickcube_ppo.yaml")
    config = yaml.safe_load(path.read_text())
    config["total_timesteps"] = MAX_STEPS[algo]
    config["eval"] = {**config.get("eval", {}), "every_steps": EVAL_EVERY[algo]}
    config["log_every_steps"] = EVAL_EVERY[algo]
    config["name"] = f"gpu-check-{algo}"
    return config


def train_command(config_path: Path, log_path: Path) -> list[str]:
    """The `canary train` command line for one training (no checkpoints: this is a timing)."""
    return [
        sys.executable,
        "-m",
        "canary.cli",
        "train",
        str(config_path),
        "--log-jsonl",
        str(log_path),
        "--quiet",
    ]


def first_crossing(points: list[dict[str, Any]], threshold: float = THRESHOLD) -> dict[str, Any]:
    """Where eval/success_once first reached `threshold`: its step and the training seconds spent by then."""
    evals = sorted((p["step"], p["value"]) for p in points if p.get("key") == "eval/success_once")
    train: dict[int, float] = {}
    for p in points:
        if p.get("key") in ("time/rollout_time", "time/update_time") and isinstance(
            p.get("value"), int | float
        ):
            train[p["step"]] = train.get(p["step"], 0.0) + float(p["value"])
    clock = sorted(train.items())
    best = max((v for _, v in evals), default=None)
    for step, value in evals:
        if value is not None and value >= threshold:
            return {"reached": True, "step": step, "train_seconds": _at(clock, step), "best": best}
    return {
        "reached": False,
        "step": None,
        "train_seconds": clock[-1][1] if clock else None,
        "best": best,
    }


def _at(clock: list[tuple[int, float]], step: int) -> float | None:
    """Training seconds at `step`, linear between the logged points around it."""
    if not clock:
        return None
    before = [(s, t) for s, t in clock if s <= step]
    after = [(s, t) for s, t in clock if s >= step]
    if not before:
        return after[0][1] * step / after[0][0] if after[0][0] else after[0][1]
    if not after:
        return before[-1][1]
    (s0, t0), (s1, t1) = before[-1], after[0]
    return t0 if s1 == s0 else t0 + (t1 - t0) * (step - s0) / (s1 - s0)


def read_points(path: Path) -> list[dict[str, Any]]:
    """The JSON lines a training wrote, up to the last whole one (a training cut at its time cap)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


def run_training(algo: str, workdir: Path, seconds: float) -> dict[str, Any]:
    config_path = workdir / f"{algo}.yaml"
    config_path.write_text(yaml.safe_dump(config_for(algo)))
    log_path = workdir / f"{algo}.jsonl"
    started = time.monotonic()
    proc = subprocess.Popen(train_command(config_path, log_path), cwd=ROOT)
    cut = False
    while proc.poll() is None:
        points = read_points(log_path)
        if first_crossing(points)["reached"]:
            break
        if time.monotonic() - started > seconds:
            cut = True
            break
        time.sleep(2.0)
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    result = first_crossing(read_points(log_path))
    result.update(
        wall_seconds=round(time.monotonic() - started, 1), cut_at_time_cap=cut, exit_code=proc.returncode
    )
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sac-seconds", type=float, default=240.0)
    parser.add_argument("--ppo-seconds", type=float, default=150.0)
    parser.add_argument("--skip-tests", action="store_true", help="leave out the CUDA test marks")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and configs, run nothing")
    args = parser.parse_args(argv)
    work = (
        Path(tempfile.gettempdir(), "canary-gpu-check")
        if args.dry_run
        else Path(tempfile.mkdtemp(prefix="canary-gpu-check-"))
    )
    tests = [sys.executable, "-m", "pytest", "-q", "-m", "gpu", "tests/"]
    if args.dry_run:
        print(" ".join(tests))
        for algo in ("sac", "ppo"):
            print(" ".join(train_command(work / f"{algo}.yaml", work / f"{algo}.jsonl")))
            print(yaml.safe_dump(config_for(algo)), end="")
        return 0
    report: dict[str, Any] = {}
    if not args.skip_tests:
        started = time.monotonic()
        code = subprocess.call(tests, cwd=ROOT, env={**os.environ, "CANARY_GPU_CHECK": "1"})
        report["cuda_tests"] = {"exit_code": code, "seconds": round(time.monotonic() - started, 1)}
    report["sac"] = run_training("sac", work, args.sac_seconds)
    report["ppo"] = run_training("ppo", work, args.ppo_seconds)
    sac_t, ppo_t = report["sac"]["train_seconds"], report["ppo"]["train_seconds"]
    both = report["sac"]["reached"] and report["ppo"]["reached"] and sac_t and ppo_t
    report["sac_over_ppo"] = round(sac_t / ppo_t, 3) if both and not math.isclose(ppo_t, 0.0) else None
    report["threshold"] = THRESHOLD
    print(json.dumps(report))  # the one line this script is for
    return 0 if both else 1


if __name__ == "__main__":
    sys.exit(main())
