"""The Monitor: one run's detectors fed point by point, with replay-safe deduplication and JSON state.

    monitor = Monitor(RunContext(algo="sac", action_dim=6, total_timesteps=1_000_000))
    for alert in monitor.feed("losses/alpha", step=12_000, value=0.003):
        ...
    saved = monitor.state_dict()          # JSON-serializable; persist it between ingest batches
    monitor = Monitor.from_state(saved)   # carry on where it stopped

Points must arrive in step order per key; a point whose step is not after the last one seen for its key (a
retry, a replayed batch) is ignored, so a replay never alerts twice. After a rollback to step S, build a fresh
Monitor and feed it the stored points up to S. Alerts are deduplicated per signature: one alert per episode of
the condition (a later escalation from warning to critical is reported once more), and a new episode may
alert only after the condition cleared and a cooldown passed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from rl.collapse import alerts as sig
from rl.collapse import names
from rl.collapse.alerts import ADVICE, SEVERITY_RANK, Alert
from rl.collapse.detectors import (
    ActionSaturation,
    AlphaCollapse,
    AlphaRunaway,
    Board,
    CriticLossExplosion,
    Detector,
    DropFromBest,
    Finding,
    LeadingShift,
    PPOEntropyCollapse,
    QDivergence,
    RunContext,
    SACEntropyCollapse,
    ThroughputDrop,
    detector_from_state,
)

STATE_VERSION = 1
CLEAR_POINTS = 3  # updates without the condition before an episode counts as over
ALL_SIGNATURES = tuple(sig.TITLES)
# Leading indicators watched for sudden shifts, and whether each is compared in log space (positive series whose
# changes are multiplicative) or as is (entropy in nats, Q and the alpha loss, which may cross zero). PPO's value
# loss is left out: its targets are the returns of the episodes just collected, so it jumps with every dip of
# a healthy run (by 10^3 on CartPole) and is no independent evidence; SAC's critic loss is measured on replay
# data, so it answers a change of reward or dynamics, not the latest episodes.
LEADING: dict[str, bool] = {
    names.ALPHA: True,
    names.ENTROPY: False,
    names.Q_VALUE: False,
    names.CRITIC_LOSS: True,
    names.KL: True,
    names.CLIP_FRACTION: False,
    names.ALPHA_LOSS: False,
}


class _Route:
    """What one key's points go to, worked out at its first point (the run context is fixed for a Monitor).

    `runs` holds the (detector name, factory) pairs of a signal whose detectors never change; None where they
    depend on what else the run has logged so far (`Monitor._changing_runs` works them out at every point)."""

    __slots__ = ("latest", "lead", "performance", "reward_source", "runs", "throughput")

    def __init__(self) -> None:
        self.latest = ""  # the Board.latest entry this key's points update
        # its LeadingShift's name and factory, for a leading indicator
        self.lead: tuple[str, Any] | None = None
        self.runs: list[tuple[str, Any]] | None = []
        self.performance = False  # a return or success series: its DropFromBest informs the Board
        self.reward_source: str | None = None  # the source whose reward scale its points update
        self.throughput = False  # a logged throughput: the wall-time clock is not needed

    @classmethod
    def of(cls, key: str, signal: names.Signal, ctx: RunContext) -> _Route:
        route = cls()
        route.latest = f"{signal.name}:{signal.source}"
        log = LEADING.get(signal.name)
        if log is not None:
            route.lead = (f"lead:{key}", lambda: LeadingShift(key, signal.name, log=log))
        # training episodes end under the policy that played them (eval ones are played at the step logged)
        lag = signal.source if signal.source == "train" else None
        if signal.name == names.RETURN:
            route.runs = [(f"return:{key}", lambda: DropFromBest(key, sig.RETURN_CRASH, lag_source=lag))]
            route.performance = True
            route.reward_source = signal.source
        elif signal.name == names.SUCCESS:
            route.runs = [
                (f"success:{key}", lambda: DropFromBest(key, sig.SUCCESS_CRASH, floor=0.0, min_gain=0.2))
            ]
            route.performance = True
        elif signal.name == names.EPISODE_LEN:
            route.reward_source = signal.source
            if ctx.terminates_on_failure is not False:
                route.runs = [
                    (
                        f"eplen:{key}",
                        lambda: DropFromBest(
                            key, sig.EPISODE_LENGTH_CRASH, min_growth_ratio=1.5, lag_source=lag
                        ),
                    )
                ]
        elif signal.name == names.Q_VALUE:
            route.runs = [(f"q:{key}", lambda: QDivergence(key))]
        elif signal.name == names.CRITIC_LOSS:
            route.runs = [(f"qloss:{key}", lambda: CriticLossExplosion(key))]
        elif signal.name == names.SATURATION:
            route.runs = [(f"saturation:{key}", lambda: ActionSaturation(key))]
        elif signal.name == names.THROUGHPUT:
            route.throughput = True
            route.runs = [(f"throughput:{key}", lambda: ThroughputDrop(key, cumulative=signal.cumulative))]
        elif signal.name in (names.ALPHA, names.ENTROPY, names.ALPHA_LOSS, names.ACTOR_LOSS):
            route.runs = None
        return route


class Monitor:
    """Feeds one run's metric points to its collapse detectors and turns their findings into alerts."""

    def __init__(self, context: RunContext | dict[str, Any] | None = None) -> None:
        if isinstance(context, dict):
            unknown = set(context) - set(RunContext.__dataclass_fields__)
            if unknown:
                raise ValueError(f"unknown run context field(s): {', '.join(sorted(unknown))}")
            context = RunContext(**context)
        self.context = context or RunContext()
        bad = [s for s in self.context.disabled if s not in ALL_SIGNATURES]
        if bad:
            raise ValueError(
                f"unknown signature(s) to disable: {', '.join(bad)} (known: {', '.join(ALL_SIGNATURES)})"
            )
        self.board = Board()
        self.detectors: dict[str, Detector] = {}
        self.last_step: dict[str, int] = {}
        self.episodes: dict[str, dict[str, Any]] = {}
        self.alerts: list[Alert] = []
        self.clock_key: str | None = None
        self.clock_prev: list[float] | None = None
        # derived from the above, never saved: per-key lookups that would otherwise run on every point
        self._watched: dict[str, bool] = {}
        self._routes: dict[str, _Route] = {}
        self._rate_logged = False
        self._value = math.nan  # the point being fed, named in the evidence of what it raises

    # --- feeding -------------------------------------------------------------------------------------------
    def feed(
        self, key: str, step: int, value: float | str | None, wall_time: float | None = None
    ) -> list[Alert]:
        """Take one point and return the alerts it raises (usually none); None (JSON null) is a NaN."""
        if not isinstance(key, str) or not key:
            raise ValueError(f"metric key must be a non-empty string, got {key!r}")
        if type(step) is not int and (isinstance(step, bool) or not isinstance(step, int)):
            raise ValueError(f"{key}: step must be an integer, got {step!r}")
        x = value if type(value) is float else _as_float(key, value)
        last = self.last_step.get(key)
        if last is not None and step <= last:
            return []
        self.last_step[key] = step
        self._value = x
        out: list[Alert] = []
        watched = self._watched.get(key)
        if watched is None:
            watched = self._watched[key] = names.watched_for_non_finite(key)
        if not math.isfinite(x):
            if watched:
                finding = Finding(
                    "critical", step, {"metric": key, "value": x, "rule": "any NaN/Inf is fatal"}
                )
                out += self._report(sig.NON_FINITE, key, step, finding)
            return out
        if watched and self.episodes:
            self._settle(sig.NON_FINITE, key)
        signal = names.SIGNALS.get(key)  # names.signal_for, without the call
        if signal is not None:
            out = self._route(key, signal, step, x * signal.sign)
        if wall_time is not None and not self._rate_logged:
            out += self._clock(key, step, wall_time)
        return out

    def feed_many(self, points: Iterable[Any]) -> list[Alert]:
        """Take many points — (key, step, value[, wall_time]) tuples or objects with those attributes."""
        out: list[Alert] = []
        for p in points:
            if isinstance(p, tuple | list):
                out += self.feed(*p)
            elif isinstance(p, dict):
                out += self.feed(p["key"], p["step"], p["value"], p.get("wall_time"))
            else:
                out += self.feed(p.key, p.step, p.value, getattr(p, "wall_time", None))
        return out

    # --- routing -------------------------------------------------------------------------------------------
    def _detector(self, name: str, factory: Any) -> Detector:
        det = self.detectors.get(name)
        if det is None:
            det = factory()
            self.detectors[name] = det
        return det

    def _enabled(self, signature: str) -> bool:
        return signature not in self.context.disabled

    def _route(self, key: str, signal: names.Signal, step: int, x: float) -> list[Alert]:
        ctx = self.context
        board = self.board
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = _Route.of(key, signal, ctx)
        board.latest[route.latest] = x
        if route.lead is not None:
            # first, so the detectors fed this same point see the shift it completes
            lead = self.detectors.get(route.lead[0]) or self._detector(*route.lead)
            lead.update(step, x, ctx, board)
        if route.reward_source is not None:
            self._reward_scale(route.reward_source)
        if route.throughput:
            self._rate_logged = True
        runs = route.runs if route.runs is not None else self._changing_runs(key, signal, step, x)
        out: list[Alert] = []
        for name, factory in runs:
            det = self.detectors.get(name) or self._detector(name, factory)
            finding = det.update(step, x, ctx, board)
            if route.performance:
                assert isinstance(det, DropFromBest)
                if det.ratio is None:
                    board.perf_ratio.pop(key, None)
                else:
                    board.perf_ratio[key] = det.ratio
                board.unarmed[key] = det.unarmed()
                board.crashed[key] = finding is not None
            if finding is None:
                if self.episodes:
                    self._settle(det.signature, key)
            elif self._enabled(det.signature):
                out += self._report(det.signature, key, step, finding)
        return out

    def _changing_runs(self, key: str, signal: names.Signal, step: int, x: float) -> list[tuple[str, Any]]:
        """The detectors of a signal whose reading depends on what else the run has logged so far (alpha and
        its loss, the entropy, the actor loss), after feeding what those carry to the detectors they inform."""
        ctx = self.context
        runs: list[tuple[str, Any]] = []
        if signal.name == names.ALPHA:
            if ctx.algo != "ppo":
                runs.append((f"alpha:{key}", lambda: AlphaRunaway(key)))
                runs.append((f"alpha_collapse:{key}", lambda: AlphaCollapse(key)))
                for det in self.detectors.values():
                    if isinstance(det, SACEntropyCollapse):
                        det.feed_alpha(step, x)
                self.board.latest["alpha_seen"] = 1.0
        elif signal.name == names.ENTROPY:
            sac = ctx.algo == "sac" or (ctx.algo is None and "alpha_seen" in self.board.latest)
            if sac:
                name = f"sac_entropy:{key}"
                # entropy logged before alpha first appeared went to the PPO reading; this is SAC after all
                self.detectors.pop(f"ppo_entropy:{key}", None)
                if name not in self.detectors:
                    fresh = SACEntropyCollapse(key)
                    self._backfill_alpha(fresh)
                    self.detectors[name] = fresh
                runs.append((name, None))
            elif ctx.algo == "ppo" or ctx.algo is None:
                runs.append((f"ppo_entropy:{key}", lambda: PPOEntropyCollapse(key)))
        elif signal.name == names.ALPHA_LOSS:
            form = names.ALPHA_LOSS_FORM.get(key)
            if form is not None:
                for det in self.detectors.values():
                    if isinstance(det, AlphaCollapse):
                        det.feed_gap(step, x, form)
                        if det.gap is not None and det.gap[0] == step:
                            self.board.target_gap = [step, -det.gap[1]]
        elif signal.name == names.ACTOR_LOSS:
            # alpha log pi - Q: read as |Q| for SAC only (a PPO policy loss is another quantity), and only while
            # Q itself is not logged (Q's own detector is the better reading, and one is enough per point)
            if f"{names.Q_VALUE}:train" in self.board.latest or f"{names.Q_VALUE}:eval" in self.board.latest:
                self.detectors.pop(f"q:{key}", None)
            elif ctx.algo == "sac" or (ctx.algo is None and "alpha_seen" in self.board.latest):
                runs.append((f"q:{key}", lambda: QDivergence(key)))
        return runs

    def _backfill_alpha(self, det: Detector) -> None:
        for other in self.detectors.values():
            if isinstance(other, AlphaRunaway) and isinstance(det, SACEntropyCollapse):
                for s, v in other.pts:
                    det.feed_alpha(int(s), v)

    def _reward_scale(self, source: str) -> None:
        ret = self.board.latest.get(f"{names.RETURN}:{source}")
        length = self.board.latest.get(f"{names.EPISODE_LEN}:{source}")
        if ret is None or not length or length <= 0:
            return
        per_step = abs(ret) / length
        if self.board.reward_per_step is None or per_step > self.board.reward_per_step:
            self.board.reward_per_step = per_step
        if self.board.max_abs_return is None or abs(ret) > self.board.max_abs_return:
            self.board.max_abs_return = abs(ret)

    def _clock(self, key: str, step: int, wall_time: float | None) -> list[Alert]:
        """Throughput from wall times, for logs that carry no throughput metric of their own.

        The clock is the first key with a signal to carry a wall time: ingest feeds the detectors only the keys
        they read, so a key no detector reads never becomes the clock here either, and both paths agree.
        """
        if wall_time is None or self._rate_logged:
            return []
        if self.clock_key is None:
            if names.signal_for(key) is None:
                return []
            self.clock_key = key
        if key != self.clock_key:
            return []
        prev, self.clock_prev = self.clock_prev, [step, wall_time]
        if prev is None or step <= prev[0] or wall_time <= prev[1]:
            return []
        det = self._detector("throughput:wall_time", lambda: ThroughputDrop("wall_time", cumulative=False))
        assert isinstance(det, ThroughputDrop)
        finding = det.update_rate(step, (step - prev[0]) / (wall_time - prev[1]), self.context)
        if finding is None:
            self._settle(det.signature, "wall_time")
            return []
        return self._report(det.signature, "wall_time", step, finding) if self._enabled(det.signature) else []

    # --- episodes and deduplication -----------------------------------------------------------------------
    def _report(self, signature: str, key: str, step: int, finding: Any) -> list[Alert]:
        if not self._enabled(signature):
            return []
        ep = self.episodes.get(signature)
        escalates: int | None = None
        if ep is not None and ep["open"]:
            ep["quiet"] = 0
            ep["keys"] = sorted(set(ep["keys"]) | {key})
            if SEVERITY_RANK[finding.severity] <= SEVERITY_RANK[ep["severity"]]:
                return []
            escalates = int(ep.get("first_step", ep["last_step"]))
        elif ep is not None and step < ep["last_step"] + self.context.cooldown_steps():
            return []
        # the evidence names the logged point that fired it, whatever the detector computed from it
        evidence = {
            k: _spelled(v)
            for k, v in {"metric": key, **finding.evidence, "logged_value": self._value}.items()
        }
        if escalates is not None:
            evidence["escalates_alert_of_step"] = escalates  # the same episode: one alert row, now critical
        alert = Alert(
            signature=signature,
            severity=finding.severity,
            onset_step=int(min(finding.onset_step, step)),
            detected_step=int(step),
            key=key,
            evidence=evidence,
            advice=ADVICE[signature],
        )
        self.episodes[signature] = {
            "open": True,
            "severity": finding.severity,
            "last_step": step,
            "first_step": step if escalates is None else escalates,
            "quiet": 0,
            "keys": sorted({key} | set(ep["keys"] if ep and ep["open"] else [])),
        }
        self.alerts.append(alert)
        return [alert]

    def _settle(self, signature: str, key: str) -> None:
        ep = self.episodes.get(signature)
        if ep is None or not ep["open"] or key not in ep["keys"]:
            return
        ep["quiet"] += 1
        if ep["quiet"] >= CLEAR_POINTS:
            ep["open"] = False

    # --- state ---------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue later, as plain JSON."""
        return {
            "version": STATE_VERSION,
            "context": self.context.to_dict(),
            "board": {
                "perf_ratio": self.board.perf_ratio,
                "crashed": self.board.crashed,
                "unarmed": self.board.unarmed,
                "latest": self.board.latest,
                "reward_per_step": self.board.reward_per_step,
                "max_abs_return": self.board.max_abs_return,
                "leads": self.board.leads,
                "target_gap": self.board.target_gap,
            },
            "detectors": {name: det.state() for name, det in self.detectors.items()},
            "last_step": dict(self.last_step),
            "episodes": {k: dict(v) for k, v in self.episodes.items()},
            "alerts": [a.to_dict() for a in self.alerts],
            "clock_key": self.clock_key,
            "clock_prev": self.clock_prev,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Monitor:
        """A Monitor that carries on from `state_dict()`."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError(f"not a collapse monitor state of version {STATE_VERSION}")
        mon = cls(state["context"])
        board = state["board"]
        mon.board = Board(
            perf_ratio=dict(board["perf_ratio"]),
            crashed=dict(board["crashed"]),
            unarmed=dict(board.get("unarmed", {})),
            latest=dict(board["latest"]),
            reward_per_step=board["reward_per_step"],
            leads={k: list(v) for k, v in board.get("leads", {}).items()},
            max_abs_return=board.get("max_abs_return"),
            target_gap=board.get("target_gap"),
        )
        mon.detectors = {name: detector_from_state(s) for name, s in state["detectors"].items()}
        mon.last_step = {k: int(v) for k, v in state["last_step"].items()}
        mon.episodes = {k: dict(v) for k, v in state["episodes"].items()}
        mon.alerts = [Alert.from_dict(a) for a in state["alerts"]]
        mon.clock_key = state["clock_key"]
        mon.clock_prev = state["clock_prev"]
        mon._rate_logged = any(
            isinstance(d, ThroughputDrop) and d.key != "wall_time" for d in mon.detectors.values()
        )
        return mon


def _spelled(value: Any) -> Any:
    """A non-finite float as the API spells it ("NaN", "Infinity", "-Infinity"): alerts travel as plain JSON to
    the database, webhooks and `canary doctor --json`, and plain JSON has no NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")
    return value


def _as_float(key: str, value: float | str | None) -> float:
    if value is None:  # JSON null: how pandas and JavaScript write a NaN or an infinity
        return math.nan
    if isinstance(value, bool):
        raise ValueError(f"{key}: value must be a number, got a boolean")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        spelled = {
            "nan": math.nan,
            "infinity": math.inf,
            "-infinity": -math.inf,
            "inf": math.inf,
            "-inf": -math.inf,
            "null": math.nan,
        }
        if value.strip().lower() in spelled:
            return spelled[value.strip().lower()]
    raise ValueError(f"{key}: value must be a number or 'NaN'/'Infinity'/'-Infinity', got {value!r}")


def episodes_of(alerts: Iterable[Alert]) -> list[Alert]:
    """One alert per episode of a signature, as the server stores them: a critical escalation folded into the
    warning that opened its episode (the warning's onset kept; severity, detected step and evidence from the
    escalation, marked "escalated_from": "warning")."""
    out: list[Alert] = []
    opened: dict[
        tuple[str, int], int
    ] = {}  # (signature, detected step of the episode's first alert) -> index
    for alert in alerts:
        first = alert.evidence.get("escalates_alert_of_step")
        index = opened.get((alert.signature, int(first))) if first is not None else None
        if index is None:
            opened[(alert.signature, alert.detected_step)] = len(out)
            out.append(alert)
            continue
        was = out[index]
        out[index] = Alert(
            signature=was.signature,
            severity=alert.severity,
            onset_step=was.onset_step,
            detected_step=alert.detected_step,
            key=alert.key,
            evidence={**alert.evidence, "escalated_from": "warning"},
            advice=alert.advice,
        )
        opened[(alert.signature, alert.detected_step)] = index  # a later escalation names this one
    return out


def replay(points: Iterable[Any], context: RunContext | dict[str, Any] | None = None) -> list[Alert]:
    """All alerts a finished series of points raises, in the order they were raised."""
    mon = Monitor(context)
    mon.feed_many(points)
    return list(mon.alerts)
