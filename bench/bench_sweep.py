"""Sweep early stopping (issue 15): the same grid with and without successive halving, compute and answer.

Real servers and local workers (`canary worker`, one torch thread each) run one grid sweep twice: once with no
pruner, every point trained to the end, once with `early_stop.pruner: successive_halving` on env steps. Both
sweeps have the same points, seeds and search seed, and a trial is deterministic in its seed, so a point the
pruner lets through trains exactly as it does in the full sweep. For each it prints the compute used
(training wall time, time/rollout_time + time/update_time at each trial's last step, summed over trials, from
the runs' metrics) and the env steps trained, the points pruned and how far past its rung each pruned seed
trained before the stop reached it; then both ratios (env steps and training seconds), and the best-point
check: is the pruned sweep's best the full sweep's; if not, does its full-sweep mean lie within the full
best's 95% interval, and what is its rank among the full sweep's points.
Goal: pruning saves >= 40% of the compute and finds the same best point (or one within its interval).

Training seconds are wall-clock seconds, so they grow with the machine's load. By default (`--mode
concurrent`) the two sweeps run at the same time, each on a server of its own with workers of its own, so
both see the same load. Once the pruned sweep ends, the full sweep's tail runs on a quieter machine (its
workers have the cores to themselves), which makes the full sweep's seconds cheaper than they would have been:
the training-seconds ratio is then conservative, never flattering to pruning. `--mode sequential` runs them
one after the other on one server (the earlier design: their seconds are comparable only if the load held).

The task is PPO on CartPole-v1 (configs/cartpole_ppo.yaml's setting for 40,000 env steps), a grid of learning
rate x update epochs x entropy coefficient, 4 x 3 x 2 = 24 points x 3 seeds (with three seeds a point's 95%
interval is +- 4.30 standard errors; with two it was 12.7, and every point lay within the best's). The score
is the env steps until the deterministic eval return first reaches 475 (CartPole-v1's own "solved"
threshold; a seed that never does counts as its whole run), so it does not saturate as the final return does
and it does not depend on how busy the machine is. A point's interval is Student-t 95% over its seeds'
scores, from the full sweep. Rungs are at 10,000 and 20,000 env steps (min_resource 5,000, reduction factor
2, `min_early_stopping_rate` 1: no cut at 5,000, where only the evaluation at 2,560 counts, evaluations
falling at multiples of 512 env steps; the earlier design's runs cut the best point there), and no point is
cut at a rung until 4 points reached it (`min_points`, the spec's default; the point itself counts, so the
first 3 points pass every rung). One point runs at a time (max_parallel 1), its 3 seeds side by side on
3 workers per sweep (a rung waits for every live seed, so a seed left queued would hold its point's others
past the rung). The servers ask for heartbeats every 0.5 s: a stop reaches a trial at its next heartbeat
after the rung's eval has been sent (the SDK sends every 0.5 s). A seed that passes a rung before its
point's other seeds is paused there until the point is decided (its job cancelled with a final checkpoint,
requeued to resume from it if the point goes on); the bench prints how many seeds were paused and resumed.

Beside training seconds it prints the CPU seconds of the training processes (each worker's reaped
children, /proc/PID/stat): the whole of each child, its start (imports: a few seconds, paid again by every
resume), evaluations and checkpoints included, and not inflated by how many processes share a core.

    nice -n 5 python bench/bench_sweep.py --save sweep.json   # 35 minutes on 2 shared cores at load 15
    python bench/bench_sweep.py --report sweep.json           # the figures again, from the saved sweeps
    python bench/bench_sweep.py --timesteps 20000 --lrs 0.001,0.005 --epochs 4 --ent-coefs 0 --min-points 1
                                                              # a quick check of the machinery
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from servers import start_server, start_workers, stop, stop_workers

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
            "ppo.ent_coef": {"values": [float(v) for v in args.ent_coefs.split(",")]},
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


@dataclass
class Running:
    """A sweep submitted to one server, followed until it ends: its wall time and the load while it ran."""

    name: str
    client: httpx.Client
    sweep_id: int
    planned: int
    started: float
    loads: list[float] = field(default_factory=list)
    sweep: dict[str, Any] | None = None
    wall: float = 0.0


def submit(client: httpx.Client, body: dict[str, Any]) -> Running:
    """Submit a sweep; the handle `wait_all` follows."""
    response = client.post("/api/sweeps", json=body)
    response.raise_for_status()
    answer = response.json()
    return Running(body["name"], client, int(answer["id"]), int(answer["planned_points"]), time.monotonic())


def wait_all(sweeps: list[Running], timeout: float) -> None:
    """Poll the sweeps until each has ended, noting each one's wall time and the 1-min load while it ran."""
    said = time.monotonic()
    while any(r.sweep is None for r in sweeps):
        now = time.monotonic()
        load = os.getloadavg()[0]
        for r in sweeps:
            if r.sweep is not None:
                continue
            answer: dict[str, Any] = r.client.get(f"/api/sweeps/{r.sweep_id}").json()
            r.loads.append(load)
            if answer["state"] != "running":
                r.sweep, r.wall = answer, time.monotonic() - r.started
            elif now - r.started > timeout:
                r.client.post(f"/api/sweeps/{r.sweep_id}/cancel")
                raise SystemExit(f"{r.name}: not finished after {timeout:.0f} s; cancelled it")
        if now - said >= 60:
            said = now
            progress = []
            for r in sweeps:
                if r.sweep is not None:
                    progress.append(f"{r.name} ended after {r.wall:.0f} s")
                    continue
                points = answer_counts(r)
                progress.append(f"{r.name} {points}/{r.planned} points")
            print(
                f"  after {now - sweeps[0].started:.0f} s (load {load:.1f}): {'; '.join(progress)}",
                file=sys.stderr,
            )
        time.sleep(2.0)


def answer_counts(r: Running) -> int:
    """Points of a running sweep that have ended."""
    points = r.client.get(f"/api/sweeps/{r.sweep_id}").json()["counts"]["points"]
    return int(sum(points[s] for s in ("done", "pruned", "failed", "cancelled")))


def children_cpu_seconds(workers: list[subprocess.Popen[bytes]]) -> float:
    """CPU seconds (user + system) of the training processes the workers started and reaped so far.

    A worker waits for each training child it starts, so the kernel adds the child's CPU time to the
    worker's `cutime`/`cstime` (/proc/PID/stat): the whole child, its start (imports), evaluations and
    checkpoints included. Unlike training wall time it does not grow with how many processes share a core,
    so the two sweeps compare on it even though the pruned one ends first and the full one's tail then runs
    on a quieter machine.
    """
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for worker in workers:
        try:
            fields = Path(f"/proc/{worker.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[13]) + int(fields[14])) / tick  # cutime, cstime: fields 16 and 17 of stat
    return total


def pauses_of(client: httpx.Client, sweep: dict[str, Any]) -> tuple[int, int]:
    """How many times the sweep's trials were paused at a rung, and how many of those resumed."""
    paused = resumed = 0
    for point in sweep["points"]:
        for trial in point["trials"]:
            events = client.get(f"/api/jobs/{trial['job_id']}").json().get("events", [])
            paused += sum(1 for e in events if str(e.get("reason", "")).startswith("paused at rung"))
            resumed += sum(1 for e in events if str(e.get("reason", "")).startswith("resumed:"))
    return paused, resumed


def compute_used(client: httpx.Client, sweep: dict[str, Any]) -> tuple[float, int]:
    """Training seconds summed over the sweep's trials (each run's cumulative rollout + update time), and trials.

    Each run's own seconds go into the sweep's answer as `train_seconds` (run id -> s), for `cost_text`.
    """
    query = {"tag": sweep["tag"], "latest": ",".join(TRAIN_TIME_KEYS), "config": "", "limit": 1000}
    runs = client.get("/api/runs", params=query).json()["runs"]
    seconds = {str(r["id"]): sum(float(r["latest"].get(k, 0.0)) for k in TRAIN_TIME_KEYS) for r in runs}
    sweep["train_seconds"] = seconds
    return sum(seconds.values()), len(runs)


def cost_text(sweep: dict[str, Any]) -> str | None:
    """Training seconds per 1,000 env steps of the points trained to the end and of the pruned ones."""
    seconds = sweep.get("train_seconds")
    if not seconds:
        return None
    parts = []
    for state in ("done", "pruned"):
        trials = [t for p in sweep["points"] if p["state"] == state for t in p["trials"]]
        steps = sum(t["last_step"] or 0 for t in trials)
        spent = sum(seconds.get(str(t["run_id"]), 0.0) for t in trials)
        if steps:
            parts.append(f"{state} points {1000 * spent / steps:.2f}")
    return ", ".join(parts)


def load_text(figures: list[float] | None) -> str:
    if not figures:
        return ""
    low, median, high = figures
    return f" at load {median:.1f} (median; {low:.1f} to {high:.1f})"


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


@dataclass
class BestCheck:
    """Where the pruned sweep's best point stands in the full sweep: the same point, within the full best's
    interval, and its rank among the full sweep's points (1 + the points with a strictly better mean)."""

    full_best: dict[str, Any]
    found: dict[str, Any]
    same: bool
    within: bool
    rank: int
    points: int
    tied: int  # points whose full-sweep mean lies within the full best's interval, the best included


def best_check(full: dict[str, Any], pruned: dict[str, Any]) -> BestCheck:
    """The best-point half of the goal, judged on the full sweep's scores (lower is better: a time)."""
    by_key = {params_key(p["params"]): p for p in full["points"]}
    full_best = by_key[params_key(full["best"]["params"])]
    found = by_key[params_key(pruned["best"]["params"])]
    band = interval(full_best)
    means = {params_key(p["params"]): m[0] for p in full["points"] if (m := interval(p)) is not None}
    mine = means.get(params_key(found["params"]))
    within = band is not None and mine is not None and band[1] <= mine <= band[2]
    rank = 1 + sum(1 for m in means.values() if mine is not None and m < mine)
    tied = sum(1 for m in means.values() if band is not None and band[1] <= m <= band[2])
    same = params_key(found["params"]) == params_key(full_best["params"])
    return BestCheck(full_best, found, same, within, rank, len(full["points"]), tied)


def report(
    args: argparse.Namespace,
    results: dict[str, tuple[dict[str, Any], float, float, int]],
    loads: dict[str, list[float]] | None = None,
) -> None:
    """The figures: each point in both sweeps, the compute of each, both ratios, and the best-point check."""
    full, pruned = results["full"][0], results["pruned"][0]
    score = f"env steps to {METRIC} >= {args.threshold:g}"
    print(
        f"sweep: PPO CartPole-v1, {args.timesteps:,} env steps a trial, grid {' x '.join(full['parameters'])} "
        f"({full['planned_points']} points x {len(full['seeds'])} seeds), {args.workers} workers a server; score: "
        f"{score} (never: the whole run), lower is better; successive halving, rungs from "
        f"{args.min_resource:,.0f} env steps, reduction factor {args.reduction_factor}, min_early_stopping_rate "
        f"{args.min_early_stopping_rate}, min_points {args.min_points}"
    )
    in_pruned = {params_key(p["params"]): p for p in pruned["points"]}
    lags: list[float] = []
    print(f"{'point':<52} {'full: score [95%]':<28} pruned sweep")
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
        print(f"{params_text(point['params']):<52} {interval_text(interval(point)):<28} {there}")
    for name in ("full", "pruned"):
        sweep, wall, seconds, trials = results[name]
        points = sweep["counts"]["points"]
        best = sweep["best"]
        print(
            f"{name:>6}: compute {seconds:7.1f} s of training over {trials} trials; "
            f"{points['done']} points scored, {points['pruned']} pruned, {points['failed']} failed; "
            f"wall {wall:.0f} s{load_text((loads or {}).get(name))}; "
            f"best {params_text(best['params']) if best else 'none'}"
            + (f" (score {best['score']:,.0f})" if best and best["score"] is not None else "")
        )
    for name in ("full", "pruned"):
        if (cost := cost_text(results[name][0])) is not None:
            print(f"{name:>6}: training s per 1,000 env steps: {cost}")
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
    for name in ("full", "pruned"):
        paused, resumed = results[name][0].get("pauses") or (0, 0)
        if paused:
            print(
                f"{name:>6}: {paused} seeds paused at a rung until their point was decided, {resumed} resumed"
            )
    cpu = {name: results[name][0].get("cpu_seconds") for name in results}
    if cpu["full"] and cpu["pruned"] is not None:
        print(
            f"CPU seconds of the training processes (start, evaluation and checkpoints included) pruned/full: "
            f"{cpu['pruned']:.1f} / {cpu['full']:.1f} = {cpu['pruned'] / cpu['full']:.2f} "
            f"(saves {1 - cpu['pruned'] / cpu['full']:.0%})"
        )
    ratio = results["pruned"][2] / results["full"][2] if results["full"][2] > 0 else float("nan")
    saves = ratio <= 0.6
    print(
        f"compute (training seconds) ratio pruned/full: {results['pruned'][2]:.1f} / {results['full'][2]:.1f} = "
        f"{ratio:.2f} (saves {1 - ratio:.0%}; goal: saves >= 40%: {'met' if saves else 'not met'})"
    )
    if full["best"] is None or pruned["best"] is None:
        print("best point: one of the sweeps has none; goal not met")
        return
    check = best_check(full, pruned)
    full_best, found = check.full_best, check.found
    print(
        f"full sweep's best: {params_text(full_best['params'])}, score {interval_text(interval(full_best))}; "
        f"{check.tied} of {check.points} points' full-sweep scores lie within it"
    )
    same, within = check.same, check.within
    print(
        f"pruned sweep's best: {params_text(found['params'])}, its full-sweep score "
        f"{interval_text(interval(found))} (rank {check.rank} of {check.points} in the full sweep): "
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


def run_both(args: argparse.Namespace, root: Path) -> dict[str, Running]:
    """The full and the pruned sweep, at the same time on two servers (concurrent) or one after the other."""
    env = {"CANARY_HEARTBEAT_SECONDS": "0.5", "CANARY_REAPER_INTERVAL_S": "0.5"}
    headers = {"Authorization": f"Bearer {TOKEN}"}
    names = ("full", "pruned")
    # Concurrent: a server and workers per sweep, so neither sweep's trials wait on the other's workers.
    homes = [root / name for name in names] if args.mode == "concurrent" else [root / "both"]
    servers: list[subprocess.Popen[bytes]] = []
    workers: list[subprocess.Popen[bytes]] = []
    clients: list[httpx.Client] = []
    try:
        for home in homes:
            home.mkdir()
            server, url = start_server(home / "data", token=TOKEN, env=env, log=home / "server.log")
            servers.append(server)
            workers += start_workers(url, args.workers, home, token=TOKEN)
            clients.append(httpx.Client(base_url=url, headers=headers, timeout=60))
        running: dict[str, Running] = {}
        if args.mode == "concurrent":
            for name, client in zip(names, clients, strict=True):
                running[name] = submit(client, spec(args, pruned=name == "pruned"))
            wait_all(list(running.values()), args.timeout)
        else:
            for name in names:
                running[name] = submit(clients[0], spec(args, pruned=name == "pruned"))
                wait_all([running[name]], args.timeout)
        per_server = len(workers) // len(homes)
        for i, r in enumerate(running.values()):
            assert r.sweep is not None
            r.sweep["compute"] = compute_used(r.client, r.sweep)
            mine = workers[per_server * i : per_server * (i + 1)] if len(homes) > 1 else workers
            # Sequential mode shares the workers: their CPU is the two sweeps' together, so not shown.
            r.sweep["cpu_seconds"] = children_cpu_seconds(mine) if len(homes) > 1 else None
            r.sweep["pauses"] = pauses_of(r.client, r.sweep)
        return running
    finally:
        for client in clients:
            client.close()
        stop_workers(workers)
        for server in servers:
            stop(server)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--mode",
        choices=("concurrent", "sequential"),
        default="concurrent",
        help="run the two sweeps at the same time, each on its own server and workers (default), or one "
        "after the other on one server",
    )
    parser.add_argument("--workers", type=int, default=3, help="workers per server (one per seed by default)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--lrs", default="0.001,0.0025,0.005,0.01", help="ppo.learning_rate grid")
    parser.add_argument("--epochs", default="2,4,8", help="ppo.update_epochs grid")
    parser.add_argument("--ent-coefs", default="0,0.01", help="ppo.ent_coef grid")
    parser.add_argument("--threshold", type=float, default=475.0, help="the eval return a point must reach")
    parser.add_argument("--min-resource", type=float, default=5_000, help="rung 0, in env steps")
    parser.add_argument("--reduction-factor", type=int, default=2)
    parser.add_argument("--min-points", type=int, default=4, help="points at a rung before any is cut there")
    parser.add_argument(
        "--min-early-stopping-rate",
        type=int,
        default=1,
        help="rungs left uncut (Optuna's s): 1 cuts from 10,000",
    )
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per sweep before giving up")
    parser.add_argument("--save", type=Path, help="also write both sweeps as the API answered them (JSON)")
    parser.add_argument("--report", type=Path, help="print the figures of a --save file instead of running")
    args = parser.parse_args()
    if args.report is not None:
        saved = json.loads(args.report.read_text())
        print(f"(from {args.report}: {saved.get('mode', 'sequential')}, load average {saved['load']})")
        report(args, {name: tuple(value) for name, value in saved["results"].items()}, saved.get("loads"))
        return
    load = [f"{os.getloadavg()[0]:.1f}"]
    with tempfile.TemporaryDirectory(prefix="canary-bench-sweep-") as tmp:
        running = run_both(args, Path(tmp))
    load.append(f"{os.getloadavg()[0]:.1f}")
    results: dict[str, tuple[dict[str, Any], float, float, int]] = {}
    for name, r in running.items():
        assert r.sweep is not None
        seconds, trials = r.sweep.pop("compute")
        results[name] = (r.sweep, r.wall, seconds, trials)
    loads = {name: load_figures(r.loads) for name, r in running.items()}
    print(
        f"{args.mode}; load average (1 min, this bench's processes included) at start and end: "
        f"{', '.join(load)} on {os.cpu_count()} cores"
    )
    if args.save is not None:
        args.save.write_text(
            json.dumps({"mode": args.mode, "load": load, "loads": loads, "results": results})
        )
    report(args, results, loads)


def load_figures(samples: list[float]) -> list[float]:
    """The 1-min load average while a sweep ran: min, median, max of the samples."""
    if not samples:
        return []
    return [round(min(samples), 1), round(statistics.median(samples), 1), round(max(samples), 1)]


if __name__ == "__main__":
    main()
