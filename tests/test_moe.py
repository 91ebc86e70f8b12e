"""Tests of the sparse MoE fusion branch and its drop-in residual linear."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn

from lerobot_ccvla.policies.ccvla.moe import MoEResidualLinear, SparseMoE

torch.set_num_threads(1)

E = 4


def _randomise_outputs(moe: SparseMoE) -> None:
    """Give the (zero-initialised) last expert layers non-zero weights."""
    with torch.no_grad():
        for expert in moe.experts:
            nn.init.normal_(expert[-1].weight, std=0.3)
            nn.init.normal_(expert[-1].bias, std=0.3)


def _cyclic_router(moe: SparseMoE, second: float) -> Tensor:
    """Router so that one-hot input e prefers expert e, then e+1 (weight ``second``): uniform routing.

    Returns router inputs (E·3 tokens, one-hot over E) as (1, 3E, E).
    """
    w = torch.eye(E) * 4.0 + torch.roll(torch.eye(E), 1, dims=0) * second
    with torch.no_grad():
        moe.router.weight.copy_(w)
        moe.router.bias.zero_()
    return torch.eye(E).repeat(3, 1).unsqueeze(0)


def test_shapes_and_validation() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(in_dim=8, out_dim=5, router_dim=3, num_experts=E, top_k=2, hidden_dim=16)
    assert moe(torch.randn(2, 7, 8), torch.randn(2, 7, 3)).shape == (2, 7, 5)
    for bad_k in (0, E + 1):
        with pytest.raises(ValueError, match="top_k"):
            SparseMoE(8, 5, 3, num_experts=E, top_k=bad_k)
    with pytest.raises(ValueError, match="router_dim"):
        moe(torch.randn(2, 7, 8), torch.randn(2, 7, 4))
    with pytest.raises(ValueError, match="leading shape"):
        moe(torch.randn(2, 7, 8), torch.randn(2, 6, 3))


@pytest.mark.parametrize("top_k", [1, 2, 3])
def test_exactly_k_experts_with_renormalised_gates(top_k: int) -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, 3, num_experts=E, top_k=top_k)
    _, gates, indices = moe.route(torch.randn(50, 3))
    assert gates.shape == indices.shape == (50, top_k)
    assert (gates > 0).all()
    torch.testing.assert_close(gates.sum(-1), torch.ones(50))
    # k distinct experts per token
    assert all(len(set(row.tolist())) == top_k for row in indices)


def test_top1_output_is_the_single_chosen_expert() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, 3, num_experts=E, top_k=1, zero_init_output=False)
    x, r = torch.randn(2, 6, 8), torch.randn(2, 6, 3)
    out = moe(x, r)
    chosen = moe.router(r).argmax(-1)
    assert len(set(chosen.flatten().tolist())) > 1  # the check covers several experts
    for b in range(2):
        for t in range(6):
            expected = moe.experts[int(chosen[b, t])](x[b, t])
            torch.testing.assert_close(out[b, t], expected)


def test_top_all_equals_dense_softmax_mixture() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, 3, num_experts=E, top_k=E, zero_init_output=False)
    x, r = torch.randn(3, 4, 8), torch.randn(3, 4, 3)
    probs = moe.router(r).softmax(-1)
    dense = sum(probs[..., e : e + 1] * moe.experts[e](x) for e in range(E))
    torch.testing.assert_close(moe(x, r), dense)


def test_zero_init_output_is_exactly_zero() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, 3, num_experts=E, top_k=2)
    out = moe(torch.randn(2, 10, 8) * 10, torch.randn(2, 10, 3))
    assert torch.equal(out, torch.zeros_like(out))
    # without zero init the branch is not silent
    dense = SparseMoE(8, 5, 3, zero_init_output=False)
    assert dense(torch.randn(2, 10, 8), torch.randn(2, 10, 3)).abs().sum() > 0


def test_residual_linear_is_bit_exact_plain_linear_at_init() -> None:
    torch.manual_seed(0)
    plain = nn.Linear(16, 13)
    layer = MoEResidualLinear.from_linear(plain, router_dim=6, num_experts=E, top_k=2)
    assert torch.equal(layer.weight, plain.weight) and torch.equal(layer.bias, plain.bias)
    x = torch.randn(3, 40, 16)
    expected = plain(x)
    assert torch.equal(layer(x), expected)  # no context yet
    assert layer.aux == {}
    layer.set_router_context(torch.randn(3, 6))
    assert torch.equal(layer(x), expected)  # context set, branch active but zero
    assert set(layer.aux) == {"balance_loss", "z_loss", "expert_load"}
    layer.enabled = False
    assert torch.equal(layer(x), expected) and layer.aux == {}


def test_residual_linear_plain_when_disabled_even_after_training_the_branch() -> None:
    torch.manual_seed(0)
    layer = MoEResidualLinear(16, 13, router_dim=6)
    _randomise_outputs(layer.moe)
    x, ctx = torch.randn(2, 5, 16), torch.randn(2, 6)
    layer.set_router_context(ctx)
    with_branch = layer(x)
    plain = nn.functional.linear(x, layer.weight, layer.bias)
    assert (with_branch - plain).abs().max() > 1e-3
    layer.set_router_context(None)
    assert torch.equal(layer(x), plain)
    layer.set_router_context(ctx)
    layer.enabled = False
    assert torch.equal(layer(x), plain)


def test_context_broadcast_and_shapes() -> None:
    torch.manual_seed(0)
    layer = MoEResidualLinear(16, 13, router_dim=6)
    _randomise_outputs(layer.moe)
    x, ctx = torch.randn(2, 5, 16), torch.randn(2, 6)
    layer.set_router_context(ctx)
    broadcast = layer(x)
    layer.set_router_context(ctx.unsqueeze(1).expand(-1, 5, -1))
    torch.testing.assert_close(layer(x), broadcast)
    layer.set_router_context(ctx)
    torch.testing.assert_close(layer(x[:, 2]), broadcast[:, 2])  # 2-D input (B, in)
    with pytest.raises(ValueError, match="does not match"):
        layer(torch.randn(3, 5, 16))  # stale context from a batch of 2
    with pytest.raises(ValueError, match="router context"):
        layer.set_router_context(torch.randn(2, 7))


def test_gradients_reach_only_selected_experts_single_token() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, 3, num_experts=E, top_k=2)
    x, r = torch.randn(1, 1, 8), torch.randn(1, 1, 3)
    _, _, indices = moe.route(r.reshape(1, 3))
    selected = set(indices.flatten().tolist())
    assert len(selected) == 2
    moe(x, r).sum().backward()
    for e, expert in enumerate(moe.experts):
        last, first = expert[-1], expert[0]
        if e in selected:
            assert last.weight.grad is not None and last.weight.grad.abs().sum() > 0
            assert last.bias.grad is not None and last.bias.grad.abs().sum() > 0
            # the zero last layer blocks the signal to the earlier layer at init
            assert first.weight.grad is not None
            assert torch.equal(first.weight.grad, torch.zeros_like(first.weight))
        else:
            assert all(p.grad is None for p in expert.parameters())
    # the task loss alone does not reach the router at init (all expert outputs are zero) ...
    assert moe.router.weight.grad is None or torch.equal(moe.router.weight.grad, torch.zeros(E, 3))

    # ... but once the last layers are non-zero, earlier layers and the router learn too.
    moe.zero_grad(set_to_none=True)
    _randomise_outputs(moe)
    moe(x, r).sum().backward()
    for e in selected:
        assert moe.experts[e][0].weight.grad.abs().sum() > 0
    assert moe.router.weight.grad.abs().sum() > 0
    for e in set(range(E)) - selected:
        assert all(p.grad is None for p in moe.experts[e].parameters())


@pytest.mark.parametrize("top_k,second", [(1, 0.0), (2, 2.0)])
def test_balance_loss_is_one_for_uniform_routing(top_k: int, second: float) -> None:
    moe = SparseMoE(8, 5, router_dim=E, num_experts=E, top_k=top_k)
    r = _cyclic_router(moe, second)
    moe(torch.randn(1, r.shape[1], 8), r)
    torch.testing.assert_close(moe.aux["expert_load"], torch.full((E,), 1 / E))
    torch.testing.assert_close(moe.aux["balance_loss"], torch.tensor(1.0))


@pytest.mark.parametrize("top_k", [1, 2])
def test_balance_loss_is_larger_for_collapsed_router(top_k: int) -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, router_dim=3, num_experts=E, top_k=top_k)
    x, r = torch.randn(4, 16, 8), torch.randn(4, 16, 3)
    with torch.no_grad():
        moe.router.bias.copy_(torch.tensor([8.0, 0.0, 0.0, 0.0]))
    moe(x, r)
    assert moe.aux["expert_load"][0] == pytest.approx(1 / top_k)
    assert moe.aux["balance_loss"] > 1.5  # about E / top_k; uniform routing gives 1


def test_expert_load_stats() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, router_dim=3, num_experts=E, top_k=2)
    x, r = torch.randn(2, 9, 8), torch.randn(2, 9, 3)
    moe(x, r)
    load = moe.aux["expert_load"]
    assert load.shape == (E,) and not load.requires_grad
    torch.testing.assert_close(load.sum(), torch.tensor(1.0))
    _, _, indices = moe.route(r.reshape(-1, 3))
    counts = torch.stack([(indices == e).sum() for e in range(E)]).float()
    torch.testing.assert_close(load, counts / (18 * 2))


def test_z_loss_grows_with_logit_scale_and_trains_router() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, router_dim=3, num_experts=E)
    x, r = torch.randn(2, 9, 8), torch.randn(2, 9, 3)
    moe(x, r)
    small = moe.aux["z_loss"]
    small.backward()
    assert moe.router.weight.grad.abs().sum() > 0
    with torch.no_grad():
        moe.router.weight.mul_(10)
        moe.router.bias.add_(5)
    moe(x, r)
    assert moe.aux["z_loss"] > small > 0


@pytest.mark.parametrize("top_k", [1, 2])
def test_balance_loss_training_spreads_a_collapsed_router(top_k: int) -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, router_dim=6, num_experts=E, top_k=top_k)
    x, r = torch.randn(4, 16, 8), torch.randn(4, 16, 6)
    with torch.no_grad():
        moe.router.bias.copy_(torch.tensor([4.0, 0.0, 0.0, 0.0]))
    moe(x, r)
    load = moe.aux["expert_load"]
    before = (load.max() - load.min()).item()
    assert before >= 0.3  # expert 0 takes every token (top-1: load 1; top-2: 1/2 of the slots)
    opt = torch.optim.SGD(moe.router.parameters(), lr=0.5)
    for _ in range(300):
        moe(x, r)
        opt.zero_grad()
        moe.aux["balance_loss"].backward()
        opt.step()
    moe(x, r)
    load = moe.aux["expert_load"]
    after = (load.max() - load.min()).item()
    assert after < 0.1 < before
    assert moe.aux["balance_loss"] < 1.05


def test_router_noise_only_in_training() -> None:
    torch.manual_seed(0)
    moe = SparseMoE(8, 5, router_dim=3, num_experts=E, top_k=1, router_noise_std=5.0)
    r = torch.randn(64, 3)
    moe.eval()
    assert torch.equal(moe.route(r)[2], moe.route(r)[2])
    moe.train()
    assert not torch.equal(moe.route(r)[2], moe.route(r)[2])


def test_state_dict_loads_plain_linear_weights() -> None:
    torch.manual_seed(0)
    plain = nn.Linear(16, 13)
    layer = MoEResidualLinear(16, 13, router_dim=6, num_experts=E)
    keys = set(layer.state_dict())
    moe_keys = {k for k in keys if k.startswith("moe.")}
    assert keys - moe_keys == {"weight", "bias"} and moe_keys
    result = layer.load_state_dict(plain.state_dict(), strict=False)
    assert set(result.missing_keys) == moe_keys
    assert result.unexpected_keys == []
    assert torch.equal(layer.weight, plain.weight) and torch.equal(layer.bias, plain.bias)
    # and round-trips its own state dict strictly
    other = MoEResidualLinear(16, 13, router_dim=6, num_experts=E)
    other.load_state_dict(layer.state_dict())
    theirs, ours = other.state_dict(), layer.state_dict()
    assert theirs.keys() == ours.keys() and all(torch.equal(theirs[k], ours[k]) for k in ours)


def test_from_linear_without_bias_and_dtype() -> None:
    torch.manual_seed(0)
    plain = nn.Linear(16, 13, bias=False).to(torch.float64)
    layer = MoEResidualLinear.from_linear(plain, router_dim=6, top_k=1, num_experts=3)
    assert layer.bias is None and layer.moe.top_k == 1 and layer.moe.num_experts == 3
    assert layer.moe.router.weight.dtype == torch.float64
    x = torch.randn(2, 4, 16, dtype=torch.float64)
    layer.set_router_context(torch.randn(2, 6, dtype=torch.float64))
    assert torch.equal(layer(x), plain(x))


def test_bfloat16_layer_with_float32_context() -> None:
    torch.manual_seed(0)
    plain = nn.Linear(16, 13).to(torch.bfloat16)
    layer = MoEResidualLinear.from_linear(plain, router_dim=6)
    _randomise_outputs(layer.moe)
    x = torch.randn(2, 4, 16, dtype=torch.bfloat16)
    layer.set_router_context(torch.randn(2, 6))  # float32, as the force encoder produces
    out = layer(x)
    assert out.dtype == torch.bfloat16 and out.shape == (2, 4, 13)
    assert (out.float() - plain(x).float()).abs().max() > 0
