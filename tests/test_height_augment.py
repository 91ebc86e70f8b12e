"""``--policy.height_augment_m``: each training sample's absolute heights shifted together by one draw, so a
policy cannot read the contact height from ``tcp.z``; inference untouched."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.processor import TransitionKey
from policy_data import fit_on_batch, history_task, raw_batch, stats_from_arrays, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.height_augment import ACTION_Z, CCVLAHeightAugmentProcessorStep

torch.set_num_threads(2)
H, T = 10, 4


def _transition(n: int = 64, tcp_history: bool = False) -> tuple[dict, list[str]]:
    d = history_task(n, H, T, 8, seed=3, tcp_history=tcp_history)
    names = list(schema.state_names(H, tcp_history))
    return {
        TransitionKey.OBSERVATION: {schema.STATE_KEY: torch.tensor(d["state"])},
        TransitionKey.ACTION: torch.tensor(d["action"]),
    }, names


def test_every_height_of_a_sample_moves_by_the_same_draw_and_nothing_else_moves():
    tr, names = _transition(tcp_history=True)
    step = CCVLAHeightAugmentProcessorStep(state_names=names, max_shift_m=0.07)
    torch.manual_seed(0)
    out = step(tr)
    s0, s1 = tr[TransitionKey.OBSERVATION][schema.STATE_KEY], out[TransitionKey.OBSERVATION][schema.STATE_KEY]
    a0, a1 = tr[TransitionKey.ACTION], out[TransitionKey.ACTION]
    z = [i for i, n in enumerate(names) if n == "tcp.z" or (n.startswith("tcp_history.") and n[-2:] == ".z")]
    assert len(z) == 1 + H
    shift = s1[:, names.index("tcp.z")] - s0[:, names.index("tcp.z")]
    torch.testing.assert_close(s1[:, z] - s0[:, z], shift[:, None].expand(-1, len(z)), atol=1e-6, rtol=0)
    torch.testing.assert_close(a1[:, :, ACTION_Z] - a0[:, :, ACTION_Z], shift[:, None].expand(-1, T),
                               atol=1e-6, rtol=0)  # fmt: skip
    others = [i for i in range(s0.shape[1]) if i not in z]
    assert torch.equal(s1[:, others], s0[:, others])  # forces, x/y, orientation, gripper, history x/y
    keep = [i for i in range(a0.shape[2]) if i != ACTION_Z]
    assert torch.equal(a1[:, :, keep], a0[:, :, keep])
    assert shift.abs().max() <= 0.07 + 1e-6
    assert shift.std() > 0.02  # one draw per sample (U[-7, 7] cm: std 4 cm), not one per batch
    assert shift.max() > 0.03 and shift.min() < -0.03
    # the input is not modified in place
    assert torch.equal(tr[TransitionKey.ACTION], torch.tensor(history_task(64, H, T, 8, seed=3)["action"]))


def test_inference_and_switched_off_pass_through_and_the_config_round_trips():
    tr, names = _transition()
    obs_only = {TransitionKey.OBSERVATION: tr[TransitionKey.OBSERVATION]}
    on = CCVLAHeightAugmentProcessorStep(state_names=names, max_shift_m=0.05)
    assert on(obs_only) is obs_only  # lerobot-eval, the policy server: no action chunk, no shift
    single = {**tr, TransitionKey.ACTION: tr[TransitionKey.ACTION][:, 0]}  # (B, A): not a training chunk
    assert on(single) is single
    off = CCVLAHeightAugmentProcessorStep(state_names=names, max_shift_m=0.0)
    assert off(tr) is tr
    assert CCVLAHeightAugmentProcessorStep(**on.get_config()).get_config() == on.get_config()


def test_bad_shifts_and_missing_names_are_refused_with_the_fix():
    for bad in (-0.01, float("nan"), float("inf"), 0.5):
        with pytest.raises(ValueError, match="height_augment_m"):
            CCVLAConfig(model_size="tiny", height_augment_m=bad)
    with pytest.raises(ValueError, match="needs the dataset's observation.state names"):
        CCVLAHeightAugmentProcessorStep(state_names=None, max_shift_m=0.05)
    with pytest.raises(ValueError, match="lack 'tcp.z'"):
        CCVLAHeightAugmentProcessorStep(state_names=["tcp.x", "tcp.y"], max_shift_m=0.05)
    names = list(schema.state_names(H))
    tr, _ = _transition()
    step = CCVLAHeightAugmentProcessorStep(state_names=names, max_shift_m=0.05)
    with pytest.raises(ValueError, match="same B"):
        step({**tr, TransitionKey.ACTION: tr[TransitionKey.ACTION][:3]})


def _descend_task(n: int, seed: int) -> dict:
    """Demonstrations at one height: the tool starts at z ≈ 0.15 m (± 5 mm) and goes down 5 mm per step."""
    d = history_task(n, H, T, 16, seed=seed)
    rng = np.random.default_rng(seed)
    d["state"][:, 2] = 0.15 + rng.normal(0, 0.005, n).astype(np.float32)
    d["action"][..., 2] = d["state"][:, None, 2] - 0.005 * np.arange(1, T + 1, dtype=np.float32)[None]
    return d


def test_a_policy_trained_with_the_shift_follows_its_own_height_where_none_was_demonstrated():
    """The mechanism behind PB-OOD: trained at one height, the policy's targets stay near that height when the
    tool is 6 cm lower; trained with the shift (same data, same steps), they follow the tool's own height."""
    d = _descend_task(64, seed=1)
    stats = stats_from_arrays(
        **{schema.STATE_KEY: d["state"], schema.ACTION_KEY: d["action"].reshape(-1, 13)}
    )
    probe = _descend_task(8, seed=2)
    probe["state"][:, 2] -= 0.06  # 6 cm below every demonstration, as PB-OOD's button
    want = torch.tensor(probe["state"][:, None, 2] - 0.005 * np.arange(1, T + 1)[None], dtype=torch.float32)
    errors = {}
    for shift in (0.07, 0.0):
        policy, pre, post = tiny_policy(H, chunk=T, stats=stats, variant="pi0", height_augment_m=shift)
        fit_on_batch(policy, pre, d, n=64, steps=60)
        raw = raw_batch(probe, range(8))
        batch = pre({k: v for k, v in raw.items() if k not in (schema.ACTION_KEY, "action_is_pad")})
        noise = torch.zeros(8, T, policy.config.max_action_dim)
        chunk = post(policy.predict_action_chunk(batch, noise=noise))
        errors[shift] = float((chunk[..., 2] - want).abs().median())
    assert errors[0.07] < 0.5 * errors[0.0], errors
    assert errors[0.07] < 0.015, errors  # metres
