"""Coherent chunk selection across replans (``--policy.coherent_samples``).

A chunking policy replans every ``n_action_steps`` actions, and a flow-matching sample is one draw of a
multi-modal distribution. Where the demonstrations hold two modes at the same observation (PB: keep pressing
or pull back), consecutive replans can land in different modes, and the executed path switches between
them: measured on a trained PB policy (validation seed 5013), every second or third chunk was a retract
chunk, so the tool went down five steps, up five, down again, and never reached the latch force.

The selection follows the backward-coherence criterion of bidirectional decoding (Liu et al., 2024): sample
``K`` chunks per replan and execute the one whose first ``T − n`` actions are closest (mean squared distance
of the normalised actions) to the part of the previous chunk that was planned for the same steps and not
executed. The first chunk of an episode has no predecessor; it is the medoid of the ``K`` samples (the one
with the least total distance to the others), a consensus that drops outlying draws. A true change of mode
still happens when most samples agree on it, because then every candidate departs from the old plan.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


def repeat_batch(batch: dict[str, Any], k: int) -> dict[str, Any]:
    """Each batch item ``k`` times in a row: tensors along dim 0, lists and tuples element-wise."""
    out: dict[str, Any] = {}
    for key, value in batch.items():
        if isinstance(value, Tensor) and value.ndim > 0:
            out[key] = value.repeat_interleave(k, dim=0)
        elif isinstance(value, (list, tuple)):
            out[key] = [v for v in value for _ in range(k)]
        else:
            out[key] = value
    return out


class CoherentChunkSelector:
    """Picks one of ``K`` candidate chunks per batch item; remembers the pick for the next replan."""

    def __init__(self) -> None:
        self.previous: Tensor | None = None  # (B, T, D): the last chunk executed from

    def reset(self) -> None:
        self.previous = None

    def select(self, candidates: Tensor, shift: int | Tensor, rows: Tensor | None = None) -> Tensor:
        """``candidates`` (B, K, T, D) normalised chunks; ``shift`` (int or ``(B,)``) actions each row
        executed since its previous pick (``n_action_steps``; fewer after an early replan); ``rows`` ``(B,)``
        bool when only some rows replan: the others keep their remembered pick. Returns the picks."""
        if candidates.ndim != 4:
            raise ValueError(f"expected (B, K, T, D) candidates, got {tuple(candidates.shape)}")
        b, k, t, d = candidates.shape
        prev = self.previous
        if prev is not None and (prev.shape[0] != b or prev.shape[1] != t):
            prev = None  # another batch size or chunk length: start over
        flat = candidates.reshape(b, k, -1)
        cost = torch.cdist(flat, flat).sum(dim=2)  # (B, K): total distance to the other samples (the medoid)
        if prev is not None:
            shift = torch.as_tensor(shift, device=candidates.device, dtype=torch.long).expand(b)
            steps = torch.arange(t, device=candidates.device)
            idx = shift.view(b, 1) + steps.view(1, t)  # (B, T): the previous plan's step for each new step
            valid = (idx < t).to(candidates.dtype)  # the overlap: the previous plan's unexecuted part
            planned = prev.gather(1, idx.clamp(max=t - 1).unsqueeze(-1).expand(b, t, d)).unsqueeze(1)
            sq = (candidates - planned).pow(2).mean(dim=3)  # (B, K, T)
            n = valid.sum(dim=1)  # (B,)
            coherent = (sq * valid.unsqueeze(1)).sum(dim=2) / n.clamp_min(1).unsqueeze(1)
            cost = torch.where((n > 0).unsqueeze(1), coherent, cost)
        pick = cost.argmin(dim=1)
        chosen = candidates[torch.arange(b, device=candidates.device), pick]
        if rows is None or self.previous is None or self.previous.shape != chosen.shape:
            self.previous = chosen
        else:
            keep = ~rows.to(device=chosen.device, dtype=torch.bool)
            self.previous = torch.where(keep.view(b, 1, 1), self.previous, chosen)
        return chosen
