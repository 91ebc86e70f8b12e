"""Wrench targets led in time (``--policy.wrench_label_lead``): learn the force the demonstration reached.

The recorded wrench label is the *measured* contact wrench (the paper's "actual proprioceptive state"). A
policy that also sees the measured wrench can predict the label by copying its input (the copycat shortcut):
during a press the recorded force rises only because the operator kept pushing, and a copied force never
rises. With a lead of ``L`` frames the chunk's wrench targets are the wrench recorded ``L`` frames after each
pose target, so the feed-forward the policy learns is where the contact force went next, which VG-ACC tracks.
"""

from __future__ import annotations

from lerobot.utils.constants import ACTION
from torch import Tensor

ACTION_IS_PAD = f"{ACTION}_is_pad"  # lerobot's padding mask of a delta-indexed feature


def lead_wrench_targets(batch: dict, wrench_idx: list[int], chunk_size: int, lead: int) -> dict:
    """Return ``batch`` with ``action`` ``(B, chunk_size + lead, D)`` cut to ``(B, chunk_size, D)``.

    Pose and gripper targets come from frames ``[0, chunk_size)``, the ``wrench_idx`` channels from
    ``[lead, lead + chunk_size)``. ``action_is_pad`` keeps the chunk's own frames: past an episode's end
    lerobot repeats the last frame, so a led wrench there is the episode's final (at rest) wrench.
    """
    actions: Tensor = batch[ACTION]
    if actions.ndim != 3 or actions.shape[1] != chunk_size + lead:
        raise ValueError(
            f"with wrench_label_lead={lead} the batch's action must be (B, chunk_size + lead = "
            f"{chunk_size + lead}, D), got {tuple(actions.shape)}: load the dataset with the policy config's "
            "action_delta_indices (lerobot-train does)"
        )
    if lead == 0:
        return batch
    out = actions[:, :chunk_size].clone()
    out[:, :, wrench_idx] = actions[:, lead : lead + chunk_size][:, :, wrench_idx]
    new = {**batch, ACTION: out}
    if batch.get(ACTION_IS_PAD) is not None:
        new[ACTION_IS_PAD] = batch[ACTION_IS_PAD][:, :chunk_size]
    return new
