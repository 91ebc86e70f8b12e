"""Cross-fading a fresh action chunk into the previous plan at each replan (``--policy.chunk_blend``).

A chunking policy that replans every ``n_action_steps`` actions executes the head of each fresh chunk as it
comes, and two consecutive samples of a briefly trained flow-matching policy can disagree by centimetres about
where the tool should be next. The executed targets then jump at every replan; in contact that jump is a
force (trained OW policies, probe seeds 6010–6019: targets 4–7 cm ahead of the tool at a replan while it held
the handle, the pull force 5 → 70 N within 0.2 s and a protective stop). PB's premature releases start at a
replan too: the fresh chunk's first action drops F_d.

With a blend of ``m`` steps, action ``i < m`` of the fresh chunk becomes

    a_i = (1 − w_i) · p_{s+i} + w_i · c_i,    w_i = (i + 1) / (m + 1),

where ``c`` is the fresh chunk, ``p`` the previous (blended) chunk and ``s`` the number of actions executed
since it was sampled (``n_action_steps``; fewer for a row that replanned early): ``p_{s+i}`` is what the
previous plan had for the same step. The switch to the new plan is spread over ``m`` steps instead of one,
a decision of the new chunk (release, change of direction) still takes effect, ``m`` steps later at full
weight. The gripper channel is not blended (a gripper command is a step, not a path: the fresh chunk's value
is taken). It is the cross-fade the deployment loop applies to a chunk that arrives mid-execution
(``lerobot_ccvla.deploy``), here at the replan of ``select_action`` (:mod:`.chunk_queue`) so that
``lerobot-eval`` runs it. Works on the normalised actions; a convex combination
commutes with lerobot's per-channel affine unnormalisation.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_ccvla import schema


def check_chunk_blend(blend: int, chunk_size: int, n_action_steps: int) -> None:
    """Raise ``ValueError`` unless ``--policy.chunk_blend`` is an int in [0, chunk_size − n_action_steps]
    (the previous chunk must still hold a plan for every blended step)."""
    room = chunk_size - n_action_steps
    if not (isinstance(blend, int) and 0 <= blend <= max(room, 0)):
        raise ValueError(
            f"chunk_blend={blend!r} must be an int in [0, chunk_size - n_action_steps = {chunk_size} - "
            f"{n_action_steps} = {room}]: the previous chunk has a plan for only that many of the next steps"
        )


class ChunkCrossfade:
    """Cross-fades each fresh ``(B, T, D)`` chunk with the previous one (see the module docstring)."""

    def __init__(self, steps: int) -> None:
        if steps < 1:
            raise ValueError(f"ChunkCrossfade needs steps >= 1, got {steps}")
        self.steps = steps
        self.previous: Tensor | None = None  # (B, T, D): the last chunk returned

    def reset(self) -> None:
        self.previous = None

    def __call__(self, chunk: Tensor, shift: int | Tensor, rows: Tensor | None = None) -> Tensor:
        """``chunk`` (B, T, D) the fresh sample; ``shift`` (int or ``(B,)``) actions each row executed since
        the previous call; ``rows`` ``(B,)`` bool, when only some rows replan: the others keep their
        remembered plan (their output rows are the sample, unblended). Returns the blended chunk (the first
        chunk of an episode, after a change of batch size or chunk length, or a row whose previous plan ends
        too soon, passes unchanged) and remembers it."""
        if chunk.ndim != 3:
            raise ValueError(f"expected a (B, T, D) chunk, got {tuple(chunk.shape)}")
        b, t, d = chunk.shape
        prev, m = self.previous, self.steps
        if prev is None or prev.shape != chunk.shape or m > t:
            self.previous = chunk
            return chunk
        shift = torch.as_tensor(shift, device=chunk.device, dtype=torch.long).expand(b)
        idx = shift.view(b, 1) + torch.arange(m, device=chunk.device).view(1, m)  # (B, m) steps of prev
        fits = idx[:, -1] < t  # the previous plan still covers all m blended steps
        planned = prev.gather(1, idx.clamp(max=t - 1).unsqueeze(-1).expand(b, m, d))
        w = (torch.arange(1, m + 1, device=chunk.device, dtype=chunk.dtype) / (m + 1)).view(1, m, 1)
        head = (1.0 - w) * planned + w * chunk[:, :m]
        g = schema.GRIPPER_INDEX
        if g < d:
            head[..., g] = chunk[:, :m, g]
        blend = fits if rows is None else fits & rows.to(device=chunk.device, dtype=torch.bool)
        out = chunk.clone()
        out[:, :m] = torch.where(blend.view(b, 1, 1), head, chunk[:, :m])
        keep = None if rows is None else ~rows.to(device=chunk.device, dtype=torch.bool)
        self.previous = out if keep is None else torch.where(keep.view(b, 1, 1), prev, out)
        return out
