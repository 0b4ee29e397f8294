"""The run page as a researcher reads it, in headless Chromium: header, order, fold, hover, config, chart tools."""

from __future__ import annotations

from typing import Any

import httpx
import test_browser_dashboard as dashboard
from test_browser_dashboard import XSS_NAME, log_points, make_run

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

LONG_KEY = "losses/qf1_values_mean_over_the_whole_batch_of_critics"
CONFIG: dict[str, Any] = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1", "num_envs": 8},
    "seed": 3,
    "total_timesteps": 6000,
    "sac": {"batch_size": 1024, "policy_lr": 0.0003, "note": XSS_NAME},
}


def researcher_run(server: Any, *, name: str = "sac-pendulum", config: dict[str, Any] | None = None) -> int:
    """A finished SAC run logging CleanRL/Canary-style names, three of them constant, with a summary."""
    rid = make_run(server, name=name, group="readable", config=config or CONFIG)
    steps = range(0, 6000, 100)
    log_points(
        server,
        rid,
        {
            "eval/return": [(s, -1200.0 + s / 10) for s in steps],
            "eval/success_once": [(s, min(1.0, s / 5000)) for s in steps],
            "eval/episode_len": [(s, 200.0) for s in steps],
            "train/learning_rate": [(s, 0.001) for s in steps],
            "losses/clip_fraction": [(s, 0.0) for s in steps],
            "losses/actor_loss": [(s, 5.0 - s / 2000) for s in steps],
            "time/sps": [(s, 850.0 + (s % 700) / 10) for s in steps],
            "charts/episodic_return": [(s, -1100.0 + s / 12) for s in steps],
            LONG_KEY: [(s, s / 1000) for s in steps],
        },
    )
    r = httpx.post(
        f"{server.url}/api/runs/{rid}/finish",
        json={
            "status": "succeeded",
            "summary": {"stop_reason": "converged", "final": {"eval/return": -610.5}},
        },
        headers=server.headers,
        timeout=10,
    )
    assert r.status_code in (200, 201), r.text
    return rid


def chart(key: str) -> str:
    return f".chart[data-key={key!r}]"


def test_run_header_reads_with_units_headline_first_and_no_raw_json(
    page: Any, shared_live_server: Any
) -> None:
    rid = researcher_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    page.wait_for_selector("#run-headline .metric")
    lead = page.locator("#run-headline .metric").first
    assert lead.get_attribute("data-key") == "eval/success_once"
    assert lead.locator(".metric-value").text_content() == "100%"
    headline = page.locator("#run-headline").inner_text()
    assert "eval/return" in headline
    assert "-610" in headline.replace("\u2212", "-")  # the last value, not a rounded-away one
    assert "steps/s" in headline  # time/sps with its unit
    facts = page.locator("#run-facts").inner_text()
    assert "5,900 of 6,000 env steps" in facts
    summary = page.locator("#run-summary").inner_text()
    # A string in the summary reads as typed (it read "NaN"); a nested one is a row, not JSON.
    assert "converged" in summary
    assert "NaN" not in summary
    assert "final.eval/return" in summary
    assert "-610.5" in summary.replace("\u2212", "-")
    for box in ("#run-facts", "#run-summary", "#run-headline"):
        text = page.locator(box).inner_text()
        assert "{" not in text, text
        assert '"' not in text, text
    assert not page.script_errors, page.script_errors


def test_constant_series_are_folded_away_and_open_on_demand(page: Any, shared_live_server: Any) -> None:
    rid = researcher_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    page.wait_for_selector(f"{chart('eval/return')} .main-svg")
    fold = page.locator("details.constant-series")
    assert fold.locator("summary").inner_text().startswith("3 constant series")
    assert not fold.evaluate("d => d.open")
    # Folded means not drawn: none of the three is a chart among the others.
    drawn = page.eval_on_selector_all(".chart[data-key]", "cs => cs.map(c => c.dataset.key)")
    assert not {"eval/episode_len", "train/learning_rate", "losses/clip_fraction"} & set(drawn)
    listed = fold.locator("li[data-key]").all_text_contents()
    assert any("train/learning_rate" in t and "0.001" in t for t in listed), listed
    fold.locator("summary").click()
    page.wait_for_selector(f"details.constant-series {chart('train/learning_rate')} .main-svg")
    page.wait_for_selector(f"details.constant-series {chart('eval/episode_len')} .main-svg")
    assert not page.script_errors, page.script_errors


def test_charts_put_returns_and_success_first(page: Any, shared_live_server: Any) -> None:
    rid = researcher_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    page.wait_for_selector(f"{chart('eval/return')} .main-svg")
    order = page.eval_on_selector_all(
        "#charts > section.chart-group .chart[data-key]", "cs => cs.map(c => c.dataset.key)"
    )
    assert order[:2] == ["eval/success_once", "eval/return"], order
    # The next group is the one holding a return (CleanRL's charts/), before losses and time.
    prefixes = page.eval_on_selector_all(
        "#charts > section.chart-group", "ss => ss.map(s => s.dataset.prefix)"
    )
    assert prefixes == ["eval", "charts", "losses", "time"], prefixes
    assert not page.script_errors, page.script_errors


def test_chart_hover_shows_the_whole_metric_name_the_step_and_the_unit(
    page: Any, shared_live_server: Any
) -> None:
    rid = researcher_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    for key, expected in (
        (LONG_KEY, [LONG_KEY, "step 1,000"]),
        ("time/sps", ["time/sps", "step 1,000", "steps/s"]),
    ):
        page.wait_for_selector(f"{chart(key)} .main-svg")
        page.eval_on_selector(
            chart(key), "c => Plotly.Fx.hover(c, [{curveNumber: c.data.length - 1, pointNumber: 10}])"
        )
        page.wait_for_selector(f"{chart(key)} .hoverlayer .hovertext")
        label = page.eval_on_selector(f"{chart(key)} .hoverlayer", "h => h.textContent")
        for part in expected:
            assert part in label, label
    assert not page.script_errors, page.script_errors


def test_config_is_a_table_with_a_diff_against_another_run(page: Any, shared_live_server: Any) -> None:
    rid = researcher_run(shared_live_server)
    other = {**CONFIG, "seed": 4, "sac": {**CONFIG["sac"], "batch_size": 256}}
    other_id = researcher_run(shared_live_server, name="sac-pendulum-b256", config=other)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    page.wait_for_selector("#config-table tbody tr")
    rows = dict(
        zip(
            page.locator("#config-table tbody td.path").all_inner_texts(),
            page.locator("#config-table tbody td.value").all_inner_texts(),
            strict=True,
        )
    )
    assert rows["sac.batch_size"] == "1024"
    assert rows["sac.policy_lr"] == "0.0003"
    assert rows["env.id"] == "Pendulum-v1"
    assert rows["sac.note"] == XSS_NAME  # typed text stays text
    assert page.locator("#config-table img").count() == 0
    assert page.locator("pre#run-config").count() == 0
    page.fill("#config-diff-run", str(other_id))
    page.press("#config-diff-run", "Enter")
    page.wait_for_selector("#config-table tbody tr.differs")
    differs = page.locator("#config-table tbody tr.differs td.path").all_inner_texts()
    assert sorted(differs) == ["sac.batch_size", "seed"]
    page.check("#config-only-diff")
    assert page.locator("#config-table tbody tr:visible").count() == 2
    assert not page.script_errors, page.script_errors


def test_each_chart_has_its_own_log_scale_and_y_range(page: Any, shared_live_server: Any) -> None:
    rid = researcher_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    sps = chart("time/sps")
    page.wait_for_selector(f"{sps} .main-svg")
    cell = page.locator(".chart-cell", has=page.locator(sps))
    cell.locator("input.log-y").check()
    page.wait_for_function("sel => document.querySelector(sel)._fullLayout.yaxis.type === 'log'", arg=sps)
    # Only that chart changed.
    assert page.eval_on_selector(chart("eval/return"), "c => c._fullLayout.yaxis.type") == "linear"
    # Log scale needs positive values: a return below zero cannot have one.
    ret_cell = page.locator(".chart-cell", has=page.locator(chart("eval/return")))
    assert ret_cell.locator("input.log-y").is_disabled()
    cell.locator("input.log-y").uncheck()
    cell.locator("input.y-min").fill("0")
    cell.locator("input.y-max").fill("2000")
    cell.locator("input.y-max").press("Enter")
    page.wait_for_function(
        "sel => { const r = document.querySelector(sel)._fullLayout.yaxis.range; return r[0] === 0 && r[1] === 2000; }",
        arg=sps,
    )
    # One end alone: the other stays fitted to the data.
    cell.locator("input.y-max").fill("")
    cell.locator("input.y-max").press("Enter")
    page.wait_for_function(
        "sel => { const r = document.querySelector(sel)._fullLayout.yaxis.range; return r[0] === 0 && r[1] < 1000; }",
        arg=sps,
    )
    assert not page.script_errors, page.script_errors
