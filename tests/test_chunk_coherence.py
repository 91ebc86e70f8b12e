"""Coherent chunk selection across replans (``--policy.coherent_samples``): the selector, the policy path."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla.policies.ccvla.chunk_coherence import CoherentChunkSelector, repeat_batch
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig


def test_repeat_batch_repeats_each_item_in_a_row():
    out = repeat_batch({"x": torch.tensor([[1.0], [2.0]]), "task": ["a", "b"], "n": 3}, 3)
    assert out["x"].squeeze(1).tolist() == [1, 1, 1, 2, 2, 2]
    assert out["task"] == ["a", "a", "a", "b", "b", "b"] and out["n"] == 3


def _ramp(t: int, up: bool) -> torch.Tensor:
    z = torch.linspace(0.0, 1.0, t) * (1.0 if up else -1.0)
    return z[:, None].repeat(1, 3)  # (T, D)


def test_selector_keeps_the_mode_of_the_previous_chunk_and_starts_from_the_consensus():
    t, shift = 8, 2
    sel = CoherentChunkSelector()
    outlier = torch.full((t, 3), 5.0)
    first = torch.stack([outlier, _ramp(t, True), _ramp(t, True) + 0.01, _ramp(t, True) - 0.01])[None]
    pick = sel.select(first, shift)
    assert (pick[0] - outlier).abs().max() > 1  # the medoid, not the outlying draw
    # next replan: the continuation of the previous plan (its last T - shift actions) vs a mode switch
    cont = torch.cat([pick[0, shift:], pick[0, -1:].repeat(shift, 1)])
    switch = -cont
    second = torch.stack([switch, cont + 0.05, switch + 0.02])[None]
    assert torch.allclose(sel.select(second, shift)[0], cont + 0.05)
    # two batch items choose independently
    sel.reset()
    both = torch.stack([first[0], -first[0]])
    picks = sel.select(both, shift)
    assert picks.shape == (2, t, 3) and not torch.allclose(picks[0], picks[1])
    with pytest.raises(ValueError, match=r"\(B, K, T, D\)"):
        sel.select(first[0], shift)


def test_config_rejects_coherent_sampling_without_noise():
    with pytest.raises(ValueError, match="coherent_samples=0 must be >= 1"):
        CCVLAConfig(model_size="tiny", coherent_samples=0)
    with pytest.raises(ValueError, match="needs sampling noise"):
        CCVLAConfig(model_size="tiny", coherent_samples=4, inference_noise_scale=0.0)


def test_policy_samples_k_chunks_per_replan_and_queues_the_coherent_one(monkeypatch):
    policy, pre, _ = tiny_policy(chunk=8, n_action_steps=4, coherent_samples=4)
    d = history_task(4, chunk=8, image_size=16)
    batch = pre({k: v for k, v in raw_batch(d, np.arange(2)).items() if k != "action"})
    seen: list[int] = []
    orig = policy.predict_action_chunk

    def spy(b, **kw):
        seen.append(b["observation.state"].shape[0])
        return orig(b, **kw)

    monkeypatch.setattr(policy, "predict_action_chunk", spy)
    policy.reset()
    actions = [policy.select_action(batch) for _ in range(8)]  # two replans of n_action_steps = 4
    assert seen == [8, 8]  # B = 2 items × K = 4 samples, once per replan
    assert all(a.shape == (2, 13) and torch.isfinite(a).all() for a in actions)
    assert policy._coherence.previous.shape == (2, 8, 13)
    policy.reset()
    assert policy._coherence.previous is None
