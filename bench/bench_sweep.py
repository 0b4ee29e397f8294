"""Sweep early stopping (issue 15): the same small grid with and without successive halving, compute and answer.

A real server and local workers (`canary worker`, one torch thread each) run one grid sweep twice: first with
no pruner, every point trained to the end, then with `early_stop.pruner: successive_halving` on env steps.
Both sweeps have the same points, seeds and search seed, and a trial is deterministic in its seed, so a point
the pruner lets through trains exactly as it did in the first sweep. For each it prints the compute used
(training wall time, time/rollout_time + time/update_time at each trial's last step, summed over trials,
from the runs' metrics) and the env steps trained, the points pruned and how far past its rung each pruned
seed trained before the stop reached it; then the compute ratio, and the explicit check: is the pruned
sweep's best point the full sweep's, or one whose full-sweep score lies within the full best's 95% interval.
Goal: pruning saves >= 40% of the compute and finds the same best point (or one within its interval).

The task is PPO on CartPole-v1 (configs/cartpole_ppo.yaml's setting for 40,000 env steps), a grid of learning
rate × update epochs, 12 points × 2 seeds (with two, a 95% interval is wide: t is 12.7). The score is the env steps until the deterministic eval return
first reaches 475 (CartPole-v1's own "solved" threshold; a seed that never does counts as its whole run), so
it does not saturate as the final return does (many points end at 500) and it does not depend on how busy
the machine is. A point's interval is Student-t 95% over its seeds' scores, from the full sweep. Rungs are at
5,000, 10,000 and 20,000 env steps (reduction factor 2); none is cut at 5,000 (`min_early_stopping_rate` 1:
after two evaluations the distance from 475 says little, and the full sweep's best was cut there), and no
point is cut at a rung until 4 points reached it (`min_points`, the spec's default). One point runs at a time (max_parallel 1, its seeds on the workers).
The server asks for heartbeats every 0.5 s: a stop reaches a trial at its next heartbeat after the rung's
eval has been sent (the SDK sends every 0.5 s).

    python bench/bench_sweep.py                    # about 30 minutes on 2 cores at load 10-20
    python bench/bench_sweep.py --min-early-stopping-rate 0   # cut from 5,000 env steps too
    python bench/bench_sweep.py --timesteps 20000 --lrs 0.001,0.005 --epochs 4 --min-points 1   # a quick check
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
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
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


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
        "eval": {"every_steps": 2500, "episodes": 5},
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
            "min_points": args.min_points,
            "min_early_stopping_rate": args.min_early_stopping_rate,
        }
    return {
        "name": f"bench-{'pruned' if pruned else 'full'}",
        "base": base_config(args.timesteps),
        "parameters": {
            "ppo.learning_rate": {"values": [float(v) for v in args.lrs.split(",")]},
            "ppo.update_epochs": {"values": [int(v) for v in args.epochs.split(",")]},
        },
        "seeds": args.seeds,
        "metric": {
            "name": METRIC,
            "goal": "maximize",
            "score": "time_to_threshold",
            "threshold": args.threshold,
            "axis": "env_steps",
        },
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


def params_text(params: dict[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={v}" for k, v in params.items())


def params_key(params: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((k, repr(v)) for k, v in params.items()))


def interval(point: dict[str, Any]) -> tuple[float, float, float] | None:
    """A point's mean score over its seeds with the Student-t 95% interval (None without two scored seeds)."""
    scores = [float(t["score"]) for t in point["trials"] if t["score"] is not None]
    if len(scores) < 2:
        return None
    mean = statistics.fmean(scores)
    half = T95.get(len(scores) - 1, 1.96) * statistics.stdev(scores) / math.sqrt(len(scores))
    return mean, mean - half, mean + half


def interval_text(found: tuple[float, float, float] | None) -> str:
    if found is None:
        return "no interval"
    mean, low, high = found
    return f"{mean:,.0f} [{low:,.0f}, {high:,.0f}]"


def report(args: argparse.Namespace, results: dict[str, tuple[dict[str, Any], float, float, int]]) -> None:
    """The figures: each point in both sweeps, the compute of each, their ratio, and the best-point check."""
    full, pruned = results["full"][0], results["pruned"][0]
    score = f"env steps to {METRIC} >= {args.threshold:g}"
    print(
        f"sweep: PPO CartPole-v1, {args.timesteps:,} env steps a trial, grid {' x '.join(full['parameters'])} "
        f"({full['planned_points']} points x {len(full['seeds'])} seeds), {args.workers} workers; score: "
        f"{score} (never: the whole run), lower is better; successive halving, rungs from "
        f"{args.min_resource:,.0f} env steps, reduction factor {args.reduction_factor}, min_early_stopping_rate "
        f"{args.min_early_stopping_rate}, min_points {args.min_points}"
    )
    in_pruned = {params_key(p["params"]): p for p in pruned["points"]}
    lags: list[float] = []
    print(f"{'point':<38} {'full: score [95%]':<28} pruned sweep")
    for point in sorted(full["points"], key=lambda p: params_key(p["params"])):
        other = in_pruned.get(params_key(point["params"]))
        if other is None:
            there = "not run"
        else:
            trained = [t["last_step"] or 0 for t in other["trials"]]
            there = f"{other['state']}, {statistics.fmean(trained):,.0f} env steps a seed"
            if other["state"] == "pruned" and other["rungs"]:
                cut = float(other["rungs"][-1]["resource"])
                lags += [step - cut for step in trained if step]
                there += f", cut at rung {other['rungs'][-1]['rung']} ({cut:,.0f})"
            elif other["state"] == "done":
                there += f", score {interval_text(interval(other))}"
        print(f"{params_text(point['params']):<38} {interval_text(interval(point)):<28} {there}")
    for name in ("full", "pruned"):
        sweep, wall, seconds, trials = results[name]
        points = sweep["counts"]["points"]
        best = sweep["best"]
        print(
            f"{name:>6}: compute {seconds:7.1f} s of training over {trials} trials; "
            f"{points['done']} points scored, {points['pruned']} pruned, {points['failed']} failed; "
            f"wall {wall:.0f} s; best {params_text(best['params']) if best else 'none'}"
            + (f" (score {best['score']:,.0f})" if best and best["score"] is not None else "")
        )
    steps = {
        name: sum(t["last_step"] or 0 for p in results[name][0]["points"] for t in p["trials"])
        for name in results
    }
    print(
        f"env steps trained: full {steps['full']:,}, pruned {steps['pruned']:,} "
        f"(ratio {steps['pruned'] / max(steps['full'], 1):.2f})"
    )
    if lags:
        print(
            f"a pruned seed trained {statistics.median(lags):,.0f} env steps past its rung (median of {len(lags)}; "
            f"{min(lags):,.0f} to {max(lags):,.0f}) before the stop reached it"
        )
    ratio = results["pruned"][2] / results["full"][2] if results["full"][2] > 0 else float("nan")
    saves = ratio <= 0.6
    print(
        f"compute ratio pruned/full: {ratio:.2f} (saves {1 - ratio:.0%}; goal: saves >= 40%: "
        f"{'met' if saves else 'not met'})"
    )
    if full["best"] is None or pruned["best"] is None:
        print("best point: one of the sweeps has none; goal not met")
        return
    by_key = {params_key(p["params"]): p for p in full["points"]}
    full_best = by_key[params_key(full["best"]["params"])]
    found = by_key[params_key(pruned["best"]["params"])]
    best_band = interval(full_best)
    tied = [
        params_text(p["params"])
        for p in full["points"]
        if best_band is not None
        and (mine := interval(p)) is not None
        and best_band[1] <= mine[0] <= best_band[2]
    ]
    print(
        f"full sweep's best: {params_text(full_best['params'])}, score {interval_text(best_band)}; "
        f"{len(tied)} of {len(full['points'])} points' full-sweep scores lie within it"
    )
    same = found is full_best
    found_band = interval(found)
    within = (
        found_band is not None and best_band is not None and best_band[1] <= found_band[0] <= best_band[2]
    )
    ranked = sorted(full["points"], key=lambda p: (p["score"] is None, p["score"]))
    rank = next(i for i, p in enumerate(ranked) if p is found) + 1
    print(
        f"pruned sweep's best: {params_text(found['params'])}, its full-sweep score {interval_text(found_band)} "
        f"(rank {rank} of {len(ranked)} in the full sweep): "
        + ("the same best point" if same else f"{'within' if within else 'outside'} the full best's interval")
    )
    full_best_there = in_pruned.get(params_key(full_best["params"]))
    if not same and full_best_there is not None:
        print(
            f"the full sweep's best in the pruned sweep: {full_best_there['state']}, {full_best_there['reason']}"
        )
    goal = saves and (same or within)
    print(
        f"goal (saves >= 40% and the same best point or one within its interval): {'met' if goal else 'not met'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--lrs", default="0.001,0.0025,0.005,0.01", help="ppo.learning_rate grid")
    parser.add_argument("--epochs", default="1,2,4", help="ppo.update_epochs grid")
    parser.add_argument("--threshold", type=float, default=475.0, help="the eval return a point must reach")
    parser.add_argument("--min-resource", type=float, default=5_000, help="the first rung, in env steps")
    parser.add_argument("--reduction-factor", type=int, default=2)
    parser.add_argument("--min-points", type=int, default=4, help="points at a rung before any is cut there")
    parser.add_argument(
        "--min-early-stopping-rate",
        type=int,
        default=1,
        help="rungs left uncut (Optuna's s): 1 cuts from 10,000",
    )
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per sweep before giving up")
    parser.add_argument("--save", type=Path, help="also write both sweeps as the API answered them (JSON)")
    parser.add_argument("--report", type=Path, help="print the figures of a --save file instead of running")
    args = parser.parse_args()
    if args.report is not None:
        saved = json.loads(args.report.read_text())
        print(f"(from {args.report}: load average {saved['load']})")
        report(args, {name: tuple(value) for name, value in saved["results"].items()})
        return
    load = [f"{os.getloadavg()[0]:.1f}"]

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

    load.append(f"{os.getloadavg()[0]:.1f}")
    print(f"load average (1 min) at start and end: {', '.join(load)} on {os.cpu_count()} cores")
    if args.save is not None:
        args.save.write_text(json.dumps({"load": load, "results": results}))
    report(args, results)


if __name__ == "__main__":
    main()
