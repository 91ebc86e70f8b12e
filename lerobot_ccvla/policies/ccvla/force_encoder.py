"""Force encoders of CC-VLA (paper §III-C, "Historical Force Sequence Encoder").

Two small modules turn force/torque readings into feature vectors for the policy:

* :class:`ForceHistoryEncoder` summarises the wrench history ``F_t`` (``h`` samples × 6 axes) into one
  "historical force token": the history is cut into ``h / P`` contiguous segments of ``P`` samples,
  a shared MLP (the force-patch encoder) embeds each segment, temporal positional encodings mark
  the segment order, and one learnable force token cross-attends over the segment embeddings
  (multi-head attention + residual + MLP + LayerNorm) before a linear projection to ``out_dim``.
* :class:`RealTimeForceMapper` maps the current wrench ``f_t`` (6) to a feature of ``out_dim``
  (the paper's "real-time force feature mapper"), a two-layer MLP.

Shapes and units
----------------
* history: ``(B, h, 6)`` float, ordered **oldest first** (index 0 = oldest sample, ``h - 1`` =
  newest), axes ``fx, fy, fz, tx, ty, tz`` as in :mod:`lerobot_ccvla.schema`. Note that the paper
  writes ``F_t = {f_t, ..., f_{t-h+1}}`` newest first; we follow the dataset's ``wrench_history.{k}``
  order (k = 0 oldest) instead, which is the same information. With ``--policy.tcp_history`` the encoder
  reads ``(B, h, 9)``: each sample's wrench, then the TCP's displacement from its current position at the
  same instant (``in_channels=9``): the motion that goes with the force (where a search has been).
* wrench: ``(B, 6)``.
* Both take **normalised** wrenches (the policy's normaliser maps N and N·m to roughly unit scale,
  with a per-axis floor on the scale), not raw SI values: the modules have no scaling of their own.
* outputs: ``(B, out_dim)``.

Positional encoding choice
--------------------------
The default is *learnable* positional encodings (one vector per segment, ``h / P`` of them),
initialised with the sinusoidal table so that segment order is already distinguishable at step 0;
``h`` is fixed by the dataset, so there is no need to extrapolate to unseen lengths. Pass
``pos_encoding="sinusoidal"`` for a fixed table, or ``"none"`` for an ablation (the encoder is then
invariant to permutations of the segments).

Where the tokens enter the network
----------------------------------
The policy projects both features to the action-expert width through a zero-initialised layer and
*adds* them to π0's state token in the action expert's input sequence (an extra token would change the
attention normalisation even when zero, so stage II could not start exactly at stage I); the force features
also form the router input of the sparse MoE fusion branch (:mod:`.moe`). See ``modeling_ccvla.py``.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor, nn

WRENCH_DIM = 6

PosEncoding = Literal["learnable", "sinusoidal", "none"]


def sinusoidal_table(length: int, dim: int) -> Tensor:
    """Sinusoidal positional table ``(length, dim)``: sin on even channels, cos on odd channels."""
    pos = torch.arange(length, dtype=torch.float32).unsqueeze(1)
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return table


def _check_finite(x: Tensor, what: str) -> None:
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"the {what} contains NaN/Inf values; check the F/T sensor stream and normaliser")


class ForceHistoryEncoder(nn.Module):
    """Encode a wrench history ``(B, h, C)`` (oldest first) into one feature ``(B, out_dim)``.

    Args:
        history_len: ``h``, samples in the history window.
        in_channels: ``C``, channels per sample: 6 (the wrench fx..tz) or 9 (the wrench, then the TCP's
            displacement x, y, z from its current position, ``--policy.tcp_history``).
        patch_len: ``P``, samples per segment; ``h`` must be a multiple of ``P``.
        embed_dim: width of the segment embeddings and the force token.
        out_dim: width of the returned feature.
        num_heads: heads of the cross-attention; must divide ``embed_dim``.
        mlp_ratio: hidden width of the token MLP as a multiple of ``embed_dim``.
        dropout: dropout in attention and MLPs.
        pos_encoding: ``"learnable"`` (default), ``"sinusoidal"`` or ``"none"`` (ablation).
        check_finite: raise ``ValueError`` on NaN/Inf inputs (costs one device sync per call).
    """

    def __init__(
        self,
        history_len: int = 10,
        patch_len: int = 2,
        in_channels: int = WRENCH_DIM,
        embed_dim: int = 64,
        out_dim: int = 64,
        num_heads: int = 4,
        mlp_ratio: float = 2.0,
        dropout: float = 0.0,
        pos_encoding: PosEncoding = "learnable",
        check_finite: bool = True,
    ) -> None:
        super().__init__()
        if history_len < 1 or patch_len < 1:
            raise ValueError(f"history_len ({history_len}) and patch_len ({patch_len}) must be >= 1")
        if history_len % patch_len != 0:
            raise ValueError(
                f"history_len ({history_len}) must be a multiple of patch_len ({patch_len}) "
                "to split the history into contiguous segments"
            )
        if in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels}")
        if embed_dim % num_heads != 0:
            raise ValueError(f"embed_dim ({embed_dim}) must be divisible by num_heads ({num_heads})")
        if pos_encoding not in ("learnable", "sinusoidal", "none"):
            raise ValueError(
                f"pos_encoding must be 'learnable', 'sinusoidal' or 'none', got {pos_encoding!r}"
            )
        self.history_len = history_len
        self.patch_len = patch_len
        self.in_channels = in_channels
        self.num_segments = history_len // patch_len
        self.embed_dim = embed_dim
        self.out_dim = out_dim
        self.pos_encoding_kind = pos_encoding
        self.check_finite = check_finite

        self.patch_mlp = nn.Sequential(
            nn.Linear(patch_len * in_channels, embed_dim),
            nn.GELU(),
            nn.Linear(embed_dim, embed_dim),
        )
        table = sinusoidal_table(self.num_segments, embed_dim)
        if pos_encoding == "learnable":
            self.pos_embed = nn.Parameter(table.clone())
        elif pos_encoding == "sinusoidal":
            # Not persistent: it is a pure function of the config, so state dicts stay identical.
            self.register_buffer("pos_embed", table, persistent=False)
        else:
            self.pos_embed = None

        self.force_token = nn.Parameter(torch.randn(1, 1, embed_dim) * 0.02)
        self.norm_q = nn.LayerNorm(embed_dim)
        self.norm_kv = nn.LayerNorm(embed_dim)
        self.attn = nn.MultiheadAttention(embed_dim, num_heads, dropout=dropout, batch_first=True)
        hidden = max(1, int(round(embed_dim * mlp_ratio)))
        self.norm_mlp = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(
            nn.Linear(embed_dim, hidden),
            nn.GELU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, embed_dim),
            nn.Dropout(dropout),
        )
        self.norm_out = nn.LayerNorm(embed_dim)
        self.out_proj = nn.Linear(embed_dim, out_dim)

    def _validate(self, history: Tensor) -> None:
        if history.ndim != 3:
            raise ValueError(
                f"wrench history must be 3-D (B, h, {self.in_channels}), got shape {tuple(history.shape)}"
            )
        if history.shape[-1] != self.in_channels:
            what = "6 (fx..tz)" if self.in_channels == WRENCH_DIM else f"{self.in_channels}"
            if self.in_channels == WRENCH_DIM + 3:
                what = "9 (fx..tz, then the TCP displacement x, y, z)"
            raise ValueError(f"wrench history last dim must be {what}, got shape {tuple(history.shape)}")
        if history.shape[1] != self.history_len:
            raise ValueError(
                f"wrench history has {history.shape[1]} samples, the encoder expects history_len="
                f"{self.history_len}"
            )
        if self.check_finite:
            _check_finite(history, "wrench history")

    def embed_segments(self, history: Tensor) -> Tensor:
        """Segment embeddings ``(B, h/P, embed_dim)`` *without* positional encodings."""
        b = history.shape[0]
        segments = history.reshape(b, self.num_segments, self.patch_len * self.in_channels)
        return self.patch_mlp(segments)

    def forward(self, history: Tensor, return_attention: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """Encode ``history`` ``(B, h, C)`` (oldest first).

        Returns:
            ``(B, out_dim)``; with ``return_attention=True`` also the force token's attention
            weights over the segments, ``(B, num_heads, h/P)`` (each row sums to 1).
        """
        self._validate(history)
        tokens = self.embed_segments(history)
        if self.pos_embed is not None:
            tokens = tokens + self.pos_embed.to(tokens.dtype)
        kv = self.norm_kv(tokens)
        query = self.force_token.to(tokens.dtype).expand(history.shape[0], -1, -1)
        attended, weights = self.attn(
            self.norm_q(query), kv, kv, need_weights=return_attention, average_attn_weights=False
        )
        z = query + attended
        z = z + self.mlp(self.norm_mlp(z))
        out = self.out_proj(self.norm_out(z)).squeeze(1)
        if return_attention:
            return out, weights.squeeze(2)
        return out


class RealTimeForceMapper(nn.Module):
    """Map the current (normalised) wrench ``(B, 6)`` to a feature ``(B, out_dim)`` with a 2-layer MLP."""

    def __init__(self, out_dim: int = 64, hidden_dim: int = 64, check_finite: bool = True) -> None:
        super().__init__()
        self.out_dim = out_dim
        self.check_finite = check_finite
        self.net = nn.Sequential(
            nn.Linear(WRENCH_DIM, hidden_dim),
            nn.GELU(),
            nn.Linear(hidden_dim, out_dim),
        )

    def forward(self, wrench: Tensor) -> Tensor:
        """``wrench`` ``(B, 6)`` → ``(B, out_dim)``."""
        if wrench.ndim != 2 or wrench.shape[-1] != WRENCH_DIM:
            raise ValueError(f"wrench must have shape (B, 6), got {tuple(wrench.shape)}")
        if self.check_finite:
            _check_finite(wrench, "wrench")
        return self.net(wrench)
