"""The dashboard in headless Chromium against a real server, with runs created through the API."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from headless import CHROMIUM
from metric_series import columnar_body

SCREENSHOTS = Path(__file__).resolve().parent / "screenshots"
XSS_NAME = "<img src=x onerror=alert(1)>"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not os.path.exists(CHROMIUM), reason=f"headless tests need Debian's chromium at {CHROMIUM}"
    ),
]

# Skips the browser modules (they import this one) when Playwright is absent.
pytest.importorskip("playwright.sync_api", reason="the playwright python package is not installed")


@pytest.fixture(scope="module")
def browser(shared_browser: Any) -> Any:
    """The headless Chromium the browser modules share (starting one is the slow part; see tests/conftest.py)."""
    return shared_browser


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A fresh page that fails the test on any script error or alert dialog."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    pg = context.new_page()
    errors: list[str] = []
    dialogs: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    # HTTP errors the page handles (a 422 it shows inline) log "Failed to load resource"; those are not script errors.
    pg.on(
        "console",
        lambda msg: (
            errors.append(msg.text)
            if msg.type == "error" and not msg.text.startswith("Failed to load resource")
            else None
        ),
    )

    def on_dialog(dialog: Any) -> None:
        if dialog.type == "confirm" and getattr(pg, "accept_confirms", False):
            dialog.accept()  # a confirmation the test asked for (e.g. "Cancel job 3?")
            return
        dialogs.append(dialog.message)
        dialog.dismiss()

    pg.on("dialog", on_dialog)
    pg.script_errors = errors
    pg.dialogs = dialogs
    yield pg
    context.close()
    assert not dialogs, f"a dialog opened (script injection?): {dialogs}"


def shot(pg: Any, name: str) -> None:
    """Save a full-page screenshot under tests/screenshots/."""
    SCREENSHOTS.mkdir(exist_ok=True)
    pg.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True)


def make_run(
    server: Any, *, name: str, group: str | None, config: dict[str, Any], tags: list[str] | None = None
) -> int:
    """Create a run through POST /api/runs, as the SDK does."""
    body = {"project": "browser-tests", "name": name, "group": group, "config": config, "tags": tags or []}
    r = httpx.post(f"{server.url}/api/runs", json=body, headers=server.headers, timeout=10)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def log_points(
    server: Any, run_id: int, series: dict[str, list[tuple[int, float]]], t0: float = 1.7e9
) -> None:
    """Post series {key: [(step, value)]} in the columnar ingest format."""
    body = columnar_body(series, t0=t0, steps_per_second=100.0)
    r = httpx.post(f"{server.url}/api/runs/{run_id}/metrics", json=body, headers=server.headers, timeout=10)
    assert r.status_code in (200, 201, 202), r.text


def training_curves(speed: float, seed: int, steps: int = 20) -> dict[str, list[tuple[int, float]]]:
    """Success rate rising over env steps, with cumulative rollout/update seconds (a tiny synthetic run)."""
    out: dict[str, list[tuple[int, float]]] = {
        "eval/success_once": [],
        "time/rollout_time": [],
        "time/update_time": [],
    }
    out["losses/qf_loss"] = []
    for i in range(steps + 1):
        step = i * 1000
        success = 1.0 / (1.0 + math.exp(-(i * speed - 6 + 0.4 * seed)))
        out["eval/success_once"].append((step, round(success, 4)))
        out["time/rollout_time"].append((step, i * 0.5))
        out["time/update_time"].append((step, i * (0.3 + 0.05 * seed)))
        out["losses/qf_loss"].append((step, 1.0 / (1 + i) + 0.01 * seed))
    return out


def make_two_groups(server: Any) -> dict[str, list[int]]:
    """Two groups of 3 seeds (sac fast, ppo slower) plus a run whose name is an XSS probe."""
    ids: dict[str, list[int]] = {"sac": [], "ppo": []}
    for algo, speed in (("sac", 1.0), ("ppo", 0.6)):
        for seed in (1, 2, 3):
            config = {"algo": algo, "env": {"id": "PickCube-v1"}, "seed": seed}
            rid = make_run(server, name=f"{algo}-s{seed}", group=f"{algo}-pickcube", config=config)
            log_points(server, rid, training_curves(speed, seed))
            ids[algo].append(rid)
    xss = make_run(server, name=XSS_NAME, group=XSS_NAME, config={"algo": "sac"}, tags=[XSS_NAME])
    log_points(server, xss, training_curves(1.0, 1, steps=5))
    ids["xss"] = [xss]
    return ids


@pytest.fixture
def two_groups(live_server: Any) -> dict[str, list[int]]:
    """The two groups on the test's own fresh `live_server`, for tests that take that server."""
    return make_two_groups(live_server)


@pytest.fixture(scope="module")
def shared_two_groups(module_live_server: Any) -> dict[str, list[int]]:
    """The two groups, made once on the module's shared server: the tests that take them only read them."""
    return make_two_groups(module_live_server)


def test_runs_page_lists_runs_and_keeps_the_xss_name_as_text(
    page: Any, module_live_server: Any, shared_two_groups: dict
) -> None:
    page.goto(f"{module_live_server.url}/")
    page.wait_for_selector("#runs-table tbody tr")
    # The server is shared with the module's other tests: the table lists every run it holds, these among them.
    stored = httpx.get(f"{module_live_server.url}/api/runs", params={"limit": 1000}, timeout=10).json()[
        "runs"
    ]
    shown = page.eval_on_selector_all("#runs-table tbody tr", "rs => rs.map(r => Number(r.dataset.runId))")
    assert sorted(shown) == sorted(r["id"] for r in stored)
    assert {i for ids in shared_two_groups.values() for i in ids} <= set(shown)
    names = page.locator("#runs-table .run-name").all_text_contents()
    assert {"sac-s1", "ppo-s3", XSS_NAME} <= set(names)
    # The probe is a text node, never an element.
    assert page.locator("#runs-table img").count() == 0
    assert page.evaluate("() => window.__xss === undefined")
    page.fill("input[name=group]", "sac-pickcube")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 3")
    shot(page, "runs")
    page.check(f"#runs-table tr[data-run-id='{shared_two_groups['sac'][0]}'] input.select-run")
    page.check(f"#runs-table tr[data-run-id='{shared_two_groups['sac'][1]}'] input.select-run")
    page.click("#compare-selected")
    page.wait_for_url("**/compare?run_ids=*")
    assert not page.script_errors, page.script_errors


def test_run_page_shows_charts_grouped_by_prefix(
    page: Any, module_live_server: Any, shared_two_groups: dict
) -> None:
    rid = shared_two_groups["sac"][0]
    page.goto(f"{module_live_server.url}/runs/{rid}")
    page.wait_for_selector(".chart[data-key='eval/success_once'] .main-svg")
    chart = ".chart[data-key='eval/success_once']"
    # The line holds the run's 21 logged points (the last value per bucket).
    assert page.eval_on_selector(chart, "c => c.data[c.data.length - 1].y.length") == 21
    prefixes = page.eval_on_selector_all("section.chart-group", "els => els.map(e => e.dataset.prefix)")
    assert prefixes[:2] == ["eval", "losses"]
    assert "time" in prefixes
    assert page.locator("#run-name").text_content() == "sac-s1"
    # Switching to training wall time redraws the charts on that axis.
    page.select_option("#x-axis", "train_time")
    page.wait_for_function(
        "() => { const c = document.querySelector(\".chart[data-key='eval/success_once']\");"
        " return c && c.layout && c.layout.xaxis.title.text === 'training seconds'; }"
    )
    xs = page.eval_on_selector(chart, "c => c.data[c.data.length - 1].x")
    assert xs[0] == 0
    assert xs[-1] == pytest.approx(20 * (0.5 + 0.35))
    assert page.locator(f"{chart} .scatterlayer .trace").count() >= 3
    shot(page, "run")
    assert not page.script_errors, page.script_errors


def test_compare_two_groups_draws_two_means_two_bands_and_the_small_n_warning(
    page: Any, module_live_server: Any, shared_two_groups: dict
) -> None:
    ids = ",".join(str(i) for i in shared_two_groups["sac"] + shared_two_groups["ppo"])
    page.goto(
        f"{module_live_server.url}/compare?run_ids={ids}&metric=eval/success_once&x=train_time&threshold=0.9"
    )
    page.wait_for_selector("#compare-chart .main-svg")
    kinds = page.evaluate(
        "() => document.getElementById('compare-chart').data.map(t => t.meta.kind + ':' + t.meta.group)"
    )
    centers = sorted(k for k in kinds if k.startswith("center:"))
    bands = {k for k in kinds if k.startswith("band:")}
    assert centers == ["center:ppo-pickcube", "center:sac-pickcube"]
    assert bands == {"band:ppo-pickcube", "band:sac-pickcube"}
    # Two filled band polygons are actually drawn in the SVG.
    assert page.locator("#compare-chart .scatterlayer .trace .fills path").count() >= 2
    assert page.locator("#groups-table .n-runs").all_text_contents() == ["3", "3"]
    warnings = page.locator("#compare-warnings .small-n").all_text_contents()
    assert len(warnings) == 2
    assert all("n = 3" in w for w in warnings)
    assert page.locator("#threshold-table .reached").count() == 2
    shot(page, "compare")
    # Per-seed traces on demand: three per group.
    page.check("input[name=traces]")
    page.click("#compare-form button[type=submit]")
    page.wait_for_function(
        "() => document.getElementById('compare-chart').data.filter(t => t.meta.kind === 'trace').length === 6"
    )
    assert not page.script_errors, page.script_errors


def test_compare_shows_a_clear_message_for_unknown_runs(page: Any, module_live_server: Any) -> None:
    page.goto(f"{module_live_server.url}/compare?run_ids=99999&metric=eval/success_once&x=step")
    page.wait_for_selector("#flash.error")
    assert "99999" in page.locator("#flash").text_content()


def test_submit_form_creates_runs_and_shows_field_errors_inline(page: Any, module_live_server: Any) -> None:
    page.goto(f"{module_live_server.url}/submit")
    page.evaluate(f"() => localStorage.setItem('canary.token', {module_live_server.token!r})")
    page.reload()
    page.wait_for_selector("[name='env.id']")
    # A bad value first: the API's error lands next to the field it names.
    page.fill("[name='total_timesteps']", "-5")
    page.click("#submit-button")
    page.wait_for_selector(".field-error[data-error-for='total_timesteps']:not(:empty)")
    page.fill("[name='total_timesteps']", "2000")
    page.fill("[name='_seeds']", "1,2,3")
    page.fill("[name='_group']", "from-the-form")
    page.click("#submit-button")
    page.wait_for_selector("#submitted-runs li")
    assert page.locator("#submitted-runs li").count() == 3
    shot(page, "submit")
    runs = httpx.get(
        f"{module_live_server.url}/api/runs", params={"group": "from-the-form"}, timeout=10
    ).json()["runs"]
    assert len(runs) == 3
    assert {r["status"] for r in runs} == {"queued"}
    page.click("text=See them in Runs")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 3")
    assert not page.script_errors, page.script_errors


def test_alerts_page_shows_the_alerts_a_real_collapsing_log_raises(
    page: Any, module_live_server: Any
) -> None:
    """A real SB3 log (PPO made to collapse mid-run) streamed in: the Alerts page lists what ingest raised."""
    from canary.logreaders import read_points

    log = (
        Path(__file__).resolve().parent.parent
        / "bench"
        / "collapse_logs"
        / "sb3_ppo_cartpole_epochs_lr_s2.jsonl.gz"
    )
    if not log.exists():
        pytest.skip("the labelled log set is not present")
    series: dict[str, list[tuple[int, float]]] = {}
    for p in read_points(log):
        if p.key in ("rollout/ep_rew_mean", "rollout/ep_len_mean", "train/entropy_loss"):
            series.setdefault(p.key, []).append((p.step, p.value))
    rid = make_run(
        module_live_server,
        name="ppo-epochs-collapse",
        group="alerts-page",
        config={"algo": "ppo", "env": {"id": "CartPole-v1"}},
    )
    for key, points in series.items():  # in batches, as a trainer streams them
        for i in range(0, len(points), 100):
            log_points(module_live_server, rid, {key: points[i : i + 100]})
    api = httpx.get(f"{module_live_server.url}/api/alerts", params={"run_id": rid}, timeout=10).json()
    signatures = {a["signature"] for a in api}
    assert {"return_crash", "episode_length_crash"} <= signatures, api

    page.goto(f"{module_live_server.url}/alerts?run_id={rid}")
    page.wait_for_function(
        "n => document.querySelectorAll('#alerts-table tbody tr').length === n", arg=len(api)
    )
    rows = page.locator("#alerts-table tbody tr")
    shown = {rows.nth(i).locator("td.signature").inner_text() for i in range(rows.count())}
    assert shown == signatures
    assert page.locator("#alerts-table tbody tr a", has_text="ppo-epochs-collapse").count() == len(api)
    onset = page.locator(".onset-link").first.get_attribute("href")
    assert onset is not None
    assert onset.startswith(f"/runs/{rid}?at=")
    page.select_option("[name='severity']", "critical")
    page.wait_for_function(
        "n => document.querySelectorAll('#alerts-table tbody tr').length === n",
        arg=sum(1 for a in api if a["severity"] == "critical"),
    )
    shot(page, "alerts")
    assert not page.script_errors, page.script_errors


def test_queue_page_groups_submitted_jobs_by_state_and_cancels_one(
    page: Any, module_live_server: Any
) -> None:
    config = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 2000}
    r = httpx.post(
        f"{module_live_server.url}/api/jobs",
        json={"config": config, "seeds": [1, 2], "group": "queue-page"},
        headers=module_live_server.headers,
        timeout=10,
    )
    assert r.status_code == 201, r.text
    jobs = r.json()["jobs"]
    page.goto(f"{module_live_server.url}/queue")
    page.evaluate(f"() => localStorage.setItem('canary.token', {module_live_server.token!r})")
    page.reload()
    page.wait_for_selector("table[data-state='queued'] tbody tr")
    queued = page.locator("table[data-state='queued'] tbody tr", has_text="queue-page")
    assert queued.count() == 2
    page.accept_confirms = True  # the cancel confirmation
    queued.first.locator("button", has_text="Cancel").click()
    page.wait_for_selector("table[data-state='cancelled'] tbody tr:has-text('queue-page')")
    states = {
        j["id"]: httpx.get(f"{module_live_server.url}/api/jobs/{j['id']}", timeout=10).json()["status"]
        for j in jobs
    }
    assert sorted(states.values()) == ["cancelled", "queued"]
    assert not page.script_errors, page.script_errors


def test_a_metric_key_with_markup_reads_as_typed_in_the_charts_hover_label(
    page: Any, module_live_server: Any
) -> None:
    key = "losses/<b>bold</b><i>x</i>"
    rid = make_run(module_live_server, name="markup", group=None, config={"algo": "sac"})
    log_points(module_live_server, rid, {key: [(i * 100, float(i)) for i in range(10)]})
    page.goto(f"{module_live_server.url}/runs/{rid}")
    chart = f".chart[data-key={key!r}]"
    page.wait_for_selector(f"{chart} .main-svg")
    page.eval_on_selector(
        chart, "c => Plotly.Fx.hover(c, [{curveNumber: c.data.length - 1, pointNumber: 4}])"
    )
    page.wait_for_selector(f"{chart} .hoverlayer .hovertext")
    label = page.eval_on_selector(f"{chart} .hoverlayer", "h => h.textContent")
    assert "losses/<b>bold</b><i>x</i>" in label, label
    # Plotly turns its <b>/<i> markup into styled tspans: none may appear in the hover label or the title.
    styled = page.eval_on_selector_all(
        f"{chart} .hoverlayer tspan, {chart} .gtitle tspan",
        "els => els.filter(e => /bold|italic/.test(e.getAttribute('style') || '')).length",
    )
    assert styled == 0
    assert not page.script_errors, page.script_errors


def test_open_in_viewer_starts_the_viewer_with_an_authorized_post(page: Any, module_live_server: Any) -> None:
    rid = make_run(module_live_server, name="recorded", group=None, config={"algo": "sac"})
    recordings = module_live_server.data_dir / "artifacts" / "runs" / str(rid) / "recordings"
    recordings.mkdir(parents=True)
    (recordings / "eval_step000000000100.rrd").write_bytes(b"RRF2")
    asked: list[tuple[str, str | None]] = []
    target = f"{module_live_server.url}/api/health"  # stands in for the viewer's own page

    def viewer(route: Any) -> None:
        asked.append((route.request.method, route.request.headers.get("authorization")))
        route.fulfill(status=200, content_type="application/json", body=f'{{"url": "{target}"}}')

    page.route("**/recordings/*/viewer", viewer)
    page.goto(f"{module_live_server.url}/runs/{rid}")
    page.evaluate(f"() => localStorage.setItem('canary.token', {module_live_server.token!r})")
    page.reload()
    page.wait_for_selector("button.open-viewer")
    assert page.locator("a[href$='/viewer']").count() == 0  # no plain link a crawler or <img> could follow
    with page.context.expect_page() as opened:
        page.click("button.open-viewer")
    window = opened.value
    window.wait_for_url(target)
    assert asked == [("POST", f"Bearer {module_live_server.token}")]
    assert window.evaluate("() => window.opener") is None
    assert not page.script_errors, page.script_errors
