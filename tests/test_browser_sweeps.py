"""The sweep pages in headless Chromium (issue 15): the list, and one sweep's points, plots, importance, best, cancel.

No training: each test submits a sweep to a real server, claims its jobs over the API as a worker would, logs
the metric and reports the jobs' ends (as tests/test_sweeps_api.py does in process); the server's own driver
(every 2 s) tells Optuna and asks for the next points. The tests share one server, so each ends its sweep
(finished or cancelled) before it returns: a queued trial left behind would be claimed by the next test.
"""

from __future__ import annotations

import re
import time
import uuid
from collections.abc import Callable
from typing import Any

import httpx
import pytest
import test_browser_dashboard as dashboard
from test_browser_dashboard import XSS_NAME

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

METRIC = "eval/return"
BASE: dict[str, Any] = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1"},
    "total_timesteps": 1000,
    "eval": {"every_steps": 100, "episodes": 1},
}
GRID = {"sac.batch_size": [32, 64, 128], "sac.replay.kind": ["uniform", "prioritized"]}
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def api(server: Any, method: str, path: str, body: Any = None, status: int = 200) -> Any:
    response = httpx.request(method, f"{server.url}{path}", json=body, headers=server.headers, timeout=30)
    assert response.status_code == status, response.text
    return response.json() if response.content else None


def submit(server: Any, parameters: dict[str, Any], **fields: Any) -> dict[str, Any]:
    body = {"base": BASE, "parameters": parameters, "metric": {"name": METRIC}, "seeds": 1, **fields}
    sweep: dict[str, Any] = api(server, "POST", "/api/sweeps", body, status=201)
    return sweep


def claim_all(server: Any, sweep_id: int) -> list[dict[str, Any]]:
    """Claim every queued job, each by a worker of its own; they are all this sweep's (see the module doc)."""
    runs = {t["run_id"] for p in api(server, "GET", f"/api/sweeps/{sweep_id}")["points"] for t in p["trials"]}
    claimed: list[dict[str, Any]] = []
    while True:
        worker = f"browser-{uuid.uuid4().hex[:8]}"
        response = httpx.post(
            f"{server.url}/api/workers/claim", json={"worker_id": worker}, headers=server.headers, timeout=30
        )
        if response.status_code == 204:
            return claimed
        assert response.status_code == 200, response.text
        job = {**response.json()["job"], "worker_id": worker}
        assert job["run_id"] in runs, "a job of another test's sweep was left queued"
        claimed.append(job)


def log(server: Any, run_id: int, points: list[tuple[int, float]]) -> None:
    body = {
        "keys": [METRIC],
        "key": [0] * len(points),
        "step": [s for s, _ in points],
        "value": [v for _, v in points],
        "wall_time": [1.7e9 + s for s, _ in points],
    }
    api(server, "POST", f"/api/runs/{run_id}/metrics", body)


def complete(server: Any, job: dict[str, Any], *, stopped: bool = False) -> None:
    body = {"worker_id": job["worker_id"], "status": "succeeded", "summary": {"stopped_early": stopped}}
    api(server, "POST", f"/api/jobs/{job['id']}/complete", body)


POLLS = 300  # reads of the sweep before giving up (a bound on tries, not a timing)


def wait_sweep(server: Any, sweep_id: int, ready: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
    """The sweep once `ready` holds (the server's driver advances it every couple of seconds)."""
    for _ in range(POLLS):
        sweep: dict[str, Any] = api(server, "GET", f"/api/sweeps/{sweep_id}")
        if ready(sweep):
            return sweep
        time.sleep(0.2)
    pytest.fail(f"sweep {sweep_id} never got there in {POLLS} polls: {sweep['state']}")


def cancel_if_running(server: Any, sweep_id: int) -> None:
    if api(server, "GET", f"/api/sweeps/{sweep_id}")["state"] == "running":
        api(server, "POST", f"/api/sweeps/{sweep_id}/cancel")


def numbers(text: str) -> list[float]:
    return [float(n) for n in NUMBER.findall(text.replace("\u2212", "-").replace(",", ""))]


def finished_grid(server: Any) -> dict[str, Any]:
    """A 3 × 2 grid, 2 seeds a point, under successive halving: five points scored, the last one pruned.

    Each point's seeds log the same value at every rung, points in rising order, so each leads the rungs it
    reaches and goes on; point 5 comes last and far behind, and is cut at the first rung.
    """
    parameters = {path: {"values": values} for path, values in GRID.items()}
    early_stop = {"pruner": "successive_halving", "min_resource": 200, "reduction_factor": 2}
    sweep = submit(server, parameters, name="grid-sweep", seeds=2, max_parallel=6, early_stop=early_stop)
    jobs = {j["run_id"]: j for j in claim_all(server, sweep["id"])}
    assert len(jobs) == 12
    for point in sorted(sweep["points"], key=lambda p: p["number"]):
        level = -900.0 if point["number"] == 5 else -600.0 + 40 * point["number"]
        for trial in point["trials"]:
            value = level + 6 * trial["seed"]
            log(server, trial["run_id"], [(200, value), (400, value), (800, value), (1000, value + 5)])
    for job in jobs.values():
        status = api(server, "GET", f"/api/jobs/{job['id']}")["status"]
        complete(server, job, stopped=status == "stopping")
    return wait_sweep(server, sweep["id"], lambda s: s["state"] == "finished" and s["importance"]["values"])


def test_the_sweeps_list_shows_each_sweep_and_a_name_with_markup_as_text(
    page: Any, module_live_server: Any
) -> None:
    server = module_live_server
    sweep = submit(server, {"sac.batch_size": {"values": [64, 128]}}, name=XSS_NAME)
    try:
        page.goto(f"{server.url}/sweeps")
        row = page.locator(f"#sweeps-table tr[data-sweep-id='{sweep['id']}']")
        row.wait_for()
        assert row.locator(".sweep-name").text_content() == XSS_NAME
        assert row.locator(".sweep-name").get_attribute("href") == f"/sweeps/{sweep['id']}"
        assert row.locator("img").count() == 0  # the probe is a text node, never an element
        assert row.locator(".badge").first.text_content() == "running"
        text = row.inner_text()
        assert "0 of 2 ended" in text
        assert "2 queued" in text
        assert "sac.batch_size" in text
        assert page.locator("header.top nav a.active").text_content() == "Sweeps"
        dashboard.shot(page, "sweeps")
        row.locator(".sweep-name").click()
        page.wait_for_selector("#points-table tbody tr")
        assert page.locator("#sweep-name").text_content() == XSS_NAME
        assert page.locator("h1 img, #points-table img").count() == 0
        assert page.title() == f"{XSS_NAME} · Canary"
        assert not page.script_errors
    finally:
        cancel_if_running(server, sweep["id"])


def test_an_unknown_sweep_says_so(page: Any, module_live_server: Any) -> None:
    page.goto(f"{module_live_server.url}/sweeps/99999")
    page.wait_for_selector("#flash:not([hidden])")
    assert page.locator("#flash").text_content() == "sweep 99999 not found"
    assert httpx.get(f"{module_live_server.url}/sweeps/0", timeout=10).status_code == 422


def test_a_finished_sweep_shows_its_points_intervals_reasons_plots_importance_and_best(
    page: Any, module_live_server: Any
) -> None:
    server = module_live_server
    sweep = finished_grid(server)
    page.goto(f"{server.url}/sweeps/{sweep['id']}")
    page.wait_for_selector("#points-table tbody tr")
    page.wait_for_selector("#sweep-parallel .main-svg")
    dashboard.shot(page, "sweep")

    # The table: a row per point with its fields, state, metric and interval, seeds and reason.
    headers = page.locator("#points-table thead th").all_text_contents()
    assert headers[2:4] == list(GRID)
    assert METRIC in headers[4]
    rows = page.locator("#points-table tbody tr")
    assert rows.count() == 6
    for point in sweep["points"]:
        row = page.locator(f"#points-table tr[data-point-id='{point['id']}']")
        assert row.get_attribute("data-state") == point["state"]
        assert row.locator("td").nth(1).inner_text() == point["state"]
        shown = [row.locator(f"td.param[data-path='{p}']").inner_text() for p in GRID]
        assert shown == [str(point["params"][p]) for p in GRID]
        metric = point["metric"]
        center, low, high = numbers(row.locator(".metric-cell").inner_text())[:3]
        assert center == pytest.approx(metric["center"], rel=1e-3)
        assert (low, high) == (
            pytest.approx(metric["low"], rel=1e-3),
            pytest.approx(metric["high"], rel=1e-3),
        )
        assert "n=2" in row.locator(".metric-cell").inner_text()
        seeds = row.locator(".seed-line")
        assert seeds.count() == 2
        for i, trial in enumerate(point["trials"]):
            assert seeds.nth(i).locator("a").get_attribute("href") == f"/runs/{trial['run_id']}"
            assert seeds.nth(i).locator("a").text_content() == f"seed {trial['seed']}"
        assert row.locator("td.reason").inner_text() == (point["reason"] or "")
        assert row.locator("a.point-compare").get_attribute("href") == point["compare_url"]
    pruned = next(p for p in sweep["points"] if p["state"] == "pruned")
    assert pruned["number"] == 5
    pruned_row = page.locator(f"#points-table tr[data-point-id='{pruned['id']}']")
    assert pruned_row.locator("td.reason").inner_text().startswith("pruned at rung 1 (200 env steps)")
    assert pruned_row.locator(".seed-line .badge").all_text_contents() == ["pruned", "pruned"]
    counts = page.locator("#sweep-counts").inner_text()
    assert "done 5" in counts
    assert "pruned 1" in counts

    # Parallel coordinates: a line per point (the pruned one dotted), over the fields and the metric.
    parallel = page.evaluate(
        "() => { const d = document.getElementById('sweep-parallel');"
        " return { traces: d.data.map(t => ({meta: t.meta, dash: t.line.dash, n: t.y.length})),"
        " axes: d.layout.xaxis.ticktext }; }"
    )
    assert sorted(t["meta"]["number"] for t in parallel["traces"]) == list(range(6))
    assert {t["meta"]["number"]: t["dash"] for t in parallel["traces"]}[5] == "dot"
    assert all(t["n"] == 3 for t in parallel["traces"])
    assert parallel["axes"][:2] == list(GRID)
    assert METRIC in parallel["axes"][2]

    # Effects: one chart per field, each scored point's mean with its interval from the API.
    effects = page.evaluate(
        "() => [...document.querySelectorAll('#sweep-effects .chart.effect')].map(d => ({"
        " path: d.dataset.path, kinds: d.data.map(t => t.meta.kind), y: d.data[0].y,"
        " plus: d.data[0].error_y.array, minus: d.data[0].error_y.arrayminus }))"
    )
    assert [e["path"] for e in effects] == list(GRID)
    scored = [p for p in sweep["points"] if p["state"] == "done"]
    for effect in effects:
        assert effect["kinds"] == ["effect-points", "effect-mean"]  # each value has several points
        assert sorted(effect["y"]) == pytest.approx(sorted(p["metric"]["center"] for p in scored))
        expected = sorted(p["metric"]["high"] - p["metric"]["center"] for p in scored)
        assert sorted(effect["plus"]) == pytest.approx(expected)
        assert all(m > 0 for m in effect["minus"])

    # Importance: the API's fANOVA shares, one row per field.
    shares = {
        row.get_attribute("data-path"): numbers(row.locator(".share").inner_text())[0]
        for row in page.locator("#importance-table tr").all()
    }
    assert set(shares) == set(GRID)
    assert sum(shares.values()) == pytest.approx(100.0, abs=0.2)
    for path, share in sweep["importance"]["values"].items():
        assert shares[path] == pytest.approx(100 * share, abs=0.06)

    # The best point, its seeds linked to their runs and to Compare.
    best = sweep["best"]
    assert best["number"] == 4
    assert page.locator("#best-point").get_attribute("data-number") == "4"
    assert page.locator("#best-compare").get_attribute("href") == best["compare_url"]
    seed_links = page.locator("#best-point a.best-seed")
    assert [seed_links.nth(i).get_attribute("href") for i in range(seed_links.count())] == [
        f"/runs/{i}" for i in best["run_ids"]
    ]
    assert page.locator(f"#points-table tr.best[data-point-id='{best['point_id']}']").count() == 1
    assert page.locator("#sweep-compare").get_attribute("href") == sweep["compare_url"]
    assert page.locator("#sweep-cancel").is_hidden()  # a finished sweep has nothing to cancel
    assert not page.script_errors


def test_a_sweep_with_too_few_points_says_why_there_is_no_importance_and_cancel_ends_it(
    page: Any, module_live_server: Any
) -> None:
    server = module_live_server
    parameters = {
        "sac.q_lr": {"distribution": "log_uniform", "low": 1e-4, "high": 1e-2},
        "sac.batch_size": {"distribution": "int", "low": 32, "high": 256, "step": 32},
    }
    sweep = submit(server, parameters, name="random-sweep", method="random", max_trials=3, max_parallel=1)
    try:
        (job,) = claim_all(server, sweep["id"])
        log(server, job["run_id"], [(500, -700.0), (1000, -650.0)])
        complete(server, job)
        sweep = wait_sweep(server, sweep["id"], lambda s: s["counts"]["points"]["done"] == 1)
        page.goto(f"{server.url}/sweeps")
        page.evaluate(f"() => localStorage.setItem('canary.token', {server.token!r})")
        page.goto(f"{server.url}/sweeps/{sweep['id']}")
        page.wait_for_selector("#importance-why")
        assert page.locator("#importance-why").text_content() == sweep["importance"]["why"]
        assert "needs at least 4 points" in sweep["importance"]["why"]
        page.wait_for_selector("#sweep-effects .chart.effect .main-svg")
        axis_types = page.evaluate(
            "() => Object.fromEntries([...document.querySelectorAll('#sweep-effects .chart.effect')]"
            ".map(d => [d.dataset.path, d.layout.xaxis.type]))"
        )
        assert axis_types == {"sac.q_lr": "log", "sac.batch_size": "linear"}
        one_seed = page.locator("#points-table tr[data-state='done'] .metric-cell").inner_text()
        assert "-650" in one_seed.replace("\u2212", "-")
        assert "[" not in one_seed  # one seed has no interval, and none is made up

        page.accept_confirms = True  # the cancel confirmation
        page.click("#sweep-cancel")
        page.wait_for_selector("#sweep-state .badge.status-cancelled")
        assert page.locator("#sweep-reason").text_content() == "cancelled by user"
        assert page.locator("#sweep-cancel").is_hidden()
        answer = api(server, "GET", f"/api/sweeps/{sweep['id']}")
        assert answer["state"] == "cancelled"
        running = next(p for p in answer["points"] if p["state"] == "cancelled")
        row = page.locator(f"#points-table tr[data-point-id='{running['id']}']")
        assert row.get_attribute("data-state") == "cancelled"
        assert row.locator(".seed-line .badge").all_text_contents() == ["cancelled"]
        assert not page.script_errors
    finally:
        cancel_if_running(server, sweep["id"])
