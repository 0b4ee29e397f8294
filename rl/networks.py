"""Networks shared by the algorithms: an MLP builder, SAC's actors, and a batched critic ensemble.

The critic ensemble keeps the weights of all `num_q` critics stacked in one tensor per layer and evaluates them
with one batched matmul per layer (`torch.baddbmm`), so an ensemble of 2 or 10 critics costs a few large ops
instead of a Python loop over small ones: on a CPU, per-op overhead is most of the time at SAC's sizes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

Activation = Literal["relu", "tanh", "elu", "gelu", "silu"]

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
}

_LOG_2 = math.log(2.0)


def _activation(name: str) -> type[nn.Module]:
    try:
        return _ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose one of {sorted(_ACTIVATIONS)}") from None


def _check_sizes(in_dim: int, out_dim: int, hidden_sizes: Sequence[int]) -> None:
    if in_dim < 1 or out_dim < 1:
        raise ValueError(f"network input and output sizes must be positive, got in={in_dim}, out={out_dim}")
    if any(h < 1 for h in hidden_sizes):
        raise ValueError(f"hidden sizes must be positive, got {list(hidden_sizes)}")


def mlp(
    in_dim: int,
    out_dim: int,
    hidden_sizes: Sequence[int],
    *,
    activation: Activation = "relu",
    layer_norm: bool = False,
    orthogonal_init: bool = False,
    hidden_gain: float = math.sqrt(2.0),
    output_gain: float = 1.0,
) -> nn.Sequential:
    """Build Linear → [LayerNorm] → activation blocks and a final Linear (no activation on the output)."""
    _check_sizes(in_dim, out_dim, hidden_sizes)
    act = _activation(activation)
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden_sizes:
        linear = nn.Linear(last, width)
        if orthogonal_init:
            nn.init.orthogonal_(linear.weight, gain=hidden_gain)
            nn.init.zeros_(linear.bias)
        layers.append(linear)
        if layer_norm:
            layers.append(nn.LayerNorm(width))
        layers.append(act())
        last = width
    head = nn.Linear(last, out_dim)
    if orthogonal_init:
        nn.init.orthogonal_(head.weight, gain=output_gain)
        nn.init.zeros_(head.bias)
    layers.append(head)
    return nn.Sequential(*layers)


def tanh_log_det_jacobian(pre_tanh: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) per component, in a form that stays finite for large |u|."""
    return 2.0 * (_LOG_2 - pre_tanh - F.softplus(-2.0 * pre_tanh))


class SquashedGaussianActor(nn.Module):
    """SAC's continuous policy: a Gaussian in pre-tanh space squashed into [-1, 1] by tanh.

    log_std is squashed into [log_std_min, log_std_max] with a tanh rescale (smooth, unlike a clamp, so its
    gradient never dies at the bounds).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        *,
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
        activation: Activation = "relu",
        layer_norm: bool = False,
        orthogonal_init: bool = False,
    ) -> None:
        super().__init__()
        if log_std_min >= log_std_max:
            raise ValueError(f"log_std_min ({log_std_min}) must be below log_std_max ({log_std_max})")
        self.act_dim = act_dim
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)
        # One head emits mean and log_std together: one matmul instead of two.
        self.net = mlp(
            obs_dim,
            2 * act_dim,
            hidden_sizes,
            activation=activation,
            layer_norm=layer_norm,
            orthogonal_init=orthogonal_init,
            output_gain=0.01,
        )

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and bounded log_std of the pre-tanh Gaussian."""
        mean, raw_log_std = self.net(obs).chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (
            torch.tanh(raw_log_std) + 1.0
        )
        return mean, log_std

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action in [-1, 1] and its log-probability (tanh Jacobian included), shape [B]."""
        mean, log_std = self(obs)
        std = log_std.exp()
        noise = torch.randn_like(mean)
        pre_tanh = mean + std * noise
        # Gaussian log-density written out: cheaper than building a torch.distributions object per update.
        gauss = -0.5 * noise.square() - log_std - 0.5 * math.log(2.0 * math.pi)
        log_prob = (gauss - tanh_log_det_jacobian(pre_tanh)).sum(-1)
        return torch.tanh(pre_tanh), log_prob

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """A stochastic action for collecting data (no log-probability needed)."""
        mean, log_std = self(obs)
        return torch.tanh(mean + log_std.exp() * torch.randn_like(mean))

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """The evaluation action tanh(mean)."""
        mean, _ = self(obs)
        return torch.tanh(mean)


class CategoricalActor(nn.Module):
    """Discrete SAC's policy: logits over |A| actions (Christodoulou 2019 uses the exact expectation over them)."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (256, 256),
        *,
        activation: Activation = "relu",
        layer_norm: bool = False,
        orthogonal_init: bool = False,
    ) -> None:
        super().__init__()
        if n_actions < 2:
            raise ValueError(f"a categorical actor needs at least 2 actions, got {n_actions}")
        self.n_actions = n_actions
        self.net = mlp(
            obs_dim,
            n_actions,
            hidden_sizes,
            activation=activation,
            layer_norm=layer_norm,
            orthogonal_init=orthogonal_init,
            output_gain=0.01,
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Unnormalised logits, shape [B, |A|]."""
        return self.net(obs)

    def probs_and_log_probs(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """π(·|s) and log π(·|s), each [B, |A|]."""
        log_probs = torch.log_softmax(self(obs), dim=-1)
        return log_probs.exp(), log_probs

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """A sampled action index per row, int64 [B]."""
        return torch.multinomial(torch.softmax(self(obs), dim=-1), 1).squeeze(-1)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """The most likely action per row, int64 [B]."""
        return self(obs).argmax(dim=-1)


class CriticEnsemble(nn.Module):
    """`num_q` independent MLP critics evaluated in one batched pass.

    Continuous SAC feeds `cat(obs, action)` and reads one value per critic; discrete SAC feeds `obs` and reads
    |A| values per critic. Each hidden block is Linear → [LayerNorm] → ReLU, as in the fast-SAC study.
    Output shape: [num_q, B, out_dim].
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        num_q: int = 2,
        hidden_sizes: Sequence[int] = (256, 256),
        *,
        layer_norm: bool = True,
        orthogonal_init: bool = False,
    ) -> None:
        super().__init__()
        _check_sizes(in_dim, out_dim, hidden_sizes)
        if num_q < 1:
            raise ValueError(f"num_q must be at least 1, got {num_q}")
        self.num_q = num_q
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.layer_norm = layer_norm
        sizes = [in_dim, *hidden_sizes, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.norm_weights = nn.ParameterList()
        self.norm_biases = nn.ParameterList()
        for i, (fan_in, fan_out) in enumerate(pairwise(sizes)):
            weight = torch.empty(num_q, fan_in, fan_out)
            bias = torch.empty(num_q, 1, fan_out)
            for q in range(num_q):
                # Initialise each member as nn.Linear would (or orthogonally), each independently.
                layer = nn.Linear(fan_in, fan_out)
                if orthogonal_init:
                    nn.init.orthogonal_(layer.weight, gain=math.sqrt(2.0) if i < len(sizes) - 2 else 1.0)
                    nn.init.zeros_(layer.bias)
                weight[q] = layer.weight.detach().t()
                bias[q, 0] = layer.bias.detach()
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))
            if layer_norm and i < len(sizes) - 2:
                self.norm_weights.append(nn.Parameter(torch.ones(num_q, 1, fan_out)))
                self.norm_biases.append(nn.Parameter(torch.zeros(num_q, 1, fan_out)))

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """Evaluate every critic (or only `members`, an index tensor) on the same input x [B, in_dim]."""
        if x.dim() != 2 or x.shape[1] != self.in_dim:
            raise ValueError(f"critic input must be [batch, {self.in_dim}], got {list(x.shape)}")
        n = self.num_q if members is None else members.numel()
        h = x.unsqueeze(0).expand(n, -1, -1)
        last = len(self.weights) - 1
        for i in range(last + 1):
            weight, bias = self.weights[i], self.biases[i]
            if members is not None:
                weight, bias = weight.index_select(0, members), bias.index_select(0, members)
            h = torch.baddbmm(bias, h, weight)
            if i == last:
                break
            if self.layer_norm:
                gain, shift = self.norm_weights[i], self.norm_biases[i]
                if members is not None:
                    gain, shift = gain.index_select(0, members), shift.index_select(0, members)
                # Normalise without affine, then apply each member's own gain and shift.
                h = torch.addcmul(shift, F.layer_norm(h, h.shape[-1:]), gain)
            h = F.relu(h)
        return h
