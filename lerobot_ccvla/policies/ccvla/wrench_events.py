"""Sudden force drops: unforeseeable in training targets, a replanning cue at inference.

Why. The shared teleop labels each frame's wrench with the wrench *measured* after it, so a contact event that
happens to the tool (a button's latch giving way, pins slipping into their holes) enters every chunk that
spans it, also the chunks of the frames before it, whose observations carry no sign of it yet. A policy
trained on those chunks learns the event's prior *hazard*: from a pre-click PB state it samples "the force
collapses and the operator lets go" at random times (measured offline on the stop-25 PB checkpoint's own
training frames: 4–25 % of the chunks sampled 0.6–1 s before the click release within their first five
actions), and executing such a chunk aborts the press before the latch. Two parts fix that:

* **Training** (``--policy.mask_unforeseen_drop_n=X``): a chunk's targets from the first sudden drop of the
  labelled contact-force magnitude (more than X N from one frame to the next, the first step compared with
  the measured force) are marked as padding (``action_is_pad``) when the sample's observation shows no drop
  yet (its force is within X/2 of the maximum of its wrench history). The policy then learns what the
  operator does *until* something happens, and what he does once it shows.
* **Inference** (``--policy.replan_on_drop_n=Y``): when the measured force falls more than Y N below the
  maximum of its history (rising edge), the queued actions are dropped and the policy replans on the fresh
  observation, so the reaction to an event comes one frame later, not at the next scheduled replan.

Both read the raw (un-normalised) state, so the processor step :class:`CCVLAWrenchEventsProcessorStep` runs
before normalisation and writes ``observation.wrench_drop`` ``(B,)``: max(‖f_k‖ over the history and the
current wrench) − ‖f_now‖, in N (≥ 0). Forces are the three force axes (environment on tool, base frame);
torques are ignored.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_ccvla import schema

FORCE_AXES = ("fx", "fy", "fz")


def force_indices(state_names: list[str], history_len: int) -> tuple[list[int], list[list[int]]]:
    """Indices of the current force (3) and of each history entry's force ((h, 3)) in ``observation.state``.

    Raises ``ValueError`` naming the first missing entry (the dataset must follow DESIGN §4's state names).
    """
    pos = {str(n): i for i, n in enumerate(state_names)}
    now_names = [f"wrench.{a}" for a in FORCE_AXES]
    hist_names = [[f"wrench_history.{k}.{a}" for a in FORCE_AXES] for k in range(history_len)]
    missing = [n for n in now_names + [n for row in hist_names for n in row] if n not in pos]
    if missing:
        raise ValueError(
            f"ccvla_wrench_events: observation.state names lack {missing[:3]}; expected the wrench and "
            f"{history_len} wrench_history entries of lerobot_ccvla.schema (DESIGN §4)"
        )
    return [pos[n] for n in now_names], [[pos[n] for n in row] for row in hist_names]


def visible_drop(force_now: Tensor, force_history: Tensor) -> Tensor:
    """``(B,)`` N: how far the current force magnitude lies below the largest of the history and itself.

    ``force_now`` ``(B, 3)``, ``force_history`` ``(B, h, 3)`` (any order; block means), both N.
    """
    now = torch.linalg.vector_norm(force_now, dim=-1)
    peak = torch.linalg.vector_norm(force_history, dim=-1).amax(dim=-1)
    return (torch.maximum(peak, now) - now).clamp_min(0.0)


def unforeseen_drop_mask(label_force: Tensor, force_now: Tensor, drop: Tensor, drop_n: float) -> Tensor:
    """``(B, T)`` bool: the chunk steps at and after the first sudden force drop the observation cannot see.

    ``label_force`` ``(B, T, 3)`` the chunk's labelled contact force (N); ``force_now`` ``(B, 3)`` measured;
    ``drop`` ``(B,)`` from :func:`visible_drop`. A drop is ``‖F_i‖ < ‖F_{i-1}‖ − drop_n`` with ``F_{-1}`` the
    measured force; samples whose observation already shows a drop of more than ``drop_n / 2`` are kept whole.
    """
    if drop_n <= 0:
        raise ValueError(f"drop_n must be > 0 N, got {drop_n}")
    g = torch.linalg.vector_norm(label_force, dim=-1)  # (B, T)
    prev = torch.cat([torch.linalg.vector_norm(force_now, dim=-1).unsqueeze(-1), g[:, :-1]], dim=-1)
    event = g < prev - drop_n
    after = torch.cumsum(event.int(), dim=-1) > 0
    unseen = drop <= 0.5 * drop_n
    return after & unseen.unsqueeze(-1)


def label_forces(actions: Tensor) -> Tensor:
    """The force part ``(..., 3)`` of raw 13-D actions ``(..., 13)`` (lerobot_ccvla.schema order)."""
    start = schema.WRENCH_SLICE.start
    return actions[..., start : start + 3]


class DropReplanTrigger:
    """Rising-edge detector of ``observation.wrench_drop`` > ``threshold_n`` over consecutive calls."""

    def __init__(self, threshold_n: float) -> None:
        if threshold_n <= 0:
            raise ValueError(f"DropReplanTrigger needs threshold_n > 0 N, got {threshold_n}")
        self.threshold_n = threshold_n
        self._above: Tensor | None = None

    def reset(self) -> None:
        self._above = None

    def __call__(self, drop: Tensor) -> Tensor:
        """``drop`` ``(B,)`` N; returns ``(B,)`` bool: the rows that crossed the threshold since the previous
        call (a new batch size starts from "below")."""
        above = drop.reshape(-1) > self.threshold_n
        prev = self._above
        if prev is None or prev.shape != above.shape:
            prev = torch.zeros_like(above)
        self._above = above
        return above & ~prev.to(above.device)
