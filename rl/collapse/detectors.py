"""The collapse detectors: small incremental state machines over one metric series each.

Every detector is scale-free: it compares a series with the run's own statistics (its best, its settled level,
a robust noise scale from the median absolute deviation), so one setting fits Pendulum and ManiSkill alike. Each
waits for a warm-up and asks a condition to persist before it reports, and reports the onset as the last point
before the change, not the point where it was noticed. State is plain JSON (lists, numbers, None) so the server
can persist it between ingest batches.
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

from rl.collapse import alerts as sig
from rl.collapse import names

HISTORY = 256  # points kept per series: enough to place an onset, bounded so state stays small
SMOOTH = 3  # a running median of 3 ignores a single outlier point
LAG = 10  # points between a series and the reference level it is compared with
MIN_REFERENCE = 10  # points a reference level needs before it is trusted


@dataclass
class RunContext:
    """What is known about the run before any point arrives; every field is optional."""

    algo: str | None = None  # "sac" | "ppo"
    action_dim: int | None = None
    discrete: bool | None = None
    target_entropy: float | None = None
    gamma: float | None = None
    total_timesteps: int | None = None
    learning_starts: int | None = None
    terminates_on_failure: bool | None = None  # episodes end early when the agent fails (Hopper, CartPole)
    disabled: list[str] = field(default_factory=list)

    def warmup_step(self) -> int:
        """No learning alarm before this step: the longer of learning_starts and 5% of the run."""
        frac = int(0.05 * self.total_timesteps) if self.total_timesteps else 0
        return max(self.learning_starts or 0, frac)

    def agreement_steps(self) -> int | None:
        """How far apart a leading indicator and a performance drop may be and still count as one event.

        10% of the run (the reference's recommendation for leading + performance agreement); None when the
        run's length is unknown, and the caller falls back to a count of log points.
        """
        return int(0.1 * self.total_timesteps) if self.total_timesteps else None

    def cooldown_steps(self) -> int:
        """Steps after an alert before the same signature may alert again (5% of the run)."""
        return int(0.05 * self.total_timesteps) if self.total_timesteps else 0

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of the context."""
        return asdict(self)

    @classmethod
    def from_logged_config(cls, config: Any) -> RunContext:
        """What a config logged beside a run says (an SDK run's, the SB3 callback's, an import's hyperparameters).

        Reads `algo` (sac | ppo), `total_timesteps` and `gamma` from the top level, from the algorithm's own
        section (`config["sac"]["gamma"]`, as the SB3 callback writes it) or from `hparams` (a TensorBoard
        log's); whatever is missing or malformed stays unknown. `canary doctor`, `canary import` and ingest all
        build the context of a run they did not train this way, so they diagnose it alike.
        """
        if not isinstance(config, dict):
            return cls()
        raw_hparams, raw_algo = config.get("hparams"), config.get("algo")
        hparams: dict[str, Any] = raw_hparams if isinstance(raw_hparams, dict) else {}
        algo = raw_algo.lower() if isinstance(raw_algo, str) and raw_algo.lower() in ("sac", "ppo") else None
        raw_section = config.get(algo) if algo else None
        section: dict[str, Any] = raw_section if isinstance(raw_section, dict) else {}

        def pick(name: str) -> Any:
            for place in (config, section, hparams):
                if name in place:
                    return place[name]
            return None

        total = pick("total_timesteps")
        total = total if isinstance(total, int) and not isinstance(total, bool) and total > 0 else None
        gamma = pick("gamma")
        ok = isinstance(gamma, int | float) and not isinstance(gamma, bool) and 0.0 <= float(gamma) < 1.0
        return cls(algo=algo, total_timesteps=total, gamma=float(gamma) if ok else None)

    @classmethod
    def from_run_config(
        cls, config: Any, *, action_dim: int | None = None, discrete: bool | None = None
    ) -> RunContext:
        """The context a server or trainer knows from a `rl.config.RunConfig` (plus the env's action space)."""
        algo_cfg = config.algo_config
        return cls(
            algo=config.algo,
            action_dim=action_dim,
            discrete=discrete,
            target_entropy=getattr(algo_cfg, "target_entropy", None)
            if getattr(algo_cfg, "autotune", True)
            else None,
            gamma=algo_cfg.gamma,
            total_timesteps=config.total_timesteps,
            learning_starts=getattr(algo_cfg, "learning_starts", None),
            # a fixed-horizon ManiSkill run never ends early, so episode length says nothing there
            terminates_on_failure=False if config.env.ignore_terminations else None,
            disabled=list(config.collapse.disabled),
        )


@dataclass
class Finding:
    """A detector's verdict on its latest point, when the condition holds."""

    severity: sig.Severity
    onset_step: int
    evidence: dict[str, Any]


@dataclass
class Board:
    """What detectors share about the run: how far performance is below its best, the per-step reward scale."""

    perf_ratio: dict[str, float] = field(
        default_factory=dict
    )  # per return/success key: retained fraction of best
    crashed: dict[str, bool] = field(default_factory=dict)  # per return/success key: a crash is holding
    # per return/success key: past its warm-up with its progress within the noise's reach (DropFromBest.unarmed),
    # so the length rules tell "no return logged" from "a return logged that has not progressed"
    unarmed: dict[str, bool] = field(default_factory=dict)
    latest: dict[str, float] = field(default_factory=dict)  # per canonical signal and source: latest value
    reward_per_step: float | None = None  # largest |return| / length seen
    # per leading-indicator key: [signal, onset_step, detected_step, direction (+1/-1), z, active (1/0)]
    leads: dict[str, list[Any]] = field(default_factory=dict)
    max_abs_return: float | None = None  # largest |return| seen
    # [step, entropy - target] read back from the latest alpha-loss point (names.ALPHA_LOSS_FORM), if any
    target_gap: list[float] | None = None

    def q_bound(self, gamma: float | None) -> float | None:
        """The largest |Q| the logged rewards allow, or None before a return and an episode length were seen.

        max(r / (1 - gamma), max |return|), r the per-step reward scale (largest |return| / length): a critic's
        value is a discounted sum of rewards, so it cannot exceed r / (1 - gamma) where rewards are spread over
        the episode, nor (much) the largest return where they come at once (a sparse or terminal reward, which
        r, an average per step, understates). gamma is DEFAULT_GAMMA where nothing says otherwise.
        """
        if self.reward_per_step is None:
            return None
        g = gamma if gamma is not None and 0.0 <= gamma < 1.0 else names.DEFAULT_GAMMA
        return max(self.reward_per_step / (1.0 - g), self.max_abs_return or 0.0)

    def performance(self) -> float | None:
        """The worst retained fraction of best performance over the performance series, or None if unknown."""
        return min(self.perf_ratio.values()) if self.perf_ratio else None

    def performance_unarmed(self) -> bool:
        """Whether a return or success series is logged, past its warm-up, and has not progressed beyond its noise."""
        return any(self.unarmed.values())

    def performance_crashed(self) -> bool:
        """Whether any return or success crash is holding."""
        return any(self.crashed.values())

    def fresh_leads(
        self, since: int, *, signals: tuple[str, ...] | None = None, direction: int | None = None
    ) -> list[list[Any]]:
        """Leading-indicator shifts detected at or after `since` (optionally of some signals or one direction)."""
        return [
            lead
            for lead in self.leads.values()
            if lead[2] >= since
            and (signals is None or lead[0] in signals)
            and (direction is None or lead[3] == direction)
        ]


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    n = len(ordered)
    mid = n // 2
    return ordered[mid] if n % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def _mad_scale(values: list[float], centre: float | None = None) -> float:
    """A robust standard deviation: 1.4826 x the median absolute deviation (from `centre`, their median, where
    the caller has it already)."""
    if len(values) < 2:
        return 0.0
    m = _median(values) if centre is None else centre
    return 1.4826 * _median([abs(v - m) for v in values])


def _change_noise(pts: list[list[float]]) -> float:
    """A series' point-to-point noise: the robust spread of its changes between successive points, over sqrt 2.

    A windowed mean logged more often than episodes end repeats itself; repeats say nothing of noise, so the
    changes are those between distinct successive values. The same figure as _mad_scale over those changes."""
    return _noise_of_changes(_sorted_changes(pts))


def _sorted_changes(pts: list[list[float]]) -> list[float]:
    """The changes between a series' distinct successive values, sorted."""
    return sorted(b[1] - a[1] for a, b in itertools.pairwise(pts) if b[1] != a[1])


def _noise_of_changes(ordered: list[float]) -> float:
    """`_change_noise` from the changes already sorted (DropFromBest keeps them so as its points come and go)."""
    k = len(ordered)
    if k < 2:
        return 0.0
    mid = k // 2
    centre = ordered[mid] if k % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])
    # |change - centre| falls, then rises, along the sorted changes: two runs, which sorted() merges in one pass
    deviations = sorted([abs(c - centre) for c in ordered])
    mad = deviations[mid] if k % 2 else 0.5 * (deviations[mid - 1] + deviations[mid])
    return 1.4826 * mad / math.sqrt(2)


def _agreement_window(det: Detector, step: int, ctx: RunContext) -> int:
    """Steps within which a leading shift and this detector's condition count as one event."""
    window = ctx.agreement_steps()
    if window is None:  # run length unknown: 30 of this series' log points
        spacing = (step - int(det.pts[0][0])) // max(1, len(det.pts) - 1) if det.pts else 1
        window = 30 * max(1, spacing)
    return window


def _r(x: float | None) -> float | None:
    return None if x is None else float(f"{x:.6g}")


class Detector:
    """Base class: one series in, a Finding out while the condition holds."""

    kind: ClassVar[str] = ""
    signature: str = ""

    def __init__(self, key: str) -> None:
        self.key = key
        self.pts: list[list[float]] = []  # [step, value] pairs, the last HISTORY of them
        self.run_count = 0  # consecutive points the condition has held
        self.run_since: int | None = None  # step of the first of them

    def _push(self, step: int, value: float) -> None:
        self.pts.append([step, value])
        if len(self.pts) > HISTORY:
            del self.pts[: len(self.pts) - HISTORY]

    def _values(self) -> list[float]:
        return [p[1] for p in self.pts]

    def _smoothed(self) -> float:
        pts = self.pts
        if SMOOTH == 3 and len(pts) >= 3:  # the running median of 3 without building and sorting a list
            a, b, c = pts[-3][1], pts[-2][1], pts[-1][1]
            return max(min(a, b), min(max(a, b), c))
        return _median([p[1] for p in pts[-SMOOTH:]])

    def _hold(self, cond: bool, step: int) -> None:
        if cond:
            if self.run_count == 0:
                self.run_since = step
            self.run_count += 1
        else:
            self.run_count = 0
            self.run_since = None

    def _held(self, k: int, ctx: RunContext, step: int) -> bool:
        """Whether the condition has held for k consecutive log points (persistence is counted in points: a
        fraction of the run made a 100k-step PPO run wait 4 log points where a 10k-step SAC run waited 1)."""
        return self.run_count >= k and self.run_since is not None

    def _step_before_run(self) -> int:
        """The last point before the current run of the condition began."""
        assert self.run_since is not None
        before = [int(p[0]) for p in self.pts if p[0] < self.run_since]
        return before[-1] if before else int(self.run_since)

    def _last_step_where(self, pred: Any, *, before: int) -> int | None:
        for s, v in reversed(self.pts):
            if s < before and pred(v):
                return int(s)
        return None

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        """Take one finite point (in step order) and say whether the condition holds now."""
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        """The detector's state as plain JSON (attributes named with a leading underscore are derived: not saved)."""
        return {"kind": self.kind, **{k: v for k, v in self.__dict__.items() if k[0] != "_"}}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Detector:
        """Rebuild a detector from `state()`."""
        body = dict(state)
        body.pop("kind", None)
        obj = cls.__new__(cls)
        obj.__dict__.update(body)
        return obj


def _length_rule(
    fired: list[int] | None, below: float, share: float, ctx: RunContext
) -> dict[str, Any] | None:
    """The evidence of a length rule (stretch or slide) that raised a crash: where its stretch began, how long."""
    if fired is None:
        return None
    return {
        "below": below,
        "since_step": fired[0],
        "points": fired[1],
        "share_of_run": share,
        "run_steps_from": "run config" if ctx.total_timesteps else "steps so far",
    }


def _run_below(r: float, below: float, count: int, since: int | None, step: int) -> tuple[int, int | None]:
    """One point more of a run of points below `below`: (points in the run, step of its first; 0 when it broke)."""
    if r >= below:
        return 0, since
    return count + 1, step if count == 0 else since


def _lasted(since: int | None, points: int, least: int, share: float, step: int, ctx: RunContext) -> bool:
    """Whether a condition that has held for `points` points since `since` (at least `least`) spans `share` of the
    run (of its steps so far where its length is unknown): the stretch, slide and under rules' test of a fall that
    lasts, not a dip."""
    if points < least or since is None:
        return False
    horizon = ctx.total_timesteps or step
    return step - since >= share * horizon


class DropFromBest(Detector):
    """Return, success or episode-length crash: far below the run's own best, and staying there.

    The retained fraction r = (level - base) / (best - base) compares the smoothed level with the best level
    the run reached since warm-up and the level of the untrained policy (the median of the points logged during
    warm-up; a best set by the random warm-up policy is not progress). A training return or length is logged when
    an episode ends and scores the policy that played it, so for those (lag_source) the warm-up lasts one
    episode length longer (the latest logged one): an episode that ends within it began under the warm-up
    policy. WARN when r < 0.1 for K = 3 points, and
    CRITICAL when it has stayed there for CRITICAL_K = 6, once the run has made real progress (best - base > 6
    robust noise scales). Healthy PPO runs dip to a third of their progress, some to an eighth, and recover
    (measured on the labelled set's 32 healthy runs: a quarter, the first setting, alarmed on 6 of them); a
    collapse loses nearly all of it, back to the untrained policy's level, so "far below" is under a tenth.
    Once alarmed, the crash holds until the run is back above half its progress for K points, so a collapsed
    run that bounces alerts once.

    A fall that stops short of a tenth and stays is caught by its length instead (the stretch rule): below
    STRETCH_BELOW of the progress for K points spanning at least STRETCH_SHARE of the run (of its steps so far
    where its length is unknown), a WARN. The labelling rule calls a run collapsed whose performance ends below
    half its progress; PPO runs given a 50x learning rate or a negated reward fell to a third of theirs and
    stayed, never reaching the crash test's tenth, while the healthy runs' dips below that level were short.
    A slow slide is caught by its length too (the slide rule): a level that has not risen above its lowest
    point by more than the noise for SLIDE_SHARE of the run, 2 K points or more, and is now below SLIDE_BELOW
    of the progress, a WARN. A 100-episode mean that slides from its best for a third of the run (a reward
    negated under PPO) takes too long to fall below a tenth; a healthy dip turns back within it. For an
    episode length both rules also ask the return to have lost half its progress where a return is logged.

    Agreement confirms sooner: when a leading indicator shifted suddenly (LeadingShift: the critic's loss or
    values, alpha, the entropy or KL jumped) within the agreement window, a drop below half the progress for
    K_AGREE points is a WARN, and below a quarter a CRITICAL. Two independent signals that move together are
    stronger evidence than one that moved further, and the leading one says where the change began, so the
    onset is placed at its shift. Healthy dips to half the progress come without such a shock.

    A run whose progress is within the noise's reach (between AGREE_GAIN_NOISE and MIN_GAIN_NOISE noise scales:
    LunarLanderContinuous SAC over its first 7,500 steps, a hundred-episode mean of a few dozen episodes) is
    watched too, but a crash, a stretch or a slide of it alone could be noise: there only a drop that a shock
    agrees with counts (alpha fell nine orders of magnitude as its return fell), or a level that has stayed
    below the untrained policy's by more than the whole progress (r < UNDER_BELOW) for STRETCH_SHARE of the run
    (the under rule, a WARN whose onset is where the level went below the untrained one).
    """

    kind = "drop_from_best"
    lag_source: str | None = None  # default for states saved before the episode lag existed
    WARN_BELOW = 0.1
    CRITICAL_BELOW = 0.1
    RECOVERED_ABOVE = 0.5
    K = 3
    CRITICAL_K = 6
    NOISE_EVERY = 4
    # defaults for states saved before these fields existed (from_state fills only what was saved)
    half_count = 0
    half_since: int | None = None
    lead: list[Any] | None = None
    noise: float | None = None
    AGREE_WARN_BELOW = 0.5
    STRETCH_BELOW = 0.4
    STRETCH_SHARE = 0.2
    low_count = 0  # consecutive points below STRETCH_BELOW (defaults for states saved before the rule)
    low_since: int | None = None
    stretch_fired: list[int] | None = None  # [since step, points] of the stretch that raised this episode
    SLIDE_BELOW = 0.4
    SLIDE_SHARE = 0.25
    SLIDE_RISE = 1.0  # a rise of this many noise scales above the slide's lowest level ends it
    # the current slide: no rise above its lowest level by more than the noise since slide_since
    slide_since: int | None = None
    slide_low: float | None = None
    slide_points = 0
    slide_fired: list[int] | None = None  # [since step, points] of the slide that raised this episode
    AGREE_CRITICAL_BELOW = 0.25
    K_AGREE = 2
    # Progress must exceed the range that noise alone reaches over a few hundred points (about 6 sigma).
    MIN_GAIN_NOISE = 6.0
    AGREE_GAIN_NOISE = 3.0
    UNDER_BELOW = -1.0  # a run of little progress: below its untrained level by more than that progress
    under_count = 0  # consecutive points below UNDER_BELOW (defaults for states saved before the rule)
    under_since: int | None = None
    under_fired: list[int] | None = None  # [since step, points] of the under stretch that raised this episode

    # derived from pts, never saved: the changes between its distinct successive values, sorted (the noise's input)
    _changes: list[float] | None = None

    def _push(self, step: int, value: float) -> None:
        pts = self.pts
        changes = self._changes
        if changes is None:
            changes = self._changes = _sorted_changes(pts)
        if pts and value != pts[-1][1]:
            bisect.insort(changes, value - pts[-1][1])
        pts.append([step, value])
        extra = len(pts) - HISTORY
        if extra > 0:
            for a, b in itertools.pairwise(pts[: extra + 1]):
                if b[1] != a[1]:
                    del changes[bisect.bisect_left(changes, b[1] - a[1])]
            del pts[:extra]

    def __init__(
        self,
        key: str,
        signature: str,
        *,
        floor: float | None = None,
        min_gain: float = 0.0,
        min_growth_ratio: float | None = None,
        lag_source: str | None = None,
    ) -> None:
        super().__init__(key)
        self.signature = signature
        self.lag_source = lag_source  # the source whose episode length delays the end of warm-up, if any
        self.floor = floor  # a known natural base (0 for a success rate)
        self.min_gain = min_gain  # the smallest best - base that counts as progress
        self.min_growth_ratio = min_growth_ratio  # episode lengths: best must be this many times the base
        self.n = 0
        self.warmup: list[float] = []  # values logged before the warm-up step
        self.best: float | None = None
        self.best_step: int | None = None
        self.base: float | None = None
        self.ratio: float | None = None
        self.crit_count = 0
        self.alarmed = False
        self.recover_count = 0
        self.half_count = 0  # consecutive points below AGREE_WARN_BELOW
        self.half_since: int | None = None
        self.low_count = 0  # consecutive points below STRETCH_BELOW
        self.low_since: int | None = None
        self.stretch_fired: list[int] | None = None  # the stretch that raised this episode, if one did
        self.slide_fired: list[int] | None = None  # the slide that raised this episode, if one did
        self.under_count = 0  # consecutive points below UNDER_BELOW
        self.under_since: int | None = None
        self.under_fired: list[int] | None = None  # the under stretch that raised this episode, if one did
        self.lead: list[Any] | None = None  # the leading shift that confirmed this episode, if one did
        self.noise: float | None = None

    def _agreeing_lead(self, step: int, ctx: RunContext, board: Board) -> list[Any] | None:
        """The latest leading shift detected within the agreement window before `step`, if any."""
        leads = board.fresh_leads(step - _agreement_window(self, step, ctx))
        return max(leads, key=lambda lead: lead[2]) if leads else None

    def _return_holds(self, board: Board) -> bool:
        """For an episode length: whether the run's return keeps half its progress (or more) meanwhile.

        A length rule waits a fifth of the run and asks no shock, so for a length it also asks the return to
        agree: locomotion runs' episodes shorten while the return holds (a few long early episodes set a best
        that a faster gait never matches), and a run whose return holds has not collapsed by its length alone.
        Where a return is logged but has not progressed beyond its noise, a length that grew meanwhile was not
        progress either (a LunarLanderContinuous lander hovering for 1,000 steps before it learned to land in
        300; the fifteenth held-out batch's false alarm), so it holds too. Where no return is logged, or for the
        return itself, nothing is asked.
        """
        if self.signature != sig.EPISODE_LENGTH_CRASH:
            return False
        perf = board.performance()
        if perf is None:
            return board.performance_unarmed()
        return perf >= self.AGREE_WARN_BELOW

    def unarmed(self) -> bool:
        """Past its warm-up (a base and 2 SMOOTH points) with its progress not beyond the noise's reach."""
        return self.ratio is None and self.base is not None and self.n >= 2 * SMOOTH

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        self.n += 1
        if self.base is None:  # fixed at the first point after warm-up: the lag is asked only until then
            lag = board.latest.get(f"{names.EPISODE_LEN}:{self.lag_source}", 0.0) if self.lag_source else 0.0
            if step < ctx.warmup_step() + lag:
                self.warmup.append(value)
                return None
        if self.base is None:
            if self.floor is not None:
                self.base = self.floor
            elif self.warmup:
                self.base = _median(self.warmup[-HISTORY:])
            elif self.n >= SMOOTH:
                self.base = self._smoothed()
            else:
                return None
        s = self._smoothed()
        if self.best is None or s > self.best:
            self.best, self.best_step = s, step
        if self.noise is None or self.n % self.NOISE_EVERY == 0:
            # The noise scale over the whole history moves slowly: refreshing it every few points is enough.
            assert self._changes is not None  # kept by _push, which this point went through
            self.noise = _noise_of_changes(self._changes)
        noise = self.noise
        if self.slide_low is None or s > self.slide_low + self.SLIDE_RISE * noise:
            self.slide_since, self.slide_low, self.slide_points = step, s, 0
        self.slide_low, self.slide_points = min(self.slide_low, s), self.slide_points + 1
        gain = self.best - self.base
        grown = self.min_growth_ratio is None or (
            self.base > 0 and self.best >= self.min_growth_ratio * self.base
        )
        floor = max(self.min_gain, 1e-12)
        strong = gain > max(self.MIN_GAIN_NOISE * noise, floor)
        armed = self.n >= 2 * SMOOTH and (strong or gain > max(self.AGREE_GAIN_NOISE * noise, floor))
        if not (armed and grown):
            self.ratio = None
            self.alarmed = False
            self._hold(False, step)
            return None
        r = (s - self.base) / gain
        self.ratio = r
        self.crit_count = self.crit_count + 1 if r < self.CRITICAL_BELOW else 0
        self.half_count, self.half_since = _run_below(
            r, self.AGREE_WARN_BELOW, self.half_count, self.half_since, step
        )
        self.low_count, self.low_since = _run_below(
            r, self.STRETCH_BELOW, self.low_count, self.low_since, step
        )
        self.under_count, self.under_since = _run_below(
            r, self.UNDER_BELOW, self.under_count, self.under_since, step
        )
        if self.alarmed:
            self.recover_count = self.recover_count + 1 if r >= self.RECOVERED_ABOVE else 0
            if self.recover_count >= self.K:
                self.alarmed, self.recover_count, self.lead = False, 0, None
                self.stretch_fired = self.slide_fired = self.under_fired = None
                self._hold(False, step)
                return None
            self._hold(r < self.WARN_BELOW, step)
        else:
            self._hold(r < self.WARN_BELOW, step)
            lead = self._agreeing_lead(step, ctx, board) if self.half_count >= self.K_AGREE else None
            held_return = self._return_holds(board)
            stretched = (
                _lasted(self.low_since, self.low_count, self.K, self.STRETCH_SHARE, step, ctx)
                and not held_return
            )
            slid = (
                r < self.SLIDE_BELOW
                and _lasted(self.slide_since, self.slide_points, 2 * self.K, self.SLIDE_SHARE, step, ctx)
                and not held_return
            )
            under = False
            if not strong:
                # Progress within the noise's reach (under MIN_GAIN_NOISE noise scales): a crash, a stretch or
                # a slide could be noise, so only a drop a shock agrees with counts, or a level that has stayed
                # below the untrained policy's by more than the whole progress (the under rule).
                under = (
                    _lasted(self.under_since, self.under_count, self.K, self.STRETCH_SHARE, step, ctx)
                    and not held_return
                )
                if lead is None and not under:
                    return None
                stretched = slid = False
            elif not self._held(self.K, ctx, step) and lead is None and not stretched and not slid:
                return None
            self.alarmed, self.recover_count, self.lead = True, 0, lead
            by_length = (not self._held(self.K, ctx, step) or not strong) and lead is None
            self.stretch_fired = (
                [int(self.low_since or step), self.low_count] if by_length and stretched else None
            )
            self.slide_fired = (
                [int(self.slide_since or step), self.slide_points]
                if by_length and slid and not stretched
                else None
            )
            self.under_fired = (
                [int(self.under_since or step), self.under_count] if by_length and under else None
            )
        top = self.base + 0.8 * gain
        since = self.run_since if self.run_since is not None else self.half_since
        if self.stretch_fired is not None and self.run_since is None:
            since = self.stretch_fired[0]
        if self.under_fired is not None:
            # the onset is where the level went below the untrained one, not where it left its best
            since, top = self.under_fired[0], self.base
        assert since is not None
        onset = self._last_step_where(lambda v: v >= top, before=since)
        if onset is None:
            before = [int(p[0]) for p in self.pts if p[0] < since]
            onset = before[-1] if before else since
        if self.lead is not None:
            onset = min(onset, int(self.lead[1]))
        critical = (strong and self.crit_count >= self.CRITICAL_K) or (
            self.lead is not None and r < self.AGREE_CRITICAL_BELOW and self.run_count >= self.K_AGREE
        )
        severity: sig.Severity = "critical" if critical else "warning"
        return Finding(
            severity,
            onset,
            {
                "metric": self.key,
                "level": _r(s),
                "best": _r(self.best),
                "best_step": self.best_step,
                "base": _r(self.base),
                "retained_fraction": _r(r),
                "warn_below": self.WARN_BELOW,
                "critical_below": self.CRITICAL_BELOW,
                "critical_after_points": self.CRITICAL_K,
                "points_below": self.run_count,
                "stretch": _length_rule(self.stretch_fired, self.STRETCH_BELOW, self.STRETCH_SHARE, ctx),
                "slide": _length_rule(self.slide_fired, self.SLIDE_BELOW, self.SLIDE_SHARE, ctx),
                "under": _length_rule(self.under_fired, self.UNDER_BELOW, self.STRETCH_SHARE, ctx),
                "noise": _r(noise),
                "agreeing_shift": None
                if self.lead is None
                else {"signal": self.lead[0], "onset_step": self.lead[1], "detected_step": self.lead[2]},
            },
        )


class ThroughputDrop(Detector):
    """Throughput below half the median of the previous 10 healthy readings for 3 points and 1% of the run.

    A cumulative rate (steps since the start / seconds since the start, as SB3's time/fps and CleanRL's
    charts/SPS are) is turned back into a current one over the last SPAN of the elapsed time, not between two
    neighbouring points: those loggers round to whole steps per second, and between neighbours a rounding of
    1,000 to 1,050 reads as a current rate swinging by half. A flat cumulative rate is a steady current one.
    """

    kind = "throughput_drop"
    signature = sig.THROUGHPUT_DROP
    WARN_BELOW = 0.5
    CRITICAL_BELOW = 0.2
    K = 3
    WINDOW = 10
    SPAN = 0.2  # of the elapsed time: the stretch a cumulative rate is differenced over
    elapsed_at: list[list[float]] | None = None  # default for states saved before the span rule existed

    def __init__(self, key: str, *, cumulative: bool) -> None:
        super().__init__(key)
        self.cumulative = cumulative
        self.prev: list[float] | None = None  # [step, elapsed seconds] of the latest cumulative reading
        self.elapsed_at: list[list[float]] | None = []  # [step, elapsed seconds] over the last SPAN
        self.healthy: list[float] = []  # the last WINDOW rates that were not part of a drop
        self.crit_count = 0

    def rate(self, step: int, value: float) -> float | None:
        """The current steps-per-second from this key's value (undoing a since-the-start average)."""
        if not self.cumulative:
            return value if value > 0 else None
        if value <= 0 or step <= 0:
            return None
        elapsed = step / value
        if self.elapsed_at is None:
            self.elapsed_at = []
        history = self.elapsed_at
        self.prev = [step, elapsed]
        # the latest earlier reading at least SPAN of the elapsed time back (the oldest kept if none is)
        start = None
        while history and history[0][1] <= elapsed * (1.0 - self.SPAN):
            start = history.pop(0)
        if start is not None:
            history.insert(0, start)
        history.append([step, elapsed])
        if len(history) > HISTORY:
            del history[: len(history) - HISTORY]
        first = history[0]
        if first[0] >= step or first[1] >= elapsed:
            return None
        return (step - first[0]) / (elapsed - first[1])

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        rate = self.rate(step, value)
        if rate is None:
            return None
        return self.update_rate(step, rate, ctx)

    def update_rate(self, step: int, rate: float, ctx: RunContext) -> Finding | None:
        """Take one current rate (steps per second)."""
        self._push(step, rate)
        if step <= 2 * ctx.warmup_step():
            return None  # random-action warm-up runs faster than training: measure the reference after it
        if len(self.healthy) < 5:
            self.healthy.append(rate)
            return None
        ref = _median(self.healthy)
        low = rate < self.WARN_BELOW * ref
        self._hold(low, step)
        self.crit_count = self.crit_count + 1 if rate < self.CRITICAL_BELOW * ref else 0
        if not low:
            self.healthy = ([*self.healthy, rate])[-self.WINDOW :]
        if not self._held(self.K, ctx, step):
            return None
        severity: sig.Severity = "critical" if self.crit_count >= self.K else "warning"
        onset = self._step_before_run()
        if self.cumulative and self.elapsed_at:
            onset = min(onset, self._cumulative_onset(ref))
        return Finding(
            severity,
            onset,
            {
                "metric": self.key,
                "steps_per_second": _r(rate),
                "reference": _r(ref),
                "ratio": _r(rate / ref),
                "warn_below": self.WARN_BELOW,
                "points_below": self.run_count,
            },
        )

    def _cumulative_onset(self, ref: float) -> int:
        """Where a drop seen through a span-differenced cumulative rate began: the rate between neighbouring
        readings (3-point median, against rounding) was last at or above WARN_BELOW x the reference there."""
        hist = self.elapsed_at or []
        rates = [
            (b[0] - a[0]) / (b[1] - a[1]) if b[1] > a[1] else math.inf for a, b in itertools.pairwise(hist)
        ]
        for i in range(len(rates) - 1, 1, -1):
            if _median(rates[i - 2 : i + 1]) >= self.WARN_BELOW * ref:
                return int(hist[i][0])
        return int(hist[0][0])


class _Lagged(Detector):
    """A detector that compares its series with a reference level taken LAG points back."""

    def _reference(self, fn: Any = _median) -> float | None:
        end = max(0, len(self.pts) - LAG)
        ref = [p[1] for p in self.pts[max(0, end - 3 * LAG) : end]]  # only the window: this runs every point
        return fn(ref) if len(ref) >= MIN_REFERENCE else None


class SACEntropyCollapse(_Lagged):
    """Entropy far below its target while alpha is not rising to pull it back: the tuner has lost control.

    The target is the configured one, else -|A|, else the level the entropy settled at (the median of the
    window LAG points back, once alpha had settled too; while alpha moves, the last such level). WARN when the
    smoothed entropy is more than max(1, |A|/2) nats below it for 5 points while alpha is at or below its own
    reference and has not risen since the gap opened; CRITICAL when alpha has also fallen ten-fold or the gap
    is twice the margin.

    Faster, by agreement: a sudden shift of the tuner (a LeadingShift: alpha falling, or the alpha loss jumping
    while alpha does not rise) while the entropy sits below the level it held before that shift (by more than
    ENTROPY_Z robust sigmas of it) for K_AGREE consecutive points is a WARN. A tuner holding a fixed target
    lowers alpha only while the entropy is above the target; alpha falling abruptly while the entropy falls
    means the target itself dropped below the policy (a wrong target entropy or action dimension, the seeds'
    "tuner drives alpha toward zero"), and the entropy will keep falling. Two independent signals moving
    together are the evidence here, so each entropy point is tested as logged (no running median) at 2 sigmas:
    a healthy run shows no tuner shock, and a shock followed by the entropy returning to its level (a spike
    the tuner corrected) never sits below that level. Where the alpha loss is logged it says entropy - target
    (Board.target_gap): a fall that left the entropy within the margin of its target is the tuner bringing a
    slightly high entropy down to its target (after a reward change, say), not chasing one far below it.
    """

    kind = "sac_entropy_collapse"
    signature = sig.SAC_ENTROPY_COLLAPSE
    K = 5
    K_AGREE = 2
    ENTROPY_Z = 2.0
    agree_count = 0  # default for states saved before the fast path existed
    # [step, level]: the last settled entropy level (the class default serves states saved before it existed)
    settled: list[float] | None = None

    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.alpha: list[list[float]] = []
        self.alpha_at_gap: float | None = None
        self.settled: list[float] | None = None
        self.agree_count = 0

    def _agreement(self, step: int, ctx: RunContext, board: Board) -> Finding | None:
        """The fast path: a sudden shift of the tuner with the entropy held below its level before the shift."""
        since = step - _agreement_window(self, step, ctx)
        falls = board.fresh_leads(since, signals=(names.ALPHA,), direction=-1) + [
            lead
            for lead in board.fresh_leads(since, signals=(names.ALPHA_LOSS,))
            if self._alpha_not_risen(lead)
        ]
        below = False
        readback = None
        if falls:
            fall = max(falls, key=lambda lead: lead[2])
            before = [p[1] for p in self.pts if p[0] <= fall[1]][-3 * LAG :]
            if len(before) >= MIN_REFERENCE:
                level = _median(before)
                scale = max(_mad_scale(before, level), 0.05)
                h = self.pts[-1][1]
                below = h < level - self.ENTROPY_Z * scale
                # The fast path's reading (the target dropped below the policy) is one the alpha loss can check:
                # it carries entropy - target. Where it was logged since the shift and says the entropy sits
                # within the margin of its target, alpha fell to bring a slightly high entropy down to a target
                # it then reached (the tuner answering a change of reward or dynamics), not to chase one far
                # below the policy.
                gap = board.target_gap
                if gap is not None and gap[0] >= fall[1]:
                    readback = gap[1]
                    below = below and readback > max(1.0, 0.5 * (ctx.action_dim or 1))
        self.agree_count = self.agree_count + 1 if below else 0
        if self.agree_count < self.K_AGREE:
            return None
        return Finding(
            "warning",
            int(fall[1]),
            {
                "metric": self.key,
                "entropy": _r(h),
                "level_before": _r(level),
                "noise": _r(scale),
                "rule": "alpha fell suddenly while the entropy fell below its level before",
                "alpha_shift": {"onset_step": fall[1], "detected_step": fall[2], "z": fall[4]},
                "entropy_minus_target": _r(readback),
                "points": self.agree_count,
            },
        )

    def _alpha_not_risen(self, lead: list[Any]) -> bool:
        """Whether alpha is no higher now than before the lead's onset (a tuner raising alpha is doing its job)."""
        before = [a[1] for a in self.alpha if a[0] <= lead[1]][-SMOOTH:]
        if not before:
            return False
        return _median([a[1] for a in self.alpha[-SMOOTH:]]) <= 1.05 * _median(before)

    def _settled_reference(self, margin: float) -> float | None:
        """The level the entropy settled at LAG points back, or None while it was still moving (early learning)."""
        end = max(0, len(self.pts) - LAG)
        window = [p[1] for p in self.pts[max(0, end - 3 * LAG) : end]]
        if len(window) < MIN_REFERENCE:
            return None
        half = len(window) // 2
        if abs(_median(window[:half]) - _median(window[half:])) > 0.5 * margin:
            return None  # drifting
        level = _median(window)
        if _mad_scale(window, level) > 0.5 * margin:
            return None  # noisy
        # While alpha is still falling from its initial value, the entropy is meant to fall with it (early
        # learning): a level only counts as settled once alpha has settled too.
        # alpha arrives in step order, so the points at or before the cutoff are a prefix: bisect, don't scan.
        cutoff = self.pts[max(0, len(self.pts) - LAG - 1)][0]
        last = bisect.bisect_right(self.alpha, cutoff, key=lambda a: a[0])
        log_alpha = [math.log(a[1]) for a in self.alpha[max(0, last - 3 * LAG) : last]]
        if len(log_alpha) < MIN_REFERENCE:
            return None
        half = len(log_alpha) // 2
        if abs(_median(log_alpha[:half]) - _median(log_alpha[half:])) > math.log(1.5):
            return None
        return level

    def feed_alpha(self, step: int, value: float) -> None:
        """Record one alpha point (alpha and entropy arrive as separate series)."""
        if value > 0:
            self.alpha.append([step, value])
            if len(self.alpha) > HISTORY:
                del self.alpha[: len(self.alpha) - HISTORY]

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        if step < ctx.warmup_step() or len(self.alpha) < MIN_REFERENCE + LAG:
            self._hold(False, step)
            return None
        dim = ctx.action_dim or 1
        margin = max(1.0, 0.5 * dim)
        if ctx.target_entropy is not None:
            target, target_from = ctx.target_entropy, "configured target"
        elif ctx.action_dim:
            target, target_from = -float(ctx.action_dim), "default target -|A|"
        else:
            ref = self._settled_reference(margin)
            target_from = "settled level"
            if ref is not None:
                self.settled = [step, ref]
            elif self.settled is not None:
                # alpha is moving now, so no level counts as settled; the last one that did is still the best
                # estimate of the target the tuner held the entropy at
                ref, target_from = self.settled[1], f"level settled at step {int(self.settled[0])}"
            if ref is None:
                self._hold(False, step)
                return self._agreement(step, ctx, board)
            target = ref
        n_alpha = len(self.alpha)
        alpha_now = _median([a[1] for a in self.alpha[-SMOOTH:]])
        alpha_ref = _median(
            [a[1] for a in self.alpha[max(0, n_alpha - LAG - 3 * LAG) : max(0, n_alpha - LAG)]]
        )
        h = self._smoothed()
        gap = target - h
        was_running = self.run_count > 0
        in_gap = gap > margin
        if in_gap and not was_running:
            self.alpha_at_gap = alpha_now
        not_rising = self.alpha_at_gap is not None and alpha_now <= self.alpha_at_gap * 1.05
        self._hold(in_gap and not_rising and alpha_now <= alpha_ref, step)
        if not in_gap:
            self.alpha_at_gap = None
        fast = self._agreement(step, ctx, board)
        if not self._held(self.K, ctx, step):
            return fast
        assert self.run_since is not None
        onset = self._last_step_where(lambda v: v >= target - 0.25 * margin, before=self.run_since)
        onset = self._step_before_run() if onset is None else onset
        collapsed = alpha_now <= 0.1 * alpha_ref or gap >= 2 * margin
        return Finding(
            "critical" if collapsed else "warning",
            onset,
            {
                "metric": self.key,
                "entropy": _r(h),
                "target": _r(target),
                "target_from": target_from,
                "gap_nats": _r(gap),
                "margin_nats": margin,
                "alpha": _r(alpha_now),
                "alpha_reference": _r(alpha_ref),
                "alpha_ratio": _r(alpha_now / alpha_ref) if alpha_ref > 0 else None,
                "points": self.run_count,
            },
        )


class AlphaRunaway(Detector):
    """alpha grown a hundred-fold over its settled level (WARN) or ten-thousand-fold / above 1e3 (CRITICAL)."""

    kind = "alpha_runaway"
    signature = sig.ALPHA_RUNAWAY
    WARN_RATIO = 100.0
    CRITICAL_RATIO = 1e4
    CRITICAL_ABS = 1e3
    K = 3

    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.ref: float | None = None

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        if value <= 0:
            return None
        if step < ctx.warmup_step() or self.ref is None:
            if step >= ctx.warmup_step():
                after = [v for s, v in self.pts if s >= ctx.warmup_step() and v > 0]
                if len(after) >= MIN_REFERENCE:
                    self.ref = _median(after[:MIN_REFERENCE])
            # no reference yet: only a value no healthy run reaches speaks (a run broken from its first point)
            a = self._smoothed()
            self._hold(a > self.CRITICAL_ABS, step)
            if not self._held(self.K, ctx, step):
                return None
            ratio: float | None = a / self.ref if self.ref else None
        else:
            a = self._smoothed()
            ratio = a / self.ref
            self._hold(ratio >= self.WARN_RATIO or a > self.CRITICAL_ABS, step)
            if not self._held(self.K, ctx, step):
                return None
        assert self.run_since is not None
        ref = self.ref if self.ref is not None else self.CRITICAL_ABS / 10
        onset = self._last_step_where(lambda v: v <= 10 * ref, before=self.run_since)
        onset = self._step_before_run() if onset is None else onset
        severity: sig.Severity = (
            "critical"
            if (ratio is not None and ratio >= self.CRITICAL_RATIO) or a > self.CRITICAL_ABS
            else "warning"
        )
        return Finding(
            severity,
            onset,
            {
                "metric": self.key,
                "alpha": _r(a),
                "reference": _r(self.ref),
                "ratio": _r(ratio),
                "warn_ratio": self.WARN_RATIO,
                "critical_ratio": self.CRITICAL_RATIO,
                "points": self.run_count,
            },
        )


class AlphaCollapse(Detector):
    """alpha driven toward zero by orders of magnitude and still falling: the entropy tuner chasing a target the
    policy cannot or should not reach (a target entropy set far too low, or a wrong action dimension).

    A run whose target is mis-set has an entropy that follows the bad target, so "entropy far below its target"
    never holds there; what still shows is alpha itself, and, where the alpha loss is logged, the gap between
    the policy's entropy and its target read back from (alpha, alpha loss) (names.ALPHA_LOSS_FORM). Healthy SAC
    settles alpha between about 1e-2 and 1 (Stable-Baselines3 and CleanRL start it at 1) with the entropy close
    to its target. WARN when, for K points:
    - the smoothed alpha is below LOW and at most a tenth of its largest value over the last FALL_WINDOW points
      (far below any healthy level and still falling fast), or
    - the entropy sits more than GAP_NATS above its target while alpha keeps falling, and alpha is below
      GAP_ALPHA, or had settled (moved less than SETTLED_DECADES over the FALL_WINDOW points before the gap
      opened), or the gap opened or widened with a jump of GAP_JUMP_NATS over its median before (then for
      K_JUMP points): the tuner keeps pushing alpha down because the target moved away from the policy. Early
      in training the entropy is far above its target too, but alpha is still falling from its initial value
      then and the gap narrows as it falls, never jumps; a target moved then jumps it wider, and the alert
      begins at that jump, not where alpha's fall from its initial value began.
    CRITICAL below FLOOR, when both hold, or when the logged entropy is more than NATS_PER_DIM nats per action
    dimension below zero (a near-deterministic policy). No warm-up and no healthy stretch are needed: the first
    rule holds for any run, so a target mis-set from step 0 is caught too. Once alarmed, the episode lasts until
    alpha is back above three times the level it alarmed at (and above LOW).
    """

    kind = "alpha_collapse"
    signature = sig.SAC_ENTROPY_COLLAPSE
    gaps: list[float] | None = None  # defaults for states saved before the jump rule existed
    gap_step: int | None = None  # default for states that kept an index into pts instead (see from_state)
    jump_step: int | None = None
    LOW = 1e-3
    FLOOR = 1e-4
    GAP_ALPHA = 1e-2
    GAP_NATS = 3.0
    # Healthy runs' gap never jumped by more than 1.5 nats over its recent median (the labelled set's 95 healthy
    # SAC runs that log an alpha loss, no target moved); a target moved 9 nats per action dimension jumps it by
    # 7.5 to 52. The policy's entropy moves by gradient steps, so a jump of several nats between two logs is the
    # target moving.
    GAP_JUMP_NATS = 4.0
    # Points a gap that jumped open must hold: the jump is itself the evidence a longer hold waits for, so its
    # first point alarms (alpha still falling over the last K points, as every rule asks). Two points cost each
    # of the set's 18 runs whose target moved mid-run one log interval and spared no healthy run an alarm.
    K_JUMP = 1
    SETTLED_DECADES = 0.3
    NATS_PER_DIM = -5.0
    FALL_WINDOW = 20
    K = 3

    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.gap: list[float] | None = None  # [step, target - entropy] from the latest alpha-loss point
        self.gaps: list[float] = []  # the last FALL_WINDOW gaps, to tell a gap that jumped open
        self.gap_step: int | None = None  # the step of the alpha point where the current wide gap opened
        # the step of the alpha-loss point that showed the current wide gap open (or widen) with a jump; None
        # while it has not jumped
        self.jump_step: int | None = None
        self.alarm_alpha: float | None = None  # the smoothed alpha when the current episode alarmed

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Detector:
        """Rebuild from `state()`; a state that kept the gap's start as an index into its points (which moved once
        the points were trimmed) drops it, with whether that gap jumped, and the next wide gap starts afresh."""
        body = dict(state)
        if "gap_since" in body:
            body.pop("gap_since")
            body.pop("jumped", None)
        return super().from_state(body)

    def feed_gap(self, step: int, alpha_loss: float, form: str) -> None:
        """Read target - entropy back from an alpha-loss point and the latest alpha (see names.ALPHA_LOSS_FORM)."""
        if not self.pts:
            return
        alpha = self.pts[-1][1]
        if alpha <= 0:
            return
        if form == "log_alpha":
            log_alpha = math.log(alpha)
            if abs(log_alpha) < 0.5:  # alpha near 1: the loss carries too little of the gap to divide it out
                return
            gap = -alpha_loss / log_alpha
        else:
            gap = -alpha_loss / alpha
        self.gap = [step, gap]
        if self.gaps is None:  # a state saved before gaps were kept
            self.gaps = []
        self.gaps.append(gap)
        del self.gaps[: max(0, len(self.gaps) - self.FALL_WINDOW - 1)]

    def _jump_at(self, before: list[float]) -> int | None:
        """The step of the latest gap if it lies GAP_JUMP_NATS or more below the median of `before` (K of them at
        least), else None."""
        if self.gap is None or len(before) < self.K or self.gap[1] > _median(before) - self.GAP_JUMP_NATS:
            return None
        return int(self.gap[0])

    def _index_of(self, step: int) -> int:
        """The index in pts of the point logged at `step` (or of the first one after it)."""
        return bisect.bisect_left(self.pts, float(step), key=lambda p: p[0])

    def _settled_before(self, step: int) -> bool:
        """Whether alpha moved less than SETTLED_DECADES over the FALL_WINDOW points before the one at `step` (the
        point before it left out too: a logged alpha is a mean over the updates since the last log, so the point
        where the gap is first seen has already begun to fall)."""
        index = self._index_of(step)
        window = [p[1] for p in self.pts[max(0, index - 1 - self.FALL_WINDOW) : max(0, index - 1)]]
        if len(window) < self.FALL_WINDOW // 2:
            return False
        return math.log10(max(window) / min(window)) < self.SETTLED_DECADES

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        if value <= 0:
            return None
        self._push(step, value)
        if len(self.pts) < SMOOTH:
            return None
        a = self._smoothed()
        window = [p[1] for p in self.pts[-self.FALL_WINDOW :]]
        peak = max(window)
        low = a < self.LOW and a <= 0.1 * peak
        gap = self.gap[1] if self.gap is not None and step - self.gap[0] <= 2 * self._spacing() else None
        wide = gap is not None and gap < -self.GAP_NATS
        before = (self.gaps or [])[:-1]
        if not wide:
            self.gap_step = self.jump_step = None
        elif self.gap_step is None:
            self.gap_step, self.jump_step = step, self._jump_at(before)
        elif self.jump_step is None:
            # a gap already open (alpha still falling from its initial value, as early in training) that jumps
            # wider between two logs: the target moved away from the policy from here. Measured against the
            # last K gaps only, so a gap that widens step by step is not read as a jump.
            self.jump_step = self._jump_at(before[-self.K :])
            if self.jump_step is not None:
                self.gap_step = step
        recent = [p[1] for p in self.pts[-(self.K + 1) :]]
        still_falling = len(recent) > self.K and recent[-1] < recent[0]
        chasing = (
            wide
            and still_falling
            and self.gap_step is not None
            and (a < self.GAP_ALPHA or self.jump_step is not None or self._settled_before(self.gap_step))
        )
        entropy = board.latest.get(f"{names.ENTROPY}:train")
        dim = ctx.action_dim if ctx.discrete is False and ctx.action_dim else None
        deterministic = entropy is not None and dim is not None and entropy < self.NATS_PER_DIM * dim
        if self.alarm_alpha is not None:
            recovered = a > max(self.LOW, 3.0 * self.alarm_alpha)
            if recovered:
                self.alarm_alpha = None
            cond = not recovered
        else:
            cond = low or chasing
        self._hold(cond, step)
        jumped = chasing and self.jump_step is not None
        if not self._held(self.K_JUMP if jumped else self.K, ctx, step):
            return None
        if self.alarm_alpha is None:
            self.alarm_alpha = a
        onset = self._fall_start()
        if jumped and self.jump_step is not None:
            # the target moved after the last alpha point logged before the loss point that showed the jump:
            # alpha's fall may run back to its initial value (CleanRL's and SB3's start at 1), the collapse only
            # to there
            index = self._index_of(self.jump_step)
            onset = max(onset, int(self.pts[index - 1][0]) if index > 0 else self.jump_step)
        critical = a < self.FLOOR or (low and chasing) or deterministic
        return Finding(
            "critical" if critical else "warning",
            onset,
            {
                "metric": self.key,
                "alpha": _r(a),
                "alpha_peak_recent": _r(peak),
                "low": self.LOW,
                "floor": self.FLOOR,
                "entropy_minus_target": None if gap is None else _r(-gap),
                "gap_nats": self.GAP_NATS,
                "entropy": _r(entropy),
                "rule": "alpha far below any healthy level and still falling"
                if low
                else "alpha falling while the entropy stays far above its target",
                "points": self.run_count,
            },
        )

    def _spacing(self) -> int:
        """Typical steps between this series' points."""
        if len(self.pts) < 2:
            return 1
        return max(1, int((self.pts[-1][0] - self.pts[0][0]) // (len(self.pts) - 1)))

    def _fall_start(self) -> int:
        """Where the current fall began: walking back, the first point where alpha fell at under a quarter of the
        pace of its latest K points (or rose). Early training's slower fall from alpha's initial value is not
        part of a collapse that began later."""
        logs = [math.log(max(p[1], 1e-300)) for p in self.pts]
        n = len(logs)
        k = min(self.K, n - 1)
        pace = (logs[-1 - k] - logs[-1]) / max(1.0, self.pts[-1][0] - self.pts[-1 - k][0])
        if pace <= 0:
            return int(self.pts[-1 - k][0])
        i = n - 1
        while i > 0:
            drop = (logs[i - 1] - logs[i]) / max(1.0, self.pts[i][0] - self.pts[i - 1][0])
            if drop < 0.25 * pace:
                break
            i -= 1
        return int(self.pts[i][0])


class PPOEntropyCollapse(Detector):
    """The policy's entropy gone while performance is below 90% of its best.

    Collapsed means: a diagonal Gaussian below -1.5 nats per dimension (sigma ~ 0.055); a categorical below 10%
    of log|A|; otherwise more than 3 nats under the starting entropy. WARN for 5 points; CRITICAL when a return
    or success crash holds too.
    """

    kind = "ppo_entropy_collapse"
    signature = sig.PPO_ENTROPY_COLLAPSE
    K = 5

    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.h0: float | None = None

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        if self.h0 is None:
            if len(self.pts) >= 5:
                self.h0 = _median(self._values()[:5])
            return None
        h = self._smoothed()
        if ctx.discrete and ctx.action_dim and ctx.action_dim > 1:
            limit, rule = 0.1 * math.log(ctx.action_dim), "below 10% of log|A|"
        elif ctx.discrete is False and ctx.action_dim:
            limit, rule = -1.5 * ctx.action_dim, "below -1.5 nats per action dimension"
        else:
            limit, rule = self.h0 - 3.0, "more than 3 nats below the starting entropy"
        perf = board.performance()
        lagging = perf is None or perf < 0.9
        self._hold(step >= ctx.warmup_step() and h < limit and lagging, step)
        if not self._held(self.K, ctx, step):
            return None
        onset = self._step_before_run()
        severity: sig.Severity = "critical" if board.performance_crashed() else "warning"
        return Finding(
            severity,
            onset,
            {
                "metric": self.key,
                "entropy": _r(h),
                "limit": _r(limit),
                "rule": rule,
                "starting_entropy": _r(self.h0),
                "performance_retained": _r(perf),
                "points": self.run_count,
            },
        )


class ActionSaturation(_Lagged):
    """Most action components at the bounds, up sharply from the run's own level, while performance lags (WARN)."""

    kind = "action_saturation"
    signature = sig.ACTION_SATURATION
    LIMIT = 0.5
    RISE = 0.25
    K = 5

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        ref = self._reference()
        if ref is None or step < ctx.warmup_step():
            return None
        sat = self._smoothed()
        perf = board.performance()
        lagging = perf is None or perf < 0.9
        self._hold(sat > self.LIMIT and sat >= ref + self.RISE and lagging, step)
        if not self._held(self.K, ctx, step):
            return None
        onset = self._last_step_where(lambda v: v <= ref + 0.5 * self.RISE, before=self.run_since or step)
        onset = self._step_before_run() if onset is None else onset
        return Finding(
            "warning",
            onset,
            {
                "metric": self.key,
                "saturated_fraction": _r(sat),
                "reference": _r(ref),
                "limit": self.LIMIT,
                "performance_retained": _r(perf),
                "points": self.run_count,
            },
        )


class QDivergence(_Lagged):
    """Mean Q beyond what the rewards allow, or ten-fold above the largest magnitude it reached before.

    Bound: Board.q_bound, the most |Q| the logged rewards allow. A run whose critic diverges from its first
    updates has no healthy stretch to compare with, so the bound alone speaks from the first point: the smoothed
    |Q| above HARD_FACTOR times the bound for K points is CRITICAL at any step. After warm-up and a history of
    2 x MIN_REFERENCE points, WARN when it exceeds SOFT_FACTOR times the bound, or ten times its running maximum
    of LAG points back, for K points; CRITICAL past HARD_FACTOR times the bound or a hundred-fold growth since
    the onset. Fed SAC's actor loss (alpha log pi - Q) where Q itself is not logged: its magnitude follows |Q|.
    """

    kind = "q_divergence"
    signature = sig.Q_DIVERGENCE
    K = 3
    SOFT_FACTOR = 2.0
    HARD_FACTOR = 10.0
    # [max |Q|, its step, last step folded in] over the points older than LAG (default for older states)
    prior: list[float] | None = None

    def _prior_max(self) -> float | None:
        """max |Q| over the kept points but the last LAG, kept up to date instead of rescanned every point.

        Each call folds in the points that became older than LAG since the last one; the full scan runs only
        when the maximum itself has dropped out of the kept history.
        """
        n = len(self.pts)
        if n <= LAG:
            return None
        head = self.pts[: n - LAG]
        cached = self.prior
        if cached is None or cached[1] < self.pts[0][0]:  # none yet, or the maximum was dropped
            best = max(head, key=lambda p: abs(p[1]))
            self.prior = [abs(best[1]), best[0], head[-1][0]]
            return self.prior[0]
        for s, v in reversed(head):
            if s <= cached[2]:
                break
            if abs(v) > cached[0]:
                cached[0], cached[1] = abs(v), s
        cached[2] = head[-1][0]
        return cached[0]

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        q = abs(self._smoothed()) if len(self.pts) >= SMOOTH else None
        if q is None:
            return None
        bound = board.q_bound(ctx.gamma)
        bound = bound if bound is not None and bound > 0 else None
        beyond = bound is not None and q > self.HARD_FACTOR * bound
        history = step >= ctx.warmup_step() and len(self.pts) >= 2 * MIN_REFERENCE
        prior_max = self._prior_max() if history else None
        growth = q / prior_max if prior_max and prior_max > 0 else None
        over_bound = history and bound is not None and q > self.SOFT_FACTOR * bound
        grew = growth is not None and growth >= 10
        self._hold(beyond or over_bound or grew, step)
        if not self._held(self.K, ctx, step):
            return None
        assert self.run_since is not None
        limits = [
            x
            for x in (self.SOFT_FACTOR * bound if bound else None, 2 * prior_max if prior_max else None)
            if x
        ]
        limit = min(limits) if limits else q
        onset = self._last_step_where(lambda v: abs(v) <= limit, before=self.run_since)
        onset = self._step_before_run() if onset is None else onset
        before = [abs(v) for st, v in self.pts if st <= onset]
        since_onset = q / max(before) if before and max(before) > 0 else None
        critical = beyond or (since_onset is not None and since_onset >= 100)
        return Finding(
            "critical" if critical else "warning",
            onset,
            {
                "metric": self.key,
                "abs_q": _r(q),
                "bound": _r(bound),
                "gamma": ctx.gamma if ctx.gamma is not None else names.DEFAULT_GAMMA,
                "gamma_from": "run config" if ctx.gamma is not None else "default",
                "bound_factor": self.SOFT_FACTOR,
                "hard_factor": self.HARD_FACTOR,
                "prior_max_abs_q": _r(prior_max),
                "growth": _r(growth),
                "growth_factor": 10,
                "growth_since_onset": _r(since_onset),
                "points": self.run_count,
            },
        )


class CriticLossExplosion(_Lagged):
    """The critic loss a hundred-fold above its recent median: an early sign of Q divergence (WARN).

    Each point above FACTOR x the reference adds log10(loss / reference) to the evidence of its run of
    consecutive such points; the run alerts once that evidence reaches what K points at the bare threshold
    give (K x log10(FACTOR)), and never on fewer than MIN_POINTS points. Three points a hundred-fold up alert,
    as do two ten-thousand-fold up: the larger the explosion, the sooner it is believed, and a single spike
    never alerts.
    """

    kind = "critic_loss_explosion"
    signature = sig.Q_DIVERGENCE
    FACTOR = 100.0
    K = 3
    MIN_POINTS = 2
    BOUND_FACTOR = 10.0
    evidence = 0.0  # default for states saved before the evidence rule existed
    bound_count = 0  # default for states saved before the bound rule existed

    def _beyond_bound(self, step: int, loss: float, ctx: RunContext, board: Board) -> Finding | None:
        """A loss no run with bounded values can have: above BOUND_FACTOR x the squared Q bound, MIN_POINTS in a row.

        A TD error is at most |r| + 2 max|Q|, about three Q bounds, so a mean squared one past ten squared bounds
        means the values themselves are far outside it. It needs no history: a critic broken from its first
        updates is caught by it.
        """
        bound = board.q_bound(ctx.gamma)
        over = bound is not None and bound > 0 and loss > self.BOUND_FACTOR * bound * bound
        self.bound_count = self.bound_count + 1 if over else 0
        if self.bound_count < self.MIN_POINTS or bound is None:
            return None
        start = len(self.pts) - self.bound_count
        onset = int(self.pts[start - 1][0]) if start > 0 else int(self.pts[start][0])
        return Finding(
            "critical",
            onset,
            {
                "metric": self.key,
                "critic_loss": _r(loss),
                "q_bound": _r(bound),
                "loss_bound": _r(self.BOUND_FACTOR * bound * bound),
                "rule": f"critic loss above {self.BOUND_FACTOR:g} x the squared Q bound",
                "points": self.bound_count,
            },
        )

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        self._push(step, value)
        beyond = self._beyond_bound(step, value, ctx, board)
        if beyond is not None:
            return beyond
        ref = self._reference()
        if ref is None or ref <= 0 or step < ctx.warmup_step():
            return None
        loss = value
        above = loss > self.FACTOR * ref
        self._hold(above, step)
        self.evidence = self.evidence + math.log10(loss / ref) if above else 0.0
        if self.run_count < self.MIN_POINTS or self.evidence < self.K * math.log10(self.FACTOR):
            return None
        onset = self._step_before_run()
        return Finding(
            "warning",
            onset,
            {
                "metric": self.key,
                "critic_loss": _r(loss),
                "reference": _r(ref),
                "factor": self.FACTOR,
                "points": self.run_count,
                "evidence_log10": _r(self.evidence),
            },
        )


class LeadingShift(Detector):
    """A sudden, sustained level shift in a leading indicator: alpha, entropy, Q, a critic, value or alpha loss, KL.

    These move before the return does: after a reward change the critic is calibrated to the old reward, so its
    loss and values jump at once while the policy takes thousands of steps to get worse; a wrong target entropy
    moves alpha and its loss at the first update. Robust two-sided CUSUM: each point is standardised against the
    median of the REF in-control points before it, scaled by the largest of their robust spread (MAD), their
    drift between halves (so a steady trend, such as alpha's fall early in training, is not a shift) and a floor
    (FLOOR in log units for positive series, a fraction of the level otherwise); S+ = max(0, S+ + z - ALLOW),
    alike downwards. Only points beyond ALLOW robust sigmas accumulate, and a shift is posted to the board when
    S passes H within MIN_POINTS..MAX_POINTS points of its start: a 25-sigma jump confirms in 2 points, a
    10-sigma one in 3, while a slow drift that needs more points to get there is training moving on, not a
    shock (healthy critic losses grow like that while the policy improves). Its onset is the last point where
    S was 0.
    It never alerts by itself (a leading indicator alone is not a collapse): it lets the performance and
    entropy detectors confirm a drop sooner and place its onset where the change began.
    """

    kind = "leading_shift"
    REF = 20
    # A sparse log (PPO's one point per rollout: 25 in a 100k-step Pendulum run) would spend most of the run
    # gathering REF points; its reference is complete after REF_SHARE of the run once it holds MIN_REF points.
    MIN_REF = 8
    REF_SHARE = 0.4
    ref_since: int | None = None  # default for states saved before it existed
    ALLOW = 3.0
    H = 20.0
    MIN_POINTS = 2
    MAX_POINTS = 5
    FLOOR = 0.05
    SHARE_FLOOR: ClassVar[dict[str, float]] = {names.CLIP_FRACTION: 0.02}
    REBASE_EVERY = 4

    def __init__(self, key: str, signal: str, *, log: bool) -> None:
        super().__init__(key)
        self.signal = signal
        self.log = log
        self.ref: list[float] = []  # in-control points (transformed) the current point is compared with
        self.ref_since: int | None = None  # step of the reference's first point
        self.centre: float | None = None
        self.scale: float | None = None
        self.cusum = [0.0, 0.0]  # upward, downward
        self.since: list[int | None] = [None, None]  # step before each excursion began
        self.count = [0, 0]
        self.prev_step: int | None = None
        self.excursion: list[float] = []  # transformed points since an excursion began, to re-baseline on
        self.fresh = 0  # in-control points added to the reference since it was last summarised

    def _rebase(self) -> None:
        self.fresh = 0
        ref = self.ref
        self.centre = _median(ref)
        half = len(ref) // 2
        drift = abs(_median(ref[:half]) - _median(ref[half:]))
        floor = self.FLOOR if self.log else self.FLOOR * abs(self.centre) + 1e-12
        # A share that sits near 0 (PPO's clip fraction, 0 for many updates running) would get a scale of
        # nearly nothing from its own level: moves of a few points of a percent are noise in a share.
        floor = max(floor, self.SHARE_FLOOR.get(self.signal, 0.0))
        self.scale = max(_mad_scale(ref, self.centre), drift, floor)

    def update(self, step: int, value: float, ctx: RunContext, board: Board) -> Finding | None:
        prev, self.prev_step = self.prev_step, step
        if self.log:
            if value == 0:
                return None
            y = math.log(abs(value))
        else:
            y = value
        if step < ctx.warmup_step():
            return None
        if self.centre is None or self.scale is None:
            self.ref.append(y)
            if self.ref_since is None:
                self.ref_since = step
            long_enough = (
                ctx.total_timesteps is not None
                and step - self.ref_since >= self.REF_SHARE * ctx.total_timesteps
            )
            if len(self.ref) >= self.REF or (len(self.ref) >= self.MIN_REF and long_enough):
                self._rebase()
            return None
        z = (y - self.centre) / self.scale
        for side, signed in ((0, z), (1, -z)):
            was = self.cusum[side]
            self.cusum[side] = max(0.0, was + signed - self.ALLOW)
            if self.cusum[side] > 0.0:
                if was == 0.0:
                    self.since[side], self.count[side] = prev if prev is not None else step, 0
                self.count[side] += 1
            else:
                self.since[side], self.count[side] = None, 0
        active = self.cusum[0] > 0.0 or self.cusum[1] > 0.0
        lead = board.leads.get(self.key)
        if lead is not None:
            lead[5] = 1 if active and self.cusum[0 if lead[3] > 0 else 1] > 0.0 else 0
        for side in (0, 1):
            since = self.since[side]
            sudden = self.MIN_POINTS <= self.count[side] <= self.MAX_POINTS
            new = lead is None or lead[1] != since
            if self.cusum[side] > self.H and sudden and since is not None and new:
                board.leads[self.key] = [self.signal, since, step, 1 if side == 0 else -1, _r(z), 1]
        if not active:
            self.excursion = []
            self.ref.append(y)
            del self.ref[: len(self.ref) - self.REF]
            self.fresh += 1
            if self.fresh >= self.REBASE_EVERY:  # the reference moves slowly: refresh it every few points
                self._rebase()
        else:
            # A shift that lasts REF points is the new level: compare later points with it.
            self.excursion.append(y)
            if len(self.excursion) >= self.REF:
                self.ref, self.excursion = self.excursion[-self.REF :], []
                self.cusum, self.since, self.count = [0.0, 0.0], [None, None], [0, 0]
                self._rebase()
        return None


KINDS: dict[str, type[Detector]] = {
    cls.kind: cls
    for cls in (
        DropFromBest,
        ThroughputDrop,
        SACEntropyCollapse,
        AlphaRunaway,
        AlphaCollapse,
        PPOEntropyCollapse,
        ActionSaturation,
        QDivergence,
        CriticLossExplosion,
        LeadingShift,
    )
}


def detector_from_state(state: dict[str, Any]) -> Detector:
    """Rebuild any detector from its `state()`."""
    kind = state.get("kind")
    if kind not in KINDS:
        raise ValueError(f"unknown detector kind in saved state: {kind!r}")
    return KINDS[kind].from_state(state)
