"""The Compare page opened as the README's quickstart leaves a user: a group of SAC and PPO seeds, no metric.

Headless Chromium against one shared server; each test makes its own runs under its own group.
"""

from __future__ import annotations

import math
from typing import Any

import httpx
import pytest
import test_browser_dashboard as dashboard
from test_browser_dashboard import log_points, make_run

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

SAC = {"algo": "sac", "env": {"id": "Pendulum-v1", "num_envs": 8}, "sac": {"batch_size": 512}}
PPO = {"algo": "ppo", "env": {"id": "Pendulum-v1", "num_envs": 4}, "ppo": {"num_steps": 1024}}


def curves(rate: float, steps: int = 20) -> dict[str, list[tuple[int, float]]]:
    """A return rising from -1000 towards 0, an episode length of 200, and 1 s of training per 1,000 steps."""
    return {
        "eval/return": [(i * 1000, round(-1000.0 * math.exp(-rate * i), 3)) for i in range(steps + 1)],
        "eval/episode_len": [(i * 1000, 200.0) for i in range(steps + 1)],
        "time/rollout_time": [(i * 1000, i * 0.5) for i in range(steps + 1)],
        "time/update_time": [(i * 1000, i * 0.5) for i in range(steps + 1)],
    }


def finish(server: Any, run_id: int, status: str = "succeeded") -> None:
    r = httpx.post(
        f"{server.url}/api/runs/{run_id}/finish", json={"status": status}, headers=server.headers, timeout=10
    )
    assert r.status_code == 200, r.text


def quickstart(server: Any, group: str, *, ppo_steps: int = 20) -> dict[str, list[int]]:
    """Two SAC and two PPO seeds in one group, finished, as `canary submit … --group demo` leaves them."""
    ids: dict[str, list[int]] = {"sac": [], "ppo": []}
    for algo, config, rates, steps in (
        ("sac", SAC, (0.5, 0.3), 20),
        ("ppo", PPO, (0.2, 0.15), ppo_steps),
    ):
        for seed, rate in enumerate(rates, start=1):
            rid = make_run(
                server, name=f"{group}-{algo}-s{seed}", group=group, config={**config, "seed": seed}
            )
            log_points(server, rid, curves(rate, steps))
            finish(server, rid)
            ids[algo].append(rid)
    return ids


def open_compare(pg: Any, server: Any, query: str) -> None:
    pg.goto(f"{server.url}/compare?{query}")
    pg.wait_for_selector("#compare-chart .main-svg")


def centers(pg: Any) -> list[dict[str, Any]]:
    found: list[dict[str, Any]] = pg.evaluate(
        "() => document.getElementById('compare-chart').data.filter(t => t.meta.kind === 'center')"
        ".map(t => ({group: t.meta.group, name: t.name, x: t.x}))"
    )
    return found


def test_the_quickstart_group_opens_on_one_curve_per_algo_on_a_return_they_log(
    page: Any, shared_live_server: Any
) -> None:
    quickstart(shared_live_server, "qs-demo")
    open_compare(page, shared_live_server, "group=qs-demo")
    assert sorted(c["name"] for c in centers(page)) == ["algo=ppo (n=2)", "algo=sac (n=2)"]
    choices = page.locator("#compare-choices").inner_text()
    assert "metric eval/return" in choices
    assert "chosen by default" in choices
    assert "grouped by algo" in choices
    assert "is not logged" not in page.locator("#flash").inner_text()
    assert page.eval_on_selector("[name=metric]", "e => e.placeholder") == "default: eval/return"
    assert not page.script_errors, page.script_errors


def test_runs_that_did_not_succeed_are_listed_and_one_click_brings_them_in(
    page: Any, shared_live_server: Any
) -> None:
    quickstart(shared_live_server, "qs-left")
    cancelled = make_run(
        shared_live_server, name="qs-left-sac-cancelled", group="qs-left", config={**SAC, "seed": 7}
    )
    log_points(shared_live_server, cancelled, curves(0.4, 6))
    finish(shared_live_server, cancelled, "cancelled")
    failed = make_run(
        shared_live_server, name="qs-left-ppo-failed", group="qs-left", config={**PPO, "seed": 7}
    )
    log_points(shared_live_server, failed, curves(0.4, 3))
    finish(shared_live_server, failed, "failed")
    open_compare(page, shared_live_server, "group=qs-left")
    left = page.locator("#excluded-runs")
    assert "Left out: 2 of 6 runs" in left.inner_text()
    items = left.locator("li.excluded-run").all_inner_texts()
    assert any("qs-left-sac-cancelled" in t and "cancelled" in t for t in items), items
    assert any("qs-left-ppo-failed" in t and "failed" in t for t in items), items
    assert sorted(c["name"] for c in centers(page)) == ["algo=ppo (n=2)", "algo=sac (n=2)"]
    page.locator("#excluded-runs label.include-status", has_text="include cancelled").locator("input").check()
    page.wait_for_url("**include=cancelled**")
    page.wait_for_function(
        "() => document.getElementById('compare-chart').data.some(t => t.name === 'algo=sac (n=3)')"
    )
    assert page.locator("#excluded-runs li.excluded-run").count() == 1
    assert page.locator("#excluded-runs input[value=cancelled]").is_checked()
    assert not page.script_errors, page.script_errors


def test_each_curve_stops_where_its_runs_stop_and_the_end_is_marked(
    page: Any, shared_live_server: Any
) -> None:
    quickstart(shared_live_server, "qs-ext", ppo_steps=8)  # PPO's seeds end at 8 s of training, SAC's at 20 s
    open_compare(page, shared_live_server, "group=qs-ext")
    xs = {c["group"]: c["x"] for c in centers(page)}
    assert max(xs["algo=ppo"]) == pytest.approx(8.0)
    assert max(xs["algo=sac"]) == pytest.approx(20.0)
    ends = page.evaluate(
        "() => document.getElementById('compare-chart').layout.shapes"
        ".filter(s => s.name === 'data-end').map(s => s.x0)"
    )
    assert ends == [pytest.approx(8.0)]
    x_range = page.evaluate("() => document.getElementById('compare-chart')._fullLayout.xaxis.range")
    assert x_range == [pytest.approx(0.0), pytest.approx(20.0)]
    assert not page.script_errors, page.script_errors


def test_the_probability_of_improvement_is_stated_in_words(page: Any, shared_live_server: Any) -> None:
    quickstart(shared_live_server, "qs-poi")
    open_compare(page, shared_live_server, "group=qs-poi&threshold=-200")
    page.wait_for_selector("#improvement-list li")
    final, fast = page.locator("#improvement-list li").all_inner_texts()
    # SAC's seeds reach -200 at 4 s and 6 s of training, PPO's at 9 s and 11 s, and end higher.
    assert fast == "sac reaches \u2212200 before ppo with probability 1.00 [1.00, 1.00], n = 2 vs 2"
    assert (
        final == "sac's final eval/return is higher than ppo's with probability 1.00 [1.00, 1.00], n = 2 vs 2"
    )
    assert "stratified bootstrap" in page.locator("#compare-improvement").inner_text()
    assert not page.script_errors, page.script_errors


def test_the_threshold_table_says_which_seeds_never_got_there(page: Any, shared_live_server: Any) -> None:
    quickstart(shared_live_server, "qs-cens")
    # PPO's slower seed gets to about -50 by the end; its faster one passes -40.
    open_compare(page, shared_live_server, "group=qs-cens&threshold=-40")
    page.wait_for_selector("#threshold-table tbody tr")
    row = page.locator("#threshold-table tbody tr", has_text="algo=ppo")
    per_seed = row.locator("td.per-seed").inner_text()
    assert "qs-cens-ppo-s2: not reached by 20 s (censored)" in per_seed, per_seed
    assert "censored" in row.locator("td.notes").inner_text()
    assert not page.script_errors, page.script_errors


def test_parallel_coordinates_draw_the_varying_config_against_the_final_metric(
    page: Any, shared_live_server: Any
) -> None:
    for batch, rate in ((256, 0.2), (1024, 0.4)):
        for seed in (1, 2):
            config = {"algo": "sac", "env": {"id": "Pendulum-v1"}, "sac": {"batch_size": batch}, "seed": seed}
            rid = make_run(shared_live_server, name=f"pc-{batch}-s{seed}", group="qs-pc", config=config)
            log_points(shared_live_server, rid, curves(rate * seed))
            finish(shared_live_server, rid)
    open_compare(page, shared_live_server, "group=qs-pc")
    page.wait_for_selector("#compare-parallel .main-svg")
    drawn = page.evaluate(
        "() => { const d = document.getElementById('compare-parallel');"
        " return {lines: d.data.filter(t => t.meta.kind === 'parallel-run').map(t => t.y),"
        " axes: d.layout.xaxis.ticktext, ticks: d.layout.annotations.map(a => a.text)}; }"
    )
    assert drawn["axes"] == ["sac.batch_size", "final eval/return"]
    assert len(drawn["lines"]) == 4  # one line per run
    assert all(0 <= y <= 1 for line in drawn["lines"] for y in line)
    assert "256" in drawn["ticks"]
    assert "1,024" in drawn["ticks"]
    assert "4 runs" in page.locator("#compare-parallel-note").inner_text()
    # Drawn in SVG: the page's CSP forbids the eval that plotly's WebGL parcoords needs.
    assert "WebGL" not in page.locator("#compare-parallel").inner_text()
    assert not page.script_errors, page.script_errors
