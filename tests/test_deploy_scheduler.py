"""The slow–fast scheduler: requests early enough at the measured latency, aligns and blends chunks, holds
safely when starved. A simulated loop stands in for the policy: it answers each request after a set latency
with a chunk that follows a known trajectory, so every executed action can be checked against it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla import schema
from lerobot_ccvla.deploy import ChunkScheduler, SchedulerConfig

FPS = 10
W = schema.WRENCH_SLICE


def trajectory(step: int, offset: float = 0.0) -> np.ndarray:
    """The action a perfect policy plans for ``step``: x moves 1 mm per step, fz = 20 N."""
    a = np.zeros(schema.ACTION_DIM)
    a[0] = 0.4 + 0.001 * step + offset
    a[2] = 0.2
    a[schema.GRIPPER_INDEX] = 0.05
    a[W.start + 2] = 20.0
    return a


def run(sched: ChunkScheduler, steps: int, latency_steps, chunk_len: int, offsets=None, die_at=None):
    """Drive ``sched`` for ``steps`` control steps; the policy answers each request ``latency_steps(k)``
    steps later (k = request number) with ``chunk_len`` actions of :func:`trajectory` (chunk k shifted by
    ``offsets[k]``), and never answers requests made at or after ``die_at``. Returns (actions, starved)."""
    pending, sent, starved, k = [], [], [], 0
    for s in range(steps):
        for req in [p for p in pending if p[1] == s]:
            obs, _, kk = req
            off = 0.0 if offsets is None else offsets[kk % len(offsets)]
            chunk = np.stack([trajectory(obs + i, off) for i in range(chunk_len)])
            sched.on_chunk(chunk, obs, s, (s - obs) / FPS)
            pending.remove(req)
        if sched.should_request(s):
            sched.on_request(s)
            if die_at is None or s < die_at:
                pending.append((s, s + latency_steps(k), k))
            k += 1
        a, st_ = sched.action(s)
        sent.append(a)
        starved.append(st_)
    return np.array(sent), np.array(starved)


@settings(max_examples=40, deadline=None)
@given(latency=st.integers(1, 8), extra=st.integers(0, 6))
def test_never_starves_when_a_chunk_lasts_twice_the_latency(latency, extra):
    cfg = SchedulerConfig(fps=FPS, blend_steps=0, latency_init_s=latency / FPS)
    sched = ChunkScheduler(cfg)
    sched.reset(trajectory(0))
    sent, starved = run(sched, 120, lambda k: latency, chunk_len=2 * latency + extra)
    first = int(np.argmin(starved))  # the first chunk arrives `latency` steps in; from then on, never dry
    assert first == latency and not starved[first:].any()
    assert sched.stats.starved_steps == latency
    # aligned: the executed action of every step is the plan for that step (stale heads dropped)
    for s in range(first, 120):
        np.testing.assert_allclose(sent[s], trajectory(s), atol=1e-12)
    assert sched.stats.stale_actions_dropped == latency * sched.stats.chunks


@pytest.mark.parametrize("latency", [2, 5])
def test_a_chunk_shorter_than_twice_the_latency_starves(latency):
    sched = ChunkScheduler(SchedulerConfig(fps=FPS, blend_steps=0, latency_init_s=latency / FPS))
    sched.reset(trajectory(0))
    _, starved = run(sched, 100, lambda k: latency, chunk_len=2 * latency - 1)
    assert starved[50:].mean() == pytest.approx(1 / latency, abs=0.03)  # one dry step per latency cycle


def test_latency_estimate_follows_the_measured_latency_and_requests_earlier():
    cfg = SchedulerConfig(fps=FPS, latency_init_s=0.0, blend_steps=0)
    sched = ChunkScheduler(cfg)
    sched.reset(trajectory(0))
    _, starved = run(sched, 200, lambda k: 6, chunk_len=14)
    assert sched.latency_steps == pytest.approx(6.0, abs=0.1)
    assert starved[:40].any() and not starved[100:].any()  # dry while it learns, then never
    assert sched.stats.latencies_s[-1] == pytest.approx(0.6)
    frozen = ChunkScheduler(SchedulerConfig(fps=FPS, latency_init_s=0.0, latency_ema=1e-9, blend_steps=0))
    frozen.reset(trajectory(0))
    _, starved_frozen = run(frozen, 200, lambda k: 6, chunk_len=14)
    assert starved_frozen[100:].mean() > 0.2  # an estimate that does not learn keeps running dry


def test_a_new_chunk_is_blended_in_without_a_jump():
    cfg = SchedulerConfig(fps=FPS, blend_steps=3, latency_init_s=0.2)
    sched = ChunkScheduler(cfg)
    sched.reset(trajectory(0))
    # consecutive chunks disagree by ±1 cm in x (a policy's sample-to-sample spread)
    sent, starved = run(sched, 80, lambda k: 2, chunk_len=10, offsets=[0.0, 0.01, -0.01, 0.0])
    steps = np.abs(np.diff(sent[5:, 0]))
    assert steps.max() <= 0.001 + 0.02 / (cfg.blend_steps + 1) + 1e-9  # ≤ 1 mm/step + a quarter of the switch
    no_blend = ChunkScheduler(SchedulerConfig(fps=FPS, blend_steps=0, latency_init_s=0.2))
    no_blend.reset(trajectory(0))
    raw, _ = run(no_blend, 80, lambda k: 2, chunk_len=10, offsets=[0.0, 0.01, -0.01, 0.0])
    assert np.abs(np.diff(raw[5:, 0])).max() > 0.015  # the same chunks without blending: a 2 cm jump


def test_a_dead_policy_holds_the_pose_and_ramps_the_wrench_to_zero():
    cfg = SchedulerConfig(fps=FPS, blend_steps=2, latency_init_s=0.2, hold_ramp_s=0.5)
    sched = ChunkScheduler(cfg)
    sched.reset(trajectory(0))
    sent, starved = run(sched, 60, lambda k: 2, chunk_len=8, die_at=20)
    dry = int(np.argmax(starved[10:])) + 10  # the first starved step after the policy died
    assert 20 <= dry <= 30 and starved[dry:].all()
    last = sent[dry - 1]
    held = sent[dry:]
    np.testing.assert_array_equal(held[:, :7], np.repeat(last[None, :7], len(held), 0))  # pose, gripper
    fz = held[:, W.start + 2]
    expected = last[W.start + 2] * np.clip(1 - np.arange(1, len(held) + 1) / (cfg.hold_ramp_s * FPS), 0, 1)
    np.testing.assert_allclose(fz, expected)  # linear, to exactly 0 after hold_ramp_s
    assert fz[5:].max() == 0.0 and np.abs(np.diff(fz)).max() <= 20.0 / 5 + 1e-9
    assert sched.stats.starved_steps == starved.sum()


def test_bad_chunks_and_configs_are_refused():
    sched = ChunkScheduler(SchedulerConfig(fps=FPS))
    sched.reset(trajectory(0))
    with pytest.raises(ValueError, match=r"shape \(T >= 1, 13\)"):
        sched.on_chunk(np.zeros((4, 12)), 0, 1, 0.1)
    bad = np.stack([trajectory(i) for i in range(4)])
    bad[2, 9] = np.nan
    with pytest.raises(ValueError, match="NaN/Inf"):
        sched.on_chunk(bad, 0, 1, 0.1)
    with pytest.raises(ValueError, match="before obs_step"):
        sched.on_chunk(bad[:1] * 0, 5, 3, 0.1)
    with pytest.raises(ValueError, match="fps=0 must be > 0"):
        SchedulerConfig(fps=0)
    with pytest.raises(ValueError, match="hold action must be 13 finite"):
        sched.reset(np.full(13, np.inf))
    fresh = ChunkScheduler(SchedulerConfig(fps=FPS))
    assert fresh.action(0) == (None, True)  # nothing planned, nothing to hold: the caller decides


@pytest.mark.parametrize("replan, spacing", [(10, 7), (None, 37)])
def test_replans_at_the_policys_n_action_steps_with_the_tail_kept_as_a_buffer(replan, spacing):
    """Latency 2 steps, margin 1, 40-action chunks: with ``replan_steps=10`` (the policy's n_action_steps) a
    request leaves 10 - 2 - 1 = 7 steps after the previous observation, as lerobot-eval's replanning rate
    less the latency; without, only near the chunk's end."""
    sched = ChunkScheduler(SchedulerConfig(fps=FPS, blend_steps=0, latency_init_s=0.2, replan_steps=replan))
    sched.reset(trajectory(0))
    pending, requests = [], []
    for s in range(120):
        for obs in [o for o in pending if o + 2 == s]:
            sched.on_chunk(np.stack([trajectory(obs + i) for i in range(40)]), obs, s, 0.2)
            pending.remove(obs)
        if sched.should_request(s):
            sched.on_request(s)
            pending.append(s)
            requests.append(s)
        a, starved = sched.action(s)
        assert s < 2 or not starved
        if s >= 2:
            np.testing.assert_allclose(a, trajectory(s))
    assert np.all(np.diff(requests) == spacing), requests


def test_replan_steps_must_be_positive():
    with pytest.raises(ValueError, match="replan_steps=0"):
        SchedulerConfig(fps=FPS, replan_steps=0)
