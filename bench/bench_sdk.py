"""SDK overhead in the training process: the cost of run.log() per point, and the slowdown of a training loop.

Starts a real server (`python -m server`) on a free loopback port with a throwaway data directory, so the
background sender really serializes and POSTs batches while the training thread runs. Prints medians over
several repetitions and the ratios against the goals (<= 5 us per point; <= 2 % slowdown with 10 keys a step).

    .venv/bin/python bench/bench_sdk.py [--reps 7] [--calls 20000] [--steps 1500]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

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
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="canary-bench-sdk-") as tmp:
        tmp_path = Path(tmp)
        process, url = start_server(tmp_path / "data", token=TOKEN, timeout=60)
        try:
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
