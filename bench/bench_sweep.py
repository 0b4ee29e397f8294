"""Sweep early stopping (issue 15): the same small grid with and without successive halving, compute and answer.

A real server and local workers (`canary worker`, one torch thread each) run one grid sweep twice: first with
no pruner, every point trained to the end, then with `early_stop.pruner: successive_halving` on env steps.
Both sweeps have the same points, seeds and search seed, so a point the pruner lets through trains exactly
as it did in the first sweep. For each it prints the compute used (training wall time, time/rollout_time +
time/update_time at each trial's last step, summed over trials, from the runs' metrics), the points pruned,
and the best point with its 95% interval over seeds; then the compute ratio, and whether the pruned sweep's
best point is the full sweep's, or one whose full-sweep value lies within the full sweep's best interval.
Goal: pruning saves >= 40% of the compute and finds the same best point (or one within its interval).

The task is PPO on CartPole-v1 (configs/cartpole_ppo.yaml with fewer env steps), a grid of learning rate ×
update epochs, 8 points × 2 seeds; the server asks for heartbeats every 0.5 s so a pruned trial hears of it
within one PPO iteration or two. One point runs at a time (max_parallel 1, its seeds on the workers), so
each point is compared at a rung with all the points before it.

    python bench/bench_sweep.py                    # about 8-12 minutes on 2 busy cores
    python bench/bench_sweep.py --timesteps 20000 --lrs 0.001,0.005 --epochs 4   # a quick check
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from servers import ROOT, start_server, stop

TOKEN = "bench-token-0123456789"
TRAIN_TIME_KEYS = ("time/rollout_time", "time/update_time")
METRIC = "eval/return"


def base_config(timesteps: int) -> dict[str, Any]:
    """configs/cartpole_ppo.yaml's setting, for fewer env steps and a shorter evaluation."""
    return {
        "algo": "ppo",
        "env": {"id": "CartPole-v1", "num_envs": 16},
        "total_timesteps": timesteps,
        "device": "cpu",
        "torch_threads": 1,
        "ppo": {
            "num_steps": 32,
            "learning_rate": 0.005,
            "anneal_lr": True,
            "anneal_clip": True,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "num_minibatches": 1,
            "update_epochs": 4,
            "ent_coef": 0.0,
            "vf_coef": 1.0,
            "hidden_sizes": [64, 64],
            "activation": "tanh",
        },
        "eval": {"every_steps": 5000, "episodes": 5},
    }


def spec(args: argparse.Namespace, *, pruned: bool) -> dict[str, Any]:
    """The sweep both runs ask for; only early_stop differs."""
    early_stop: dict[str, Any] = {"pruner": "none"}
    if pruned:
        early_stop = {
            "pruner": "successive_halving",
            "resource": "env_steps",
            "min_resource": args.min_resource,
            "reduction_factor": args.reduction_factor,
        }
    return {
        "name": f"bench-{'pruned' if pruned else 'full'}",
        "base": base_config(args.timesteps),
        "parameters": {
            "ppo.learning_rate": {"values": [float(v) for v in args.lrs.split(",")]},
            "ppo.update_epochs": {"values": [int(v) for v in args.epochs.split(",")]},
        },
        "seeds": args.seeds,
        "metric": {"name": METRIC, "goal": "maximize", "score": "final"},
        "method": "grid",
        "max_parallel": 1,
        "early_stop": early_stop,
        "search_seed": 0,
    }


def start_workers(url: str, count: int, logs: Path) -> list[subprocess.Popen[bytes]]:
    """`canary worker` processes, one torch thread each, their output in logs/."""
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "CANARY_QUIET": "1",
        "CANARY_SPOOL_DIR": str(logs / "spool"),
    }
    workers = []
    for i in range(count):
        out = (logs / f"worker-{i}.log").open("wb")
        argv = [
            sys.executable,
            "-m",
            "canary.cli",
            "worker",
            "--server",
            url,
            "--token",
            TOKEN,
            "--poll",
            "0.2",
        ]
        workers.append(subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT))
        out.close()
    return workers


def run_sweep(client: httpx.Client, body: dict[str, Any], timeout: float) -> tuple[dict[str, Any], float]:
    """Submit a sweep and wait for it to finish; the sweep as the API answers, and its wall time."""
    started = time.monotonic()
    response = client.post("/api/sweeps", json=body)
    response.raise_for_status()
    sweep_id = response.json()["id"]
    said = 0.0
    while True:
        sweep: dict[str, Any] = client.get(f"/api/sweeps/{sweep_id}").json()
        elapsed = time.monotonic() - started
        if sweep["state"] != "running":
            return sweep, elapsed
        if elapsed > timeout:
            client.post(f"/api/sweeps/{sweep_id}/cancel")
            raise SystemExit(f"{body['name']}: not finished after {timeout:.0f} s; cancelled it")
        if elapsed - said >= 30:
            said = elapsed
            points = sweep["counts"]["points"]
            ended = sum(points[s] for s in ("done", "pruned", "failed", "cancelled"))
            print(
                f"  {body['name']}: {ended}/{sweep['planned_points']} points after {elapsed:.0f} s",
                file=sys.stderr,
            )
        time.sleep(1.0)


def compute_used(client: httpx.Client, sweep: dict[str, Any]) -> tuple[float, int]:
    """Training seconds summed over the sweep's trials (each run's cumulative rollout + update time), and trials."""
    query = {"tag": sweep["tag"], "latest": ",".join(TRAIN_TIME_KEYS), "config": "", "limit": 1000}
    runs = client.get("/api/runs", params=query).json()["runs"]
    total = sum(sum(float(r["latest"].get(k, 0.0)) for k in TRAIN_TIME_KEYS) for r in runs)
    return total, len(runs)


def point_text(point: dict[str, Any] | None) -> str:
    if point is None:
        return "none"
    m = point["metric"]
    interval = f" [{m['low']:.1f}, {m['high']:.1f}]" if m["low"] is not None else ""
    params = ", ".join(f"{k}={v}" for k, v in point["params"].items())
    return f"{params}: {METRIC} {m['center']:.1f}{interval} (n={m['n']})"


def params_key(params: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, repr(v)) for k, v in params.items()))


def inside(value: float | None, metric: dict[str, Any]) -> bool:
    """Whether a value lies within a point's 95% interval (none with one seed)."""
    low, high = metric["low"], metric["high"]
    return value is not None and low is not None and low <= value <= high


def report(args: argparse.Namespace, results: dict[str, tuple[dict[str, Any], float, float, int]]) -> None:
    """The figures: each point in both sweeps, the compute of each, their ratio, and the best points."""
    full, pruned = results["full"][0], results["pruned"][0]
    print(
        f"sweep: PPO CartPole-v1, {args.timesteps:,} env steps a trial, grid {' × '.join(full['parameters'])} "
        f"({full['planned_points']} points × {len(full['seeds'])} seeds), {args.workers} workers, "
        f"successive halving from {args.min_resource:,.0f} env steps, reduction factor {args.reduction_factor}"
    )
    in_pruned = {params_key(p["params"]): p for p in pruned["points"]}
    print(f"{'point':<48} {'full: ' + METRIC + ' [95%]':<32} pruned sweep")
    for point in sorted(full["points"], key=lambda p: params_key(p["params"])):
        other = in_pruned.get(params_key(point["params"]))
        params = ", ".join(f"{k}={v}" for k, v in point["params"].items())
        m = point["metric"]
        shown = f"{m['center']:.1f}" + (f" [{m['low']:.1f}, {m['high']:.1f}]" if m["low"] is not None else "")
        if other is None:
            there = "not run"
        else:
            trained = sum(t["last_step"] or 0 for t in other["trials"]) / max(len(other["trials"]), 1)
            rung = (
                f", {other['reason'].split(':')[0]}" if other["state"] == "pruned" and other["reason"] else ""
            )
            there = f"{other['state']}, {trained:,.0f} env steps a seed{rung}"
        print(f"{params:<48} {shown:<32} {there}")
    for name in ("full", "pruned"):
        sweep, wall, seconds, trials = results[name]
        points = sweep["counts"]["points"]
        print(
            f"{name:>6}: compute {seconds:7.1f} s of training over {trials} trials; "
            f"{points['done']} points scored, {points['pruned']} pruned, {points['failed']} failed; "
            f"wall {wall:.0f} s; best {point_text(sweep['best'])}"
        )
    steps = {
        name: sum(t["last_step"] or 0 for p in results[name][0]["points"] for t in p["trials"])
        for name in results
    }
    print(
        f"env steps trained: full {steps['full']:,}, pruned {steps['pruned']:,} "
        f"(ratio {steps['pruned'] / max(steps['full'], 1):.2f})"
    )
    ratio = results["pruned"][2] / results["full"][2] if results["full"][2] > 0 else float("nan")
    print(f"compute ratio pruned/full: {ratio:.2f} (saves {1 - ratio:.0%}; goal: saves >= 40%)")
    if full["best"] is None or pruned["best"] is None:
        print("best point: one of the sweeps has none; goal not met")
        return
    same = params_key(full["best"]["params"]) == params_key(pruned["best"]["params"])
    found = next(p for p in full["points"] if params_key(p["params"]) == params_key(pruned["best"]["params"]))
    value = found["metric"]["center"]
    within = inside(value, full["best"]["metric"])
    if same:
        verdict = "the same best point"
    else:
        where = "within" if within else "outside"
        verdict = f"a different point, whose full-sweep value {value:.1f} is {where} the full best's interval"
        # The other way round too: is the full sweep's best within the interval of the point pruning found?
        back = inside(full["best"]["metric"]["center"], pruned["best"]["metric"])
        verdict += f"; the full best's value is {'within' if back else 'outside'} the found point's interval"
    goal = ratio <= 0.6 and (same or within)
    print(f"best point: {verdict}; goal {'met' if goal else 'not met'}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--lrs", default="0.0005,0.001,0.0025,0.005", help="ppo.learning_rate grid")
    parser.add_argument("--epochs", default="1,4", help="ppo.update_epochs grid")
    parser.add_argument("--min-resource", type=float, default=10_000, help="the first rung, in env steps")
    parser.add_argument("--reduction-factor", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per sweep before giving up")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="canary-bench-sweep-") as tmp:
        root = Path(tmp)
        env = {"CANARY_HEARTBEAT_SECONDS": "0.5", "CANARY_REAPER_INTERVAL_S": "0.5"}
        server, url = start_server(root / "data", token=TOKEN, env=env, log=root / "server.log")
        workers = start_workers(url, args.workers, root)
        results: dict[str, tuple[dict[str, Any], float, float, int]] = {}
        try:
            with httpx.Client(
                base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60
            ) as client:
                for name, prune in (("full", False), ("pruned", True)):
                    sweep, wall = run_sweep(client, spec(args, pruned=prune), args.timeout)
                    seconds, trials = compute_used(client, sweep)
                    results[name] = (sweep, wall, seconds, trials)
        finally:
            for worker in workers:
                worker.terminate()
            for worker in workers:
                try:
                    worker.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    worker.kill()
            stop(server)

    report(args, results)


if __name__ == "__main__":
    main()
