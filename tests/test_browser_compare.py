"""The Compare page in headless Chromium with two seeds a group: threshold line, hover, clipped bands, units."""

from __future__ import annotations

import math
from typing import Any

import pytest
import test_browser_dashboard as dashboard
from test_browser_dashboard import log_points, make_run

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

THRESHOLD = -200.0
# Return rates per seed: one fast and one slow seed a group, so that at n = 2 the Student-t band is far
# wider than the data (t = 12.7), as in the quickstart's SAC vs PPO on Pendulum.
RATES = {"sac": (0.5, 0.1), "ppo": (0.2, 0.05)}


def return_curves(rate: float, steps: int = 20) -> dict[str, list[tuple[int, float]]]:
    """A return rising from -1000 towards 0 (never above), with 1 s of rollout + update per 1,000 steps."""
    return {
        "eval/return": [(i * 1000, round(-1000.0 * math.exp(-rate * i), 3)) for i in range(steps + 1)],
        "time/rollout_time": [(i * 1000, i * 0.5) for i in range(steps + 1)],
        "time/update_time": [(i * 1000, i * 0.5) for i in range(steps + 1)],
    }


def make_two_seeds(server: Any) -> dict[str, list[int]]:
    """Two seeds a group, sac and ppo, with the return curves of RATES."""
    ids: dict[str, list[int]] = {}
    for algo, rates in RATES.items():
        for seed, rate in enumerate(rates, start=1):
            config = {"algo": algo, "env": {"id": "Pendulum-v1"}, "seed": seed}
            rid = make_run(server, name=f"{algo}-s{seed}", group=f"{algo}-pendulum", config=config)
            log_points(server, rid, return_curves(rate))
            ids.setdefault(algo, []).append(rid)
    return ids


@pytest.fixture
def two_seeds(live_server: Any) -> dict[str, list[int]]:
    """The two seeds a group on the test's own fresh `live_server`, for tests that take that server."""
    return make_two_seeds(live_server)


@pytest.fixture(scope="module")
def shared_two_seeds(module_live_server: Any) -> dict[str, list[int]]:
    """The two seeds a group, made once on the module's shared server: the tests that take them only read them."""
    return make_two_seeds(module_live_server)


def open_compare(pg: Any, server: Any, ids: dict[str, list[int]], extra: str = "") -> None:
    run_ids = ",".join(str(i) for group in ids.values() for i in group)
    pg.goto(
        f"{server.url}/compare?run_ids={run_ids}&metric=eval/return&x=train_time&threshold={THRESHOLD}{extra}"
    )
    pg.wait_for_selector("#compare-chart .main-svg")
    pg.wait_for_selector("#threshold-table tbody tr")


def kinds(pg: Any, kind: str) -> list[dict[str, Any]]:
    found: list[dict[str, Any]] = pg.evaluate(
        "k => document.getElementById('compare-chart').data.filter(t => t.meta.kind === k)"
        ".map(t => ({group: t.meta.group, x: t.x, y: t.y}))",
        kind,
    )
    return found


def test_the_threshold_is_a_line_on_the_chart_with_each_groups_time_to_reach_it(
    page: Any, module_live_server: Any, shared_two_seeds: dict[str, list[int]]
) -> None:
    open_compare(page, module_live_server, shared_two_seeds)
    lines = page.evaluate(
        "() => document.getElementById('compare-chart').layout.shapes"
        ".filter(s => s.name === 'threshold').map(s => [s.xref, s.y0, s.y1])"
    )
    assert lines == [["paper", THRESHOLD, THRESHOLD]]
    labels = page.evaluate(
        "() => document.getElementById('compare-chart').layout.annotations.map(a => a.text).join(' ')"
    )
    assert "-200" in labels.replace("\u2212", "-"), labels
    # Each group's mean time to the threshold sits on the line; sac's seeds get there at 4 s and 17 s.
    reach = {r["group"]: r for r in kinds(page, "reach")}
    assert set(reach) == {"sac-pendulum", "ppo-pendulum"}
    assert reach["sac-pendulum"]["x"] == [pytest.approx(10.5)]
    assert reach["sac-pendulum"]["y"] == [THRESHOLD]
    assert not page.script_errors, page.script_errors


def test_compare_hover_shows_the_interval_the_units_and_n(
    page: Any, module_live_server: Any, shared_two_seeds: dict[str, list[int]]
) -> None:
    open_compare(page, module_live_server, shared_two_seeds)
    # A real mouse over the curves' plot, a third of the way along (the unified hover's header is x).
    box = page.locator("#compare-chart .draglayer .xy .nsewdrag").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.5, steps=5)
    page.wait_for_function(
        "() => document.querySelector('#compare-chart .hoverlayer').textContent.includes('CI')"
    )
    label = page.eval_on_selector("#compare-chart .hoverlayer", "h => h.textContent")
    assert "95% CI" in label, label
    assert " to " in label, label
    assert "n = 2" in label, label
    assert " s" in label, label  # x in seconds of training
    assert not page.script_errors, page.script_errors


def test_bands_are_clipped_at_the_plot_edge_and_the_y_range_fits_the_means_and_data(
    page: Any, module_live_server: Any, shared_two_seeds: dict[str, list[int]]
) -> None:
    open_compare(page, module_live_server, shared_two_seeds)
    low, high = page.evaluate("() => document.getElementById('compare-chart')._fullLayout.yaxis.range")
    # The data span -1000..0 (a return capped at 0); the n = 2 bands reach thousands beyond.
    assert -1100 <= low <= -1000, low
    assert 0 <= high <= 100, high
    for band in kinds(page, "band"):
        ys = [y for y in band["y"] if y is not None]
        assert min(ys) >= low
        assert max(ys) <= high
    clipped = {c["group"] for c in kinds(page, "clipped")}
    assert clipped == {"sac-pendulum", "ppo-pendulum"}
    notes = page.locator("#compare-warnings .clipped").all_text_contents()
    assert len(notes) == 2
    assert all("clipped" in n for n in notes), notes
    assert not page.script_errors, page.script_errors


def test_threshold_table_writes_each_interval_in_one_unit_never_below_zero_with_per_seed_times(
    page: Any, module_live_server: Any, shared_two_seeds: dict[str, list[int]]
) -> None:
    open_compare(page, module_live_server, shared_two_seeds)
    row = page.locator("#threshold-table tbody tr", has_text="sac-pendulum")
    ci = row.locator("td.ci").inner_text()
    # mean 10.5 s, t interval -72 s .. 93 s at n = 2: a time is never negative, and one unit for the cell.
    assert "\u2212" not in ci  # no minus sign
    assert "-" not in ci
    assert ci.startswith("0")
    assert ci.count(" s") == 1, ci
    assert "min" not in ci, ci
    assert row.locator("td.ci .clipped-bound").count() == 1
    per_seed = row.locator("td.per-seed").inner_text()
    assert "sac-s1: 4 s" in per_seed, per_seed
    assert "sac-s2: 17 s" in per_seed, per_seed
    assert not page.script_errors, page.script_errors


def test_the_threshold_table_stays_inside_its_panel_with_three_long_seed_names(
    page: Any, module_live_server: Any
) -> None:
    ids: dict[str, list[int]] = {}
    for algo, rates in (("sac", (0.5, 0.3, 0.1)), ("ppo", (0.2, 0.1, 0.05))):
        for seed, rate in enumerate(rates, start=1):
            config = {"algo": algo, "env": {"id": "Pendulum-v1"}, "seed": seed}
            name = f"{algo}-pendulum-lr3e-4-batch512-buffer1m-layer-norm-seed-{seed}"
            rid = make_run(module_live_server, name=name, group=f"{algo}-long-names", config=config)
            log_points(module_live_server, rid, return_curves(rate))
            ids.setdefault(algo, []).append(rid)
    open_compare(page, module_live_server, ids)  # the fixture's viewport is 1,400 px wide
    panel = page.locator("#compare-threshold").bounding_box()
    table = page.locator("#threshold-table").bounding_box()
    assert table["x"] + table["width"] <= panel["x"] + panel["width"] + 1, (table, panel)
    assert panel["x"] + panel["width"] <= 1400, panel  # inside the viewport: the page is not widened
    assert page.evaluate("document.documentElement.scrollWidth") <= 1400
    per_seed = page.locator("#threshold-table tbody tr", has_text="sac-long-names").locator("td.per-seed div")
    assert per_seed.count() == 3  # a line per seed
    assert not page.script_errors, page.script_errors
