"""Cross-fading a fresh chunk into the previous plan at a replan (``--policy.chunk_blend``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.chunk_blending import ChunkCrossfade
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig


def test_a_fresh_chunk_takes_over_the_previous_plan_over_m_steps_and_the_gripper_switches_at_once():
    t, shift, m = 10, 4, 3
    fade = ChunkCrossfade(m)
    old = torch.zeros(1, t, 13)
    assert fade(old, shift) is old  # the first chunk of an episode passes unchanged
    new = torch.ones(1, t, 13)
    out = fade(new, shift)
    g = schema.GRIPPER_INDEX
    pose = out[0, :, 0]
    assert torch.allclose(pose[:m], torch.tensor([0.25, 0.5, 0.75]))  # w_i = (i + 1) / (m + 1)
    assert torch.all(pose[m:] == 1.0)
    assert torch.all(out[0, :, g] == 1.0)
    assert torch.all(new == 1.0)  # the sample itself is not modified
    # the previous plan is read at the steps it had planned for them (shift ahead), not at its head
    ramp = torch.arange(t, dtype=torch.float32)[None, :, None].repeat(1, 1, 13)
    fade.reset()
    fade(ramp, shift)
    out = fade(torch.full((1, t, 13), 100.0), shift)
    assert out[0, 0, 0] == pytest.approx(0.75 * ramp[0, shift, 0] + 0.25 * 100.0)
    # the blended chunk is what the next replan blends against
    assert torch.equal(fade.previous, out)
    # another batch size starts over
    assert torch.equal(fade(torch.ones(2, t, 13), shift), torch.ones(2, t, 13))


def test_config_rejects_a_blend_longer_than_what_the_previous_chunk_still_plans():
    CCVLAConfig(model_size="tiny", chunk_size=20, n_action_steps=5, chunk_blend=15)
    with pytest.raises(ValueError, match=r"chunk_blend=16 must be an int in \[0, chunk_size - n_action"):
        CCVLAConfig(model_size="tiny", chunk_size=20, n_action_steps=5, chunk_blend=16)
    with pytest.raises(ValueError, match="chunk_blend=-1"):
        CCVLAConfig(model_size="tiny", chunk_blend=-1)


def test_policy_cross_fades_each_replan_and_resets_between_episodes(monkeypatch):
    policy, pre, _ = tiny_policy(chunk=8, n_action_steps=4, chunk_blend=2)
    d = history_task(4, chunk=8, image_size=16)
    batch = pre({k: v for k, v in raw_batch(d, np.arange(2)).items() if k != "action"})
    chunks = iter([torch.zeros(2, 8, 13), torch.ones(2, 8, 13)])
    monkeypatch.setattr(policy, "predict_action_chunk", lambda b, **kw: next(chunks))
    policy.reset()
    actions = torch.stack([policy.select_action(batch) for _ in range(8)])  # two replans
    assert actions.shape == (8, 2, 13)
    assert torch.all(actions[:4] == 0.0)
    x = actions[4:, 0, 0]
    assert torch.allclose(x, torch.tensor([1 / 3, 2 / 3, 1.0, 1.0]))
    policy.reset()
    assert policy._queue.crossfade.previous is None
