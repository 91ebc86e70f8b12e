"""``--policy.relative_wrench``: the chunk's feed-forward wrench relative to the wrench measured at its start.

The shared teleop labels each frame's wrench with the wrench measured after it, so an absolute label is the
next measurement: a policy that reads the current wrench learns F_d ≈ F_now plus a small lead, and under
VG-ACC, where the measured force follows F_d, any shortfall of that lead stalls a force ramp. Measured on the
PB policies: they pressed to 0.8–0.9× the hidden latch force and stopped rising. Relative labels
``F_d(t + k) − F(t)`` remove the absolute level from what must be learned: a press chunk is a ramp of
increments whatever the latch force, and a release a drop to −F(t).

Both directions are exact in the normalised action space: the processor step ``ccvla_wrench_reference``
writes ``r = F(t) / (σ + eps)`` (the action normaliser's scale), so
``(a − μ)/(σ + eps) − r = (a − F(t) − μ)/(σ + eps)``.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_REFERENCE


def _reference(batch: dict[str, Any]) -> Tensor:
    ref = batch.get(OBS_WRENCH_REFERENCE)
    if ref is None:
        raise ValueError(
            f"relative_wrench needs {OBS_WRENCH_REFERENCE!r} in the batch: run the policy's own "
            "pre-processor (its ccvla_wrench_reference step); a checkpoint trained without "
            "--policy.relative_wrench cannot switch it on"
        )
    return ref


def wrench_targets_relative(batch: dict[str, Any], action_key: str) -> dict[str, Any]:
    """A copy of ``batch`` whose normalised chunk ``(B, T, D)`` has its wrench relative to the reference."""
    actions = batch[action_key].clone()
    actions[..., schema.WRENCH_SLICE] -= _reference(batch).to(actions.dtype).unsqueeze(-2)
    return {**batch, action_key: actions}


def wrench_chunk_absolute(chunk: Tensor, batch: dict[str, Any]) -> Tensor:
    """The normalised chunk ``(B, T, D)`` with the reference added back to its relative wrench."""
    chunk = chunk.clone()
    chunk[..., schema.WRENCH_SLICE] += _reference(batch).to(chunk.dtype).unsqueeze(-2)
    return chunk
