"""``--policy.force_scale_augment``: each training sample's wrenches (state, history, chunk targets) scaled
by one draw, so the force level is no cue of the release; inference untouched; refused where it is noise."""

from __future__ import annotations

import pytest
import torch
from lerobot.processor import TransitionKey
from policy_data import history_task

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.force_scale_augment import CCVLAForceScaleAugmentProcessorStep

H, T = 10, 4


def _transition(n: int = 64) -> tuple[dict, list[str]]:
    d = history_task(n, H, T, 8, seed=3)
    return {
        TransitionKey.OBSERVATION: {schema.STATE_KEY: torch.tensor(d["state"])},
        TransitionKey.ACTION: torch.tensor(d["action"]),
    }, list(schema.state_names(H))


def test_every_wrench_of_a_sample_scales_by_the_same_draw_and_nothing_else_changes():
    tr, names = _transition()
    step = CCVLAForceScaleAugmentProcessorStep(state_names=names, max_rel=0.3)
    torch.manual_seed(0)
    out = step(tr)
    s0, s1 = tr[TransitionKey.OBSERVATION][schema.STATE_KEY], out[TransitionKey.OBSERVATION][schema.STATE_KEY]
    a0, a1 = tr[TransitionKey.ACTION], out[TransitionKey.ACTION]
    w = [i for i, n in enumerate(names) if n.startswith(("wrench.", "wrench_history."))]
    assert len(w) == 6 * (1 + H)
    fz = names.index("wrench.fz")
    assert s0[:, fz].abs().min() > 1e-3  # the factor is observable on every sample
    scale = s1[:, fz] / s0[:, fz]
    torch.testing.assert_close(s1[:, w], s0[:, w] * scale[:, None], atol=1e-5, rtol=1e-5)
    wa0, wa1 = a0[:, :, schema.WRENCH_SLICE], a1[:, :, schema.WRENCH_SLICE]
    torch.testing.assert_close(wa1, wa0 * scale[:, None, None], atol=1e-5, rtol=1e-5)
    others = [i for i in range(s0.shape[1]) if i not in w]
    assert torch.equal(s1[:, others], s0[:, others])  # pose, gripper untouched
    assert torch.equal(a1[:, :, :7], a0[:, :, :7])
    assert scale.min() >= 0.7 - 1e-5 and scale.max() <= 1.3 + 1e-5
    assert scale.std() > 0.1  # one draw per sample (U[0.7, 1.3]: std 0.17), not one per batch
    assert torch.equal(tr[TransitionKey.ACTION], torch.tensor(history_task(64, H, T, 8, seed=3)["action"]))


def test_inference_and_switched_off_pass_through_and_the_config_round_trips():
    tr, names = _transition()
    obs_only = {TransitionKey.OBSERVATION: tr[TransitionKey.OBSERVATION]}
    on = CCVLAForceScaleAugmentProcessorStep(state_names=names, max_rel=0.3)
    assert on(obs_only) is obs_only  # lerobot-eval, the policy server: no action chunk, no scaling
    single = {**tr, TransitionKey.ACTION: tr[TransitionKey.ACTION][:, 0]}
    assert on(single) is single
    off = CCVLAForceScaleAugmentProcessorStep(state_names=names, max_rel=0.0)
    assert off(tr) is tr
    assert CCVLAForceScaleAugmentProcessorStep(**on.get_config()).get_config() == on.get_config()


def test_bad_spreads_force_blind_variants_and_missing_names_are_refused_with_the_fix():
    for bad in (-0.1, float("nan"), float("inf"), 1.0):
        with pytest.raises(ValueError, match="force_scale_augment"):
            CCVLAConfig(model_size="tiny", force_scale_augment=bad)
    with pytest.raises(ValueError, match="needs a variant that sees the wrench"):
        CCVLAConfig(model_size="tiny", variant="pi0", force_scale_augment=0.3)
    assert CCVLAConfig(model_size="tiny", variant="pi0_force_state", force_scale_augment=0.3)
    with pytest.raises(ValueError, match="needs the dataset's observation.state names"):
        CCVLAForceScaleAugmentProcessorStep(state_names=None, max_rel=0.3)
    with pytest.raises(ValueError, match="lack 'wrench.fz'"):
        CCVLAForceScaleAugmentProcessorStep(state_names=["tcp.x", "tcp.z"], max_rel=0.3)
    tr, names = _transition()
    step = CCVLAForceScaleAugmentProcessorStep(state_names=names, max_rel=0.3)
    with pytest.raises(ValueError, match="same B"):
        step({**tr, TransitionKey.ACTION: tr[TransitionKey.ACTION][:3]})
