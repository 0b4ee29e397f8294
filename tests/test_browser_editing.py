"""Editing and starting from what exists, in headless Chromium: names, tags and notes edited in place, the
Runs table's project selector, config columns and return column, and Submit started from a config or a run."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import test_browser_dashboard as dashboard
from conftest import LiveServer
from test_browser_dashboard import XSS_NAME, log_points

# The dashboard tests' headless Chromium, page fixture and skip conditions, shared rather than copied.
browser = dashboard.browser
page = dashboard.page
pytestmark = dashboard.pytestmark

REPO_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One server for the module; each test files its runs under a project of its own."""
    live = LiveServer(tmp_path_factory.mktemp("editing") / "data")
    live.start()
    yield live
    live.kill()


@pytest.fixture
def project() -> str:
    return f"p-{uuid.uuid4().hex[:8]}"


def new_run(server: LiveServer, project: str, **fields: Any) -> int:
    body = {"project": project, "name": "run", "config": {"algo": "sac"}, "tags": [], **fields}
    r = httpx.post(f"{server.url}/api/runs", json=body, headers=server.headers, timeout=10)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def stored(server: LiveServer, run_id: int) -> dict[str, Any]:
    return httpx.get(f"{server.url}/api/runs/{run_id}", timeout=10).json()


def open_with_token(pg: Any, server: LiveServer, path: str) -> None:
    """Open a page with the server's token saved, as a user who has written once has it."""
    pg.goto(f"{server.url}/submit")
    pg.evaluate(f"() => localStorage.setItem('canary.token', {server.token!r})")
    pg.goto(f"{server.url}{path}")


def rows(pg: Any) -> list[int]:
    return pg.eval_on_selector_all("#runs-table tbody tr", "rs => rs.map(r => Number(r.dataset.runId))")


def test_the_runs_table_edits_a_name_and_tags_in_place(page: Any, server: LiveServer, project: str) -> None:
    rid = new_run(server, project, name="before", tags=["old"])
    open_with_token(page, server, f"/?project={project}")
    row = f"#runs-table tr[data-run-id='{rid}']"
    page.wait_for_selector(row)
    page.click(f"{row} .edit-run")
    page.fill(f"{row} form.run-edit input[name=name]", "sac-lr3e-4")
    page.fill(f"{row} form.run-edit input[name=tags]", f"baseline, lr sweep ,{XSS_NAME}")
    page.press(f"{row} form.run-edit input[name=tags]", "Enter")
    page.wait_for_function(f"() => document.querySelector(\"{row} .run-name\")?.textContent === 'sac-lr3e-4'")
    assert page.locator(f"{row} .tag").all_text_contents() == ["baseline", "lr sweep", XSS_NAME]
    assert page.locator("#runs-table img").count() == 0  # the tag is text, never markup
    run = stored(server, rid)
    assert (run["name"], run["tags"]) == ("sac-lr3e-4", ["baseline", "lr sweep", XSS_NAME])

    # What the server refuses is said beside the inputs, naming the field, and nothing changes.
    page.click(f"{row} .edit-run")
    page.fill(f"{row} form.run-edit input[name=name]", "n" * 250)
    page.press(f"{row} form.run-edit input[name=name]", "Enter")
    page.wait_for_selector(f"{row} .edit-error:not(:empty)")
    assert "name" in page.locator(f"{row} .edit-error").text_content()
    assert "200" in page.locator(f"{row} .edit-error").text_content()
    assert stored(server, rid)["name"] == "sac-lr3e-4"
    # Escape leaves the row as it was.
    page.press(f"{row} form.run-edit input[name=name]", "Escape")
    page.wait_for_selector(f"{row} form.run-edit", state="detached")
    assert page.locator(f"{row} .run-name").text_content() == "sac-lr3e-4"
    assert not page.script_errors, page.script_errors


def test_the_project_selector_filters_runs_and_the_column_names_each_project(
    page: Any, server: LiveServer, project: str
) -> None:
    other = f"{project}-other"
    mine = [new_run(server, project), new_run(server, project)]
    theirs = new_run(server, other)
    page.goto(f"{server.url}/")
    page.wait_for_selector(f"#project-select option[value='{other}']", state="attached")
    page.select_option("#project-select", other)
    page.wait_for_function(
        f"() => [...document.querySelectorAll('#runs-table tbody tr')].map(r => r.dataset.runId).join() === '{theirs}'"
    )
    assert f"project={other}" in page.url
    assert page.locator(f"#runs-table tr[data-run-id='{theirs}'] td.project").text_content() == other
    # The URL is the view: opened as is, it shows the same runs.
    page.goto(f"{server.url}/?project={project}")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 2")
    assert sorted(rows(page)) == sorted(mine)
    assert page.locator("#project-select").input_value() == project
    assert not page.script_errors, page.script_errors


def test_config_columns_are_chosen_filtered_sorted_and_kept_in_the_url(
    page: Any, server: LiveServer, project: str
) -> None:
    ids = {
        size: new_run(
            server,
            project,
            name=f"bs{size}",
            config={"algo": "sac", "sac": {"batch_size": size, "tau": 0.005}},
        )
        for size in (256, 512, 1024)
    }
    page.goto(f"{server.url}/?project={project}")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 3")
    page.focus("#column-add")
    # The config fields of the runs the filters match are offered (asked for when the picker is focused).
    # (the list is refilled when its answer arrives: wait for the whole answer, not its first option)
    page.wait_for_function(
        "() => ['sac.batch_size', 'sac.tau', 'algo'].every("
        "v => document.querySelector(`#config-paths option[value='${v}']`))"
    )
    offered = page.eval_on_selector_all("#config-paths option", "os => os.map(o => o.value)")
    assert {"sac.batch_size", "sac.tau", "algo"} <= set(offered)
    page.fill("#column-add", "sac.batch_size")
    page.click("#column-add-button")
    page.wait_for_selector("#runs-table th.config-col[data-path='sac.batch_size']")
    cell = "td.config-col[data-path='sac.batch_size']"
    page.wait_for_selector(f"#runs-table tr[data-run-id='{ids[512]}'] {cell}")
    assert page.locator(f"#runs-table tr[data-run-id='{ids[512]}'] {cell}").text_content() == "512"
    # Sorted by the column, descending on the second click.
    page.click("#runs-table th.config-col[data-path='sac.batch_size']")
    assert rows(page) == [ids[256], ids[512], ids[1024]]
    page.click("#runs-table th.config-col[data-path='sac.batch_size']")
    assert rows(page) == [ids[1024], ids[512], ids[256]]
    # Filtered by it: a comparison, then a list of values.
    page.fill(".chip[data-path='sac.batch_size'] input.column-filter", ">= 512")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 2")
    assert set(rows(page)) == {ids[512], ids[1024]}
    assert "2 shown" in page.locator("#runs-shown").text_content()
    assert "cols=sac.batch_size" in page.url
    shared = page.url
    page.fill(".chip[data-path='sac.batch_size'] input.column-filter", "256, 1024")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 2")
    assert set(rows(page)) == {ids[256], ids[1024]}
    # The shared URL opens on the same columns, filter and sort.
    page.goto(shared)
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 2")
    assert rows(page) == [ids[1024], ids[512]]
    assert page.locator(".chip[data-path='sac.batch_size'] input.column-filter").input_value() == ">= 512"
    # Removing the column drops its filter too.
    page.click(".chip[data-path='sac.batch_size'] button.column-remove")
    page.wait_for_function("() => document.querySelectorAll('#runs-table tbody tr').length === 3")
    assert page.locator("#runs-table th.config-col").count() == 0
    assert "cols=" not in page.url
    assert not page.script_errors, page.script_errors


def test_the_return_column_reads_sb3_and_cleanrl_return_keys(
    page: Any, server: LiveServer, project: str
) -> None:
    keys = {"eval/return": -150.0, "rollout/ep_rew_mean": -300.0, "charts/episodic_return": -450.0}
    ids = {}
    for key, value in keys.items():
        rid = new_run(server, project, name=key)
        log_points(server, rid, {key: [(0, value - 100), (1000, value)], "losses/x": [(0, 1.0)]})
        ids[key] = rid
    page.goto(f"{server.url}/?project={project}&sort=-return")
    page.wait_for_function(
        "() => document.querySelectorAll('#runs-table tbody tr td.return[data-key]').length === 3"
    )
    for key, value in keys.items():
        cell = page.locator(f"#runs-table tr[data-run-id='{ids[key]}'] td.return")
        assert cell.text_content() == f"{value:g}"
        assert cell.get_attribute("title") == key  # which key the value came from
    # Sorted by the return whichever library logged it: highest first.
    assert rows(page) == [ids["eval/return"], ids["rollout/ep_rew_mean"], ids["charts/episodic_return"]]
    assert not page.script_errors, page.script_errors


def test_the_run_page_edits_notes_and_tags_inline(page: Any, server: LiveServer, project: str) -> None:
    rid = new_run(server, project, tags=["first"])
    open_with_token(page, server, f"/runs/{rid}")
    page.wait_for_selector("#run-tags .tag")
    assert page.locator("#run-notes-text").text_content() == "No notes yet."
    notes = f"lr too high: Q values diverge after 40k steps\n{XSS_NAME}"
    page.click("#notes-edit")
    page.fill("#notes-input", notes)
    page.click("#notes-form button[type=submit]")
    page.wait_for_selector("#notes-form", state="hidden")
    assert page.locator("#run-notes-text").text_content() == notes
    assert page.locator("#run-notes img").count() == 0
    page.click("#tags-edit")
    assert page.locator("#tags-input").input_value() == "first"
    page.fill("#tags-input", "first, diverged")
    page.press("#tags-input", "Enter")
    page.wait_for_function("() => document.querySelectorAll('#run-tags .tag').length === 2")
    run = stored(server, rid)
    assert (run["notes"], run["tags"]) == (notes, ["first", "diverged"])
    # A refusal is shown beside the tags, naming what is wrong; the stored tags stay.
    page.click("#tags-edit")
    page.fill("#tags-input", "t" * 150)
    page.press("#tags-input", "Enter")
    page.wait_for_selector("#tags-error:not(:empty)")
    assert "tags" in page.locator("#tags-error").text_content()
    assert stored(server, rid)["tags"] == ["first", "diverged"]
    # What was saved is there on the next visit.
    page.reload()
    page.wait_for_selector("#run-tags .tag")
    assert page.locator("#run-notes-text").text_content() == notes
    assert not page.script_errors, page.script_errors


def test_clone_config_opens_submit_with_the_runs_config(page: Any, server: LiveServer, project: str) -> None:
    config = {
        "algo": "sac",
        "env": {"id": "Pendulum-v1", "num_envs": 4},
        "total_timesteps": 3000,
        "seed": 5,
        "sac": {"batch_size": 333, "policy_lr": 0.0007, "hidden_sizes": [32, 32]},
    }
    rid = new_run(server, project, name="to-clone", config=config)
    open_with_token(page, server, f"/runs/{rid}")
    page.click("#run-clone")
    page.wait_for_url(f"**/submit?from_run={rid}")
    page.wait_for_selector("[name='sac.batch_size']")
    assert page.locator("[name='sac.batch_size']").input_value() == "333"
    assert page.locator("[name='sac.policy_lr']").input_value() == "0.0007"
    assert page.locator("[name='sac.hidden_sizes']").input_value() == "32,32"
    assert page.locator("[name='env.num_envs']").input_value() == "4"
    assert page.locator("[name='total_timesteps']").input_value() == "3000"
    assert f"Cloned from run {rid} (to-clone)" in page.locator("#start-note").text_content()
    page.fill("[name='_seeds']", "7")
    page.fill("[name='_group']", f"{project}-clone")
    page.click("#submit-button")
    page.wait_for_selector("#submitted-runs li")
    (queued,) = httpx.get(f"{server.url}/api/runs", params={"group": f"{project}-clone"}, timeout=10).json()[
        "runs"
    ]
    assert queued["config"]["sac"]["batch_size"] == 333
    assert queued["config"]["sac"]["hidden_sizes"] == [32, 32]
    assert queued["config"]["env"]["num_envs"] == 4
    assert not page.script_errors, page.script_errors


def test_submit_starts_from_the_tuned_config_and_loads_another(page: Any, server: LiveServer) -> None:
    page.goto(f"{server.url}/submit")
    page.wait_for_selector("[name='sac.batch_size']")
    # The tuned Pendulum SAC config, not the schema's generic defaults (batch 256, 1 env).
    assert page.locator("#start-config").input_value() == "pendulum_sac.yaml"
    assert page.locator("[name='sac.batch_size']").input_value() == "512"
    assert page.locator("[name='env.num_envs']").input_value() == "8"
    assert page.locator("[name='total_timesteps']").input_value() == "20000"
    assert "tuned for training wall time" in page.locator("#start-note").text_content()
    # The editor holds the file as written, comments and all.
    page.click("#tab-editor")
    assert page.locator("#config-editor").input_value() == (REPO_CONFIGS / "pendulum_sac.yaml").read_text()
    page.click("#tab-form")
    # Switching the algorithm on an untouched form loads the tuned config for it on the same env.
    page.select_option("[name='algo']", "ppo")
    page.wait_for_function("() => document.getElementById('start-config').value === 'pendulum_ppo.yaml'")
    page.wait_for_selector("[name='ppo.num_steps']")
    assert page.locator("[name='ppo.num_steps']").input_value() == "1024"
    assert page.locator("[name='env.num_envs']").input_value() == "4"
    assert "config=pendulum_ppo.yaml" in page.url
    # Any config from the folder, named in the URL.
    page.goto(f"{server.url}/submit?config=cartpole_ppo.yaml")
    page.wait_for_selector("[name='env.id']")
    assert page.locator("[name='env.id']").input_value() == "CartPole-v1"
    assert page.locator("#start-config").input_value() == "cartpole_ppo.yaml"
    assert not page.script_errors, page.script_errors
