"""``--policy.relative_position``: the chunk's TCP positions trained and predicted as offsets from the TCP
position at the chunk's start, exactly invertible in the normalised action space."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_data import fit_on_batch, history_task, raw_batch, stats_from_arrays, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.relative_position import (
    OBS_POSITION_GAIN,
    OBS_POSITION_REFERENCE,
    CCVLAPositionReferenceProcessorStep,
    position_chunk_absolute,
    position_targets_relative,
)

torch.set_num_threads(2)
H, T = 10, 4


def _moving_task(n: int = 16, seed: int = 0) -> dict:
    """history_task samples whose TCP positions and position targets spread over a few centimetres."""
    d = history_task(n, H, T, 16, seed=seed)
    rng = np.random.default_rng(seed)
    d["state"][:, :3] += rng.normal(0, 0.03, (n, 3)).astype(np.float32)
    step = rng.normal(0, 0.002, (n, 1, 3)).astype(np.float32)
    d["action"][..., :3] = (
        d["state"][:, None, :3] + step * np.arange(1, T + 1, dtype=np.float32)[None, :, None]
    )
    return d


def _step(d: dict, scale: float = 0.01) -> tuple[CCVLAPositionReferenceProcessorStep, dict]:
    stats = stats_from_arrays(
        **{schema.STATE_KEY: d["state"], schema.ACTION_KEY: d["action"].reshape(-1, 13)}
    )
    names = list(schema.state_names(H))
    return CCVLAPositionReferenceProcessorStep(
        enabled=True, state_names=names, scale_m=scale, stats=stats
    ), stats


def test_relative_targets_are_offsets_over_the_scale_and_invert_exactly():
    d = _moving_task()
    step, stats = _step(d, scale=0.01)
    state, action = torch.tensor(d["state"]), torch.tensor(d["action"])
    obs = step.observation({schema.STATE_KEY: state})
    mean, std = stats[schema.ACTION_KEY]["mean"], stats[schema.ACTION_KEY]["std"]
    normalised = (action - mean) / (std + 1e-8)  # lerobot's MEAN_STD normaliser
    batch = {**obs, "action": normalised}
    rel = position_targets_relative(batch, "action")["action"]
    expected = (action[..., :3] - state[:, None, :3]) / 0.01
    torch.testing.assert_close(rel[..., :3], expected, atol=2e-4, rtol=1e-4)
    torch.testing.assert_close(rel[..., 3:], normalised[..., 3:])  # orientation, gripper and wrench untouched
    torch.testing.assert_close(position_chunk_absolute(rel, batch), normalised, atol=2e-5, rtol=1e-5)
    zeros = torch.zeros_like(normalised)
    held = position_chunk_absolute(zeros, batch)[..., :3] * (std[:3] + 1e-8) + mean[:3]
    torch.testing.assert_close(held, state[:, None, :3].expand_as(held), atol=1e-6, rtol=0)  # 0 = stay put
    assert obs[OBS_POSITION_GAIN].shape == (16, 3) and obs[OBS_POSITION_REFERENCE].shape == (16, 3)


def test_position_reference_step_errors_and_round_trip():
    d = _moving_task()
    step, _ = _step(d)
    off = CCVLAPositionReferenceProcessorStep(enabled=False)
    assert off.observation({"x": 1}) == {"x": 1}  # off: a no-op
    with pytest.raises(ValueError, match=r"lack \['tcp.x', 'tcp.y', 'tcp.z'\]"):
        CCVLAPositionReferenceProcessorStep(enabled=True, state_names=["gripper.width"])
    with pytest.raises(ValueError, match="scale_m must be > 0"):
        CCVLAPositionReferenceProcessorStep(enabled=True, state_names=list(schema.state_names(H)), scale_m=0)
    bare = CCVLAPositionReferenceProcessorStep(enabled=True, state_names=list(schema.state_names(H)))
    with pytest.raises(ValueError, match="no action statistics"):
        bare.observation({schema.STATE_KEY: torch.tensor(d["state"])})
    bare.load_state_dict(step.state_dict())  # what a checkpoint restores
    x = {schema.STATE_KEY: torch.tensor(d["state"])}
    torch.testing.assert_close(
        bare.observation(x)[OBS_POSITION_REFERENCE], step.observation(x)[OBS_POSITION_REFERENCE]
    )
    with pytest.raises(ValueError, match="ccvla_position_reference"):
        position_chunk_absolute(torch.zeros(2, T, 13), {})
    with pytest.raises(ValueError, match="relative_position_scale_m"):
        CCVLAConfig(model_size="tiny", relative_position=True, relative_position_scale_m=-1.0)


def test_policy_trains_on_relative_positions_and_queues_absolute_ones():
    """The training loss is computed on the relative targets; the predicted chunk comes back absolute: a
    policy trained to hold still (targets = the present position) predicts positions near each sample's own
    TCP position, which an absolute-position model of the same size and training does less precisely."""
    d = _moving_task(32, seed=1)
    d["action"][..., :3] = d["state"][:, None, :3]  # hold still wherever the tool is
    stats = stats_from_arrays(
        **{schema.STATE_KEY: d["state"], schema.ACTION_KEY: d["action"].reshape(-1, 13)}
    )
    errors = {}
    for relative in (True, False):
        policy, pre, post = tiny_policy(H, chunk=T, stats=stats, variant="pi0", relative_position=relative)
        fit_on_batch(policy, pre, d, n=32, steps=40)
        batch = pre(raw_batch(d, range(8)))
        if relative:
            assert OBS_POSITION_REFERENCE in batch
        noise = torch.zeros(8, T, policy.config.max_action_dim)
        chunk = post(policy.predict_action_chunk(batch, noise=noise))
        errors[relative] = float(
            (chunk[..., :3] - torch.tensor(d["state"][:8, None, :3])).norm(dim=-1).median()
        )
    assert errors[True] < 0.5 * errors[False], errors
    assert errors[True] < 0.01, errors  # metres: within a centimetre of where each tool is
