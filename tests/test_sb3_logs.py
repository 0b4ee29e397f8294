"""Stable-Baselines3's other outputs: its text log (log.txt, a saved stdout), Monitor files and evaluations.npz.

The files of the module's run are written by SB3 itself during a real (short) PPO run: its logger in four
formats at once, the Monitor wrapper of each of its two envs (`make_vec_env(monitor_dir=...)`) and an
EvalCallback, with stdout captured as a user's terminal log would hold it. So the readers are checked against
what SB3 writes, and each format against the others of the same run.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from canary.cli import main
from canary.errors import CanaryError
from canary.logreaders import detect_format, read_points
from canary.sb3_logs import read_monitor, read_sb3_text
from tests.test_doctor_cli import crash_series

TOTAL = 1_024
N_ENVS = 2


@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1,024-step SB3 PPO run on CartPole with two envs: every file SB3 writes for it, and its stdout."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("sb3_run")
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        venv = make_vec_env("CartPole-v1", n_envs=N_ENVS, seed=0, monitor_dir=str(folder))
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=64,
            batch_size=64,
            n_epochs=1,
            seed=0,
            verbose=1,
            policy_kwargs={"net_arch": [16]},
        )
        model.set_logger(configure(str(folder), ["stdout", "log", "json"]))
        evaluation = EvalCallback(
            make_vec_env("CartPole-v1", n_envs=1, seed=1),
            eval_freq=128,
            n_eval_episodes=3,
            log_path=str(folder),
            verbose=1,
        )
        model.learn(total_timesteps=TOTAL, callback=evaluation)
    (folder / "stdout.txt").write_text(captured.getvalue())
    return folder


def _by_step_and_key(path: Path) -> dict[tuple[int, str], float]:
    return {(p.step, p.key): p.value for p in read_points(path)}


def test_the_text_log_and_a_saved_stdout_read_as_the_json_log_rounded(sb3_run: Path) -> None:
    exact = _by_step_and_key(sb3_run / "progress.json")
    text = _by_step_and_key(sb3_run / "log.txt")
    stdout = read_points(sb3_run / "stdout.txt")
    assert "Using cpu device" in (sb3_run / "stdout.txt").read_text()  # lines outside the tables pass over
    assert {(p.step, p.key): p.value for p in stdout} == text
    assert set(text) == set(exact)  # every value at its step, time/total_timesteps as the step itself
    assert {"rollout/ep_rew_mean", "train/entropy_loss", "eval/mean_reward", "time/fps"} <= {
        k for _, k in text
    }
    assert sorted({s for s, _ in text}) == list(range(128, TOTAL + 1, 128))
    for where, value in exact.items():
        assert text[where] == pytest.approx(value, rel=5e-3, abs=1e-12), where  # three significant digits
    assert {p.wall_time for p in read_points(sb3_run / "log.txt")} == {None}  # no wall clock in the text log


def test_formats_are_told_apart_by_name_and_content(sb3_run: Path, tmp_path: Path) -> None:
    assert detect_format(sb3_run / "log.txt") == "sb3_text"
    assert detect_format(sb3_run / "stdout.txt") == "sb3_text"
    assert detect_format(sb3_run / "0.monitor.csv") == "monitor"
    assert detect_format(sb3_run / "evaluations.npz") == "evaluations"
    assert detect_format(sb3_run) == "sb3_run"
    renamed = tmp_path / "episodes.csv"  # a Monitor file under another name: its header says what it is
    shutil.copy(sb3_run / "0.monitor.csv", renamed)
    assert detect_format(renamed) == "monitor"
    gz = tmp_path / "train.log.gz"
    with gzip.open(gz, "wt") as fh:
        fh.write((sb3_run / "stdout.txt").read_text())
    assert detect_format(gz) == "sb3_text"
    assert len(list(read_points(gz))) == len(list(read_points(sb3_run / "log.txt")))


def test_monitor_files_interleave_the_envs_on_the_runs_step_axis(sb3_run: Path) -> None:
    rows = []
    for index in range(N_ENVS):
        with (sb3_run / f"{index}.monitor.csv").open() as fh:
            start = json.loads(fh.readline()[1:])["t_start"]
            rows.append((start, list(csv.DictReader(fh))))
    points = list(read_points(sb3_run / "0.monitor.csv"))  # alone: its own env's steps
    lengths = [int(r["l"]) for r in rows[0][1]]
    assert [p.step for p in points if p.key == "monitor/episode_length"] == list(np.cumsum(lengths))
    assert [p.value for p in points if p.key == "monitor/episode_reward"] == [
        float(r["r"]) for r in rows[0][1]
    ]
    assert points[0].wall_time == pytest.approx(rows[0][0] + float(rows[0][1][0]["t"]))

    from canary.sb3_logs import read_monitors

    merged = list(read_monitors(sb3_run))
    steps = [p.step for p in merged]
    assert steps == sorted(steps)
    expected = sorted(
        (int(c - 1) * N_ENVS + index + 1, float(row["r"]))
        for index, (_, env_rows) in enumerate(rows)
        for c, row in zip(np.cumsum([int(r["l"]) for r in env_rows]), env_rows, strict=True)
    )
    assert sorted((p.step, p.value) for p in merged if p.key == "monitor/episode_reward") == expected
    assert max(steps) <= TOTAL  # SB3's num_timesteps counts every env's steps, as these do


def test_evaluations_npz_gives_the_means_evalcallback_logs(sb3_run: Path) -> None:
    from_npz = _by_step_and_key(sb3_run / "evaluations.npz")
    logged = {
        k: v for k, v in _by_step_and_key(sb3_run / "progress.json").items() if k[1].startswith("eval/")
    }
    assert from_npz.keys() == logged.keys()
    for where, value in logged.items():
        assert from_npz[where] == pytest.approx(value), where


def test_a_run_folder_is_read_from_its_logger_output_else_its_monitor_files(
    sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _by_step_and_key(sb3_run) == _by_step_and_key(sb3_run / "progress.json")
    zoo = (
        tmp_path / "ppo" / "CartPole-v1_1"
    )  # what the RL Zoo leaves in a run's folder, without a logger file
    zoo.mkdir(parents=True)
    for name in ("0.monitor.csv", "1.monitor.csv", "evaluations.npz"):
        shutil.copy(sb3_run / name, zoo / name)
    keys = {p.key for p in read_points(zoo)}
    assert keys == {
        "monitor/episode_reward",
        "monitor/episode_length",
        "eval/mean_reward",
        "eval/mean_ep_length",
    }
    assert main(["doctor", str(zoo), "--json"]) == 0  # no learning alert (the shared machine may slow: infra)
    assert all(a["signature"] == "throughput_drop" for a in json.loads(capsys.readouterr().out)["alerts"])
    from rl.collapse import names

    assert {k: getattr(names.signal_for(k), "name", None) for k in keys} == {
        "monitor/episode_reward": "return",
        "monitor/episode_length": "episode_len",
        "eval/mean_reward": "return",
        "eval/mean_ep_length": "episode_len",
    }

    from canary.commands.import_logs import discover

    assert [(s.kind, s.name) for s in discover(tmp_path)] == [("sb3_run", "ppo/CartPole-v1_1")]
    assert [(s.kind, s.path.name) for s in discover(sb3_run)] == [("jsonl", "progress.json")]
    only_text = tmp_path / "text_only"
    only_text.mkdir()
    shutil.copy(sb3_run / "log.txt", only_text / "log.txt")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "log.txt").write_text("2026-01-01 started\n")  # some other tool's log.txt: no run
    assert [(s.kind, s.name) for s in discover(tmp_path)] == [
        ("sb3_text", "text_only/log.txt"),
        ("sb3_run", "ppo/CartPole-v1_1"),
    ]


def write_sb3_tables(path: Path, rows: list[dict[str, Any]]) -> None:
    """Tables as SB3's own HumanOutputFormat writes them."""
    from stable_baselines3.common.logger import HumanOutputFormat

    with path.open("w") as fh:
        writer = HumanOutputFormat(fh)
        for row in rows:
            writer.write(row, {k: None for k in row}, int(row.get("time/total_timesteps", 0)))


def test_text_log_non_finite_values_are_points_and_doctor_flags_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("stable_baselines3")
    path = tmp_path / "log.txt"
    rows = [
        {
            "time/total_timesteps": s,
            "train/critic_loss": 1.0 + s / 1e4,
            "rollout/ep_rew_mean": -200.0 + s / 100,
        }
        for s in range(100, 3100, 100)
    ]
    rows[-1]["train/critic_loss"] = math.nan
    rows[-2]["train/critic_loss"] = math.inf
    write_sb3_tables(path, rows)
    assert "| nan " in path.read_text()
    assert "| inf " in path.read_text()
    values = [p.value for p in read_sb3_text(path) if p.key == "train/critic_loss"]
    assert math.isinf(values[-2])
    assert math.isnan(values[-1])
    assert main(["doctor", str(path), "--json"]) == 1
    alerts = json.loads(capsys.readouterr().out)["alerts"]
    assert [a["signature"] for a in alerts if a["key"] == "train/critic_loss"] == ["non_finite"]


def test_a_crash_in_the_text_log_alerts_as_in_the_exact_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("stable_baselines3")
    by_step: dict[int, dict[str, Any]] = {}
    for key, step, value in crash_series():
        by_step.setdefault(step, {"time/total_timesteps": step})[key] = value
    path = tmp_path / "log.txt"
    write_sb3_tables(path, list(by_step.values()))
    assert main(["doctor", str(path), "--json"]) == 1
    alerts = json.loads(capsys.readouterr().out)["alerts"]
    assert [a["signature"] for a in alerts] == ["return_crash"]
    assert alerts[0]["key"] == "rollout/ep_rew_mean"


def test_a_torn_or_stepless_table_is_named_and_import_skips_it(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    path = tmp_path / "log.txt"
    rows = [{"time/total_timesteps": s, "rollout/ep_rew_mean": float(s)} for s in (100, 200, 300)]
    rows.insert(1, {"rollout/ep_rew_mean": 5.0})
    write_sb3_tables(path, rows)
    with pytest.raises(
        CanaryError, match=r"log.txt table at line 7: a log table without time/total_timesteps"
    ):
        list(read_sb3_text(path))
    skipped: list[str] = []
    assert [p.step for p in read_sb3_text(path, skipped=skipped)] == [100, 200, 300]
    assert len(skipped) == 1
    text = path.read_text()
    path.write_text(text[: text.rindex("|") - 3])  # the writer stopped mid-table
    skipped = []
    assert [p.step for p in read_sb3_text(path, skipped=skipped)] == [100, 200]
    assert "not closed by a dashed line" in skipped[-1]
    (tmp_path / "empty.txt").write_text("Using cpu device\n")
    with pytest.raises(CanaryError, match=r"empty.txt: no SB3 log table"):
        list(read_points(tmp_path / "empty.txt"))


def test_bad_monitor_and_evaluation_files_are_clear_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monitor = tmp_path / "0.monitor.csv"
    monitor.write_text('#{"t_start": 1700000000.0, "env_id": "X"}\nr,l,t\n1.5,10,0.1\n2.5,ten,0.2\n')
    with pytest.raises(CanaryError, match=r"0.monitor.csv row 4 column 'l': value must be a number"):
        list(read_monitor(monitor))
    skipped: list[str] = []
    assert [p.step for p in read_monitor(monitor, skipped=skipped)] == [10, 10]
    assert len(skipped) == 1
    monitor.write_text('#{"t_start": 1700000000.0}\nreward,length\n1,2\n')
    assert main(["doctor", str(monitor)]) == 2
    assert "needs r (episode reward) and l (episode length) columns" in capsys.readouterr().err
    monitor.write_text('#{"t_start": "yesterday"}\nr,l,t\n1,2,3\n')
    with pytest.raises(CanaryError, match=r"has no numeric t_start"):
        list(read_monitor(monitor))
    monitor.write_text("r,l,t\nnan,5,0.1\n")  # no header line, a NaN reward: still an episode, NaN its reward
    points = list(read_monitor(monitor))
    assert points[0].key == "monitor/episode_reward"
    assert math.isnan(points[0].value)
    assert points[0].wall_time is None

    evaluations = tmp_path / "evaluations.npz"
    evaluations.write_bytes(b"not a zip")
    assert main(["doctor", str(evaluations)]) == 2
    assert "not a readable evaluations.npz" in capsys.readouterr().err
    np.savez(evaluations, timesteps=np.array([100, 200]), results=np.zeros((3, 5)))
    with pytest.raises(CanaryError, match=r"2 timesteps but 3 rows of mean_reward"):
        list(read_points(evaluations))
    np.savez(evaluations, results=np.zeros((3, 5)))
    with pytest.raises(CanaryError, match=r"holds timesteps and results arrays"):
        list(read_points(evaluations))
    np.savez(evaluations, timesteps=np.array([100, 200]), results=np.array([[1.0, np.nan], [2.0, 4.0]]))
    values = [p.value for p in read_points(evaluations)]
    assert math.isnan(values[0])
    assert values[1] == 3.0

    empty = tmp_path / "nothing_here"
    empty.mkdir()
    assert main(["doctor", str(empty)]) == 2
    assert (
        "no TensorBoard event files (events.out.tfevents.*) found, nor SB3 run files"
        in capsys.readouterr().err
    )


def test_import_makes_one_run_of_a_monitor_folder_and_one_of_a_text_log(
    live_server: Any, sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from canary.client import CanaryClient

    root = tmp_path / "logs"
    (root / "zoo").mkdir(parents=True)
    for name in ("0.monitor.csv", "1.monitor.csv", "evaluations.npz"):
        shutil.copy(sb3_run / name, root / "zoo" / name)
    (root / "text").mkdir()
    shutil.copy(sb3_run / "log.txt", root / "text" / "log.txt")
    code = main(["import", str(root), "--server", live_server.url, "--token", live_server.token])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "2 run(s) imported" in out
    with CanaryClient(live_server.url, live_server.token) as client:
        runs = {r["name"]: r for r in client.list_runs()}
        assert set(runs) == {"zoo", "text/log.txt"}
        episodes = client.get_series(runs["zoo"]["id"], "monitor/episode_reward")["buckets"]
        expected = sorted(
            (p.step, p.value) for p in read_points(root / "zoo") if p.key == "monitor/episode_reward"
        )
        assert list(zip(episodes["step"], episodes["last"], strict=True)) == expected
        assert episodes["wall_time"][0] > 1.6e9  # the Monitor's t_start + t
        text = client.get_series(runs["text/log.txt"]["id"], "rollout/ep_rew_mean")["buckets"]
        assert text["step"] == list(range(128, TOTAL + 1, 128))


def _zoo_folder(root: Path, sb3_run: Path, gamma: float = 0.98) -> Path:
    """A run folder as the RL Zoo leaves it: Monitor files, evaluations.npz, and <env>/config.yml + args.yml."""
    from collections import OrderedDict

    import yaml

    run = root / "ppo" / "CartPole-v1_1"
    (run / "CartPole-v1").mkdir(parents=True)
    for name in ("0.monitor.csv", "1.monitor.csv", "evaluations.npz"):
        shutil.copy(sb3_run / name, run / name)
    # as the Zoo writes them: yaml.dump of an OrderedDict, sorted keys
    config = OrderedDict(
        [("gamma", gamma), ("n_envs", 2), ("n_timesteps", 1024.0), ("policy", "MlpPolicy"), ("ent_coef", 0.0)]
    )
    (run / "CartPole-v1" / "config.yml").write_text(yaml.dump(config))
    args = OrderedDict([("algo", "ppo"), ("env", "CartPole-v1"), ("seed", 7), ("hyperparams", None)])
    (run / "CartPole-v1" / "args.yml").write_text(yaml.dump(args))
    return run


def test_the_rl_zoos_saved_hyperparameters_inform_doctor_and_import(sb3_run: Path, tmp_path: Path) -> None:
    from canary.commands.doctor import context_from_log
    from canary.commands.import_logs import discover, find_config

    run = _zoo_folder(tmp_path, sb3_run)
    assert "!!python/object/apply:collections.OrderedDict" in (run / "CartPole-v1" / "config.yml").read_text()
    ctx = context_from_log(run)
    assert (ctx.gamma, ctx.algo) == (0.98, "ppo")
    assert context_from_log(run / "0.monitor.csv").gamma == 0.98  # a file of the folder: the same run
    assert context_from_log(run, gamma=0.9).gamma == 0.9  # the flag still wins
    [source] = discover(tmp_path)
    config = find_config(source)
    assert config["algo"] == "ppo"
    assert config["env"] == {"id": "CartPole-v1", "num_envs": 2}
    assert config["seed"] == 7
    assert config["hparams"]["gamma"] == 0.98


def test_a_zoo_config_never_runs_what_it_names(sb3_run: Path, tmp_path: Path) -> None:
    from canary.commands.doctor import context_from_log

    run = _zoo_folder(tmp_path, sb3_run)
    marker = tmp_path / "ran"
    (run / "CartPole-v1" / "config.yml").write_text(
        f"!!python/object/apply:os.system\n- touch {marker}\n"  # a tag PyYAML's unsafe loader would call
    )
    ctx = context_from_log(run)
    assert not marker.exists()
    assert ctx.gamma is None  # nothing read; the default applies
    (run / "CartPole-v1" / "config.yml").write_text("a: &a [*a, *a]\n")  # not even valid: ignored
    assert context_from_log(run).gamma is None


def test_doctor_on_a_folder_of_runs_names_them(
    sb3_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for seed in (1, 2):
        _zoo_folder(tmp_path / f"s{seed}", sb3_run)
    assert main(["doctor", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds 2 SB3 run folder(s) (s1/ppo/CartPole-v1_1, s2/ppo/CartPole-v1_1)" in err
    assert "or import them all (canary import" in err


def test_import_makes_one_run_of_a_folder_sb3_logged_in_several_formats(tmp_path: Path) -> None:
    """configure(folder, ["csv", "json", "log", "tensorboard"]) writes one run four ways into one folder."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.logger import configure

    from canary.commands.import_logs import discover

    folder = tmp_path / "run"
    logger = configure(str(folder), ["csv", "json", "log", "tensorboard"])
    for step in (100, 200):
        logger.record("rollout/ep_rew_mean", float(step))
        logger.dump(step)
    logger.close()
    assert [(s.kind, s.name) for s in discover(tmp_path)] == [("tensorboard", "run")]
