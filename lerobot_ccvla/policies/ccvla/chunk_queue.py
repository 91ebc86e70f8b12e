"""The queue of planned actions that ``select_action`` runs during evaluation (``lerobot-eval``).

lerobot's π0 keeps one deque of ``n_action_steps`` batched actions and refills it, for every row at once,
when it runs empty. The ccvla policies need two things more: the refill may cross-fade the fresh chunk into
the previous plan (``--policy.chunk_blend``, :mod:`.chunk_blending`), and a row may have to replan early
(``--policy.replan_on_drop_n``, :mod:`.wrench_events`) while the other rows of a batched evaluation
(``--eval.batch_size`` > 1, one simulated robot per row) keep executing their plan. An early replan replaces
only that row's remaining queued actions by the head of its fresh chunk, so every row still reaches the end
of the queue at the same call and the next regular refill stays shared; each row counts the actions it ran
since its plan was sampled, and that count is the cross-fade's shift. A batch of one behaves exactly as a
whole-queue replan.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_ccvla.policies.ccvla.chunk_blending import ChunkCrossfade


class ChunkQueue:
    """Planned actions ``(B, q, D)`` still to run, refilled from ``(B, T, D)`` chunks (normalised actions)."""

    def __init__(self, n_action_steps: int, blend: int = 0) -> None:
        if n_action_steps < 1:
            raise ValueError(f"ChunkQueue needs n_action_steps >= 1, got {n_action_steps}")
        self.n_action_steps = n_action_steps
        self.crossfade = ChunkCrossfade(blend) if blend else None
        self._queue: Tensor | None = None  # (B, q, D)
        self._executed: Tensor | None = None  # (B,) int64: actions run since each row's plan was sampled

    def reset(self) -> None:
        """Forget the plan (a new episode)."""
        self._queue = None
        self._executed = None
        if self.crossfade is not None:
            self.crossfade.reset()

    def __len__(self) -> int:
        """Actions left in the queue (the same for every row)."""
        return 0 if self._queue is None else int(self._queue.shape[1])

    @property
    def executed(self) -> Tensor | None:
        """``(B,)`` actions each row ran since its current plan was sampled; ``None`` before the first."""
        return self._executed

    def refill(self, chunk: Tensor, rows: Tensor | None = None) -> None:
        """Queue the fresh ``chunk`` ``(B, T, D)``, planned from the current observation.

        Without ``rows``, with every row set, on an empty queue or after a change of batch size, every row's
        queue becomes the chunk's first ``n_action_steps`` actions. Otherwise ``rows`` ``(B,)`` bool names
        the rows that replan early: their remaining queued actions are replaced by the chunk's head (as many
        as remain), and the other rows keep theirs.
        """
        if chunk.ndim != 3 or chunk.shape[1] < self.n_action_steps:
            raise ValueError(
                f"expected a (B, T >= n_action_steps = {self.n_action_steps}, D) chunk, "
                f"got {tuple(chunk.shape)}"
            )
        b = chunk.shape[0]
        same_batch = self._queue is not None and self._queue.shape[0] == b
        if rows is not None and rows.shape != (b,):
            raise ValueError(f"rows must be a ({b},) bool mask of the batch, got shape {tuple(rows.shape)}")
        partial = rows is not None and same_batch and len(self) > 0 and not bool(rows.all())
        if self.crossfade is not None:
            shift = self._executed if same_batch else torch.full((b,), self.n_action_steps)
            chunk = self.crossfade(chunk, shift, rows=rows if partial else None)
        if not partial:
            self._queue = chunk[:, : self.n_action_steps]
            self._executed = torch.zeros(b, dtype=torch.long)
            return
        rows = rows.to(device=chunk.device, dtype=torch.bool)
        queue = self._queue.clone()
        queue[rows] = chunk[rows, : len(self)]
        self._queue = queue
        self._executed = torch.where(rows.cpu(), torch.zeros_like(self._executed), self._executed)

    def pop(self) -> Tensor:
        """The next action of every row ``(B, D)``."""
        if len(self) == 0:
            raise RuntimeError("ChunkQueue is empty: refill it with a fresh chunk first")
        action, self._queue = self._queue[:, 0], self._queue[:, 1:]
        self._executed = self._executed + 1
        return action
