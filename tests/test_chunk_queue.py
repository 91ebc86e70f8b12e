"""The evaluation action queue: shared refills, early replans of single rows, the cross-fade's shift."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla.policies.ccvla.chunk_blending import ChunkCrossfade
from lerobot_ccvla.policies.ccvla.chunk_queue import ChunkQueue
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_DROP


def ramp(b: int, t: int, start: float) -> torch.Tensor:
    """(B, T, 13) chunks whose every channel at step i is ``start + i`` (row r adds 100 r)."""
    steps = start + torch.arange(t, dtype=torch.float32).view(1, t, 1)
    rows = 100.0 * torch.arange(b, dtype=torch.float32).view(b, 1, 1)
    return (steps + rows).expand(b, t, 13).clone()


def test_an_early_replan_replaces_only_its_rows_remaining_actions():
    q = ChunkQueue(n_action_steps=4)
    q.refill(ramp(2, 8, 0.0))
    assert [q.pop()[:, 0].tolist() for _ in range(2)] == [[0.0, 100.0], [1.0, 101.0]]
    q.refill(ramp(2, 8, 50.0), rows=torch.tensor([True, False]))
    assert len(q) == 2  # the rows stay in step: the next shared refill comes at the same call
    assert q.executed.tolist() == [0, 2]
    assert [q.pop()[:, 0].tolist() for _ in range(2)] == [[50.0, 102.0], [51.0, 103.0]]
    assert len(q) == 0 and q.executed.tolist() == [2, 4]
    q.refill(ramp(2, 8, 10.0), rows=torch.tensor([True, False]))  # an empty queue refills every row
    assert q.pop()[:, 0].tolist() == [10.0, 110.0]
    q.refill(ramp(2, 8, 70.0), rows=torch.tensor([True, True]))  # every row: a whole refill
    assert len(q) == 4 and q.executed.tolist() == [0, 0]
    q.reset()
    assert len(q) == 0 and q.executed is None
    with pytest.raises(RuntimeError, match="empty"):
        q.pop()


def test_the_queue_refuses_bad_chunks_and_row_masks():
    q = ChunkQueue(n_action_steps=4)
    with pytest.raises(ValueError, match="T >= n_action_steps = 4"):
        q.refill(torch.zeros(1, 3, 13))
    q.refill(torch.zeros(2, 8, 13))
    with pytest.raises(ValueError, match=r"rows must be a \(2,\) bool mask"):
        q.refill(torch.zeros(2, 8, 13), rows=torch.tensor([True]))
    with pytest.raises(ValueError, match="n_action_steps >= 1"):
        ChunkQueue(0)


def test_the_cross_fade_reads_each_rows_previous_plan_at_the_actions_that_row_ran():
    q = ChunkQueue(n_action_steps=4, blend=2)
    q.refill(ramp(2, 8, 0.0))
    q.pop()
    q.refill(ramp(2, 8, 20.0), rows=torch.tensor([True, False]))  # row 0 replans after 1 action
    w = torch.tensor([1 / 3, 2 / 3])
    head0 = (1 - w) * torch.tensor([1.0, 2.0]) + w * torch.tensor([20.0, 21.0])
    got = torch.stack([q.pop() for _ in range(3)])  # (3, B, 13)
    assert torch.allclose(got[:2, 0, 0], head0)
    assert got[:, 1, 0].tolist() == [101.0, 102.0, 103.0]  # row 1 untouched
    # the shared refill: row 0 ran 3 actions of its new plan, row 1 all 4 of its first
    q.refill(ramp(2, 8, 40.0))
    first = q.pop()[:, 0]
    # row 0's plan is its early replan's chunk, read at its step 3 (23, beyond the blended head)
    assert first[0].item() == pytest.approx(2 / 3 * 23.0 + 1 / 3 * 40.0)
    assert first[1].item() == pytest.approx(2 / 3 * 104.0 + 1 / 3 * 140.0)


def test_crossfade_with_row_mask_keeps_the_other_rows_plan_and_skips_rows_whose_plan_ends():
    fade = ChunkCrossfade(3)
    old = ramp(2, 6, 0.0)
    fade(old, 0)
    out = fade(ramp(2, 6, 50.0), torch.tensor([1, 4]))  # row 1: 4 + 3 > 6 steps, nothing left to blend
    assert out[0, 0, 0].item() == pytest.approx(0.75 * 1.0 + 0.25 * 50.0)
    assert torch.equal(out[1], ramp(2, 6, 50.0)[1])
    fade.reset()
    fade(old, 0)
    fresh = ramp(2, 6, 50.0)
    fade(fresh, 1, rows=torch.tensor([False, True]))
    assert torch.equal(fade.previous[0], old[0])  # row 0 did not replan: its plan is remembered
    assert not torch.equal(fade.previous[1], old[1])


def test_a_drop_in_one_evaluation_row_replans_that_row_only(monkeypatch):
    policy, pre, _ = tiny_policy(chunk=8, n_action_steps=4, replan_on_drop_n=4.0)
    d = history_task(4, chunk=8, image_size=16)
    rising = int(np.flatnonzero(d["label"] == 1)[0])
    batch = pre({k: v for k, v in raw_batch(d, [rising, rising]).items() if k != "action"})
    calls = iter([ramp(2, 8, 0.0), ramp(2, 8, 50.0)])
    monkeypatch.setattr(policy, "predict_action_chunk", lambda b, **kw: next(calls))
    policy.reset()
    assert policy.select_action(batch)[:, 0].tolist() == [0.0, 100.0]
    dropped = {**batch, OBS_WRENCH_DROP: torch.tensor([0.0, 12.0])}
    got = [policy.select_action(dropped)[:, 0].tolist() for _ in range(3)]
    assert got == [[1.0, 150.0], [2.0, 151.0], [3.0, 152.0]]  # row 0 keeps its plan, row 1 replans
