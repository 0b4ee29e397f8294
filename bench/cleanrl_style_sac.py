"""A single-file SAC for continuous actions that logs the way CleanRL's SAC does, for the labelled collapse set.

It reads top to bottom like CleanRL's `sac_continuous_action.py` (twin soft Q networks with targets, a tanh
Gaussian actor with its log-std squashed into [-5, 2], delayed actor updates, automatic entropy tuning) and
writes a TensorBoard event file under CleanRL's names: charts/episodic_return, charts/episodic_length,
charts/SPS (int(global_step / elapsed), cumulative), losses/qf1_values, losses/qf2_values, losses/qf1_loss,
losses/qf2_loss, losses/qf_loss, losses/actor_loss, losses/alpha, losses/alpha_loss, and the arguments as the
markdown "hyperparameters" text table. The code is our own; only the logging convention is CleanRL's.

An intervention (`--intervene-at STEP` with a new target entropy, tau or learning rate) changes the live run
at that step, as the collapse set needs. `--truth-file` writes what CleanRL does not log (the policy's entropy,
mean Q and action saturation on a replay batch) beside the event file, for the labelling rule only.

    python bench/cleanrl_style_sac.py --env-id Hopper-v5 --total-timesteps 12000 --seed 1 --logdir runs/x
"""

from __future__ import annotations

import argparse
import random
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.tensorboard import SummaryWriter

if TYPE_CHECKING:
    from collapse_runs import RunSpec

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@dataclass
class Args:
    """The run's settings; all of them go to the hyperparameters table."""

    exp_name: str = "cleanrl_style_sac"
    env_id: str = "Hopper-v5"
    seed: int = 1
    total_timesteps: int = 12_000
    buffer_size: int = 1_000_000
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 128
    learning_starts: int = 1_000
    policy_lr: float = 1e-3
    q_lr: float = 1e-3
    policy_frequency: int = 2  # actor (and alpha) updates every 2 steps, twice, as CleanRL's delayed update
    target_network_frequency: int = 1
    hidden: int = 64
    alpha: float = 0.2  # the fixed alpha when autotune is off
    autotune: bool = True
    log_every: int = 250  # CleanRL logs its losses every 100 steps; 250 keeps the stored log small
    intervene_at: int = -1  # the step an intervention starts (-1: none)
    new_target_entropy: float | None = None
    new_tau: float | None = None
    new_lr: float | None = None  # for the actor, both critics and alpha
    logdir: str = "runs"
    truth_file: str | None = None


class SoftQNetwork(nn.Module):
    """Q(s, a) for one critic."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim + act_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=1))


class Actor(nn.Module):
    """A tanh-squashed Gaussian policy rescaled to the action bounds."""

    action_scale: torch.Tensor
    action_bias: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.mean = nn.Linear(hidden, act_dim)
        self.log_std = nn.Linear(hidden, act_dim)
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))

    def get_action(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A sampled action, its log-probability (summed over dimensions) and the squashed pre-scale action."""
        h = self.trunk(obs)
        mean = self.mean(h)
        log_std = torch.tanh(self.log_std(h))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
        normal = torch.distributions.Normal(mean, log_std.exp())
        u = normal.rsample()
        squashed = torch.tanh(u)
        action = squashed * self.action_scale + self.action_bias
        # change of variables through tanh and the rescale
        log_prob = normal.log_prob(u) - torch.log(self.action_scale * (1 - squashed.pow(2)) + 1e-6)
        return action, log_prob.sum(1, keepdim=True), squashed


class ReplayBuffer:
    """Transitions in preallocated arrays; `done` is termination only (a time-limit truncation bootstraps)."""

    def __init__(self, size: int, obs_dim: int, act_dim: int) -> None:
        self.obs = np.zeros((size, obs_dim), np.float32)
        self.next_obs = np.zeros((size, obs_dim), np.float32)
        self.act = np.zeros((size, act_dim), np.float32)
        self.rew = np.zeros((size, 1), np.float32)
        self.done = np.zeros((size, 1), np.float32)
        self.size, self.pos, self.full = size, 0, False

    def add(self, obs: np.ndarray, next_obs: np.ndarray, act: np.ndarray, rew: float, done: bool) -> None:
        self.obs[self.pos], self.next_obs[self.pos], self.act[self.pos] = obs, next_obs, act
        self.rew[self.pos], self.done[self.pos] = rew, float(done)
        self.pos = (self.pos + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size if self.full else self.pos, size=n)
        return tuple(
            torch.as_tensor(a[idx]) for a in (self.obs, self.act, self.next_obs, self.rew, self.done)
        )


def train(args: Args) -> str | None:
    """Train and log; returns why training stopped early (a NaN reached the actor), or None when it ran out."""
    torch.set_num_threads(1)
    # torch's default (a NaN reaching the actor raises), set again since the benchmark's SB3 runs in the same
    # process may have turned it off
    torch.distributions.Distribution.set_default_validate_args(True)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    writer = SummaryWriter(args.logdir)
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n" + "\n".join(f"|{f.name}|{getattr(args, f.name)}|" for f in fields(args)),
    )
    truth: Any = None
    if args.truth_file:
        from collapse_log_writers import PointsWriter  # the benchmark's writer: only a labelled run needs it

        truth = PointsWriter(Path(args.truth_file))

    env = gym.wrappers.RecordEpisodeStatistics(gym.make(args.env_id))
    assert isinstance(env.action_space, gym.spaces.Box), "continuous actions only"
    assert isinstance(env.observation_space, gym.spaces.Box)
    env.action_space.seed(args.seed)
    obs_dim = int(np.prod(env.observation_space.shape or ()))
    act_dim = int(np.prod(env.action_space.shape or ()))
    low, high = env.action_space.low, env.action_space.high

    actor = Actor(obs_dim, act_dim, args.hidden, low, high)
    qf1, qf2 = SoftQNetwork(obs_dim, act_dim, args.hidden), SoftQNetwork(obs_dim, act_dim, args.hidden)
    qf1_target, qf2_target = (
        SoftQNetwork(obs_dim, act_dim, args.hidden),
        SoftQNetwork(obs_dim, act_dim, args.hidden),
    )
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_optimizer = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.q_lr)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr)
    target_entropy = -float(act_dim)
    log_alpha = torch.zeros(1, requires_grad=True)
    alpha = log_alpha.exp().item() if args.autotune else args.alpha
    a_optimizer = torch.optim.Adam([log_alpha], lr=args.q_lr)
    tau = args.tau

    rb = ReplayBuffer(min(args.buffer_size, args.total_timesteps), obs_dim, act_dim)
    start_time = time.time()
    obs, _ = env.reset(seed=args.seed)
    actor_loss = alpha_loss = torch.zeros(())
    global_step = 0
    try:
        for global_step in range(args.total_timesteps):
            if global_step == args.intervene_at:
                if args.new_target_entropy is not None:
                    target_entropy = args.new_target_entropy
                if args.new_tau is not None:
                    tau = args.new_tau
                if args.new_lr is not None:
                    for opt in (q_optimizer, actor_optimizer, a_optimizer):
                        for group in opt.param_groups:
                            group["lr"] = args.new_lr

            if global_step < args.learning_starts:
                action = env.action_space.sample()
            else:
                with torch.no_grad():
                    action = actor.get_action(torch.as_tensor(obs, dtype=torch.float32)[None])[0][0].numpy()
            next_obs, reward, terminated, truncated, info = env.step(action)
            if "episode" in info:
                writer.add_scalar("charts/episodic_return", float(info["episode"]["r"]), global_step)
                writer.add_scalar("charts/episodic_length", int(info["episode"]["l"]), global_step)
            rb.add(obs, next_obs, action, float(reward), terminated)
            obs = next_obs
            if terminated or truncated:
                obs, _ = env.reset()

            if global_step < args.learning_starts:
                continue
            b_obs, b_act, b_next, b_rew, b_done = rb.sample(args.batch_size, rng)
            with torch.no_grad():
                next_act, next_logp, _ = actor.get_action(b_next)
                min_q_next = (
                    torch.min(qf1_target(b_next, next_act), qf2_target(b_next, next_act)) - alpha * next_logp
                )
                next_q = b_rew + (1 - b_done) * args.gamma * min_q_next
            qf1_a_values, qf2_a_values = qf1(b_obs, b_act), qf2(b_obs, b_act)
            qf1_loss, qf2_loss = F.mse_loss(qf1_a_values, next_q), F.mse_loss(qf2_a_values, next_q)
            qf_loss = qf1_loss + qf2_loss
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()

            if global_step % args.policy_frequency == 0:
                for _ in range(args.policy_frequency):
                    pi, logp, _ = actor.get_action(b_obs)
                    min_q_pi = torch.min(qf1(b_obs, pi), qf2(b_obs, pi))
                    actor_loss = (alpha * logp - min_q_pi).mean()
                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    actor_optimizer.step()
                    if args.autotune:
                        with torch.no_grad():
                            _, logp, _ = actor.get_action(b_obs)
                        alpha_loss = (-log_alpha.exp() * (logp + target_entropy)).mean()
                        a_optimizer.zero_grad()
                        alpha_loss.backward()
                        a_optimizer.step()
                        alpha = log_alpha.exp().item()

            if global_step % args.target_network_frequency == 0:
                for net, target in ((qf1, qf1_target), (qf2, qf2_target)):
                    for p, tp in zip(net.parameters(), target.parameters(), strict=True):
                        tp.data.copy_(tau * p.data + (1 - tau) * tp.data)

            if global_step % args.log_every == 0:
                writer.add_scalar("losses/qf1_values", qf1_a_values.mean().item(), global_step)
                writer.add_scalar("losses/qf2_values", qf2_a_values.mean().item(), global_step)
                writer.add_scalar("losses/qf1_loss", qf1_loss.item(), global_step)
                writer.add_scalar("losses/qf2_loss", qf2_loss.item(), global_step)
                writer.add_scalar("losses/qf_loss", qf_loss.item() / 2.0, global_step)
                writer.add_scalar("losses/actor_loss", actor_loss.item(), global_step)
                writer.add_scalar("losses/alpha", alpha, global_step)
                writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)
                if args.autotune:
                    writer.add_scalar("losses/alpha_loss", alpha_loss.item(), global_step)
                if truth is not None:
                    _write_truth(truth, actor, qf1, qf2, rb, rng, global_step)
    except ValueError as exc:  # a NaN reached the actor: torch's Normal refuses it and training dies
        return f"training stopped at step {global_step}: {str(exc).splitlines()[0][:120]}"
    finally:  # what was logged up to a crash is kept, as a flushed writer keeps it
        env.close()
        writer.close()
        if truth is not None:
            truth.close()
    return None


def _write_truth(
    truth: Any, actor: Actor, qf1: nn.Module, qf2: nn.Module, rb: ReplayBuffer, rng: Any, step: int
) -> None:
    """Entropy, mean Q and saturation of the current policy on a replay batch, under Canary's names."""
    b_obs = rb.sample(256, rng)[0]
    with torch.no_grad():
        act, logp, squashed = actor.get_action(b_obs)
        q = torch.cat([qf1(b_obs, act), qf2(b_obs, act)], dim=1)
    now = time.time()
    truth.write(step, now, "losses/entropy", float(-logp.mean()))
    truth.write(step, now, "losses/qf_mean_values", float(q.mean()))
    truth.write(step, now, "train/action_saturation", float((squashed.abs() > 0.99).float().mean()))


def train_spec(spec: RunSpec, out_dir: Path) -> tuple[Path, str | None]:
    """Train one run of the labelled set: its event file in out_dir/NAME/, its truth file beside it."""
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="collapse_log_"))
    iv = spec.intervention
    params = iv.params if iv else {}
    if iv is not None and (iv.kind not in ("target_entropy", "tau", "lr") or "until" in params):
        raise ValueError(
            f"{spec.name}: this script applies a target entropy, tau or learning-rate change that stays, not "
            f"{iv.kind!r}{' with an end' if 'until' in params else ''}"
        )
    args = Args(
        exp_name=spec.name,
        env_id=spec.env_id,
        seed=spec.seed,
        total_timesteps=spec.total_timesteps,
        log_every=spec.log_every,
        intervene_at=iv.at_step if iv else -1,
        new_target_entropy=params.get("value") if iv and iv.kind == "target_entropy" else None,
        new_tau=params.get("value") if iv and iv.kind == "tau" else None,
        new_lr=params.get("lr")
        if iv and iv.kind == "tau"
        else (params.get("value") if iv and iv.kind == "lr" else None),
        logdir=str(tmp / "run"),
        truth_file=str(tmp / "truth.jsonl.gz"),
        **spec.hparams,
    )
    ended = train(args)
    target = out_dir / spec.name
    shutil.rmtree(target, ignore_errors=True)
    target.mkdir(parents=True)
    for f in (tmp / "run").glob("events.out.tfevents.*"):
        shutil.copy(f, target / f.name)
    shutil.copy(tmp / "truth.jsonl.gz", out_dir / f"{spec.name}.truth.jsonl.gz")
    shutil.rmtree(tmp, ignore_errors=True)
    return target, ended


def _parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            parser.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=default)
        elif default is None:
            parser.add_argument(flag, type=float if f.name.startswith("new_") else str, default=None)
        else:
            parser.add_argument(flag, type=type(default), default=default)
    return Args(**vars(parser.parse_args(argv)))


if __name__ == "__main__":
    train(_parse())
