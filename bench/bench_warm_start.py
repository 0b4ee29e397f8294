"""Warm starts (issue 16): SAC on Pendulum-v1 cold vs replay_from vs bc vs init_from, time to an eval return.

A real server and local workers (`canary worker`, one torch thread each) train, in order:
1. a teacher: one SAC run (--teacher-seed) trained for --teacher-timesteps, and a partly trained run
   (--partial-seed, a third of the teacher's steps by default) whose best checkpoint is a half-learned policy;
2. `canary demos run:TEACHER --episodes N`: a few recorded episodes of the trained policy (its mode);
3. the arms, --seeds each (seeds other than the teacher's), with configs/pendulum_sac.yaml's setting for
   --timesteps env steps, evaluated every --eval-every steps:
   - cold: no warm start;
   - replay_from: `warm_start.replay_from: [demos:FILE]`, symmetric sampling (half of each batch offline);
   - bc: `warm_start.bc: {demos: [demos:FILE], steps: --bc-steps}`, the actor pre-trained on the demos;
   - init_from: `warm_start.init_from: run:TEACHER` (a solved policy: it says little, the threshold is met
     at the first evaluation);
   - init_from_partial: `warm_start.init_from: run:PARTIAL`, the partly trained run's weights.
   The arms' runs are queued seed by seed, one of each arm in turn, so a change of the machine's load falls
   on every arm alike.

The figures come from Canary's own Compare (GET /api/compare, what the Compare page draws) over the arms' runs,
grouped by `warm_start`: metric eval/return (the mean return of the deterministic eval episodes), threshold
--threshold (-200: Pendulum's usual "solved" mark, as bench/bench_sac.py uses), x = train_time (cumulative
rollout + update seconds, evaluation excluded: the training wall time) and x = step (env steps). Per arm:
the seeds that reached the threshold, the mean time with its Student-t 95% interval, each seed's time, the
ratio of the arm's mean time to the cold start's, the env steps; and the verdict against the goal
"reaches the threshold in <= 0.5x the cold start's time" (every seed must reach it for a verdict of met).

A bc run's pre-training is compute spent before the first env step, so its training wall time must include
it: the bench reads each run's training seconds at its first evaluation (step 504, when RL updates have barely
begun: learning_starts is 500) and prints the bc runs' excess over the cold runs' there, beside the span of
the pre-training's own bc/nll points. Reaching the threshold once is not staying there: per seed it also
prints the worst eval return from the first crossing on, and the last.

    nice -n 5 python bench/bench_warm_start.py --save warm.json    # 32 minutes on 2 cores at load 14-16
    python bench/bench_warm_start.py --report warm.json             # print the figures of a saved run again
    python bench/bench_warm_start.py --data DIR --refresh warm.json # read them again from the data kept in DIR
    python bench/bench_warm_start.py --quick                        # a tiny end-to-end check (a few minutes)
    python bench/bench_warm_start.py --arms cold,replay_from        # only some arms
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
from servers import ROOT, start_server, start_workers, stop, stop_workers

TOKEN = "bench-token-0123456789"
METRIC = "eval/return"
ARMS = ("cold", "replay_from", "bc", "init_from", "init_from_partial")
ARM_TEXT = {
    "cold": "no warm start",
    "replay_from": "replay_from [demos], symmetric",
    "bc": "bc on the demos",
    "init_from": "init_from the solved teacher",
    "init_from_partial": "init_from a partly trained run",
}
GOAL_RATIO = 0.5
GROUP = "warm-start-bench"


def base_config(*, timesteps: int, eval_every: int, eval_episodes: int, seed: int) -> dict[str, Any]:
    """configs/pendulum_sac.yaml's setting, for `timesteps` env steps, evaluated every `eval_every`."""
    return {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 8},
        "total_timesteps": timesteps,
        "seed": seed,
        "device": "cpu",
        "torch_threads": 1,
        "sac": {
            "batch_size": 512,
            "buffer_size": 100_000,
            "learning_starts": 500,
            "gamma": 0.99,
            "tau": 0.01,
            "policy_lr": 1.0e-3,
            "q_lr": 1.0e-3,
            "hidden_sizes": [64, 64],
            "num_q": 2,
            "min_q": 2,
            "q_layer_norm": True,
            "steps_per_env_per_iteration": 1,
            "grad_steps_per_iteration": 2,
            "policy_frequency": 1,
            "target_network_frequency": 1,
            "bootstrap_at_done": "truncated",
        },
        "eval": {"every_steps": eval_every, "episodes": eval_episodes},
    }


def warm_start(arm: str, *, demos: Path, teacher: int, partial: int, bc_steps: int) -> dict[str, Any] | None:
    """The warm_start section of an arm (None for the cold start)."""
    if arm == "cold":
        return None
    if arm == "replay_from":
        return {"replay_from": [f"demos:{demos}"], "replay_mix": "symmetric"}
    if arm == "bc":
        return {"bc": {"demos": [f"demos:{demos}"], "steps": bc_steps}}
    if arm == "init_from":
        return {"init_from": f"run:{teacher}"}
    if arm == "init_from_partial":
        return {"init_from": f"run:{partial}"}
    raise ValueError(f"unknown arm {arm!r}")


def submit(client: httpx.Client, config: dict[str, Any], seed: int) -> dict[str, Any]:
    """Queue one run of `config` for `seed`; the job as POST /api/jobs answers it."""
    response = client.post("/api/jobs", json={"config": config, "seeds": [seed], "group": GROUP})
    if response.status_code != 201:
        raise SystemExit(f"POST /api/jobs refused seed {seed}: {response.status_code} {response.text}")
    job: dict[str, Any] = response.json()["jobs"][0]
    return job


def wait_jobs(
    client: httpx.Client, jobs: list[dict[str, Any]], timeout: float, what: str
) -> list[dict[str, Any]]:
    """Wait until every job has ended; their final states. A failed job ends the bench with its error."""
    started = time.monotonic()
    said = 0.0
    ended = ("succeeded", "stopped", "failed", "cancelled")
    while True:
        states = [client.get(f"/api/jobs/{job['id']}").json() for job in jobs]
        done = [s for s in states if s["status"] in ended]
        elapsed = time.monotonic() - started
        if len(done) == len(states):
            broken = [s for s in states if s["status"] != "succeeded"]
            if broken:
                lines = [f"job {s['id']} (run {s['run_id']}): {s['status']}: {s['error']}" for s in broken]
                tail = broken[0].get("error_tail") or ""
                raise SystemExit(
                    f"{what}: not every job succeeded\n" + "\n".join(lines) + f"\n{tail[-2000:]}"
                )
            return states
        if elapsed > timeout:
            for s in states:
                if s["status"] not in ended:
                    client.post(f"/api/jobs/{s['id']}/cancel")
            raise SystemExit(f"{what}: not finished after {timeout:.0f} s; cancelled what was left")
        if elapsed - said >= 30:
            said = elapsed
            print(f"  {what}: {len(done)}/{len(states)} runs done after {elapsed:.0f} s", file=sys.stderr)
        time.sleep(1.0)


def record_demos(url: str, teacher: int, episodes: int, out: Path) -> None:
    """`canary demos run:TEACHER --episodes N --out FILE`: the teacher's best checkpoint, its mode acting."""
    argv = [sys.executable, "-m", "canary.cli", "demos", f"run:{teacher}", "--episodes", str(episodes)]
    argv += ["--out", str(out), "--server", url, "--token", TOKEN]
    done = subprocess.run(
        argv,
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise SystemExit(f"canary demos failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")


def compare(client: httpx.Client, run_ids: list[int], *, x: str, threshold: float) -> dict[str, Any]:
    """GET /api/compare over the arms' runs, grouped by warm_start, with the time to the threshold on `x`."""
    query: dict[str, str | float] = {
        "run_ids": ",".join(str(r) for r in run_ids),
        "group_by": "warm_start",
        "metric": METRIC,
        "x": x,
        "threshold": threshold,
        "points": 100,
    }
    response = client.get("/api/compare", params=query)
    if response.status_code != 200:
        raise SystemExit(f"GET /api/compare ({x}) answered {response.status_code}: {response.text}")
    answer: dict[str, Any] = response.json()
    return answer


def first_eval_train_time(client: httpx.Client, run_id: int) -> tuple[int, float] | None:
    """A run's first evaluation step and the training seconds (rollout + update) logged with it."""
    parts = []
    for key in ("time/rollout_time", "time/update_time"):
        series = client.get(f"/api/runs/{run_id}/metrics", params={"key": key, "x": "step"}).json()["buckets"]
        if not series.get("step"):
            return None
        parts.append((int(series["step"][0]), float(series["last"][0])))
    return parts[0][0], parts[0][1] + parts[1][1]


def arm_of_groups(answer: dict[str, Any], arm_runs: dict[str, list[int]]) -> dict[str, dict[str, Any]]:
    """Each arm's Compare group, found by its runs (the group labels are the warm_start sections)."""
    found: dict[str, dict[str, Any]] = {}
    for group in answer["groups"]:
        ids = set(group["run_ids"]) | {e["run_id"] for e in group.get("excluded", [])}
        for arm, runs in arm_runs.items():
            if ids == set(runs):
                found[arm] = group
    missing = [arm for arm in arm_runs if arm not in found]
    if missing:
        labels = [(g["label"], g["run_ids"]) for g in answer["groups"]]
        raise SystemExit(f"Compare's groups do not match the arms {missing}: {labels}")
    return found


def seconds_text(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def interval_text(t: dict[str, Any], fmt: str) -> str:
    """The mean time to threshold with its 95% interval, as Compare gave it."""
    if t["mean"] is None:
        return "never"
    mean = format(t["mean"], fmt)
    if t["low"] is None:
        return f"{mean} (no interval)"
    return f"{mean} [{format(t['low'], fmt)}, {format(t['high'], fmt)}]"


def per_seed_text(t: dict[str, Any], seeds: dict[int, int], fmt: str) -> str:
    """Each seed's first x at the threshold ('never (last x)' for a seed that did not reach it)."""
    censored = {c["run_id"]: c["at"] for c in t["censored"]}
    out = []
    for entry in sorted(t["per_run"], key=lambda e: seeds.get(e["run_id"], 0)):
        rid = entry["run_id"]
        if entry["x"] is None:
            at = censored.get(rid)
            shown = "never" + (f" (to {format(at, fmt)})" if at is not None else "")
        else:
            shown = format(entry["x"], fmt)
        out.append(f"s{seeds.get(rid, '?')}: {shown}")
    return ", ".join(out)


@dataclass(frozen=True)
class ArmRow:
    """One arm's line of the table: Compare's time-to-threshold on both axes, its ratio to cold, the verdict."""

    arm: str
    by_time: dict[str, Any]
    by_step: dict[str, Any]
    ratio: float | None
    step_ratio: float | None
    verdict: str
    seconds_per_kstep: float | None = None
    paired: dict[int, float] = field(default_factory=dict)


def ratio_to(mean: float | None, base: float | None) -> float | None:
    """mean / base, or None where either is missing (a group that never reached the threshold)."""
    return mean / base if mean is not None and base else None


def verdict(arm: str, t: dict[str, Any], ratio: float | None) -> str:
    """Met when every seed reached the threshold and the mean time is at most GOAL_RATIO of the cold start's."""
    if arm == "cold":
        return "(the baseline)"
    if ratio is None:
        return "not met: " + ("no seed reached it" if t["mean"] is None else "cold never reached it")
    if t["reached"] < t["n_runs"]:
        return f"not met: {t['n_runs'] - t['reached']} of {t['n_runs']} seeds never reached it"
    return "met" if ratio <= GOAL_RATIO else "not met"


def seconds_per_kstep(time_group: dict[str, Any], step_group: dict[str, Any]) -> float | None:
    """Training seconds per 1,000 env steps over whole runs (median of the group's runs): what an env step
    costs, the same in every arm but for bc's one-off pre-training, and higher wherever the load was."""
    steps = {r["id"]: r["x_last"] for r in step_group.get("runs", [])}
    rates = [1000 * r["x_last"] / steps[r["id"]] for r in time_group.get("runs", []) if steps.get(r["id"])]
    return statistics.median(rates) if rates else None


def paired_ratios(arm: dict[str, Any], cold: dict[str, Any], seeds: dict[int, int]) -> dict[int, float]:
    """Per seed, the arm's time to threshold over the cold start's of the same seed (queued next to each
    other, so they trained at about the same load); seeds where either never reached it are left out."""
    cold_by_seed = {seeds.get(e["run_id"]): e["x"] for e in cold["per_run"] if e["x"]}
    return {
        seed: e["x"] / cold_by_seed[seed]
        for e in arm["per_run"]
        if e["x"] is not None and (seed := seeds.get(e["run_id"])) is not None and cold_by_seed.get(seed)
    }


def arm_rows(saved: dict[str, Any]) -> list[ArmRow]:
    """The table's rows, in the arms' order, from the two Compare answers a run of the bench saved."""
    arm_runs: dict[str, list[int]] = {k: list(v) for k, v in saved["arm_runs"].items()}
    by_time = arm_of_groups(saved["compare"]["train_time"], arm_runs)
    by_step = arm_of_groups(saved["compare"]["step"], arm_runs)
    cold_time = by_time["cold"]["time_to_threshold"]["mean"] if "cold" in by_time else None
    cold_steps = by_step["cold"]["time_to_threshold"]["mean"] if "cold" in by_step else None
    seeds = {int(k): int(v) for k, v in saved.get("seeds", {}).items()}
    rows = []
    for arm in arm_runs:
        t, s = by_time[arm]["time_to_threshold"], by_step[arm]["time_to_threshold"]
        ratio = ratio_to(t["mean"], cold_time)
        rows.append(
            ArmRow(
                arm,
                t,
                s,
                ratio,
                ratio_to(s["mean"], cold_steps),
                verdict(arm, t, ratio),
                seconds_per_kstep(by_time[arm], by_step[arm]),
                paired_ratios(t, by_time["cold"]["time_to_threshold"], seeds) if "cold" in by_time else {},
            )
        )
    return rows


def bc_time_check(saved: dict[str, Any]) -> tuple[float, float] | None:
    """bc's pre-training seconds (median over its runs, from its bc/nll points' wall times) beside the bc
    runs' excess training seconds over the cold runs' at the first evaluation; None without both arms.

    The excess is what the training wall time counts of the pre-training: about the span if it is counted,
    about 0 if not.
    """
    first, spans = saved.get("first_eval", {}), saved.get("bc_span", {})
    cold = [first[str(r)][1] for r in saved["arm_runs"].get("cold", []) if first.get(str(r))]
    bc = [first[str(r)][1] for r in saved["arm_runs"].get("bc", []) if first.get(str(r))]
    span = [spans[str(r)] for r in saved["arm_runs"].get("bc", []) if spans.get(str(r)) is not None]
    if not cold or not bc or not span:
        return None
    return statistics.median(span), statistics.median(bc) - statistics.median(cold)


def after_text(after: dict[str, dict[str, float | None]], runs: list[int], seeds: dict[int, int]) -> str:
    """Per seed, the worst eval return once the threshold was reached, and the last: does the arm stay there?"""
    got = [(seeds.get(r, 0), after[str(r)]) for r in runs if str(r) in after]
    if not got:
        return ""
    parts = [
        f"s{seed}: " + ("—" if a["worst"] is None else f"{a['worst']:.0f}") + f" / {a['final']:.0f}"
        for seed, a in sorted(got)
        if a["final"] is not None
    ]
    return "; after reaching, worst / last eval return " + ", ".join(parts)


def report(saved: dict[str, Any]) -> None:
    """The table: per arm the seeds reaching the threshold, time and env steps to it, ratio to cold, verdict."""
    setting = saved["setting"]
    seeds = {int(k): int(v) for k, v in saved["seeds"].items()}
    print(
        f"SAC Pendulum-v1 (configs/pendulum_sac.yaml's setting), {setting['timesteps']:,} env steps a run, "
        f"eval every {setting['eval_every']:,} steps ({setting['eval_episodes']} deterministic episodes); "
        f"threshold {METRIC} >= {setting['threshold']:g}; seeds {setting['seeds']}; "
        f"{setting['workers']} workers, one torch thread each"
    )
    print(
        f"teacher: run {saved['teacher']['run_id']} (seed {setting['teacher_seed']}, "
        f"{setting['teacher_timesteps']:,} steps, best {METRIC} {saved['teacher']['best']:.1f}); partly trained: "
        f"run {saved['partial']['run_id']} (seed {setting['partial_seed']}, {setting['partial_timesteps']:,} "
        f"steps, best {saved['partial']['best']:.1f}); demos: {setting['episodes']} episodes of the teacher's "
        f"mode, mean return {saved['demos_return']:.1f}; bc: {setting['bc_steps']:,} pre-training steps"
    )
    print(
        f"{'arm':<18} {'reached':>7}  {'train s to threshold [95%]':<28} {'ratio':>6}  "
        f"{'env steps to threshold [95%]':<30} verdict (<= {GOAL_RATIO}x cold's time)"
    )
    details = []
    for row in arm_rows(saved):
        t, s = row.by_time, row.by_step
        ratio_text = "—" if row.ratio is None else f"{row.ratio:.2f}"
        print(
            f"{row.arm:<18} {t['reached']:>3} of {t['n_runs']}  {interval_text(t, '.1f'):<28} {ratio_text:>6}  "
            f"{interval_text(s, ',.0f'):<30} {row.verdict}"
        )
        details.append(
            f"  {row.arm} ({ARM_TEXT[row.arm]}): train s {per_seed_text(t, seeds, '.1f')}; env steps "
            f"{per_seed_text(s, seeds, ',.0f')}"
            + (f"; env-step ratio {row.step_ratio:.2f}" if row.step_ratio is not None else "")
            + (
                "; time ratio to cold's same seed "
                + ", ".join(f"s{seed}: {value:.2f}" for seed, value in sorted(row.paired.items()))
                if row.paired and row.arm != "cold"
                else ""
            )
            + (
                f"; {row.seconds_per_kstep:.1f} train s per 1,000 env steps over whole runs"
                if row.seconds_per_kstep is not None
                else ""
            )
            + after_text(saved.get("after", {}), saved["arm_runs"][row.arm], seeds)
        )
    print("per seed:")
    print("\n".join(details))
    first = saved.get("first_eval", {})
    if first:
        print("training seconds logged with each run's first evaluation (step: seconds):")
        for arm, runs in saved["arm_runs"].items():
            got = [first[str(r)] for r in runs if first.get(str(r))]
            print(f"  {arm}: " + ", ".join(f"{int(step):,}: {sec:.2f} s" for step, sec in got))
    check = bc_time_check(saved)
    if check is not None:
        span, excess = check
        counted = excess >= 0.5 * span
        print(
            f"bc pre-training took {span:.2f} s (median, from its bc/nll points' wall times); the bc runs' "
            f"training seconds at the first evaluation exceed the cold runs' by {excess:.2f} s: the pre-training "
            + (
                "is counted in the training wall time"
                if counted
                else "is NOT counted in the training wall time"
            )
        )
    print(f"load average (1 min) at start and end: {', '.join(saved['load'])}; wall {saved['wall']:.0f} s")


def bc_span(client: httpx.Client, run_id: int) -> float | None:
    """Seconds between a bc run's first and last bc/nll points: its pre-training, less its first few steps."""
    response = client.get(f"/api/runs/{run_id}/metrics", params={"key": "bc/nll", "x": "step"})
    if response.status_code != 200:
        return None
    walls = [w for w in response.json()["buckets"]["wall_time"] if w is not None]
    return max(walls) - min(walls) if len(walls) > 1 else None


def best_return(client: httpx.Client, run_id: int) -> float:
    """The best eval return a run logged (what init_from and `canary demos run:ID` take its checkpoint by)."""
    series = client.get(f"/api/runs/{run_id}/metrics", params={"key": METRIC, "x": "step"}).json()["buckets"]
    return max(float(v) for v in series["max"] if v is not None)


def demos_return(path: Path) -> float:
    """The mean episode return of a demos file (read as docs/demos.md says, without Canary)."""
    import numpy as np

    with np.load(path, allow_pickle=False) as f:
        rewards, lengths = f["rewards"], f["episode_lengths"]
    ends = np.cumsum(lengths)
    starts = ends - lengths
    return float(np.mean([rewards[a:b].sum() for a, b in zip(starts, ends, strict=True)]))


def after_reaching(client: httpx.Client, run_id: int, threshold: float) -> dict[str, float | None]:
    """A run's eval returns from its first at the threshold on: the worst of them and the last (None if never)."""
    series = client.get(f"/api/runs/{run_id}/metrics", params={"key": METRIC, "x": "step"}).json()["buckets"]
    values = [float(v) for v in series["last"] if v is not None]
    hit = next((i for i, v in enumerate(values) if v >= threshold), None)
    return {
        "worst": None if hit is None else min(values[hit:]),
        "final": values[-1] if values else None,
    }


def read_figures(client: httpx.Client, saved: dict[str, Any]) -> None:
    """Read the figures of the arms' runs into `saved`: Compare's answers on both axes, each run's training
    seconds at its first evaluation, bc's pre-training spans, and each run's eval returns after reaching."""
    arm_runs: dict[str, list[int]] = saved["arm_runs"]
    threshold = float(saved["setting"]["threshold"])
    run_ids = [r for runs in arm_runs.values() for r in runs]
    saved["compare"] = {x: compare(client, run_ids, x=x, threshold=threshold) for x in ("train_time", "step")}
    saved["first_eval"] = {str(r): first_eval_train_time(client, r) for r in run_ids}
    saved["bc_span"] = {str(r): bc_span(client, r) for r in arm_runs.get("bc", [])}
    saved["after"] = {str(r): after_reaching(client, r, threshold) for r in run_ids}


def refresh(path: Path, data: Path) -> None:
    """Read the figures of a saved bench again from the server data it kept (--data), into the same file."""
    saved = json.loads(path.read_text())
    server, url = start_server(data / "data", token=TOKEN, log=data / "server-refresh.log")
    try:
        with httpx.Client(base_url=url, timeout=120) as client:
            read_figures(client, saved)
    finally:
        stop(server)
    path.write_text(json.dumps(saved))


def run_bench(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    """Train the teacher, record its demos, train the arms; the figures as a JSON-able dict."""
    env = {"CANARY_HEARTBEAT_SECONDS": "0.5", "CANARY_REAPER_INTERVAL_S": "0.5"}
    server, url = start_server(root / "data", token=TOKEN, env=env, log=root / "server.log")
    workers = start_workers(url, args.workers, root, token=TOKEN)
    started = time.monotonic()
    setting = {
        "timesteps": args.timesteps,
        "teacher_timesteps": args.teacher_timesteps,
        "partial_timesteps": args.partial_timesteps,
        "teacher_seed": args.teacher_seed,
        "partial_seed": args.partial_seed,
        "seeds": args.seeds,
        "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes,
        "threshold": args.threshold,
        "episodes": args.episodes,
        "bc_steps": args.bc_steps,
        "workers": args.workers,
    }
    try:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120) as client:
            shape = {"eval_every": args.eval_every, "eval_episodes": args.eval_episodes}
            teacher_cfg = base_config(timesteps=args.teacher_timesteps, seed=args.teacher_seed, **shape)
            partial_cfg = base_config(timesteps=args.partial_timesteps, seed=args.partial_seed, **shape)
            sources = [
                submit(client, teacher_cfg, args.teacher_seed),
                submit(client, partial_cfg, args.partial_seed),
            ]
            wait_jobs(client, sources, args.timeout, "teacher and partly trained run")
            teacher, partial = sources[0]["run_id"], sources[1]["run_id"]
            demos = root / "pendulum_demos.npz"
            record_demos(url, teacher, args.episodes, demos)
            print(
                f"  teacher run {teacher} and partial run {partial} trained; demos recorded", file=sys.stderr
            )
            arm_runs: dict[str, list[int]] = {arm: [] for arm in args.arms}
            seeds: dict[int, int] = {}
            jobs = []
            for seed in args.seeds:
                for arm in args.arms:
                    config = base_config(timesteps=args.timesteps, seed=seed, **shape)
                    section = warm_start(
                        arm, demos=demos, teacher=teacher, partial=partial, bc_steps=args.bc_steps
                    )
                    if section is not None:
                        config["warm_start"] = section
                    job = submit(client, config, seed)
                    jobs.append(job)
                    arm_runs[arm].append(job["run_id"])
                    seeds[job["run_id"]] = seed
            wait_jobs(client, jobs, args.timeout, "arms")
            saved = {
                "setting": setting,
                "teacher": {"run_id": teacher, "best": best_return(client, teacher)},
                "partial": {"run_id": partial, "best": best_return(client, partial)},
                "demos_return": demos_return(demos),
                "arm_runs": arm_runs,
                "seeds": seeds,
            }
            read_figures(client, saved)
    finally:
        stop_workers(workers)
        stop(server)
    saved["wall"] = time.monotonic() - started
    return saved


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", default="1,2,3", help="the arms' seeds (not the teacher's)")
    parser.add_argument("--arms", default=",".join(ARMS), help=f"comma-separated, of {', '.join(ARMS)}")
    parser.add_argument("--timesteps", type=int, default=10_000, help="env steps of each arm's run")
    parser.add_argument("--teacher-timesteps", type=int, default=12_000)
    parser.add_argument(
        "--partial-timesteps", type=int, help="the partly trained run (default: teacher's / 3)"
    )
    parser.add_argument("--teacher-seed", type=int, default=100)
    parser.add_argument("--partial-seed", type=int, default=101)
    parser.add_argument("--episodes", type=int, default=10, help="demo episodes recorded from the teacher")
    parser.add_argument("--bc-steps", type=int, default=1000, help="warm_start.bc.steps")
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threshold", type=float, default=-200.0, help=f"the {METRIC} to reach")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds per stage before giving up")
    parser.add_argument("--quick", action="store_true", help="a tiny end-to-end check of the whole bench")
    parser.add_argument("--data", type=Path, help="keep the server's data here (else a temporary folder)")
    parser.add_argument("--save", type=Path, help="also write the figures and Compare's answers (JSON)")
    parser.add_argument("--report", type=Path, help="print the figures of a --save file instead of running")
    parser.add_argument(
        "--refresh",
        type=Path,
        help="with --data: read a --save file's figures again from the data kept there",
    )
    args = parser.parse_args()
    if args.refresh is not None:
        if args.data is None:
            parser.error("--refresh needs --data, the folder the bench kept its server's data in")
        refresh(args.refresh, args.data)
        args.report = args.refresh
    if args.report is not None:
        report(json.loads(args.report.read_text()))
        return
    args.arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    unknown = [a for a in args.arms if a not in ARMS]
    if unknown:
        parser.error(f"unknown arm {unknown[0]!r}; use any of {', '.join(ARMS)}")
    if args.quick:
        args.timesteps, args.teacher_timesteps = 1_000, 1_500
        args.eval_every, args.eval_episodes, args.episodes, args.bc_steps = 500, 2, 2, 20
        args.seeds = args.seeds if args.seeds != "1,2,3" else "1,2"
    args.seeds = [int(s) for s in args.seeds.split(",")]
    if args.partial_timesteps is None:
        args.partial_timesteps = max(args.eval_every, math.ceil(args.teacher_timesteps / 3))

    load = [f"{os.getloadavg()[0]:.1f}"]
    if args.data is not None:
        args.data.mkdir(parents=True, exist_ok=True)
        saved = run_bench(args, args.data)
    else:
        with tempfile.TemporaryDirectory(prefix="canary-bench-warm-") as tmp:
            saved = run_bench(args, Path(tmp))
    load.append(f"{os.getloadavg()[0]:.1f}")
    saved["load"] = load
    if args.save is not None:
        args.save.write_text(json.dumps(saved))
    report(saved)


if __name__ == "__main__":
    main()
