"""Networks: the MLP builder, the squashed-Gaussian and categorical actors, the batched critic ensemble."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from rl.networks import CategoricalActor, CriticEnsemble, SquashedGaussianActor, mlp, tanh_log_det_jacobian


def test_mlp_layout_layer_norm_and_orthogonal_init() -> None:
    net = mlp(4, 2, [8, 8], activation="tanh", layer_norm=True, orthogonal_init=True, output_gain=0.01)
    kinds = [type(m) for m in net]
    assert kinds == [nn.Linear, nn.LayerNorm, nn.Tanh, nn.Linear, nn.LayerNorm, nn.Tanh, nn.Linear]
    first = net[0]
    assert isinstance(first, nn.Linear)
    gram = first.weight.T @ first.weight  # [8, 4]: columns orthogonal, gain sqrt(2)
    torch.testing.assert_close(gram, 2.0 * torch.eye(4), atol=1e-5, rtol=0)
    assert torch.count_nonzero(first.bias) == 0
    assert net(torch.randn(5, 4)).shape == (5, 2)


def test_mlp_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown activation"):
        mlp(4, 2, [8], activation="swish")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="hidden sizes"):
        mlp(4, 2, [0])
    with pytest.raises(ValueError, match="positive"):
        mlp(0, 2, [8])


def test_tanh_jacobian_is_stable_and_exact() -> None:
    u = torch.tensor([-30.0, -2.0, 0.0, 1.5, 30.0])
    value = tanh_log_det_jacobian(u)
    assert torch.isfinite(value).all()
    torch.testing.assert_close(value[1:4], torch.log(1 - torch.tanh(u[1:4]) ** 2))


def test_squashed_gaussian_log_prob_matches_torch_distributions() -> None:
    torch.manual_seed(0)
    actor = SquashedGaussianActor(3, 2, [16])
    obs = torch.randn(64, 3)
    torch.manual_seed(1)
    action, log_prob = actor.sample(obs)
    mean, log_std = actor(obs)
    reference = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform(cache_size=1)])
    # Recover the pre-tanh sample the same way: same seed, same noise.
    torch.manual_seed(1)
    pre_tanh = mean + log_std.exp() * torch.randn_like(mean)
    expected = reference.log_prob(torch.tanh(pre_tanh)).sum(-1)
    torch.testing.assert_close(action, torch.tanh(pre_tanh))
    torch.testing.assert_close(log_prob, expected, atol=1e-3, rtol=1e-4)
    assert action.abs().max() <= 1.0


def test_log_std_is_bounded_and_deterministic_action_is_tanh_mean() -> None:
    actor = SquashedGaussianActor(2, 3, [8], log_std_min=-4.0, log_std_max=1.0)
    head = actor.net[-1]
    assert isinstance(head, nn.Linear)
    with torch.no_grad():
        head.bias.fill_(100.0)  # saturate the raw log_std
    _, log_std = actor(torch.randn(4, 2))
    assert log_std.max().item() == pytest.approx(1.0)
    with torch.no_grad():
        head.bias.fill_(-100.0)
    _, log_std = actor(torch.randn(4, 2))
    assert log_std.min().item() == pytest.approx(-4.0)
    obs = torch.randn(4, 2)
    torch.testing.assert_close(actor.deterministic(obs), torch.tanh(actor(obs)[0]))
    with pytest.raises(ValueError, match="log_std_min"):
        SquashedGaussianActor(2, 1, [8], log_std_min=1.0, log_std_max=1.0)


def test_categorical_actor() -> None:
    actor = CategoricalActor(4, 3, [16])
    obs = torch.randn(10, 4)
    probs, log_probs = actor.probs_and_log_probs(obs)
    torch.testing.assert_close(probs.sum(-1), torch.ones(10))
    torch.testing.assert_close(log_probs.exp(), probs)
    sampled = actor.explore(obs)
    assert sampled.dtype == torch.long
    assert sampled.shape == (10,)
    assert ((sampled >= 0) & (sampled < 3)).all()
    torch.testing.assert_close(actor.deterministic(obs), probs.argmax(-1))
    with pytest.raises(ValueError, match="at least 2 actions"):
        CategoricalActor(4, 1)


def _member_forward(ens: CriticEnsemble, q: int, x: torch.Tensor) -> torch.Tensor:
    """One ensemble member evaluated as a plain MLP, for reference."""
    h = x
    last = len(ens.weights) - 1
    for i in range(last + 1):
        h = h @ ens.weights[i][q] + ens.biases[i][q, 0]
        if i == last:
            break
        if ens.layer_norm:
            h = F.layer_norm(h, h.shape[-1:], ens.norm_weights[i][q, 0], ens.norm_biases[i][q, 0])
        h = F.relu(h)
    return h


@pytest.mark.parametrize("layer_norm", [True, False])
def test_ensemble_matches_independent_members(layer_norm: bool) -> None:
    torch.manual_seed(0)
    ens = CriticEnsemble(5, 2, num_q=3, hidden_sizes=[16, 8], layer_norm=layer_norm)
    with torch.no_grad():  # non-trivial LayerNorm affine, different per member
        for p in ens.norm_weights:
            p.uniform_(0.5, 1.5)
        for p in ens.norm_biases:
            p.uniform_(-0.5, 0.5)
    x = torch.randn(7, 5)
    out = ens(x)
    assert out.shape == (3, 7, 2)
    for q in range(3):
        torch.testing.assert_close(out[q], _member_forward(ens, q, x))
    subset = ens(x, torch.tensor([2, 0]))
    torch.testing.assert_close(subset, out[[2, 0]])


def test_ensemble_members_are_initialised_independently_and_train() -> None:
    ens = CriticEnsemble(4, 1, num_q=2, hidden_sizes=[32])
    assert not torch.equal(ens.weights[0][0], ens.weights[0][1])
    bound = 1 / math.sqrt(4)  # nn.Linear's init range for fan_in 4
    assert ens.weights[0].abs().max() <= bound
    x, y = torch.randn(64, 4), torch.randn(64)
    opt = torch.optim.Adam(ens.parameters(), lr=1e-2)
    first = None
    for _ in range(100):
        loss = (ens(x).squeeze(-1) - y).square().mean()
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_ensemble_rejects_bad_input() -> None:
    ens = CriticEnsemble(4, 1, num_q=2, hidden_sizes=[8])
    with pytest.raises(ValueError, match=r"critic input must be \[batch, 4\]"):
        ens(torch.randn(3, 5))
    with pytest.raises(ValueError, match="num_q"):
        CriticEnsemble(4, 1, num_q=0)
