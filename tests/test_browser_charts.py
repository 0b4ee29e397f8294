"""The run page's charts in headless Chromium: what a constant series, close checkpoints and close alerts look like."""

from __future__ import annotations

import json
from typing import Any

import httpx
import test_browser_dashboard as dashboard
from test_browser_dashboard import log_points, make_run

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

CONSTANT_LEN = "eval/episode_len"
CONSTANT_LR = "train/learning_rate"
RISING = "eval/return"


def constant_run(server: Any) -> int:
    """A run whose episode length (200) and learning rate (0.001) never change, next to a rising return."""
    rid = make_run(server, name="constants", group=None, config={"algo": "sac"})
    log_points(
        server,
        rid,
        {
            CONSTANT_LEN: [(i * 100, 200.0) for i in range(60)],
            CONSTANT_LR: [(i * 100, 0.001) for i in range(60)],
            RISING: [(i * 100, -1000.0 + 10.0 * i + (7.0 if i % 3 == 0 else 0.0)) for i in range(60)],
        },
    )
    return rid


def chart(key: str) -> str:
    return f".chart[data-key={key!r}]"


def open_chart(pg: Any, key: str) -> None:
    """Wait for a chart to be drawn, opening the fold of constant series first if it sits in there."""
    pg.wait_for_selector(".chart .main-svg")
    folded = pg.locator(f"details.constant-series:has([data-key={key!r}])")
    if folded.count() and not folded.evaluate("d => d.open"):
        folded.locator("summary").click()
    pg.wait_for_selector(f"{chart(key)} .main-svg")


def set_smoothing(pg: Any, weight: float) -> None:
    pg.eval_on_selector(
        "#smoothing", "(s, w) => { s.value = String(w); s.dispatchEvent(new Event('input')); }", weight
    )


def smoothed_line(pg: Any, key: str) -> list[float | None]:
    """The y values of the chart's main (last) trace once the smoothed line is drawn."""
    pg.wait_for_function(
        "sel => { const c = document.querySelector(sel);"
        " return c && c.data && c.data.some(t => t.name === 'raw'); }",
        arg=chart(key),
    )
    values: list[float | None] = pg.eval_on_selector(chart(key), "c => c.data[c.data.length - 1].y")
    return values


def test_smoothing_a_constant_series_draws_the_constant_exactly(page: Any, shared_live_server: Any) -> None:
    rid = constant_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    open_chart(page, CONSTANT_LEN)
    open_chart(page, RISING)
    for weight in (0.6, 0.9, 0.99):
        set_smoothing(page, weight)
        line = smoothed_line(page, CONSTANT_LEN)
        assert len(line) == 60
        assert all(v == 200.0 for v in line), [v for v in line if v != 200.0][:5]
        # A varying series smooths to values inside its own range, never past it.
        rising = [v for v in smoothed_line(page, RISING) if v is not None]
        assert min(rising) >= -1000.0
        assert max(rising) <= -1000.0 + 10.0 * 59 + 7.0
    assert not page.script_errors, page.script_errors


def test_a_constant_small_series_is_drawn_on_a_range_around_its_value(
    page: Any, shared_live_server: Any
) -> None:
    rid = constant_run(shared_live_server)
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    open_chart(page, CONSTANT_LR)
    low, high = page.eval_on_selector(chart(CONSTANT_LR), "c => c._fullLayout.yaxis.range")
    # Around 0.001 and tight enough that 0.001 does not read as 0 (it was drawn on -1...1).
    assert 0 < low < 0.001 < high < 0.002, (low, high)
    ticks = page.eval_on_selector_all(f"{chart(CONSTANT_LR)} .ytick text", "ts => ts.map(t => t.textContent)")
    values = [float(t.replace("\u2212", "-")) for t in ticks]
    assert values
    assert all(low <= v <= high for v in values), ticks
    assert len(set(ticks)) == len(ticks), ticks  # every tick reads as its own number
    # The same for a constant far from zero, smoothed or not.
    set_smoothing(page, 0.9)
    open_chart(page, CONSTANT_LEN)
    page.wait_for_function(
        "sel => document.querySelector(sel).data.some(t => t.name === 'raw')", arg=chart(CONSTANT_LEN)
    )
    low, high = page.eval_on_selector(chart(CONSTANT_LEN), "c => c._fullLayout.yaxis.range")
    assert 150 < low < 200 < high < 250, (low, high)
    ticks = page.eval_on_selector_all(
        f"{chart(CONSTANT_LEN)} .ytick text", "ts => ts.map(t => t.textContent)"
    )
    assert all(len(t) <= 4 for t in ticks), ticks  # no "199.99999999999997"
    assert not page.script_errors, page.script_errors


def test_checkpoints_at_4000_and_4024_have_labels_that_tell_them_apart(
    page: Any, shared_live_server: Any
) -> None:
    rid = constant_run(shared_live_server)
    for step in (4000, 4024):
        r = httpx.post(
            f"{shared_live_server.url}/api/runs/{rid}/checkpoints",
            json={"step": step, "path": f"ckpt-{step}.pt"},
            headers=shared_live_server.headers,
            timeout=10,
        )
        assert r.status_code == 201, r.text
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    page.wait_for_selector("#run-checkpoints tbody tr")
    labels = page.locator("#run-checkpoints tbody td:first-child").all_text_contents()
    assert len(labels) == 2
    assert len(set(labels)) == 2, labels
    assert labels == ["4,000", "4,024"]
    # On the charts, one marker per checkpoint at its step, each hover naming its own step.
    open_chart(page, RISING)
    marks = page.eval_on_selector(
        chart(RISING),
        "c => c.data.filter(t => t.meta && t.meta.kind === 'checkpoints').map(t => [t.x, t.text])",
    )
    assert len(marks) == 1
    xs, texts = marks[0]
    assert xs == [4000, 4024]
    assert len(set(texts)) == 2
    assert "4,000" in texts[0]
    assert "4,024" in texts[1]
    assert not page.script_errors, page.script_errors


ALERT_SIGNATURES = [
    "entropy_collapse",
    "q_value_divergence",
    "return_crash",
    "action_saturation",
    "episode_length_crash",
    "alpha_runaway",
]


def close_alerts(rid: int) -> list[dict[str, Any]]:
    """Six alerts on eval/return whose onsets lie within 1,000 steps of each other (labels would collide)."""
    return [
        {
            "id": i + 1,
            "run_id": rid,
            "signature": sig,
            "severity": "critical" if i % 2 else "warning",
            "onset_step": 3000 + 200 * i,
            "detected_step": 3400 + 200 * i,
            "evidence": {"key": RISING},
            "advice": "",
            "key": RISING,
            "created_at": "2026-01-01T00:00:00Z",
            "updated_at": None,
            "run_name": "constants",
            "infrastructure": False,
        }
        for i, sig in enumerate(ALERT_SIGNATURES)
    ]


def boxes_overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return not (
        a["right"] <= b["left"]
        or b["right"] <= a["left"]
        or a["bottom"] <= b["top"]
        or b["bottom"] <= a["top"]
    )


def test_alert_marker_labels_do_not_overlap_and_keep_their_full_text_on_hover(
    page: Any, shared_live_server: Any
) -> None:
    rid = constant_run(shared_live_server)
    alerts = close_alerts(rid)
    # The detectors decide which alerts a log raises; the layout of many close ones is what is tested here.
    page.route(
        f"**/api/runs/{rid}/alerts",
        lambda route: route.fulfill(status=200, content_type="application/json", body=json.dumps(alerts)),
    )
    page.goto(f"{shared_live_server.url}/runs/{rid}")
    open_chart(page, RISING)
    node = chart(RISING)
    page.wait_for_function(
        "sel => (document.querySelector(sel).layout.annotations || []).length > 0", arg=node
    )
    boxes = page.eval_on_selector_all(
        f"{node} .infolayer .annotation .annotation-text-g",
        "gs => gs.map(g => { const r = g.getBoundingClientRect();"
        " return {left: r.left, right: r.right, top: r.top, bottom: r.bottom}; })",
    )
    assert boxes
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not boxes_overlap(a, b), (a, b)
    # Every alert keeps a vertical line at its onset, and its whole name and step on hover.
    lines = page.eval_on_selector(node, "c => c.layout.shapes.filter(s => s.name === 'alert').map(s => s.x0)")
    assert sorted(lines) == [a["onset_step"] for a in alerts]
    hover = page.eval_on_selector(node, "c => c.layout.annotations.map(a => a.hovertext || '').join('\\n')")
    for a in alerts:
        assert a["signature"] in hover, hover
        assert f"{a['onset_step']:,}" in hover, hover
    assert not page.script_errors, page.script_errors
