"""The Runs page with many runs, in headless Chromium: rows far down the table are laid out only when scrolled
near, and that changes nothing a person sees (column widths, row heights, every row in the table)."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import test_browser_dashboard as dashboard
from conftest import LiveServer

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

RUNS = 120  # more than the rows runs.js lays out at once (EAGER_ROWS), so some are far


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    live = LiveServer(tmp_path_factory.mktemp("runs-list") / "data")
    live.start()
    yield live
    live.kill()


def make_runs(server: LiveServer, project: str) -> list[int]:
    """RUNS runs in one project; the one made first (last on the page) has the longest name and tags."""
    ids = []
    for i in range(RUNS):
        name = "a-much-longer-run-name-than-the-others" if i == 0 else f"r{i}"
        tags = ["long-tag-one", "long-tag-two"] if i == 0 else []
        body = {"project": project, "name": name, "config": {"algo": "sac"}, "tags": tags}
        r = httpx.post(f"{server.url}/api/runs", json=body, headers=server.headers, timeout=10)
        assert r.status_code == 201, r.text
        ids.append(int(r.json()["id"]))
    return ids


TABLE_SHAPE = """() => {
  const t = document.getElementById('runs-table');
  const rows = [...t.tBodies[0].rows];
  return {
    widths: [...t.tHead.rows[0].cells].map((c) => c.getBoundingClientRect().width),
    heights: [...new Set(rows.map((r) => r.getBoundingClientRect().height))],
    height: t.getBoundingClientRect().height,
    far: t.querySelectorAll('tbody tr.far').length,
  };
}"""


def test_far_rows_are_laid_out_lazily_at_full_column_widths(server: LiveServer, page: Any) -> None:
    project = f"p-{uuid.uuid4().hex[:8]}"
    ids = make_runs(server, project)
    page.goto(f"{server.url}/?project={project}")
    page.wait_for_function(f"() => document.querySelectorAll('#runs-table tbody tr').length === {RUNS}")
    lazy = page.evaluate(TABLE_SHAPE)
    assert lazy["far"] > 0  # the rows past the first screens wait to be laid out
    # The longest name, last in the table, is laid out at once: its column is as wide as it needs.
    last = page.locator(f"#runs-table tr[data-run-id='{ids[0]}'] td.name")
    assert "widest" in (last.get_attribute("class") or "")
    page.add_style_tag(content="#runs-table tr.far > td { content-visibility: visible !important; }")
    eager = page.evaluate(TABLE_SHAPE)
    assert lazy["widths"] == pytest.approx(eager["widths"], abs=1)
    assert lazy["heights"] == eager["heights"]
    assert lazy["height"] == pytest.approx(eager["height"], abs=1)
    shown = page.eval_on_selector_all("#runs-table tbody tr", "rs => rs.map(r => Number(r.dataset.runId))")
    assert shown == sorted(ids, reverse=True)
    assert page.locator(f"#runs-table tr[data-run-id='{ids[0]}'] .tag").all_text_contents() == [
        "long-tag-one",
        "long-tag-two",
    ]


# Records the far cells' content-visibility as the rows arrive (before anything is drawn) and again once the
# table has settled, so the test sees both states however fast the page is.
WATCH_FAR_CELLS = """
document.addEventListener('DOMContentLoaded', () => {
  const tbody = document.querySelector('#runs-table tbody');
  if (!tbody) return;
  const far = () => tbody.querySelector('tr.far > td:not(.widest)');
  window.farCells = {};
  new MutationObserver(() => {
    if (far() && !window.farCells.inserted) window.farCells.inserted = getComputedStyle(far()).contentVisibility;
  }).observe(tbody, { childList: true });
  new MutationObserver(() => {
    if (far() && tbody.classList.contains('drawn')) window.farCells.settled = getComputedStyle(far()).contentVisibility;
  }).observe(tbody, { attributes: true, attributeFilter: ['class'] });
});
"""


def test_far_cells_are_hidden_until_the_table_is_drawn_then_searchable(server: LiveServer, page: Any) -> None:
    project = f"p-{uuid.uuid4().hex[:8]}"
    ids = make_runs(server, project)
    page.add_init_script(WATCH_FAR_CELLS)
    page.goto(f"{server.url}/?project={project}")
    page.wait_for_function("() => window.farCells && window.farCells.settled")
    # Hidden when the rows go in: no watch set up over every far cell before the first screen is drawn.
    # Auto once drawn: found by find-in-page and laid out when scrolled near, as the eager rows are.
    assert page.evaluate("() => window.farCells") == {"inserted": "hidden", "settled": "auto"}
    last = page.locator(f"#runs-table tr[data-run-id='{ids[0]}'] td.name a.run-name")
    last.scroll_into_view_if_needed()
    assert last.is_visible()
    assert last.text_content() == "a-much-longer-run-name-than-the-others"


def test_a_table_scrolled_down_is_redrawn_with_the_rows_in_view_drawn_at_once(
    server: LiveServer, page: Any
) -> None:
    project = f"p-{uuid.uuid4().hex[:8]}"
    make_runs(server, project)
    page.goto(f"{server.url}/?project={project}")
    page.wait_for_function("() => document.querySelector('#runs-table tbody.drawn tr.far')")
    page.evaluate("() => window.scrollTo(0, document.body.scrollHeight)")
    # Sorting redraws every row at once; the far rows now in view must not wait hidden for the browser to idle.
    redrawn = page.evaluate(
        """() => {
          document.querySelector('#runs-table th[data-sort=name]').click();
          const rows = document.querySelectorAll('#runs-table tbody tr');
          const last = rows[rows.length - 1].querySelector('a.run-name');
          return { far: rows[rows.length - 1].classList.contains('far'),
                   visibility: getComputedStyle(last.closest('td')).contentVisibility,
                   width: last.getBoundingClientRect().width };
        }"""
    )
    assert redrawn["far"]
    assert redrawn["visibility"] == "auto"
    assert redrawn["width"] > 0
