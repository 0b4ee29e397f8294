"""Leading signals that let a collapse be confirmed sooner, and falls that the crash test misses, on real logs of
the labelled set.

Each test replays a real run of bench/collapse_logs as `canary doctor` does (no config, the run's length from its
last step) and checks one leading signal: PPO's clip fraction, the gap between SAC's entropy and its target read
back from the alpha loss, and a sparse log's leading-indicator reference.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canary.logreaders import read_points
from rl.collapse import Alert, Monitor, RunContext
from rl.collapse import names as signal_names
from rl.collapse.detectors import AlphaCollapse, Board, LeadingShift

LOG_DIR = Path(__file__).resolve().parent.parent / "bench" / "collapse_logs"
QUICKSTART_LOG = Path(__file__).resolve().parent / "data" / "quickstart_cartpole_ppo.csv.gz"

pytestmark = pytest.mark.skipif(not (LOG_DIR / "MANIFEST.json").exists(), reason="the labelled set is absent")


def replay(name: str) -> Monitor:
    """A Monitor fed a labelled run (any of the set's formats) in the order `canary doctor` and ingest feed it."""
    entry = json.loads((LOG_DIR / "MANIFEST.json").read_text())["runs"][name]
    points = sorted(
        read_points(LOG_DIR / entry["file"]), key=lambda p: (p.step, signal_names.feed_order(p.key))
    )
    monitor = Monitor(RunContext(total_timesteps=max(p.step for p in points)))
    monitor.feed_many(points)
    return monitor


def of(alerts: list[Alert], signature: str) -> list[Alert]:
    return [a for a in alerts if a.signature == signature]


def test_the_clip_fraction_is_a_leading_signal_for_sb3_and_cleanrl_ppo() -> None:
    """Both PPO implementations log the share of samples the ratio clip cut; each name feeds the same signal."""
    for key in ("train/clip_fraction", "losses/clipfrac", "losses/clip_fraction"):
        signal = signal_names.signal_for(key)
        assert signal is not None
        assert signal.name == signal_names.CLIP_FRACTION


def test_a_ppo_crash_that_the_clip_fraction_shift_confirms_is_caught() -> None:
    """CartPole PPO given 20x the epochs at step 50,000: its updates overshoot (the clip fraction jumps), and the
    return's fall below half its progress, confirmed by that shift, is the crash. Before the clip fraction was read
    this run went unflagged (its return never held under a tenth of its progress for three points)."""
    hits = of(replay("sb3_ppo_cartpole_epochs_s14").alerts, "return_crash")
    assert hits
    first = hits[0]
    assert first.detected_step >= 50_000
    assert first.evidence["agreeing_shift"]["signal"] == signal_names.CLIP_FRACTION


def test_a_target_entropy_moved_nine_nats_is_caught_by_the_jump_of_the_read_back_gap() -> None:
    """CleanRL-style SAC on InvertedPendulum, target entropy -1 -> -10 at step 6,000 (one action dimension): the
    gap read back from (alpha, alpha loss) jumps by ~9 nats where no healthy run's moved 1.5. It was flagged at
    step 9,000 when a 10-nat jump was asked for; now within a few log points of the change."""
    hits = of(replay("cleanrl_sac_invpendulum_low_target_entropy_s42").alerts, "sac_entropy_collapse")
    assert hits
    assert 6_000 <= hits[0].detected_step <= 6_600
    assert hits[0].evidence["rule"] == "alpha falling while the entropy stays far above its target"


def test_the_largest_gap_jump_of_a_healthy_run_raises_no_entropy_alert() -> None:
    """The healthy run whose read-back gap moved most (1.5 nats: CleanRL-style SAC on Hopper with tau = 1 and a
    high learning rate, which recovered) stays clear of the entropy signature."""
    assert of(replay("cleanrl_sac_hopper_tau1_lr_s3").alerts, "sac_entropy_collapse") == []


def _first_alarm(gaps: list[float]) -> int | None:
    """Feed AlphaCollapse a steadily falling alpha with these read-back gaps (target - entropy), a point every 100
    steps, alpha before its loss as ingest orders them; the step of its first alarm."""
    ctx, det, board = RunContext(), AlphaCollapse("losses/alpha"), Board()
    for i, gap in enumerate(gaps):
        step = 100 * (i + 1)
        alpha = 0.2 * 0.97**i  # falling steadily, above GAP_ALPHA throughout
        if det.update(step, alpha, ctx, board) is not None:
            return step
        det.feed_gap(step, -alpha * gap, "alpha")
    return None


def test_a_gap_that_jumped_open_alarms_a_point_sooner_than_one_that_widened() -> None:
    """The jump is the evidence a longer hold waits for: a gap that jumped open and stays open with alpha falling
    alarms after K_JUMP points, one that widened step by step to the same width after K."""
    jumped = _first_alarm([-0.5] * 12 + [-9.0] * 6)
    widened = _first_alarm([-0.5] * 8 + [-0.5 - 1.0 * i for i in range(1, 10)] + [-9.0] * 6)
    assert jumped is not None
    assert widened is not None
    first_wide_jumped = 100 * 13 + 100  # read back at step 1,300, seen by the alpha point after it
    first_wide_widened = 100 * (8 + 3) + 100  # -3.5 at step 1,100 is the first gap past GAP_NATS
    assert jumped - first_wide_jumped == (AlphaCollapse.K_JUMP - 1) * 100
    assert widened - first_wide_widened == (AlphaCollapse.K - 1) * 100
    assert jumped - first_wide_jumped < widened - first_wide_widened


def test_a_gap_already_open_that_jumps_wider_alarms_at_the_jump() -> None:
    """Early in training the entropy sits far above its target while alpha falls from its initial value: the gap
    is wide but no alarm (alpha is neither low nor settled). A target moved then jumps the gap wider still, and
    that jump alarms as one that opened the gap does."""
    assert _first_alarm([-12.0] * 30) is None
    jumped = _first_alarm([-12.0] * 20 + [-74.0] * 6)
    assert jumped == 100 * 21 + 100  # read back at step 2,100, seen by the alpha point after it


def test_a_target_moved_while_the_gap_was_still_wide_is_caught_within_a_few_points() -> None:
    """CleanRL-style SAC on Pusher, target entropy -7 -> -70 at step 6,000: the read-back gap was 12 nats wide
    (alpha still falling from 1) when it jumped to 74. Read only as a gap that opened with a jump, it was flagged
    at 9,250, once alpha fell below 0.01 (the twenty-second batch's slowest find)."""
    hits = of(replay("cleanrl_sac_pusher_low_target_entropy_s214").alerts, "sac_entropy_collapse")
    assert hits
    assert 6_000 <= hits[0].detected_step <= 6_500
    assert hits[0].evidence["entropy_minus_target"] > 60


def test_an_alert_from_a_jumped_gap_begins_where_the_target_moved() -> None:
    """CleanRL-style SAC on Walker2d, target entropy -6 -> -60 at step 7,500. Alpha falls from 1 all through early
    training, so a walk back over its fall reached the run's first points: the alert said it began near step
    1,000, and a rollback to before that onset would throw away the whole run. It begins at the last alpha point
    logged before the loss point that showed the jump."""
    hits = of(replay("cleanrl_sac_walker2d_low_target_entropy_s231").alerts, "sac_entropy_collapse")
    assert hits
    assert 7_000 <= hits[0].onset_step <= 7_500 <= hits[0].detected_step


def test_a_state_that_kept_the_gaps_start_as_an_index_still_loads() -> None:
    """States saved before the gap's start was kept as a step held an index into the (trimmed) points; it is
    dropped on loading and the next wide gap starts afresh."""
    det = AlphaCollapse("train/ent_coef")
    old = {**det.state(), "gap_since": 5}
    old.pop("gap_step")
    old.pop("jump_step")
    loaded = AlphaCollapse.from_state(old)
    assert "gap_since" not in loaded.state()
    assert loaded.gap_step is None
    assert loaded.update(100, 0.5, RunContext(), Board()) is None


def test_a_sparse_logs_leading_reference_completes_within_the_share_of_the_run() -> None:
    """A PPO log with one point per 4,096-step rollout has 25 points in a 100k-step run: its reference is complete
    after REF_SHARE of the run (once it holds MIN_REF points), so a shift at mid-run can still be seen."""
    ctx = RunContext(total_timesteps=100_000)
    det, board = LeadingShift("train/approx_kl", signal_names.KL, log=True), Board()
    steps = list(range(4096, 100_000, 4096))
    for step in steps:
        value = 0.02 * (1.0 + 0.05 * ((step // 4096) % 3)) if step < 60_000 else 2.0
        det.update(step, value, ctx, board)
    assert det.centre is not None
    lead = board.leads.get("train/approx_kl")
    assert lead is not None
    assert 56_000 <= lead[1] < 64_000


def test_the_quickstarts_healthy_ppo_run_raises_no_alert_from_a_near_zero_clip_fraction() -> None:
    """The quickstart's PPO on CartPole (configs/cartpole_ppo.yaml, exported as CSV from its run): its clip
    fraction sits at 0 for many updates, so a reference scaled by its own level saw 0.07 as a shock, and a
    healthy dip of the return to half its progress was confirmed as a crash. A share's scale has a floor."""
    points = sorted(read_points(QUICKSTART_LOG), key=lambda p: (p.step, signal_names.feed_order(p.key)))
    monitor = Monitor(RunContext(algo="ppo", total_timesteps=max(p.step for p in points)))
    monitor.feed_many(points)
    learning = [a for a in monitor.alerts if a.signature != "throughput_drop"]
    assert learning == []
    lead = monitor.detectors["lead:losses/clip_fraction"]
    assert isinstance(lead, LeadingShift)
    assert lead.scale is not None
    assert lead.scale >= LeadingShift.SHARE_FLOOR[signal_names.CLIP_FRACTION]


def test_a_fall_that_stops_at_a_third_of_the_progress_and_stays_is_caught_by_its_length() -> None:
    """CartPole PPO at a 50x learning rate (SB3's own JSON writer, 100-episode means): the return fell from 422 to
    about 120, a quarter of its progress, and stayed there to the end; it never held under the crash test's tenth,
    so before the length rules it went unflagged. It slid there from its best without turning back, so the slide
    rule (a quarter of the run from the best) speaks before the stretch rule (a fifth of the run below 0.4); the
    alert names the rule and the stretch of the log that fired it."""
    hits = of(replay("sb3_ppo_cartpole_native_high_lr_s44").alerts, "return_crash")
    assert hits
    assert hits[0].evidence["retained_fraction"] < 0.4
    slide, stretch = hits[0].evidence["slide"], hits[0].evidence["stretch"]
    assert (slide is None) != (stretch is None)
    fired = slide or stretch
    assert fired["below"] == 0.4
    assert hits[0].detected_step - fired["since_step"] >= fired["share_of_run"] * 99_328
    assert hits[0].detected_step >= 80_000


def test_a_deep_dip_that_recovers_within_a_fifth_of_the_run_is_not_a_stretch() -> None:
    """Canary's own healthy CartPole PPO: its return sat near a quarter of its progress from 39% to 58% of the
    run and climbed back to its best; the stretch rule waits for a fifth of the run, the labelling rule's length
    of a fall, so it stays quiet."""
    alerts = replay("canary_ppo_cartpole_healthy_s5").alerts
    assert not [a for a in alerts if a.evidence.get("stretch") or a.evidence.get("slide")]


def test_a_slow_slide_that_never_turns_back_is_caught_once_it_has_lost_most_of_the_progress() -> None:
    """Pendulum PPO with its reward negated at step 50,000 (SB3's CSV writer, a point per 4,096 steps): the
    100-episode mean kept its best until 65k, then slid point after point from -236 to -1,060 by the end, a
    quarter of its progress. No point fell fast enough for a crash test; the slide rule follows the fall from
    where it began and alerts once it has lasted a quarter of the run and is below 0.4 of the progress."""
    hits = of(replay("sb3_ppo_pendulum_native_reward_flip_s43").alerts, "return_crash")
    assert hits
    slide = hits[0].evidence["slide"]
    assert slide is not None
    assert hits[0].evidence["retained_fraction"] < 0.4
    assert 60_000 <= slide["since_step"] <= 75_000
    assert hits[0].detected_step - slide["since_step"] >= 0.25 * 102_400
    assert hits[0].onset_step >= 50_000


def test_a_length_that_shortens_while_the_return_holds_is_not_a_fall() -> None:
    """Healthy Walker2d SAC (SB3's default keys): a few 436-step episodes set its best length, and from 48% of
    the run on its episodes stayed at 150-226 steps (37-50% of that progress) while its return kept 76% of its
    progress. The stretch rule called the length a fall; a length rule now asks the return to agree."""
    alerts = replay("sb3_sac_walker2d_healthy_s63").alerts
    assert of(alerts, "episode_length_crash") == []
    assert of(alerts, "return_crash") == []


def test_a_length_that_falls_with_its_return_is_still_caught_by_its_length() -> None:
    """InvertedPendulum SAC with its reward negated (SB3's own writer): length and return are the same series,
    both slid from 8,745 on and both are alerted by the slide rule."""
    alerts = replay("sb3_sac_invpendulum_native_reward_flip_s61").alerts
    for signature in ("episode_length_crash", "return_crash"):
        hits = of(alerts, signature)
        assert hits
        assert hits[0].evidence["slide"] is not None


def test_a_run_of_little_progress_is_judged_when_a_shock_agrees_with_its_drop() -> None:
    """LunarLanderContinuous SAC at a 50x learning rate from step 7,500 (SB3's default keys): its return had
    gained 150 over the untrained policy's -270, four noise scales, too little for the crash test to trust; as the
    learning rate rose alpha fell nine orders of magnitude (a leading shift) and the return fell below its
    untrained level. The shock and the drop together are the crash, alerted within a tenth of the run."""
    hits = of(replay("sb3_sac_lunarcont_high_lr_s71").alerts, "return_crash")
    assert hits
    first = hits[0]
    assert 7_500 <= first.detected_step <= 9_000
    assert first.evidence["agreeing_shift"]["signal"] == signal_names.ALPHA
    gain = first.evidence["best"] - first.evidence["base"]
    assert 3 * first.evidence["noise"] < gain < 6 * first.evidence["noise"]


def test_a_run_of_little_progress_that_falls_far_below_its_untrained_level_is_caught() -> None:
    """LunarLanderContinuous SAC with its reward negated at 7,500 (SB3's default keys): its return's progress
    before the onset was under five noise scales, so no crash test watched it, and no shock came with the fall.
    From 11,250 on its mean stayed below the untrained policy's -242 by more than the progress (to -1,170 at
    the end); after a fifth of the run the under rule alerts, a WARN, its onset where it left the untrained
    level, and the evidence names the rule."""
    hits = of(replay("sb3_sac_lunarcont_reward_flip_s72").alerts, "return_crash")
    assert hits
    first = hits[0]
    under = first.evidence["under"]
    assert under is not None
    assert under["below"] == -1.0
    assert first.severity == "warning"
    assert first.evidence["retained_fraction"] < -1.0
    assert first.detected_step - under["since_step"] >= 0.2 * 15_000
    assert 7_500 <= first.onset_step <= under["since_step"]


def test_a_healthy_run_of_little_progress_is_not_judged_by_its_noise() -> None:
    """The healthy runs whose returns spent the most points between three and six noise scales of progress
    (CleanRL InvertedPendulum 97 points, SB3 LunarLanderContinuous 29, Canary Pendulum 25, SB3 Pendulum with
    16-sample batches 24) dip there without a shock and without falling below their untrained level for long:
    the weaker arming raises no return alert on them."""
    for name in (
        "cleanrl_sac_invpendulum_healthy_s41",
        "sb3_sac_lunarcont_healthy_s1",
        "canary_sac_pendulum_healthy_s4",
        "sb3_sac_pendulum_noisy_batch16_s13",
    ):
        assert of(replay(name).alerts, "return_crash") == [], name


def test_a_length_that_grew_while_its_return_made_no_progress_is_not_judged_alone() -> None:
    """A healthy LunarLanderContinuous run (the fifteenth batch): one 1,000-step hovering episode set the best
    length, then the lander learned to land in under 300, while its return stayed within its noise (unarmed).
    The length rules take a logged return that has not progressed as one that holds; the same lengths with no
    return logged at all are still judged by their length."""
    name = "cleanrl_sac_lunarcont_healthy_s121"
    assert of(replay(name).alerts, "episode_length_crash") == []
    entry = json.loads((LOG_DIR / "MANIFEST.json").read_text())["runs"][name]

    def is_return(key: str) -> bool:
        signal = signal_names.signal_for(key)
        return signal is not None and signal.name == signal_names.RETURN

    points = sorted(
        (p for p in read_points(LOG_DIR / entry["file"]) if not is_return(p.key)),
        key=lambda p: (p.step, signal_names.feed_order(p.key)),
    )
    without_return = Monitor(RunContext(total_timesteps=max(p.step for p in points)))
    without_return.feed_many(points)
    assert [a.severity for a in of(without_return.alerts, "episode_length_crash")] == ["warning"]
