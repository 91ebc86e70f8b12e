"""Sparse mixture-of-experts fusion branch of CC-VLA (paper §III-D, "MoE-Based Feature Fusion").

In the second training stage the cross-modal fusion expert is added as a *residual branch* of the
action expert: the router sees force (and optionally visual-language) context, picks ``top_k`` of
``num_experts`` small MLP experts per token, and their gated outputs are added to the action
expert's output projection. The experts' last layers start at zero, so the stage-1 policy is
reproduced exactly when the branch is inserted and the force-aware correction is learned as a
refinement (this is what protects the pretrained behaviour from modality competition).

* :class:`SparseMoE`: ``x (B, T, in_dim)``, ``router_input (B, T, router_dim)`` → ``(B, T, out_dim)``.
  After each forward, ``self.aux`` holds ``balance_loss`` (Switch-Transformer style
  ``E · Σ_e f_e · P_e``, 1 for perfectly uniform routing, up to ``E / top_k`` when collapsed),
  ``z_loss`` (mean squared log-sum-exp of the router logits) and ``expert_load`` ``(E,)`` (detached
  fraction of token-slots per expert). The policy decides the loss weights.
* :class:`MoEResidualLinear`: a drop-in ``nn.Linear`` (pi0's ``action_out_proj``) computing
  ``linear(x) + moe(x, ctx)``, with the router context set beforehand by
  :meth:`MoEResidualLinear.set_router_context`. ``weight``/``bias`` keep ``nn.Linear``'s names so
  pretrained pi0 weights load; the new parameters live under ``moe.*``. See ``modeling_ccvla.py``.
* :class:`FusionMoEResidualLinear`: the same layer with a batched inference path (CC-VLA's
  ``action_out_proj``): in eval mode the few small experts run as batched matmuls weighted by the
  top-k gates, routed once per chunk.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SparseMoE(nn.Module):
    """Top-k routed mixture of MLP experts.

    Args:
        in_dim: token feature width of ``x``.
        out_dim: output width.
        router_dim: width of ``router_input``.
        num_experts: ``E``.
        top_k: experts per token, in ``[1, E]``; gates are the softmax over the selected logits.
        hidden_dim: expert hidden width (default ``max(in_dim, out_dim)``).
        zero_init_output: zero the experts' last layer so the branch outputs exactly 0 at init.
        router_noise_std: std of Gaussian noise added to the logits used for selection and gates
            in training mode (exploration); the aux losses use the clean logits.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        router_dim: int,
        num_experts: int = 4,
        top_k: int = 2,
        hidden_dim: int | None = None,
        zero_init_output: bool = True,
        router_noise_std: float = 0.0,
    ) -> None:
        super().__init__()
        if num_experts < 1:
            raise ValueError(f"num_experts must be >= 1, got {num_experts}")
        if not 1 <= top_k <= num_experts:
            raise ValueError(f"top_k must be in [1, num_experts={num_experts}], got {top_k}")
        if router_noise_std < 0:
            raise ValueError(f"router_noise_std must be >= 0, got {router_noise_std}")
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.router_dim = router_dim
        self.num_experts = num_experts
        self.top_k = top_k
        self.router_noise_std = router_noise_std
        hidden = hidden_dim if hidden_dim is not None else max(in_dim, out_dim)
        self.router = nn.Linear(router_dim, num_experts)
        self.experts = nn.ModuleList(
            nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, out_dim))
            for _ in range(num_experts)
        )
        if zero_init_output:
            for expert in self.experts:
                nn.init.zeros_(expert[-1].weight)
                nn.init.zeros_(expert[-1].bias)
        self.aux: dict[str, Tensor] = {}

    def route(self, router_input: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Router for flattened tokens ``(N, router_dim)``.

        Returns ``(logits (N, E) float32, gates (N, k), indices (N, k))``; gates sum to 1 per token.
        """
        logits = self.router(router_input).float()
        select = logits
        if self.training and self.router_noise_std > 0:
            select = logits + torch.randn_like(logits) * self.router_noise_std
        top_logits, indices = select.topk(self.top_k, dim=-1)
        gates = top_logits.softmax(dim=-1)
        return logits, gates, indices

    def _aux_losses(self, logits: Tensor, indices: Tensor) -> dict[str, Tensor]:
        e = self.num_experts
        probs = logits.softmax(dim=-1)  # (N, E)
        counts = torch.bincount(indices.reshape(-1), minlength=e).to(probs.dtype)
        load = counts / counts.sum()  # f_e: fraction of token-slots (N·k of them) sent to e
        mean_prob = probs.mean(dim=0)  # P_e
        return {
            "balance_loss": e * (load * mean_prob).sum(),
            "z_loss": torch.logsumexp(logits, dim=-1).pow(2).mean(),
            "expert_load": load.detach(),
        }

    def forward(self, x: Tensor, router_input: Tensor) -> Tensor:
        """``x`` ``(B, T, in_dim)``, ``router_input`` ``(B, T, router_dim)`` → ``(B, T, out_dim)``."""
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"x last dim must be in_dim={self.in_dim}, got shape {tuple(x.shape)}")
        if router_input.shape[-1] != self.router_dim:
            raise ValueError(
                f"router_input last dim must be router_dim={self.router_dim}, got {tuple(router_input.shape)}"
            )
        if router_input.shape[:-1] != x.shape[:-1]:
            raise ValueError(
                f"router_input leading shape {tuple(router_input.shape[:-1])} must match x's "
                f"{tuple(x.shape[:-1])}"
            )
        lead = x.shape[:-1]
        flat_x = x.reshape(-1, self.in_dim)
        flat_r = router_input.reshape(-1, self.router_dim).to(self.router.weight.dtype)
        logits, gates, indices = self.route(flat_r)
        self.aux = self._aux_losses(logits, indices)

        out = flat_x.new_zeros(flat_x.shape[0], self.out_dim)
        for e, expert in enumerate(self.experts):
            token_idx, slot_idx = torch.nonzero(indices == e, as_tuple=True)
            if token_idx.numel() == 0:
                continue  # unselected experts are never run, so they get no gradient
            # Cast to the expert's dtype: pi0 may keep some modules in bf16 and others in fp32.
            y = expert(flat_x[token_idx].to(expert[0].weight.dtype))
            gate = gates[token_idx, slot_idx].unsqueeze(-1).to(y.dtype)
            out = out.index_add(0, token_idx, (y * gate).to(out.dtype))
        return out.reshape(*lead, self.out_dim)


class MoEResidualLinear(nn.Linear):
    """``nn.Linear`` plus a sparse-MoE residual: ``F.linear(x, weight, bias) + moe(x, ctx)``.

    The router context is set by :meth:`set_router_context` before the call (it stays set until
    changed, so pi0's denoising loop may call the layer many times with one context). With no
    context, or with ``enabled = False``, the layer is exactly the plain linear.
    ``x`` may be ``(B, in)`` or ``(B, T, in)``; the context ``(B, router_dim)`` is broadcast over the
    ``T`` tokens, or given per token as ``(B, T, router_dim)``.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        router_dim: int,
        bias: bool = True,
        device: Any = None,
        dtype: torch.dtype | None = None,
        **moe_kwargs: Any,
    ) -> None:
        super().__init__(in_features, out_features, bias=bias, device=device, dtype=dtype)
        self.moe = SparseMoE(in_features, out_features, router_dim, **moe_kwargs).to(
            device=self.weight.device, dtype=self.weight.dtype
        )
        self.enabled = True
        self._router_context: Tensor | None = None
        self.aux: dict[str, Tensor] = {}

    @classmethod
    def from_linear(cls, linear: nn.Linear, router_dim: int, **moe_kwargs: Any) -> MoEResidualLinear:
        """Wrap an existing linear layer, copying ``weight``/``bias`` bit-exactly."""
        layer = cls(
            linear.in_features,
            linear.out_features,
            router_dim,
            bias=linear.bias is not None,
            device=linear.weight.device,
            dtype=linear.weight.dtype,
            **moe_kwargs,
        )
        with torch.no_grad():
            layer.weight.copy_(linear.weight)
            if linear.bias is not None:
                layer.bias.copy_(linear.bias)
        layer.weight.requires_grad_(linear.weight.requires_grad)
        if linear.bias is not None:
            layer.bias.requires_grad_(linear.bias.requires_grad)
        return layer

    def set_router_context(self, ctx: Tensor | None) -> None:
        """Set the router input ``(B, router_dim)`` or ``(B, T, router_dim)``; ``None`` = plain linear."""
        if ctx is not None:
            if ctx.ndim not in (2, 3) or ctx.shape[-1] != self.moe.router_dim:
                raise ValueError(
                    f"router context must be (B, {self.moe.router_dim}) or (B, T, {self.moe.router_dim}), "
                    f"got {tuple(ctx.shape)}"
                )
        self._router_context = ctx

    @property
    def router_context(self) -> Tensor | None:
        return self._router_context

    @contextmanager
    def recomputing_with(self, ctx: Tensor | None) -> Iterator[None]:
        """Re-run the layer under ``ctx`` (e.g. a gradient-checkpoint recomputation during backward).

        Inside, the router context is ``ctx``; on exit the previous context and the ``aux`` statistics of
        the original forward are put back, so a recomputation leaves no trace on the layer.
        """
        saved = self._router_context, self.aux, self.moe.aux
        self._router_context = ctx
        try:
            yield
        finally:
            self._router_context, self.aux, self.moe.aux = saved

    def forward(self, x: Tensor) -> Tensor:
        """``x`` ``(B, in)`` or ``(B, T, in)`` → same leading shape with ``out_features``."""
        base = F.linear(x, self.weight, self.bias)
        ctx = self._router_context
        if not self.enabled or ctx is None:
            self.aux = {}
            return base
        squeeze = x.ndim == 2
        tokens = x.unsqueeze(1) if squeeze else x
        if tokens.ndim != 3:
            raise ValueError(
                f"MoEResidualLinear expects x of shape (B, in) or (B, T, in), got {tuple(x.shape)}"
            )
        b, t = tokens.shape[:2]
        if ctx.ndim == 2:
            ctx = ctx.unsqueeze(1).expand(-1, t, -1)
        if ctx.shape[:2] != (b, t):
            raise ValueError(
                f"router context of shape {tuple(ctx.shape)} does not match x of shape {tuple(x.shape)} "
                "(stale context from another batch? call set_router_context again)"
            )
        residual = self.moe(tokens, ctx)
        self.aux = self.moe.aux
        if squeeze:
            residual = residual.squeeze(1)
        return base + residual.to(base.dtype)

    def extra_repr(self) -> str:
        return (
            f"{super().extra_repr()}, router_dim={self.moe.router_dim}, "
            f"num_experts={self.moe.num_experts}, top_k={self.moe.top_k}, enabled={self.enabled}"
        )


class FusionMoEResidualLinear(MoEResidualLinear):
    """:class:`MoEResidualLinear` with a batched inference path.

    Training (and anything unusual) uses the sparse parent path with its routing statistics. In eval
    mode, the few small experts run as one batched matmul weighted by the same top-k gates (zero for
    unselected experts): the same function up to float rounding, without the per-expert
    gather/scatter that dominates the cost of a small model's 10 denoising steps. Keys are unchanged.
    """

    def _batched_ok(self) -> bool:
        if getattr(self, "_batched_ok_cached", None) is None:
            self._batched_ok_cached = all(
                isinstance(e, nn.Sequential)
                and len(e) == 3
                and isinstance(e[0], nn.Linear)
                and isinstance(e[2], nn.Linear)
                for e in self.moe.experts
            )
        return self._batched_ok_cached

    def forward(self, x: Tensor) -> Tensor:
        ctx = self.router_context
        if self.training or not self.enabled or ctx is None or x.ndim != 3 or not self._batched_ok():
            return super().forward(x)
        b, t, _ = x.shape
        cache = getattr(self, "_eval_cache", None)
        if cache is None or cache[0] is not ctx or cache[1] != (b, t):
            cache = self._build_eval_cache(ctx, b, t)
            self._eval_cache = cache
        self.aux = {}
        if cache[2] == "per_sample":
            # one routing per sample (the chunk's context): only the k selected experts, gate-scaled, as two
            # batched matmuls per denoising step; the base linear stays separate so that a zero residual
            # (stage II at initialisation) leaves the stage-I output bit-exact
            _, _, _, w1, b1, w2, bias = cache
            h = self.moe.experts[0][1](torch.baddbmm(b1, x, w1))  # (B, T, k·hidden)
            return F.linear(x, self.weight, self.bias) + torch.baddbmm(bias, h, w2)
        _, _, _, dense, w1, b1, w2, bias_mix = cache
        n, e = b * t, self.moe.num_experts
        h = self.moe.experts[0][1](F.linear(x.reshape(n, -1), w1, b1)).reshape(n, e, -1)
        # Σ_e g_e (W2_e h_e + b2_e) = W2_cat · (g ⊙ h) + Σ_e g_e b2_e
        residual = F.linear((h * dense.unsqueeze(-1).to(h.dtype)).reshape(n, -1), w2) + bias_mix
        return F.linear(x, self.weight, self.bias) + residual.reshape(b, t, -1).to(x.dtype)

    def _build_eval_cache(self, ctx: Tensor, b: int, t: int) -> tuple:
        """Routing and expert weights, constant while the context is (one chunk's denoising steps)."""
        experts = self.moe.experts
        dtype = self.weight.dtype
        if ctx.ndim == 2:
            _, gates, idx = self.moe.route(ctx.to(self.moe.router.weight.dtype))  # (B, k)
            w1_all = torch.stack([ex[0].weight for ex in experts])  # (E, hidden, in)
            b1_all = torch.stack([ex[0].bias for ex in experts])  # (E, hidden)
            w2_all = torch.stack([ex[2].weight for ex in experts])  # (E, out, hidden)
            b2_all = torch.stack([ex[2].bias for ex in experts])  # (E, out)
            g = gates.to(dtype)
            w1 = w1_all[idx].flatten(1, 2).transpose(1, 2)  # (B, in, k·hidden)
            b1 = b1_all[idx].flatten(1, 2)[:, None]  # (B, 1, k·hidden)
            w2 = (w2_all[idx] * g[..., None, None]).permute(0, 1, 3, 2).flatten(1, 2)  # (B, k·hidden, out)
            bias = (g[..., None] * b2_all[idx]).sum(1)  # (B, out)
            return (ctx, (b, t), "per_sample", w1, b1, w2, bias[:, None])
        n, e = b * t, self.moe.num_experts
        _, gates, idx = self.moe.route(ctx.reshape(n, -1).to(self.moe.router.weight.dtype))
        dense = torch.zeros(n, e, device=ctx.device, dtype=gates.dtype).scatter_(1, idx, gates)
        w1 = torch.cat([ex[0].weight for ex in experts])  # (E·hidden, in): all first layers at once
        b1 = torch.cat([ex[0].bias for ex in experts])
        w2 = torch.cat([ex[2].weight for ex in experts], dim=1)  # (out, E·hidden)
        b2 = torch.stack([ex[2].bias for ex in experts])  # (E, out)
        return (ctx, (b, t), "per_token", dense, w1, b1, w2, dense.to(b2.dtype) @ b2)
