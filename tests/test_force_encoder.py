"""Tests of the historical force sequence encoder and the real-time force mapper."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor, nn

from lerobot_ccvla.policies.ccvla.force_encoder import ForceHistoryEncoder, RealTimeForceMapper

torch.set_num_threads(1)


def _permute_segments(history: Tensor, patch_len: int, perm: list[int]) -> Tensor:
    b, h, c = history.shape
    return history.reshape(b, h // patch_len, patch_len, c)[:, perm].reshape(b, h, c)


def _step_histories(n: int, gen: torch.Generator) -> tuple[Tensor, Tensor]:
    """Contact onsets (label 1) and their segment-reversed twins, contact losses (label 0).

    Each pair holds the same multiset of segments, so any permutation-invariant summary of the
    segments cannot tell the two apart.
    """
    onset = torch.zeros(n, 10, 6)
    step_at = torch.randint(1, 5, (n,), generator=gen) * 2  # the step falls on a segment boundary
    for i in range(n):
        onset[i, step_at[i] :, 2] = 1.0  # fz rises: the tool touches the surface
    onset = onset + 0.05 * torch.randn(onset.shape, generator=gen)
    loss = _permute_segments(onset, 2, [4, 3, 2, 1, 0])
    x = torch.cat([onset, loss])
    y = torch.cat([torch.ones(n, dtype=torch.long), torch.zeros(n, dtype=torch.long)])
    return x, y


@pytest.mark.parametrize("history_len,patch_len", [(10, 2), (10, 5), (12, 3), (4, 4)])
def test_output_shapes_and_attention(history_len: int, patch_len: int) -> None:
    torch.manual_seed(0)
    enc = ForceHistoryEncoder(history_len=history_len, patch_len=patch_len, embed_dim=32, out_dim=24)
    out, attn = enc(torch.randn(3, history_len, 6), return_attention=True)
    assert out.shape == (3, 24)
    assert attn.shape == (3, 4, history_len // patch_len)
    torch.testing.assert_close(attn.sum(-1), torch.ones(3, 4))
    assert enc(torch.randn(5, history_len, 6)).shape == (5, 24)


def test_real_time_mapper_shape_and_validation() -> None:
    torch.manual_seed(0)
    mapper = RealTimeForceMapper(out_dim=16, hidden_dim=8)
    assert mapper(torch.randn(4, 6)).shape == (4, 16)
    with pytest.raises(ValueError, match="shape"):
        mapper(torch.randn(4, 7))
    with pytest.raises(ValueError, match="NaN/Inf"):
        mapper(torch.tensor([[0.0, 0.0, float("inf"), 0.0, 0.0, 0.0]]))


@pytest.mark.parametrize("pos_encoding", ["learnable", "sinusoidal"])
def test_encoder_is_sensitive_to_segment_order(pos_encoding: str) -> None:
    torch.manual_seed(0)
    enc = ForceHistoryEncoder(pos_encoding=pos_encoding).eval()
    history = torch.randn(8, 10, 6)
    out = enc(history)
    for perm in ([4, 3, 2, 1, 0], [1, 0, 2, 3, 4], [2, 3, 4, 0, 1]):
        permuted = enc(_permute_segments(history, 2, perm))
        # every sample changes, by a margin far above float noise
        assert (permuted - out).abs().amax(dim=1).min() > 1e-3


def test_positional_encoding_is_what_breaks_permutation_invariance() -> None:
    torch.manual_seed(0)
    history = torch.randn(8, 10, 6)
    reversed_history = _permute_segments(history, 2, [4, 3, 2, 1, 0])
    enc = ForceHistoryEncoder(pos_encoding="none").eval()
    # Without positional encodings both the cross-attention summary and a mean-pool baseline of
    # the segment embeddings are permutation invariant ...
    torch.testing.assert_close(enc(reversed_history), enc(history), atol=1e-5, rtol=1e-5)
    pooled = enc.embed_segments(history).mean(1)
    torch.testing.assert_close(enc.embed_segments(reversed_history).mean(1), pooled, atol=1e-5, rtol=1e-5)
    # ... and the same weights plus positional encodings are not.
    with_pe = ForceHistoryEncoder(pos_encoding="learnable").eval()
    with_pe.load_state_dict(enc.state_dict(), strict=False)
    assert (with_pe(reversed_history) - with_pe(history)).abs().max() > 1e-2


def test_encoder_learns_contact_onset_vs_loss_where_mean_pool_cannot() -> None:
    gen = torch.Generator().manual_seed(0)
    x_train, y_train = _step_histories(64, gen)
    x_test, y_test = _step_histories(64, gen)

    def fit(model: nn.Module) -> tuple[float, float]:
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(120):
            loss = nn.functional.cross_entropy(model(x_train), y_train)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            logits = model(x_test)
        acc = (logits.argmax(-1) == y_test).float().mean().item()
        return acc, nn.functional.cross_entropy(logits, y_test).item()

    torch.manual_seed(0)
    enc = ForceHistoryEncoder(embed_dim=32, out_dim=16, num_heads=4)
    encoder_acc, encoder_ce = fit(nn.Sequential(enc, nn.Linear(16, 2)))

    torch.manual_seed(0)
    base = ForceHistoryEncoder(embed_dim=32, out_dim=16, num_heads=4)
    head = nn.Linear(32, 2)

    class MeanPool(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.base, self.head = base, head

        def forward(self, h: Tensor) -> Tensor:
            return self.head(self.base.embed_segments(h).mean(1))

    _, mean_pool_ce = fit(MeanPool())
    assert encoder_acc >= 0.95 and encoder_ce < 0.2
    # Each test pair shares its segments, so the mean-pool baseline gives both members the same
    # prediction: its cross-entropy can't go below chance, log 2.
    assert mean_pool_ce >= math.log(2) - 1e-4


@pytest.mark.parametrize("history_len,patch_len", [(10, 3), (10, 4), (7, 2)])
def test_patch_length_must_divide_history(history_len: int, patch_len: int) -> None:
    with pytest.raises(ValueError) as err:
        ForceHistoryEncoder(history_len=history_len, patch_len=patch_len)
    assert str(history_len) in str(err.value) and str(patch_len) in str(err.value)


def test_other_construction_errors() -> None:
    with pytest.raises(ValueError, match="num_heads"):
        ForceHistoryEncoder(embed_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="pos_encoding"):
        ForceHistoryEncoder(pos_encoding="rotary")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "shape,match",
    [((10, 6), "3-D"), ((2, 10, 5), "last dim"), ((2, 8, 6), "history_len=10"), ((2, 10, 6, 1), "3-D")],
)
def test_input_shape_validation(shape: tuple[int, ...], match: str) -> None:
    enc = ForceHistoryEncoder()
    with pytest.raises(ValueError, match=match):
        enc(torch.zeros(shape))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_history_is_rejected(bad: float) -> None:
    enc = ForceHistoryEncoder()
    history = torch.zeros(2, 10, 6)
    history[1, 7, 3] = bad
    with pytest.raises(ValueError, match="wrench history contains NaN/Inf"):
        enc(history)


def test_gradients_reach_segment_mlp_force_token_and_positions() -> None:
    torch.manual_seed(0)
    enc = ForceHistoryEncoder()
    enc(torch.randn(4, 10, 6)).pow(2).sum().backward()
    for name in ("patch_mlp.0.weight", "patch_mlp.2.weight", "force_token", "pos_embed", "out_proj.weight"):
        grad = dict(enc.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_sinusoidal_table_is_not_in_state_dict() -> None:
    sin = ForceHistoryEncoder(pos_encoding="sinusoidal")
    learn = ForceHistoryEncoder(pos_encoding="learnable")
    assert "pos_embed" not in sin.state_dict()
    assert "pos_embed" in learn.state_dict()
    # The learnable table starts from the sinusoidal one.
    torch.testing.assert_close(learn.pos_embed.detach(), sin.pos_embed)
