"""The labelled set of real training logs: every file reads, and the detectors keep finding what they found."""

from __future__ import annotations

import importlib.util
import itertools
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
LOG_DIR = ROOT / "bench" / "collapse_logs"
MANIFEST = (
    json.loads((LOG_DIR / "MANIFEST.json").read_text())["runs"]
    if (LOG_DIR / "MANIFEST.json").exists()
    else {}
)


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


def _bench() -> ModuleType:
    return _load("bench_collapse")


pytestmark = pytest.mark.skipif(not MANIFEST, reason="the labelled log set is not present")


def test_manifest_describes_every_file_with_its_label_and_command() -> None:
    for name, entry in MANIFEST.items():
        assert (LOG_DIR / entry["file"]).exists(), name
        assert entry["label"] in ("healthy", "collapse", "excluded")
        assert entry["command"].endswith(f"--only {name}")
        if entry["label"] == "collapse":
            assert entry["signatures"]
            assert entry["onset_step"] is not None
        elif entry["label"] == "excluded":
            assert entry["note"], name  # why it is left out
        else:
            assert entry["onset_step"] is None
            assert not entry["signatures"]


def test_every_label_agrees_with_what_its_log_shows() -> None:
    """A collapse label names what the intervention did, checked against the log by one fixed rule."""
    maker = _load("make_collapse_logs")
    splits = _load("bench_collapse").SPLITS
    for name, entry in MANIFEST.items():
        if entry["label"] == "excluded":
            continue
        seen = maker.outcome(entry, LOG_DIR)
        # a signature the rule cannot check from the log (non-finite, throughput) is None, not False
        assert all(v is not False for v in seen["labelled"].values()), (name, seen)
        if entry["label"] == "healthy":
            assert seen["return_retained"] is None or seen["return_retained"] >= 0.5, (name, seen)
        assert entry["split"] in splits, name  # a batch the benchmark's table shows


def test_a_return_that_never_left_its_noise_has_no_progress_to_lose() -> None:
    """The labelling rule's progress test, on the two runs whose returns never rose above their noise before the
    onset: every dip below their start counted as a collapse before it (a stretch below a quarter of a
    "progress" set by noise), though one ended far above its start."""
    maker = _load("make_collapse_logs")
    for name in ("cleanrl_sac_halfcheetah_high_lr_s81", "sb3_sac_halfcheetah_lr_transient_s91"):
        seen = maker.outcome(MANIFEST[name], LOG_DIR)
        assert seen["return_retained"] is None, (name, seen)
        assert seen["return_low_stretch"] == 0.0, (name, seen)
    # the run with the least progress against its noise (2.1 noise scales) that the rule still calls a collapse
    seen = maker.outcome(MANIFEST["canary_sac_pendulum_resume_tau1_s5"], LOG_DIR)
    assert seen["labelled"]["return_crash"], seen


def test_first_scores_are_data_about_batches_of_the_set() -> None:
    """Each held-out batch's first score is kept as figures (FIRST_SCORES.json), not prose, and adds up."""
    scores = _load("make_collapse_logs").first_scores()
    batches = {entry["split"] for entry in MANIFEST.values()}
    for s in scores:
        assert s["batch"] in batches
        found, collapses = s["canary"]["recall"]
        alarms, healthy = s["canary"]["false_alarms"]
        assert 0 <= found <= collapses
        assert 0 <= alarms <= healthy
        in_batch = [e for e in MANIFEST.values() if e["split"] == s["batch"]]
        scored = [e for e in in_batch if e["label"] != "excluded"]
        # a batch's first score counted every run it had then; runs are never dropped from the set afterwards
        assert collapses + healthy <= len(scored), s["batch"]
        assert s["runs"] <= len(in_batch), s["batch"]
        again = s.get("relabelled")
        # a labelling-rule fix moves runs between collapse and healthy, never in or out of the batch
        if again:
            found, collapses_now = again["canary"]["recall"]
            _, healthy_now = again["canary"]["false_alarms"]
            assert collapses_now == sum(e["label"] == "collapse" for e in scored), s["batch"]
            assert collapses_now + healthy_now == collapses + healthy, s["batch"]
            assert 0 <= found <= collapses_now


def test_the_set_is_small() -> None:
    """Twenty-four batches and their manifest come to 8.4 MB compressed; a few MB is what a clone should carry."""
    total = sum(f.stat().st_size for f in LOG_DIR.rglob("*") if f.is_file())
    assert total < 9 * 1024 * 1024


def test_canary_beats_the_baseline_on_the_labelled_set() -> None:
    bench = _bench()
    results = bench.replay_all(MANIFEST)
    canary = bench.score(results["canary"])["overall"]
    baseline = bench.score(results["baseline"])["overall"]
    assert canary["recall"] >= baseline["recall"]
    assert canary["false_alarm_rate"] <= baseline["false_alarm_rate"]
    assert canary["false_alarm_rate_critical"] <= 0.1
    assert canary["recall"] >= 0.8
    paired = bench.paired_delays(results["canary"], results["baseline"])
    assert paired["first_median_delay_pct"] <= paired["second_median_delay_pct"]  # over the runs both find


def test_a_transient_intervention_ends_where_its_spec_says() -> None:
    """A hard negative's learning rate (params["until"]) is back to the spec's own after its end: the logged
    train/learning_rate holds the raised value only between the onset and the end, two logs late at most."""
    bench = _bench()
    checked = 0
    for entry in MANIFEST.values():
        iv = entry["intervention"]
        if not iv or iv["kind"] != "lr" or "until" not in iv["params"]:
            continue
        points, _ = bench._load(entry)
        logged = sorted((p.step, p.value) for p in points if p.key == "train/learning_rate")
        assert logged, entry["name"]
        assert logged[-1][1] == entry["hparams"]["learning_rate"], entry["name"]
        if not any(iv["at_step"] <= s <= iv["params"]["until"] for s, _ in logged):
            continue  # SB3's own SAC writer dumps every 4 episodes: none fell inside this window
        raised = [s for s, v in logged if v == iv["params"]["value"]]
        assert raised, entry["name"]
        spacing = max(b[0] - a[0] for a, b in itertools.pairwise(logged))
        # SB3's PPO logs the learning rate of the update before each dump: two log intervals late at most
        assert iv["at_step"] <= raised[0] <= iv["at_step"] + 2 * spacing
        assert iv["params"]["until"] <= raised[-1] + spacing
        assert raised[-1] <= iv["params"]["until"] + 2 * spacing
        checked += 1
    assert checked >= 3
