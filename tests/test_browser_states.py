"""A run stopped early reads `stopped` on its page, the Queue and the Runs filter, with its reason as text."""

from __future__ import annotations

from typing import Any

import httpx
import test_browser_dashboard as dashboard

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

WORKER = "browser-states-worker"
CONFIG: dict[str, Any] = {"algo": "ppo", "env": {"id": "CartPole-v1"}, "total_timesteps": 16_000, "seed": 4}


def post(server: Any, path: str, body: Any = None) -> Any:
    r = httpx.post(f"{server.url}{path}", json=body, headers=server.headers, timeout=10)
    assert r.status_code in (200, 201), r.text
    return r.json()


def stopped_job(server: Any, *, group: str) -> tuple[int, int]:
    """A job a worker ran to step 4,000 of 16,000 and stopped on the user's request, as a worker reports it."""
    job = post(server, "/api/jobs", {"config": CONFIG, "group": group, "priority": 1000})["jobs"][0]
    claimed = post(server, "/api/workers/claim", {"worker_id": WORKER})["job"]
    assert claimed["id"] == job["id"]
    post(server, "/api/workers/heartbeat", {"worker_id": WORKER, "job_id": job["id"], "step": 4000})
    post(server, f"/api/jobs/{job['id']}/stop")
    summary = {"stop_reason": "stop", "final_step": 4000, "stopped_early": True}
    post(
        server,
        f"/api/jobs/{job['id']}/complete",
        {"worker_id": WORKER, "status": "stopped", "summary": summary},
    )
    return int(job["id"]), int(job["run_id"])


def test_a_stopped_run_reads_stopped_with_its_reason_as_text_on_its_page(
    page: Any, shared_live_server: Any
) -> None:
    _, run_id = stopped_job(shared_live_server, group="states-run-page")
    page.goto(f"{shared_live_server.url}/runs/{run_id}")
    page.wait_for_selector("#run-status .badge")
    badge = page.locator("#run-status .badge")
    assert badge.inner_text() == "stopped"
    assert "status-stopped" in (badge.get_attribute("class") or "")
    # Its own colour (canary.css .status-stopped), not the plain badge's grey nor succeeded's green.
    colour = badge.evaluate("b => getComputedStyle(b).backgroundColor")
    assert colour not in ("rgb(229, 231, 235)", "rgb(220, 252, 231)"), colour
    summary = page.locator("#run-summary").inner_text()
    assert "stop_reason" in summary
    assert "stop asked by user" in summary
    assert "NaN" not in summary
    assert "4,000 of 16,000 env steps" in page.locator("#run-facts").inner_text()
    assert "succeeded" not in page.locator("#run-status").inner_text()
    page.wait_for_selector("#run-job p .badge")
    job_line = page.locator("#run-job p").first.inner_text()
    assert "attempt 1 of 3" in job_line, job_line  # counted as the worker logs it, not "attempt 0"
    assert not page.script_errors, page.script_errors


def test_the_queue_lists_a_stopped_job_under_stopped_with_its_attempt_from_one(
    page: Any, shared_live_server: Any
) -> None:
    job_id, _ = stopped_job(shared_live_server, group="states-queue")
    page.goto(f"{shared_live_server.url}/queue")
    row = page.locator(f'table[data-state="stopped"] tr[data-job-id="{job_id}"]')
    row.wait_for()
    assert row.locator(".badge").inner_text() == "stopped"
    assert "1 of 3" in row.inner_text()
    assert page.locator(f'table[data-state="succeeded"] tr[data-job-id="{job_id}"]').count() == 0
    page.select_option("#queue-filters select[name=status]", "stopped")
    page.wait_for_url("**/queue?status=stopped")
    row.wait_for()
    assert not page.script_errors, page.script_errors


def test_the_runs_page_filters_by_stopped(page: Any, shared_live_server: Any) -> None:
    _, run_id = stopped_job(shared_live_server, group="states-runs-filter")
    page.goto(f"{shared_live_server.url}/?group=states-runs-filter")
    page.wait_for_selector(f'tr[data-run-id="{run_id}"]')
    page.select_option("#runs-filters select[name=status]", "stopped")
    page.wait_for_selector(f'tr[data-run-id="{run_id}"] .badge.status-stopped')
    page.select_option("#runs-filters select[name=status]", "succeeded")
    page.wait_for_selector(f'tr[data-run-id="{run_id}"]', state="detached")
    assert not page.script_errors, page.script_errors
