"""Sudden force drops: masked in training targets the observation cannot foresee; a replanning cue."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.processor import TransitionKey
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_DROP, CCVLAConfig
from lerobot_ccvla.policies.ccvla.processor_ccvla import CCVLAWrenchEventsProcessorStep
from lerobot_ccvla.policies.ccvla.wrench_events import (
    DropReplanTrigger,
    force_indices,
    unforeseen_drop_mask,
    visible_drop,
)


def _press_chunk(fz: list[float]) -> torch.Tensor:
    """A raw (1, T, 13) chunk whose labelled fz follows ``fz`` (N)."""
    a = torch.zeros(1, len(fz), 13)
    a[0, :, schema.WRENCH_SLICE.start + 2] = torch.tensor(fz)
    return a


def test_a_chunk_is_masked_from_the_first_unforeseen_drop_and_kept_whole_once_the_drop_shows():
    force_now = torch.tensor([[0.0, 0.0, 20.0]])
    labels = _press_chunk([20.5, 21.0, 21.5, 12.0, 5.0, 0.0])[..., 7:10]
    rising = torch.zeros(1)  # the observation is at the peak of its history: the click cannot be seen yet
    mask = unforeseen_drop_mask(labels, force_now, rising, drop_n=4.0)
    assert mask.tolist() == [[False, False, False, True, True, True]]
    # the same chunk from an observation that already shows a 10 N drop: the release is its to learn
    assert not unforeseen_drop_mask(labels, force_now, torch.tensor([10.0]), drop_n=4.0).any()
    # a drop at the first step is measured against the current force
    first = _press_chunk([9.0, 8.0])[..., 7:10]
    assert unforeseen_drop_mask(first, force_now, rising, 4.0).tolist() == [[True, True]]
    # slow decreases (3 N per frame here) are no event at 4 N
    slow = _press_chunk([17.0, 14.0, 11.0])[..., 7:10]
    assert not unforeseen_drop_mask(slow, force_now, rising, 4.0).any()
    with pytest.raises(ValueError, match="drop_n must be > 0"):
        unforeseen_drop_mask(labels, force_now, rising, 0.0)


def test_visible_drop_is_the_force_magnitude_below_the_history_peak():
    hist = torch.tensor([[[0.0, 0.0, 10.0], [0.0, 30.0, 40.0], [0.0, 0.0, 20.0]]])  # peak |f| = 50 N
    assert visible_drop(torch.tensor([[0.0, 0.0, 20.0]]), hist).item() == pytest.approx(30.0)
    assert visible_drop(torch.tensor([[0.0, 0.0, 60.0]]), hist).item() == 0.0  # above every past sample


def test_processor_step_writes_the_drop_and_ors_the_mask_into_action_is_pad():
    d = history_task(6, chunk=4, image_size=8)  # label 1/0: history rises (0 → 20 N) or falls (40 → 20 N)
    assert set(d["label"].tolist()) == {0, 1}
    names = schema.state_names(10)
    step = CCVLAWrenchEventsProcessorStep(state_names=names, history_len=10, mask_drop_n=4.0)
    state = torch.tensor(d["state"], dtype=torch.float32)
    chunk = _press_chunk([21.0, 22.0, 5.0, 5.0]).repeat(6, 1, 1)
    pad = torch.tensor([[False, False, False, True]]).repeat(6, 1)
    out = step(
        {
            TransitionKey.OBSERVATION: {schema.STATE_KEY: state},
            TransitionKey.ACTION: chunk,
            TransitionKey.COMPLEMENTARY_DATA: {"action_is_pad": pad},
        }
    )
    expected_drop = torch.tensor([0.0 if lab else 20.0 for lab in d["label"]])
    assert torch.allclose(out[TransitionKey.OBSERVATION][OBS_WRENCH_DROP], expected_drop, atol=1.0)  # noise
    got = out[TransitionKey.COMPLEMENTARY_DATA]["action_is_pad"]
    for i, lab in enumerate(d["label"]):
        # rising history: the 22 → 5 N drop is unforeseen, masked from step 2; falling: kept, padding stays
        want = [False, False, True, True] if lab else [False, False, False, True]
        assert got[i].tolist() == want
    # inference (no action): only the drop is written, and mask_drop_n = 0 leaves the padding alone
    off = CCVLAWrenchEventsProcessorStep(state_names=names, history_len=10, mask_drop_n=0.0)
    kept = off({TransitionKey.OBSERVATION: {schema.STATE_KEY: state}, TransitionKey.ACTION: chunk,
                TransitionKey.COMPLEMENTARY_DATA: {"action_is_pad": pad}})  # fmt: skip
    assert torch.equal(kept[TransitionKey.COMPLEMENTARY_DATA]["action_is_pad"], pad)
    assert OBS_WRENCH_DROP in kept[TransitionKey.OBSERVATION]
    assert CCVLAWrenchEventsProcessorStep(**step.get_config()).get_config() == step.get_config()


def test_processor_step_names_missing_state_entries_and_needs_names_for_the_mask():
    names = [n for n in schema.state_names(10) if n != "wrench_history.3.fz"]
    with pytest.raises(ValueError, match=r"wrench_history\.3\.fz"):
        force_indices(names, 10)
    with pytest.raises(ValueError, match="needs the dataset's observation.state names"):
        CCVLAWrenchEventsProcessorStep(state_names=None, history_len=10, mask_drop_n=4.0)
    assert CCVLAWrenchEventsProcessorStep(state_names=None)({"x": 1}) == {"x": 1}  # no names, no-op


def test_replan_trigger_fires_on_the_rising_edge_only():
    trig = DropReplanTrigger(4.0)
    seq = [0.0, 1.0, 6.0, 9.0, 3.0, 5.0]
    assert [trig(torch.tensor([v])).item() for v in seq] == [False, False, True, False, False, True]
    trig.reset()
    assert trig(torch.tensor([6.0])).tolist() == [True]
    assert trig(torch.tensor([6.0, 0.0])).tolist() == [True, False]  # a new batch size starts from "below"
    assert trig(torch.tensor([6.0, 0.0])).tolist() == [False, False]
    assert trig(torch.tensor([6.0, 5.0])).tolist() == [False, True]  # each row its own edge
    with pytest.raises(ValueError, match="threshold_n > 0"):
        DropReplanTrigger(0.0)


def test_config_refuses_negative_or_non_finite_drop_thresholds():
    for field in ("mask_unforeseen_drop_n", "replan_on_drop_n"):
        for bad in (-1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match=field):
                CCVLAConfig(**{field: bad})


def test_policy_replans_as_soon_as_a_force_drop_shows_and_needs_the_pre_processor_output(monkeypatch):
    policy, pre, _ = tiny_policy(chunk=8, n_action_steps=4, replan_on_drop_n=4.0)
    d = history_task(4, chunk=8, image_size=16)
    rising = int(np.flatnonzero(d["label"] == 1)[0])
    batch = pre({k: v for k, v in raw_batch(d, [rising]).items() if k != "action"})
    assert batch[OBS_WRENCH_DROP].item() < 1.0  # a rising history shows no drop
    calls = []

    def fake_chunk(b, **kw):
        calls.append(len(calls))
        return torch.full((1, 8, 13), float(len(calls)))

    monkeypatch.setattr(policy, "predict_action_chunk", fake_chunk)
    policy.reset()
    first = [policy.select_action(batch)[0, 0].item() for _ in range(2)]
    assert first == [1.0, 1.0] and len(calls) == 1
    dropped = {**batch, OBS_WRENCH_DROP: torch.tensor([12.0])}
    assert policy.select_action(dropped)[0, 0].item() == 2.0  # the queue was dropped: a fresh chunk
    assert [policy.select_action(dropped)[0, 0].item() for _ in range(3)] == [2.0, 2.0, 2.0]
    assert len(calls) == 2  # a drop that stays visible does not replan again
    with pytest.raises(ValueError, match="predates it"):
        policy.select_action({k: v for k, v in batch.items() if k != OBS_WRENCH_DROP})
