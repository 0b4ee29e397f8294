"""The sweep spec (issue 15): every parameter path and value is checked against the run config at submission.

A bad path says what it probably meant, a bad value names the parameter and the value, a distribution with
reversed bounds or an empty grid is refused, and a budget that cannot hold the grid says so, all before
anything runs. The demo spec for the replay study is valid as shipped.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from canary.commands.sweep import read_spec
from canary.errors import CanaryError
from rl.sweep_spec import load_sweep_spec, parse_sweep_spec

REPO = Path(__file__).resolve().parent.parent
BASE: dict[str, Any] = {
    "algo": "sac",
    "env": {"id": "Pendulum-v1"},
    "total_timesteps": 2000,
    "eval": {"every_steps": 500},
}


def spec(**fields: Any) -> dict[str, Any]:
    return {
        "base": BASE,
        "parameters": {"sac.batch_size": {"values": [64, 256]}},
        "metric": {"name": "eval/return"},
        **fields,
    }


def problems(data: dict[str, Any]) -> dict[tuple[Any, ...], str]:
    with pytest.raises(ValidationError) as caught:
        parse_sweep_spec(data)
    return {tuple(e["loc"]): str(e["msg"]) for e in caught.value.errors(include_url=False)}


def test_a_valid_grid_plans_every_point_of_the_grid_for_each_seed() -> None:
    parsed = parse_sweep_spec(
        spec(
            parameters={
                "sac.batch_size": {"values": [64, 256, 512]},
                "sac.replay.kind": {"values": ["uniform", "prioritized"]},
            }
        )
    )
    assert parsed.planned_points() == 6
    assert parsed.seed_list() == [1, 2, 3]
    point = parsed.point_config({"sac.batch_size": 512, "sac.replay.kind": "prioritized"})
    assert point.sac is not None
    assert point.sac.batch_size == 512
    assert point.sac.replay.kind == "prioritized"


def test_a_misspelt_path_is_refused_naming_it_with_what_it_probably_meant() -> None:
    found = problems(spec(parameters={"sac.bach_size": {"values": [64]}}))
    assert found == {
        (
            "parameters",
            "sac.bach_size",
        ): "unknown key 'sac.bach_size'; did you mean 'sac.batch_size' or 'sac.buffer_size'?"
    }


def test_a_path_through_a_value_is_refused_naming_the_value() -> None:
    found = problems(spec(parameters={"total_timesteps.steps": {"values": [1]}}))
    assert (
        "'total_timesteps' is a value (2000), not a section" in found[("parameters", "total_timesteps.steps")]
    )


def test_a_bad_value_names_the_parameter_the_value_and_the_run_configs_reason() -> None:
    found = problems(
        spec(
            parameters={
                "sac.batch_size": {"values": [64, 0]},
                "sac.replay.kind": {"values": ["uniform", "per"]},
            }
        )
    )
    assert set(found) == {
        ("parameters", "sac.batch_size", "values", 1),
        ("parameters", "sac.replay.kind", "values", 1),
    }
    assert "'sac.batch_size' = 0" in found[("parameters", "sac.batch_size", "values", 1)]
    assert "greater than or equal to 1" in found[("parameters", "sac.batch_size", "values", 1)]
    assert "'uniform', 'prioritized' or 'her'" in found[("parameters", "sac.replay.kind", "values", 1)]


def test_an_empty_grid_is_refused() -> None:
    found = problems(spec(parameters={"sac.batch_size": {"values": []}}))
    assert "values is empty" in found[("parameters", "sac.batch_size")]


def test_reversed_bounds_are_refused_naming_low_and_high() -> None:
    found = problems(
        spec(
            parameters={"sac.q_lr": {"distribution": "log_uniform", "low": 1e-2, "high": 1e-4}},
            method="random",
            max_trials=9,
        )
    )
    assert "low (0.01) is above high (0.0001)" in found[("parameters", "sac.q_lr")]


def test_a_distributions_end_out_of_range_names_that_end() -> None:
    found = problems(
        spec(
            parameters={"sac.gamma": {"distribution": "uniform", "low": 0.9, "high": 1.5}},
            method="random",
            max_trials=3,
        )
    )
    assert set(found) == {("parameters", "sac.gamma", "high")}


def test_a_float_distribution_over_an_integer_field_says_to_use_int() -> None:
    found = problems(
        spec(
            parameters={"sac.batch_size": {"distribution": "uniform", "low": 64, "high": 512}},
            method="random",
            max_trials=3,
        )
    )
    assert "takes whole numbers" in found[("parameters", "sac.batch_size")]
    assert "distribution: int" in found[("parameters", "sac.batch_size")]


def test_a_grid_larger_than_max_trials_is_refused_at_submission_saying_how_large() -> None:
    found = problems(spec(parameters={"sac.batch_size": {"values": [64, 256, 512]}}, max_trials=6))
    message = found[("max_trials",)]
    assert "3 points × 3 seeds = 9 trials" in message
    assert "raise max_trials to 9" in message


def test_grid_method_refuses_a_distribution_and_search_needs_a_whole_number_of_points() -> None:
    found = problems(
        spec(parameters={"sac.q_lr": {"distribution": "log_uniform", "low": 1e-4, "high": 1e-2}})
    )
    assert "method grid takes values" in found[("parameters", "sac.q_lr")]
    found = problems(
        spec(
            parameters={"sac.q_lr": {"distribution": "log_uniform", "low": 1e-4, "high": 1e-2}},
            method="tpe",
            max_trials=10,
        )
    )
    assert found[("max_trials",)] == (
        "max_trials (10) is not a whole number of points of 3 seeds each: use 9 or 12"
    )


def test_grid_points_whose_fields_conflict_are_named() -> None:
    found = problems(spec(parameters={"sac.num_q": {"values": [1, 2]}, "sac.min_q": {"values": [1, 2]}}))
    assert '{"sac.num_q": 1, "sac.min_q": 2}' in found[("parameters",)]
    # The same fields where every combination is valid: each value alone would break the base, together none does.
    parse_sweep_spec(spec(parameters={"sac.num_q": {"values": [2, 3]}, "sac.min_q": {"values": [1, 2]}}))


def test_seed_and_group_are_the_sweeps_own_not_parameters() -> None:
    found = problems(spec(parameters={"seed": {"values": [1, 2]}}))
    assert "seeds" in found[("parameters", "seed")]


def test_a_pruner_whose_first_rung_precedes_the_first_evaluation_is_refused() -> None:
    found = problems(spec(early_stop={"pruner": "successive_halving", "min_resource": 100}))
    assert "eval.every_steps is 500" in found[("early_stop", "min_resource")]
    assert "min_resource" in problems(spec(early_stop={"pruner": "hyperband"}))[("early_stop",)]


def test_a_base_named_as_a_file_needs_a_reader_and_the_cli_finds_it_next_to_the_spec(tmp_path: Path) -> None:
    assert "names a file" in problems(spec(base="pendulum_sac.yaml"))[("base",)]
    (tmp_path / "base.yaml").write_text("algo: sac\nenv: {id: Pendulum-v1}\ntotal_timesteps: 3000\n")
    (tmp_path / "sweep.yaml").write_text(
        "base: base.yaml\nparameters: {sac.batch_size: {values: [64]}}\nseeds: [7]\nmetric: {name: eval/return}\n"
    )
    loaded = load_sweep_spec(tmp_path / "sweep.yaml")
    assert loaded.base.total_timesteps == 3000
    assert loaded.seed_list() == [7]


def test_the_cli_reports_every_problem_of_a_spec_naming_its_field(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(
        f"base: {BASE}\nparameters: {{sac.bach_size: {{values: [64]}}, sac.gamma: {{values: [2]}}}}\n"
        "metric: {name: eval/return}\n"
    )
    with pytest.raises(CanaryError) as caught:
        read_spec(str(path))
    assert "parameters.sac.bach_size: unknown key 'sac.bach_size'; did you mean 'sac.batch_size'" in str(
        caught.value
    )
    assert "parameters.sac.gamma.values.0" in str(caught.value)


def test_the_replay_demo_spec_is_valid_and_asks_the_studys_grid_with_three_seeds() -> None:
    demo = load_sweep_spec(REPO / "configs" / "sweep_pendulum_replay.yaml")
    assert demo.method == "grid"
    assert demo.grid() == {
        "sac.batch_size": [64, 256, 512],
        "sac.buffer_size": [1000, 5000, 20000],
        "sac.replay.kind": ["uniform", "prioritized"],
    }
    assert demo.planned_points() == 18
    assert demo.seed_list() == [1, 2, 3]
    assert demo.base.env.id == "Pendulum-v1"
    assert demo.early_stop.pruner == "successive_halving"
    # Every point of the grid is a valid run config, with the sweep's collapse stop.
    point = demo.point_config(
        {"sac.batch_size": 512, "sac.buffer_size": 1000, "sac.replay.kind": "prioritized"}
    )
    assert point.collapse.on_collapse == "stop"


def test_early_stop_defaults_wait_for_four_points_at_a_rung_and_cut_from_the_first_rung() -> None:
    early = parse_sweep_spec(
        spec(
            parameters={"sac.batch_size": {"values": [32, 64, 128, 256]}},
            early_stop={"pruner": "successive_halving", "min_resource": 500},
        )
    ).early_stop
    assert (early.min_points, early.min_early_stopping_rate, early.reduction_factor) == (4, 0, 3)
    assert early.first_cut() == 500


def test_min_points_above_the_sweeps_points_is_refused_naming_it() -> None:
    found = problems(spec(early_stop={"pruner": "successive_halving", "min_resource": 500, "min_points": 3}))
    assert "min_points (3) is more than the sweep's 2 points" in found[("early_stop", "min_points")]


def test_a_pruners_own_setting_given_to_another_pruner_is_refused_naming_it() -> None:
    rate = {"pruner": "hyperband", "min_resource": 500, "min_early_stopping_rate": 1}
    assert (
        "min_early_stopping_rate counts only with pruner: successive_halving, not hyperband"
        in (problems(spec(early_stop=rate))[("early_stop",)])
    )
    top = {"pruner": "median", "min_resource": 500, "max_resource": 1000}
    assert (
        "max_resource counts only with pruner: hyperband" in problems(spec(early_stop=top))[("early_stop",)]
    )
    factor = {"pruner": "median", "min_resource": 500, "reduction_factor": 2}
    assert "reduction_factor counts only with" in problems(spec(early_stop=factor))[("early_stop",)]
    alone = {"min_points": 2}
    assert "min_points counts only with a pruner" in problems(spec(early_stop=alone))[("early_stop",)]


def test_a_percentile_pruner_needs_its_percentile_inside_0_to_100() -> None:
    missing = {"pruner": "percentile", "min_resource": 500}
    assert "needs percentile" in problems(spec(early_stop=missing))[("early_stop",)]
    above = {"pruner": "percentile", "min_resource": 500, "percentile": 100}
    assert ("early_stop", "percentile") in problems(spec(early_stop=above))
    ok = {"pruner": "percentile", "min_resource": 500, "percentile": 25, "min_points": 2}
    assert parse_sweep_spec(spec(early_stop=ok)).early_stop.percentile == 25


def test_a_min_early_stopping_rate_whose_first_cut_is_past_the_budget_is_refused() -> None:
    late = {"pruner": "successive_halving", "min_resource": 500, "reduction_factor": 2, "min_points": 2}
    assert (
        parse_sweep_spec(spec(early_stop={**late, "min_early_stopping_rate": 1})).early_stop.first_cut()
        == 1000
    )
    found = problems(spec(early_stop={**late, "min_early_stopping_rate": 2}))
    assert (
        "the first rung that can cut a point is 2,000 env steps"
        in found[("early_stop", "min_early_stopping_rate")]
    )


def test_the_gpu_spec_asks_the_fast_sac_studys_ranges_and_validates_every_point() -> None:
    gpu = load_sweep_spec(REPO / "configs" / "sweep_pickcube_sac_gpu.yaml")
    assert gpu.grid() == {
        "env.num_envs": [1024, 2048, 4096],
        "sac.batch_size": [1024, 2048, 4096, 8192],
        "sac.grad_steps_per_iteration": [10, 20],
        "sac.policy_frequency": [1, 4],
    }
    assert (gpu.planned_points(), gpu.seed_list()) == (48, [1, 2, 3])
    assert (gpu.base.env.id, gpu.base.device, gpu.base.env.sim_backend) == ("PickCube-v1", "cuda", "gpu")
    assert gpu.metric.score == "time_to_threshold"
    assert gpu.metric.axis == "train_time"
    assert (gpu.early_stop.pruner, gpu.early_stop.resource, gpu.early_stop.min_points) == (
        "successive_halving",
        "train_time",
        4,
    )
    ratios = set()
    for values in itertools.product(*gpu.grid().values()):
        sac = gpu.point_config(dict(zip(gpu.grid(), values, strict=True))).sac
        assert sac is not None
        q = sac.grad_steps_per_iteration
        ratios.add((q, q / sac.policy_frequency, q / sac.target_network_frequency))
    # Q / policy / target updates per iteration: the study's 10/10/5, 20/20/10 and 20/5/10, and 10/2.5/5.
    assert ratios == {(10, 10, 5), (10, 2.5, 5), (20, 20, 10), (20, 5, 10)}


def test_a_sweep_of_fewer_points_than_the_default_min_points_is_taken_and_waits_for_all_of_them() -> None:
    small = parse_sweep_spec(spec(early_stop={"pruner": "successive_halving", "min_resource": 500}))
    assert (small.early_stop.min_points, small.planned_points(), small.min_points()) == (4, 2, 2)
