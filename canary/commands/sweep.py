"""`canary sweep SPEC.yaml [--wait]`: submit a sweep; `canary sweep status ID` and `canary sweep cancel ID`.

The spec is checked here first (a typo in a parameter path is reported at once, naming it), its base config
read from a file next to it when it names one, and sent with the base inline. `--wait` follows the sweep
until it ends, with one progress line (points and trials done, running, pruned; the best point so far), then
prints the points as a table: each with its swept fields, state, metric with its 95% interval over seeds,
and why it stopped early.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, TextIO

from canary.client import CanaryClient
from canary.commands.runs import format_table, print_json
from canary.commands.submit import read_validated
from canary.commands.token import connect
from canary.errors import CanaryError, ServerUnavailable
from rl.sweep_spec import SweepSpec, load_sweep_spec

ACTIONS = ("status", "cancel")
BAR_WIDTH = 24
POLL_S = 2.0


def read_spec(path: str) -> SweepSpec:
    """Validate a spec file here, so a bad path or value is reported at once and names its field."""
    return read_validated(path, load_sweep_spec, "sweep spec", joiner="\n  ")


def _call(client: CanaryClient, method: str, path: str, body: Any = None) -> dict[str, Any]:
    answer = client.request(method, path, body=body).json()
    if not isinstance(answer, dict):
        raise CanaryError(
            f"{method} {path}: expected a JSON object from the server, got {type(answer).__name__}"
        )
    return answer


def _number(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, int | float) else "-"


def metric_text(metric: Mapping[str, Any]) -> str:
    """`-153.2 [-170.1, -136.3] n=3`: a point's mean with its interval and seeds."""
    if metric.get("center") is None:
        return "-"
    text = _number(metric["center"])
    if metric.get("low") is not None and metric.get("high") is not None:
        text += f" [{_number(metric['low'])}, {_number(metric['high'])}]"
    return text + f" n={metric.get('n', 0)}"


def params_text(params: Mapping[str, Any]) -> str:
    """`sac.batch_size=512 sac.replay.kind=uniform`."""
    return " ".join(f"{k}={v}" for k, v in params.items())


def progress_line(sweep: Mapping[str, Any]) -> str:
    """One line: the bar of ended points, trials by outcome, the best point so far."""
    counts = sweep.get("counts") or {}
    points, trials = counts.get("points") or {}, counts.get("trials") or {}
    planned = int(points.get("planned") or sweep.get("planned_points") or 0)
    ended = sum(int(points.get(s) or 0) for s in ("done", "pruned", "failed", "cancelled"))
    filled = round(BAR_WIDTH * ended / planned) if planned else 0
    running = sum(int(trials.get(s) or 0) for s in ("running", "stopping"))
    parts = [
        f"sweep {sweep.get('id')} [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {ended}/{planned} points",
        f"trials: {trials.get('succeeded', 0)} done, {running} running, {trials.get('queued', 0)} queued, "
        f"{trials.get('pruned', 0)} pruned, {trials.get('stopped', 0)} stopped, {trials.get('failed', 0)} failed",
    ]
    best = sweep.get("best")
    if isinstance(best, Mapping):
        name = (sweep.get("metric") or {}).get("name", "score")
        parts.append(
            f"best {name} {metric_text(best.get('metric') or {})} ({params_text(best.get('params') or {})})"
        )
    return " · ".join(parts) + ("" if sweep.get("state") == "running" else f" · {sweep.get('state')}")


def points_table(sweep: Mapping[str, Any]) -> str:
    """The points as a table: number, each swept field, state, metric with interval, why it stopped."""
    names = list(sweep.get("parameters") or [])
    rows = []
    for point in sweep.get("points") or []:
        params = point.get("params") or {}
        row: dict[str, Any] = {f"p:{n}": params.get(n) for n in names}
        row.update(
            number=point.get("number"),
            state=point.get("state"),
            metric=metric_text(point.get("metric") or {}),
            reason=point.get("reason")
            or next((t.get("reason") for t in point.get("trials") or [] if t.get("reason")), None),
        )
        rows.append(row)
    metric = (sweep.get("metric") or {}).get("name", "metric")
    columns = [("point", "number"), *((n, f"p:{n}") for n in names), ("state", "state"), (metric, "metric")]
    return format_table(rows, [*columns, ("why stopped", "reason")])


def follow(
    client: CanaryClient,
    sweep_id: int,
    *,
    out: TextIO = sys.stderr,
    interval: float = POLL_S,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    """Poll a sweep until it is no longer running, drawing its progress line; returns its last answer."""
    live = out.isatty()
    last = ""
    while True:
        try:
            sweep = _call(client, "GET", f"/api/sweeps/{int(sweep_id)}")
        except ServerUnavailable as exc:
            print(f"(server unreachable: {exc}; still waiting)", file=out, flush=True)
            sleep(max(interval, 5.0))
            continue
        line = progress_line(sweep)
        if live:
            out.write("\r\x1b[2K" + line)
        elif line != last:
            out.write(line + "\n")
        last = line
        out.flush()
        if sweep.get("state") != "running":
            if live:
                out.write("\n")
            return sweep
        sleep(interval)


def _report(sweep: Mapping[str, Any], *, as_json: bool) -> int:
    if as_json:
        print_json(sweep)
    else:
        print(points_table(sweep))
        importance = (sweep.get("importance") or {}).get("values")
        if importance:
            print("importance (fANOVA): " + ", ".join(f"{k} {v:.2f}" for k, v in importance.items()))
        if sweep.get("compare_url"):
            print(f"compare: {sweep['compare_url']}")
    return 0 if sweep.get("state") in ("running", "finished") else 1


def run(args: argparse.Namespace) -> int:
    if args.target in ACTIONS:
        if args.sweep_id is None:
            raise CanaryError(
                f"canary sweep {args.target} needs the sweep's id, e.g. canary sweep {args.target} 3"
            )
        with connect(args, need_token=args.target == "cancel") as client:
            path = f"/api/sweeps/{int(args.sweep_id)}"
            sweep = (
                _call(client, "POST", path + "/cancel")
                if args.target == "cancel"
                else _call(client, "GET", path)
            )
            if args.wait and sweep.get("state") == "running":
                sweep = follow(client, int(sweep["id"]))
            elif not args.json:
                print(progress_line(sweep), file=sys.stderr)
            return _report(sweep, as_json=args.json)
    if args.sweep_id is not None:
        raise CanaryError(
            f"unexpected {args.sweep_id!r} after the spec file (the actions are {', '.join(ACTIONS)})"
        )
    spec = read_spec(args.target)
    with connect(args) as client:
        sweep = _call(client, "POST", "/api/sweeps", spec.model_dump(mode="json", exclude_unset=True))
        if not args.json:
            print(
                f"sweep {sweep['id']}: {sweep.get('planned_points')} points × {len(sweep.get('seeds') or [])} seeds, "
                f"method {sweep.get('method')}; follow it with `canary sweep status {sweep['id']} --wait`",
                file=sys.stderr,
            )
        if not args.wait:
            if args.json:
                print_json(sweep)
            return 0
        return _report(follow(client, int(sweep["id"])), as_json=args.json)
