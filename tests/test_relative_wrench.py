"""``--policy.relative_wrench``: the chunk's wrench relative to the wrench measured at its start, exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.policies.pi0.modeling_pi0 import PI0Policy
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_REFERENCE, CCVLAConfig
from lerobot_ccvla.policies.ccvla.relative_wrench import wrench_chunk_absolute, wrench_targets_relative


def _setup(**kw):
    policy, pre, post = tiny_policy(chunk=4, stage=2, relative_wrench=True, **kw)
    d = history_task(4, chunk=4, image_size=16)
    raw = raw_batch(d, np.arange(2))
    return policy, pre, post, raw


def test_reference_is_the_measured_wrench_in_normalised_action_units():
    policy, pre, _, raw = _setup()
    batch = pre(raw)
    norm = next(s for s in pre.steps if type(s).__name__ == "NormalizerProcessorStep")
    std = norm._tensor_stats[schema.ACTION_KEY]["std"][schema.WRENCH_SLICE]
    wrench = raw[schema.STATE_KEY][:, schema.WRENCH_SLICE]  # pose, gripper, wrench lead the state
    assert torch.allclose(batch[OBS_WRENCH_REFERENCE], wrench / (std + norm.eps), rtol=1e-5)
    # normalised(a) - r == normalised(a - F_now): the label is the wrench relative to the measured one
    rel = wrench_targets_relative(batch, schema.ACTION_KEY)[schema.ACTION_KEY][..., schema.WRENCH_SLICE]
    mean = norm._tensor_stats[schema.ACTION_KEY]["mean"][schema.WRENCH_SLICE]
    a = raw[schema.ACTION_KEY][..., schema.WRENCH_SLICE]
    assert torch.allclose(rel, (a - wrench[:, None] - mean) / (std + norm.eps), atol=1e-4)
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)


def test_predicted_chunk_adds_the_wrench_measured_at_its_start(monkeypatch):
    policy, pre, post, raw = _setup()
    obs = {k: v for k, v in raw.items() if k != schema.ACTION_KEY}
    batch = pre(obs)
    monkeypatch.setattr(PI0Policy, "predict_action_chunk", lambda self, b, **kw: torch.zeros(2, 4, 13))
    actions = post(policy.predict_action_chunk(batch))  # a zero relative chunk = mean offset + F_now
    norm = next(s for s in post.steps if type(s).__name__ == "UnnormalizerProcessorStep")
    mean = norm._tensor_stats[schema.ACTION_KEY]["mean"][schema.WRENCH_SLICE]
    want = raw[schema.STATE_KEY][:, schema.WRENCH_SLICE] + mean
    assert torch.allclose(actions[..., schema.WRENCH_SLICE], want[:, None].expand(2, 4, 6), atol=1e-4)
    with pytest.raises(ValueError, match="needs 'observation.wrench_reference'"):
        wrench_chunk_absolute(torch.zeros(2, 4, 13), {})


def test_relative_wrench_needs_a_variant_that_sees_the_wrench():
    with pytest.raises(ValueError, match="relative_wrench needs a variant that sees the current wrench"):
        CCVLAConfig(model_size="tiny", variant="pi0", relative_wrench=True)
    assert CCVLAConfig(model_size="tiny", variant="forcevla", relative_wrench=True).relative_wrench


def test_reference_step_survives_save_and_load(tmp_path):
    from lerobot.processor import PolicyProcessorPipeline

    _, pre, _, raw = _setup()
    pre.save_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    obs = {k: v for k, v in raw.items() if k != schema.ACTION_KEY}
    a, b = pre(dict(obs)), pre2(dict(obs))
    torch.testing.assert_close(a[OBS_WRENCH_REFERENCE], b[OBS_WRENCH_REFERENCE], rtol=0, atol=0)
