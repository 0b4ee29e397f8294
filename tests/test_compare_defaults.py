"""GET /api/compare when the query leaves things open: which runs, which metric, which groups, and the extras.

The quickstart submits SAC and PPO with `--group demo`; Compare on that group must show two curves (grouped
by `algo`) on a return every run logs, leave out what did not finish, and say why for each choice.
"""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from metric_series import columnar_body

from server import compare
from server.models import Run, utcnow

SAC = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1", "num_envs": 8},
    "total_timesteps": 20000,
    "device": "cpu",
    "sac": {"batch_size": 512, "policy_lr": 0.001, "q_lr": 0.001},
    "eval": {"every_steps": 1000, "episodes": 10},
}
PPO = {
    "algo": "ppo",
    "env": {"id": "Pendulum-v1", "num_envs": 4},
    "total_timesteps": 100000,
    "ppo": {"num_steps": 1024, "learning_rate": 0.001},
    "eval": {"every_steps": 10000, "episodes": 10},
}


def make_run(client: TestClient, name: str, group: str | None, config: dict[str, Any]) -> int:
    body: dict[str, Any] = {"project": "defaults", "name": name, "group": group, "config": config, "tags": []}
    r = client.post("/api/runs", json=body, headers=client.auth_headers)  # type: ignore[attr-defined]
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def log(client: TestClient, run_id: int, series: dict[str, list[tuple[int, float]]]) -> None:
    r = client.post(
        f"/api/runs/{run_id}/metrics",
        json=columnar_body(series),
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert r.status_code == 200, r.text


def finish(client: TestClient, run_id: int, status: str = "succeeded") -> None:
    r = client.post(
        f"/api/runs/{run_id}/finish",
        json={"status": status},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert r.status_code == 200, r.text


def set_status(client: TestClient, run_id: int, status: str) -> None:
    """Store a status the SDK cannot send (stopped is the queue's), as a worker's report would."""
    with client.app.state.db.write() as session:  # type: ignore[attr-defined]
        session.get(Run, run_id).status = status


def returns(reach: int, last: int = 20_000) -> list[tuple[int, float]]:
    """A return rising linearly from -1000 to 0 at step `reach`, then flat, logged every 1,000 steps."""
    return [(s, -1000.0 + 1000.0 * min(1.0, s / reach)) for s in range(0, last + 1, 1000)]


def quickstart(client: TestClient, *, seeds: int = 2) -> dict[str, list[int]]:
    """SAC and PPO seeds in the group demo, as the README's `canary submit ... --group demo` makes them."""
    ids: dict[str, list[int]] = {"sac": [], "ppo": []}
    for seed in range(1, seeds + 1):
        for algo, config, reach in (("sac", SAC, 4000 * seed), ("ppo", PPO, 10_000 + 4000 * seed)):
            rid = make_run(client, f"{algo}-{seed}", "demo", {**config, "seed": seed})
            log(
                client,
                rid,
                {
                    "eval/return": returns(reach),
                    "eval/episode_len": [(s, 200.0) for s in range(0, 20_001, 1000)],
                    "losses/qf_loss": [(s, 1.0) for s in range(0, 20_001, 1000)],
                },
            )
            finish(client, rid)
            ids[algo].append(rid)
    return ids


def get(client: TestClient, **params: Any) -> Any:
    return client.get("/api/compare", params=params)


def test_the_quickstart_group_is_compared_by_algo_on_eval_return_by_default(client: TestClient) -> None:
    ids = quickstart(client)
    r = get(client, group="demo")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["metric"] == "eval/return"
    assert body["metric_choice"]["default"] is True
    assert "eval/return" in body["metric_choice"]["reason"]
    assert "all 4 compared runs" in body["metric_choice"]["reason"]
    assert [g["label"] for g in body["groups"]] == ["algo=ppo", "algo=sac"]
    assert [g["run_ids"] for g in body["groups"]] == [ids["ppo"], ids["sac"]]
    assert body["group_by"] == ["algo"]
    grouping = body["grouping"]
    assert grouping["default"] is True
    assert grouping["reason"].startswith("the compared runs' configs differ in algo (")
    # Everything else that differs between a SAC and a PPO config splits the runs just as algo does.
    assert "env.num_envs" in grouping["folded"]["algo"]
    assert "sac.batch_size" in grouping["folded"]["algo"]
    assert "seed" in grouping["ignored"]
    assert "name" not in grouping["differing"]


def test_several_differing_fields_group_jointly_and_seed_and_names_never_split(client: TestClient) -> None:
    for env in ("Pendulum-v1", "MountainCarContinuous-v0"):
        for batch in (256, 1024):
            for seed in (1, 2):
                config = {
                    "algo": "sac",
                    "env": {"id": env},
                    "sac": {"batch_size": batch},
                    "seed": seed,
                    "run_dir": f"/runs/{env}-{batch}-{seed}",
                }
                rid = make_run(client, f"{env}-{batch}-{seed}", "sweep", config)
                log(client, rid, {"eval/return": returns(5000)})
                finish(client, rid)
    body = get(client, group="sweep").json()
    assert body["group_by"] == ["env.id", "sac.batch_size"]
    assert len(body["groups"]) == 4
    assert all(g["n_runs"] == 2 for g in body["groups"])
    assert "env.id=Pendulum-v1, sac.batch_size=256" in [g["label"] for g in body["groups"]]
    assert set(body["grouping"]["ignored"]) == {"run_dir", "seed"}
    assert "env.id, sac.batch_size" in body["grouping"]["reason"]


def test_run_groups_that_each_hold_one_config_are_kept(client: TestClient) -> None:
    for algo, config in (("sac", SAC), ("ppo", PPO)):
        for seed in (1, 2):
            rid = make_run(client, f"{algo}-{seed}", f"{algo}-pendulum", {**config, "seed": seed})
            log(client, rid, {"eval/return": returns(5000)})
            finish(client, rid)
    ids = ",".join(str(i) for i in range(1, 5))
    body = get(client, run_ids=ids).json()
    assert [g["label"] for g in body["groups"]] == ["ppo-pendulum", "sac-pendulum"]
    assert body["group_by"] == ["group"]
    assert "each run group holds one configuration" in body["grouping"]["reason"]
    # Asking for a grouping is obeyed as before.
    asked = get(client, run_ids=ids, group_by="algo").json()
    assert [g["label"] for g in asked["groups"]] == ["algo=ppo", "algo=sac"]
    assert asked["grouping"] == {"group_by": ["algo"], "default": False, "reason": "asked for"}


@pytest.mark.parametrize(
    ("keys", "expected"),
    [
        (["rollout/ep_rew_mean", "rollout/ep_len_mean", "train/critic_loss"], "rollout/ep_rew_mean"),
        (["charts/episodic_return", "charts/episodic_length", "losses/qf1_loss"], "charts/episodic_return"),
        (["eval/success_once", "eval/return", "train/return"], "eval/return"),
        (["eval/success_once", "losses/qf_loss", "time/sps"], "eval/success_once"),
    ],
)
def test_the_default_metric_is_the_return_each_library_writes(
    client: TestClient, keys: list[str], expected: str
) -> None:
    for seed in (1, 2):
        rid = make_run(client, f"run-{seed}", "lib", {"seed": seed})
        log(client, rid, {k: [(0, 0.0), (100, float(seed))] for k in keys})
        finish(client, rid)
    body = get(client, group="lib").json()
    assert body["metric"] == expected
    assert body["metric_choice"]["default"] is True


def test_the_default_metric_is_one_every_run_logs_before_a_preferred_one_only_some_log(
    client: TestClient,
) -> None:
    a = make_run(client, "a", "mixed", {})
    log(client, a, {"eval/return": [(0, 1.0), (10, 2.0)], "train/return": [(0, 1.0), (10, 2.0)]})
    b = make_run(client, "b", "mixed", {})
    log(client, b, {"train/return": [(0, 1.0), (10, 3.0)]})
    for rid in (a, b):
        finish(client, rid)
    body = get(client, group="mixed").json()
    assert body["metric"] == "train/return"
    # No metric every run logs: the most widely logged, and the answer says how many log it.
    c = make_run(client, "c", "mixed", {})
    log(client, c, {"charts/episodic_return": [(0, 1.0), (10, 3.0)]})
    finish(client, c)
    partial = get(client, group="mixed").json()
    assert partial["metric"] == "train/return"
    assert "logged by 2 of them" in partial["metric_choice"]["reason"]


def test_only_succeeded_runs_are_compared_by_default_and_the_rest_are_listed(client: TestClient) -> None:
    ids = quickstart(client)
    stopped = make_run(client, "sac-stopped", "demo", {**SAC, "seed": 9})
    log(client, stopped, {"eval/return": returns(3000, last=4000)})
    set_status(client, stopped, "stopped")
    failed = make_run(client, "ppo-failed", "demo", {**PPO, "seed": 9})
    log(client, failed, {"eval/return": returns(3000, last=2000)})
    finish(client, failed, "failed")
    running = make_run(client, "ppo-running", "demo", {**PPO, "seed": 8})
    log(client, running, {"eval/return": returns(3000, last=1000)})
    body = get(client, group="demo").json()
    compared = sorted(i for g in body["groups"] for i in g["run_ids"])
    assert compared == sorted(ids["sac"] + ids["ppo"])
    selection = body["selection"]
    assert (selection["selected"], selection["compared"]) == (7, 4)
    left = {e["run_id"]: e for e in selection["excluded"]}
    assert set(left) == {stopped, failed, running}
    assert left[stopped]["status"] == "stopped"
    assert left[stopped]["reason"] == "stopped at step 4,000 of 20,000, not succeeded"
    assert left[failed]["status"] == "failed"
    assert left[running]["name"] == "ppo-running"
    assert selection["excluded_by_status"] == {"failed": 1, "running": 1, "stopped": 1}
    assert selection["fallback"] is None
    # include= brings a status in; include=all brings every one.
    with_stopped = get(client, group="demo", include="stopped").json()
    assert stopped in next(g for g in with_stopped["groups"] if g["label"] == "algo=sac")["run_ids"]
    assert with_stopped["selection"]["unfinished_compared"] == [{"run_id": stopped, "status": "stopped"}]
    assert get(client, group="demo", include="all").json()["selection"]["compared"] == 7
    # Asking for a status by the filter is asking to compare it.
    assert get(client, group="demo", status="failed").json()["selection"]["compared"] == 1


def test_a_script_run_gone_silent_is_left_out_as_crashed(client: TestClient) -> None:
    ids = quickstart(client, seeds=1)
    silent = make_run(client, "silent", "demo", {**SAC, "seed": 5})
    log(client, silent, {"eval/return": returns(3000, last=3000)})
    with client.app.state.db.write() as session:  # type: ignore[attr-defined]
        session.get(Run, silent).last_seen_at = utcnow() - timedelta(days=1)
    body = get(client, group="demo").json()
    assert [e["status"] for e in body["selection"]["excluded"]] == ["crashed"]
    assert sorted(i for g in body["groups"] for i in g["run_ids"]) == sorted(ids["sac"] + ids["ppo"])


def test_when_no_run_has_finished_all_are_compared_and_the_answer_says_so(client: TestClient) -> None:
    for seed in (1, 2):
        rid = make_run(client, f"live-{seed}", "live", {"algo": "sac", "seed": seed})
        log(client, rid, {"eval/return": returns(3000, last=5000)})
    body = get(client, group="live").json()
    assert body["groups"][0]["n_runs"] == 2
    assert "none of the 2 selected runs has succeeded (2 running)" in body["selection"]["fallback"]
    assert body["selection"]["excluded"] == []


@pytest.mark.parametrize(
    ("params", "needle"),
    [
        ({"include": "stoped"}, "'stoped' is not a run status"),
        ({"include": "failed"}, "include=failed leaves none of the 2 selected runs"),
        ({"metric": ""}, "metric is blank"),
    ],
)
def test_bad_include_or_blank_metric_is_a_clear_422(client: TestClient, params: dict, needle: str) -> None:
    for seed in (1, 2):
        rid = make_run(client, f"live-{seed}", "live", {"algo": "sac", "seed": seed})
        log(client, rid, {"eval/return": returns(3000, last=5000)})
    r = get(client, group="live", **params)
    assert r.status_code == 422, r.text
    assert needle in r.text


def test_no_metric_at_all_is_a_clear_422(client: TestClient) -> None:
    make_run(client, "empty", "nothing", {})
    r = get(client, group="nothing")
    assert r.status_code == 422
    assert "has logged a metric yet" in r.text


def test_time_to_threshold_at_two_seeds_is_never_negative_and_says_how_it_counts(client: TestClient) -> None:
    quickstart(client)
    body = get(client, group="demo", threshold=-200).json()
    for g in body["groups"]:
        t = g["time_to_threshold"]
        assert t["low"] >= 0, t
        assert t["low_clipped"] is True  # at n = 2 the t interval reaches far below 0
        assert t["low_unbounded"] < 0
    assert "cut at 0" in body["method"]["time_to_threshold"]
    assert "censored" in body["method"]["time_to_threshold"]


def test_runs_that_never_reach_the_threshold_are_listed_as_censored(client: TestClient) -> None:
    quickstart(client)
    # Every run ends at 0, so all reach -1; none reaches 1 and each is censored where its data end.
    body = get(client, group="demo", threshold=-1, x="step").json()
    assert all(g["time_to_threshold"]["censored"] == [] for g in body["groups"])
    never = get(client, group="demo", threshold=1, x="step").json()
    for g in never["groups"]:
        t = g["time_to_threshold"]
        assert [c["at"] for c in t["censored"]] == [20_000.0, 20_000.0]
        assert t["reached"] == 0


def test_each_group_reports_the_x_range_its_runs_have_data_for(client: TestClient) -> None:
    long = make_run(client, "long", "ext", {"algo": "sac", "seed": 1})
    log(client, long, {"eval/return": returns(3000, last=20_000)})
    short = make_run(client, "short", "ext", {"algo": "sac", "seed": 2})
    log(client, short, {"eval/return": [(s, v) for s, v in returns(3000, last=8000) if s >= 2000]})
    other = make_run(client, "ppo", "ext", {"algo": "ppo", "seed": 1})
    log(client, other, {"eval/return": returns(3000, last=6000)})
    for rid in (long, short, other):
        finish(client, rid)
    body = get(client, group="ext", x="step").json()
    extents = {g["label"]: g["extent"] for g in body["groups"]}
    assert extents["algo=sac"] == {
        "x_first": 0.0,
        "x_last": 20_000.0,
        "all_runs_from": 2000.0,
        "all_runs_until": 8000.0,
    }
    assert extents["algo=ppo"]["x_last"] == 6000.0
    ppo = next(g for g in body["groups"] if g["label"] == "algo=ppo")
    assert max(ppo["x"]) == 6000.0


def test_probability_of_improvement_between_two_groups_in_words(client: TestClient) -> None:
    ids = quickstart(client, seeds=3)
    body = get(client, group="demo", threshold=-200, x="step").json()
    imp = body["improvement"]
    assert "P(A > B) + ½·P(A = B)" in imp["method"]
    assert "stratified bootstrap" in imp["method"]
    (pair,) = imp["pairs"]
    assert pair["groups"] == ["algo=ppo", "algo=sac"]
    # Every SAC seed reaches -200 (at 3,200 × seed steps) before every PPO seed (8,000 + 3,200 × seed):
    # P(ppo first) = 0, so the sentence is the other way round, the likelier winner first.
    fast = pair["time_to_threshold"]
    assert (fast["a"], fast["b"], fast["probability"]) == ("algo=sac", "algo=ppo", 1.0)
    assert fast["text"] == "sac reaches \u2212200 before ppo with probability 1.00 [1.00, 1.00], n = 3 vs 3"
    # The final returns: every SAC seed ends at 0; PPO's seeds 1 and 2 too (ties, a half each), seed 3 below.
    final = pair["final"]
    assert final["probability"] == pytest.approx(6 / 9)
    assert final["text"].startswith("sac's final eval/return is higher than ppo's with probability 0.67 [")
    # The numbers are the statistics' own, seeded by the two groups' runs.
    times: dict[str, list[float]] = {"ppo": [], "sac": []}
    for algo in times:
        for rid in ids[algo]:
            (per_run,) = [
                p["x"]
                for g in body["groups"]
                for p in g["time_to_threshold"]["per_run"]
                if p["run_id"] == rid
            ]
            times[algo].append(per_run)
    direct = compare.probability_of_improvement(
        times["ppo"],
        times["sac"],
        lower_is_better=True,
        seed=compare.pair_seed(ids["ppo"], ids["sac"], "threshold -200.0"),
    )
    assert direct.probability == 0.0
    assert (fast["low"], fast["high"]) == pytest.approx((1 - direct.high, 1 - direct.low))


def test_improvement_is_over_all_pairs_up_to_four_groups_and_against_the_first_beyond(
    client: TestClient,
) -> None:
    for lr in (1, 2, 3, 4, 5):
        for seed in (1, 2):
            rid = make_run(
                client, f"lr{lr}-{seed}", "lr", {"algo": "sac", "sac": {"policy_lr": lr}, "seed": seed}
            )
            log(client, rid, {"eval/return": [(0, 0.0), (100, float(lr + seed))]})
            finish(client, rid)
    five = get(client, group="lr").json()["improvement"]
    assert len(five["pairs"]) == 4
    assert {p["groups"][0] for p in five["pairs"]} == {"sac.policy_lr=1"}
    four = get(client, group="lr", run_ids=",".join(str(i) for i in range(1, 9))).json()["improvement"]
    assert len(four["pairs"]) == 6
    assert four["pairs_of"] == "every pair of groups"
    single = get(client, run_ids="1,2").json()
    assert "improvement" not in single


def test_parallel_coordinates_have_one_line_per_run_with_the_varying_fields_and_final_metric(
    client: TestClient,
) -> None:
    values = {}
    for lr, kind in ((0.001, "uniform"), (0.0003, "prioritized")):
        for seed in (1, 2):
            config = {"algo": "sac", "sac": {"policy_lr": lr, "replay": {"kind": kind}}, "seed": seed}
            rid = make_run(client, f"{kind}-{seed}", "pc", config)
            final = 10 * lr * 1000 + seed
            log(client, rid, {"eval/return": [(0, 0.0), (100, final)]})
            finish(client, rid)
            values[rid] = final
    par = get(client, group="pc").json()["parallel"]
    # Runs in the order of their groups (sac.policy_lr=0.0003 sorts first).
    assert [r["run_id"] for r in par["runs"]] == [3, 4, 1, 2]
    fields = {f["path"]: f for f in par["fields"]}
    assert list(fields) == ["sac.policy_lr"]  # replay.kind splits the runs exactly as policy_lr does
    assert fields["sac.policy_lr"]["kind"] == "numeric"
    assert fields["sac.policy_lr"]["same_split"] == ["sac.replay.kind"]
    assert par["metric"]["values"] == [values[r["run_id"]] for r in par["runs"]]
    assert par["metric"]["label"] == "final eval/return"
    # A categorical field is drawn by index into its categories.
    mixed = get(client, group="pc", group_by="sac.replay.kind").json()["parallel"]
    assert mixed["fields"][0]["path"] == "sac.policy_lr"
    for seed in (1, 2):
        rid = make_run(
            client, f"her-{seed}", "pc2", {"algo": "sac", "sac": {"replay": {"kind": "her"}}, "seed": seed}
        )
        log(client, rid, {"eval/return": [(0, 0.0), (100, 1.0)]})
        finish(client, rid)
        rid = make_run(
            client,
            f"uni-{seed}",
            "pc2",
            {"algo": "sac", "sac": {"replay": {"kind": "uniform"}}, "seed": seed},
        )
        log(client, rid, {"eval/return": [(0, 0.0), (100, 2.0)]})
        finish(client, rid)
    cat = get(client, group="pc2").json()["parallel"]["fields"][0]
    assert cat["kind"] == "category"
    assert cat["categories"] == ["her", "uniform"]
    assert sorted(cat["values"]) == [0, 0, 1, 1]


def test_the_group_answer_gives_each_runs_final_value(client: TestClient) -> None:
    quickstart(client)
    body = get(client, group="demo").json()
    finals = [r["final"] for g in body["groups"] for r in g["runs"]]
    assert finals == pytest.approx([0.0] * 4)
    assert np.isfinite(finals).all()
