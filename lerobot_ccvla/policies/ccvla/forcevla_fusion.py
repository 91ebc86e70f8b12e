"""ForceVLA's force fusion (FVLMoE, Yu et al. 2025): the ``--policy.variant=forcevla`` baseline.

ForceVLA treats the current 6-axis wrench as a token of its own. ``force_in_proj`` maps the (normalised)
wrench to the VLM width; the token is appended to the VLM's output tokens (the prefix's last hidden states:
image and language tokens after the VLM has fused them), and one pre-norm transformer encoder block whose MLP
is a sparse mixture of experts fuses the sequence: self-attention over every valid token, then a top-k routed
expert MLP per token (computed only for the tokens that leave the block). The block's last ``H`` output
tokens (``H`` = the chunk length), projected to the action expert's width, are added to the action
expert's output tokens before pi0's ``action_out_proj``:

    v = action_out_proj(suffix_out[:, -H:] + fused[:, -H:])

As in ForceVLA, the last ``H`` positions are the last prefix positions and the force token itself; the force
reaches the others through the block's self-attention. ForceVLA trains in one stage from π0 and sees no force
history; its state token carries pose and gripper only (the wrench enters through the fusion).

Chosen here (ForceVLA does not fix them for this setting): the output projection is zero-initialised, so an
untrained fusion adds exactly nothing and the policy starts as π0; routing is top-k with the load-balancing
and z-losses of :class:`~lerobot_ccvla.policies.ccvla.moe.SparseMoE` (ForceVLA routes top-1 with an expert
capacity).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot_ccvla.policies.ccvla.moe import SparseMoE


class FVLMoEBlock(nn.Module):
    """Force token + VLM output tokens → one self-attention + sparse-MoE block → action-expert guidance.

    Args:
        width: VLM width ``W_vlm`` (the prefix tokens' width).
        out_dim: action-expert width ``W_e``.
        num_heads: attention heads (must divide ``width``).
        num_experts, top_k, hidden_dim: the MoE MLP (``hidden_dim`` None: ``2 × width``).
        wrench_dim: 6 (force N, torque N·m, normalised by the policy's preprocessor).
    """

    def __init__(
        self,
        width: int,
        out_dim: int,
        num_heads: int,
        num_experts: int,
        top_k: int,
        hidden_dim: int | None = None,
        wrench_dim: int = 6,
    ) -> None:
        super().__init__()
        if width % num_heads:
            raise ValueError(f"FVLMoE: num_heads={num_heads} must divide the VLM width {width}")
        self.force_in_proj = nn.Linear(wrench_dim, width)
        self.attn_norm = nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, num_heads, batch_first=True)
        self.moe_norm = nn.LayerNorm(width)
        self.moe = SparseMoE(
            width, width, router_dim=width, num_experts=num_experts, top_k=top_k,
            hidden_dim=hidden_dim or 2 * width, zero_init_output=False,
        )  # fmt: skip
        self.out_proj = nn.Linear(width, out_dim)
        nn.init.zeros_(self.out_proj.weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, prefix_out: Tensor, prefix_valid: Tensor, wrench: Tensor, horizon: int) -> Tensor:
        """``prefix_out`` ``(B, L, W_vlm)``, ``prefix_valid`` ``(B, L)`` bool, ``wrench`` ``(B, 6)`` →
        guidance ``(B, horizon, W_e)`` (the fused sequence's last ``horizon`` tokens)."""
        b, n, _ = prefix_out.shape
        if n + 1 < horizon:
            raise ValueError(
                f"FVLMoE needs >= {horizon - 1} prefix tokens for a {horizon}-action chunk, got {n}"
            )
        token = self.force_in_proj(wrench.float())[:, None]
        x = torch.cat([prefix_out.float(), token], dim=1)
        valid = torch.cat([prefix_valid.bool(), prefix_valid.new_ones(b, 1, dtype=torch.bool)], dim=1)
        h = self.attn_norm(x)
        # only the last `horizon` tokens leave the block, and after the attention every op is per token: those
        # rows query every valid token, the MoE runs on them alone (the same output, ~L/H less work)
        attended, _ = self.attn(h[:, -horizon:], h, h, key_padding_mask=~valid, need_weights=False)
        x = x[:, -horizon:] + attended
        h = self.moe_norm(x)
        return self.out_proj(x + self.moe(h, h))


class GuidedActionOutProj(nn.Linear):
    """pi0's ``action_out_proj`` with ForceVLA's guidance added to its input: ``linear(x + guidance)``.

    ``guidance`` ``(B, H, W_e)`` is set per call by the model (None: plain pi0). ``weight``/``bias`` keep
    ``nn.Linear``'s names, so pi0 checkpoints load into it.
    """

    guidance: Tensor | None = None

    @classmethod
    def from_linear(cls, linear: nn.Linear) -> GuidedActionOutProj:
        layer = cls(linear.in_features, linear.out_features, bias=linear.bias is not None)
        layer.load_state_dict(linear.state_dict())
        return layer

    def forward(self, x: Tensor) -> Tensor:
        if self.guidance is None:
            return super().forward(x)
        if self.guidance.shape[0] != x.shape[0] or self.guidance.shape[-2:] != x.shape[-2:]:
            raise ValueError(
                f"FVLMoE guidance {tuple(self.guidance.shape)} does not match the action tokens "
                f"{tuple(x.shape)}"
            )
        return super().forward(x + self.guidance.to(x.dtype))
