"""SDK cost and pace: run.log() per point, the slowdown of a training loop, and logged -> stored end to end.

Starts a real server (`python -m server`) on a free loopback port with a throwaway data directory, so the
background sender really serializes and POSTs batches while the training thread runs. Prints medians over
several repetitions and the ratios against the goals:
- run.log() <= 5 us per point; <= 2 % slowdown of a training loop with 10 keys a step;
- the SDK's end-to-end rate (canary.init -> --points points through run.log, 5 keys a step -> finish -> the
  server's stored point count read back and equal) >= 80 % of the raw REST rate: the same points as
  pre-encoded 10,000-point columnar batches POSTed by one client to a twin run on the same server, timed from
  the first POST to the same count read back. Both are interleaved repetition by repetition, so drift on a
  shared machine hits both alike. Beside it: run.log() us/point in that loop and the peak memory the SDK holds
  (tracemalloc, a separate repetition, since tracing slows everything it watches).

    .venv/bin/python bench/bench_sdk.py [--reps 7] [--calls 20000] [--steps 1500] [--points 200000]
    .venv/bin/python bench/bench_sdk.py --only pace        # the end-to-end rates alone
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import httpx
import psutil

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from servers import start_server, stop  # noqa: E402

import canary  # noqa: E402

TOKEN = "bench-sdk-token-0123456789"
KEYS = [
    "losses/qf_loss",
    "losses/actor_loss",
    "losses/alpha",
    "losses/entropy",
    "losses/qf_mean_values",
    "losses/grad_norm",
    "train/action_saturation",
    "time/update_time",
    "time/rollout_time",
    "time/sps",
]


def bench_log_cost(url: str, spool: Path, calls: int) -> tuple[float, float]:
    """Microseconds per point: of the log() calls alone, and of log() plus delivering everything (finish)."""
    run = canary.init("bench-sdk", name="log-cost", server=url, token=TOKEN, spool_dir=spool)
    values = [0.1 * i for i in range(len(KEYS))]
    metrics = dict(zip(KEYS, values, strict=True))
    start = time.perf_counter()
    for step in range(calls):
        run.log(metrics, step=step)
    logged = time.perf_counter() - start
    run.finish()
    delivered = time.perf_counter() - start
    points = calls * len(KEYS)
    return logged / points * 1e6, delivered / points * 1e6


# Names no collapse detector reads, as in bench_ingest.py: the pace compares transports, so the server's
# own work per point is kept to storing it (the detectors cost the SDK and REST alike).
PACE_KEYS = [f"bench/k{i}" for i in range(5)]
REST_BATCH = 10_000


def stored_points(http: httpx.Client, run_id: int) -> int:
    """How many points the server holds for a run, summed over its series."""
    answer = http.get(f"/api/runs/{run_id}/metrics/keys").raise_for_status().json()
    return sum(int(entry["count"]) for entry in answer["keys"])


def wait_stored(http: httpx.Client, run_id: int, points: int) -> None:
    """Return once the run holds `points` points; fail loudly if it holds any other number."""
    held = stored_points(http, run_id)
    if held != points:
        raise RuntimeError(f"run {run_id} holds {held} points after finish, expected {points}")


def sdk_pace(
    url: str, spool: Path, http: httpx.Client, points: int, tuning: dict[str, Any]
) -> tuple[float, float]:
    """(points/s from canary.init to every point stored and counted, run.log() us/point in that loop)."""
    calls = points // len(PACE_KEYS)
    a, b, c, d, e = PACE_KEYS
    start = time.perf_counter()
    run = canary.init(
        "bench-sdk", name="pace-sdk", server=url, token=TOKEN, spool_dir=spool, quiet=True, **tuning
    )
    logging = time.perf_counter()
    for step in range(calls):
        x = step * 1e-3
        run.log({a: x, b: -x, c: x * 0.5, d: 1.0 - x, e: x * x}, step=step)
    logged = time.perf_counter() - logging
    run.finish()
    assert run.id is not None
    wait_stored(http, run.id, calls * len(PACE_KEYS))
    elapsed = time.perf_counter() - start
    return calls * len(PACE_KEYS) / elapsed, logged / (calls * len(PACE_KEYS)) * 1e6


def rest_bodies(points: int) -> list[bytes]:
    """The SDK loop's points as pre-encoded columnar batches of REST_BATCH points (5 keys a step, in order)."""
    n_keys = len(PACE_KEYS)
    bodies = []
    wall = time.time()
    for first in range(0, points // n_keys, REST_BATCH // n_keys):
        steps = range(first, min(first + REST_BATCH // n_keys, points // n_keys))
        value: list[float] = []
        for step in steps:
            x = step * 1e-3
            value += [x, -x, x * 0.5, 1.0 - x, x * x]
        body = {
            "keys": PACE_KEYS,
            "key": list(range(n_keys)) * len(steps),
            "step": [s for s in steps for _ in range(n_keys)],
            "value": value,
            "wall_time": [wall + s * 1e-5 for s in steps for _ in range(n_keys)],
        }
        bodies.append(json.dumps(body, separators=(",", ":")).encode())
    return bodies


def rest_pace(http: httpx.Client, bodies: list[bytes], points: int) -> float:
    """Points/s of one client POSTing pre-encoded batches to a fresh twin run, to every point stored and counted."""
    run_id = int(http.post("/api/runs", json={"project": "bench-sdk", "name": "pace-rest"}).json()["id"])
    start = time.perf_counter()
    for body in bodies:
        http.post(f"/api/runs/{run_id}/metrics", content=body).raise_for_status()
    wait_stored(http, run_id, points)
    return points / (time.perf_counter() - start)


def sdk_peak_memory(url: str, spool: Path, points: int, tuning: dict[str, Any]) -> tuple[float, float]:
    """(MiB the SDK holds at most while logging and finishing, MiB still held once the loop has logged)."""
    calls = points // len(PACE_KEYS)
    a, b, c, d, e = PACE_KEYS
    run = canary.init(
        "bench-sdk", name="pace-memory", server=url, token=TOKEN, spool_dir=spool, quiet=True, **tuning
    )
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    for step in range(calls):
        x = step * 1e-3
        run.log({a: x, b: -x, c: x * 0.5, d: 1.0 - x, e: x * x}, step=step)
    after_log = tracemalloc.get_traced_memory()[0] - base
    run.finish()
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return peak / 2**20, after_log / 2**20


class CpuClock:
    """CPU seconds of the server process and of this one (every thread), to say where a wall time went."""

    def __init__(self, server_pid: int) -> None:
        self.server = psutil.Process(server_pid)

    def now(self) -> tuple[float, float]:
        times = self.server.cpu_times()
        return times.user + times.system, time.process_time()


def bench_pace(
    url: str, spool: Path, points: int, reps: int, tuning: dict[str, Any], server_pid: int
) -> None:
    """Print the SDK's end-to-end rate beside the raw REST rate, medians of interleaved repetitions."""
    bodies = rest_bodies(points)
    headers = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    clock = CpuClock(server_pid)
    cpu: dict[str, list[tuple[float, float]]] = {"sdk": [], "rest": []}

    def timed(path: str, measure: Any) -> Any:
        before = clock.now()
        result = measure()
        after = clock.now()
        cpu[path].append((after[0] - before[0], after[1] - before[1]))
        return result

    with httpx.Client(base_url=url, headers=headers, timeout=120) as http:
        sdk_pace(url, spool, http, points // 10, tuning)  # warm-up: imports, connections, the server's caches
        rest_pace(http, bodies[:2], min(points, 2 * REST_BATCH))
        sdk, rest, cost = [], [], []
        for _ in range(reps):
            rate, per_point = timed("sdk", lambda: sdk_pace(url, spool, http, points, tuning))
            sdk.append(rate)
            cost.append(per_point)
            rest.append(timed("rest", lambda: rest_pace(http, bodies, points)))
    memory = [sdk_peak_memory(url, spool, points, tuning) for _ in range(3)]
    s, r = statistics.median(sdk), statistics.median(rest)
    per_10k = 10_000 / points * 1e3
    print(
        f"logged -> stored, {points} points (5 keys a step), {reps} reps interleaved (median), SDK {tuning or 'defaults'}:"
    )
    print(
        f"  SDK (init, run.log, finish, count)  {s:9.0f} points/s   (min {min(sdk):.0f}, max {max(sdk):.0f})"
    )
    print(
        f"  raw REST ({REST_BATCH}-point batches)    {r:9.0f} points/s   (min {min(rest):.0f}, max {max(rest):.0f})"
    )
    print(f"  ratio SDK / REST                    {s / r:9.2f}            goal >= 0.80")
    print(f"  run.log() in that loop              {statistics.median(cost):9.3f} us/point")
    for path in ("sdk", "rest"):
        server_cpu = statistics.median(c[0] for c in cpu[path]) * per_10k
        client_cpu = statistics.median(c[1] for c in cpu[path]) * per_10k
        print(
            f"  CPU per 10,000 points, {path:4}       server {server_cpu:6.1f} ms   client {client_cpu:6.1f} ms"
            + ("   (client: the training loop's run.log calls and the sender)" if path == "sdk" else "")
        )
    peak = statistics.median(m[0] for m in memory)
    held = statistics.median(m[1] for m in memory)
    print(
        f"  SDK peak memory (tracemalloc)       {peak:9.1f} MiB   ({held:.1f} MiB held when the loop ends; median of 3)"
    )


def bench_training(url: str | None, spool: Path, steps: int) -> float:
    """Seconds per step of a small SAC-sized MLP update, logging 10 keys every step when url is given."""
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(32, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 1),
    )
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    x = torch.randn(256, 32)
    y = torch.randn(256, 1)
    run = canary.init("bench-sdk", name="training", server=url, token=TOKEN, spool_dir=spool) if url else None
    for _ in range(20):  # warm-up: allocator and kernels
        loss = torch.nn.functional.mse_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    start = time.perf_counter()
    for step in range(steps):
        loss = torch.nn.functional.mse_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if run is not None:
            v = loss.item()
            run.log({key: v * (i + 1) for i, key in enumerate(KEYS)}, step=step)
    elapsed = time.perf_counter() - start
    if run is not None:
        run.finish()  # delivery is not part of the loop's time, but the loop ran while it happened
    return elapsed / steps


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--reps", type=int, default=7, help="repetitions; medians are printed")
    parser.add_argument("--calls", type=int, default=20000, help="log() calls (10 keys each) per repetition")
    parser.add_argument("--steps", type=int, default=1500, help="training steps per repetition")
    parser.add_argument("--points", type=int, default=200_000, help="points per end-to-end repetition")
    parser.add_argument(
        "--only", choices=("cost", "pace"), help="only the log cost and training slowdown, or only the pace"
    )
    parser.add_argument("--batch-points", type=int, help="the SDK's batch_points (default: the SDK's own)")
    args = parser.parse_args()
    tuning: dict[str, Any] = {} if args.batch_points is None else {"batch_points": args.batch_points}
    with tempfile.TemporaryDirectory(prefix="canary-bench-sdk-") as tmp:
        tmp_path = Path(tmp)
        process, url = start_server(tmp_path / "data", token=TOKEN, timeout=60)
        try:
            if args.only != "cost":
                bench_pace(url, tmp_path / "spool", args.points, args.reps, tuning, process.pid)
            if args.only == "pace":
                return
            import torch

            torch.set_num_threads(1)
            logged, delivered = [], []
            for _ in range(args.reps):
                a, b = bench_log_cost(url, tmp_path / "spool", args.calls)
                logged.append(a)
                delivered.append(b)
            per_point = statistics.median(logged)
            print(f"run.log() cost, 10 keys per call, {args.calls} calls x {args.reps} reps (median):")
            print(
                f"  training thread only   {per_point:6.2f} us/point   goal <= 5 us   ratio {per_point / 5:.2f}"
            )
            print(
                f"  including delivery     {statistics.median(delivered):6.2f} us/point   (log + finish, end to end)"
            )

            off, on = [], []
            for _ in range(args.reps):  # interleaved, so drift on a shared machine hits both alike
                off.append(bench_training(None, tmp_path / "spool", args.steps))
                on.append(bench_training(url, tmp_path / "spool", args.steps))
            t_off, t_on = statistics.median(off), statistics.median(on)
            slowdown = (t_on / t_off - 1) * 100
            print(
                f"training loop (MLP 32-256-256-1, batch 256, Adam, 1 thread), {args.steps} steps x {args.reps}:"
            )
            print(f"  without logging        {t_off * 1e3:7.3f} ms/step")
            print(f"  logging 10 keys/step   {t_on * 1e3:7.3f} ms/step")
            print(
                f"  slowdown               {slowdown:+6.2f} %   goal <= 2 %   ratio on/off {t_on / t_off:.4f}"
            )
        finally:
            stop(process)


if __name__ == "__main__":
    main()
