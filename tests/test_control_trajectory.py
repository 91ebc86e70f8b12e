"""TrajectoryLayer: chunk → 500 Hz interpolation, continuity across chunks, hold, validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla.control import TrajectoryLayer, action_rotvec_to_quat, quat_error

Q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])


def _layer(interp="minjerk"):
    tr = TrajectoryLayer(interp)
    tr.reset(0.0, [0.4, 0.1, 0.3], Q0, 0.05)
    return tr


def _random_chunk(rng, n, start=(0.4, 0.1, 0.3)):
    a = np.zeros((n, 13))
    a[:, :3] = np.asarray(start) + np.cumsum(rng.uniform(-0.01, 0.01, (n, 3)), axis=0)
    a[:, 3:6] = rng.uniform(-0.3, 0.3, (n, 3))
    a[:, 6] = rng.uniform(0, 0.08, n)
    a[:, 7:13] = rng.uniform(-40, 40, (n, 6))
    return a


@pytest.mark.parametrize("interp", ["minjerk", "linear"])
def test_knots_are_reached_and_held(interp):
    rng = np.random.default_rng(1)
    tr = _layer(interp)
    a = _random_chunk(rng, 5)
    tr.set_chunk(a, 1.0, 0.1)
    s = tr.sample(1.0)  # starts at the current reference
    np.testing.assert_allclose(s.pos, [0.4, 0.1, 0.3], atol=1e-12)
    for i in range(5):
        s = tr.sample(1.0 + (i + 1) * 0.1 - 1e-12)
        np.testing.assert_allclose(s.pos, a[i, :3], atol=1e-9)
        np.testing.assert_allclose(quat_error(s.quat, action_rotvec_to_quat(a[i, 3:6])), 0, atol=1e-9)
        assert abs(s.gripper - a[i, 6]) < 1e-9
        np.testing.assert_allclose(s.wrench, a[i, 7:13], atol=1e-8)
    late = tr.sample(100.0)
    np.testing.assert_allclose(late.pos, a[-1, :3], atol=1e-12)
    np.testing.assert_allclose(late.vel, 0.0)
    assert tr.end_time == pytest.approx(1.5)


def test_linear_is_linear_and_orientation_is_slerp():
    tr = _layer("linear")
    a = np.zeros((1, 13))
    a[0, :3] = [0.5, 0.1, 0.3]
    a[0, 5] = 0.4  # rotate 0.4 rad about base z
    a[0, 9] = 40.0
    tr.set_chunk(a, 0.0, 0.2)
    for s in np.linspace(0, 1, 7):
        out = tr.sample(0.2 * s)
        np.testing.assert_allclose(out.pos, [0.4 + 0.1 * s, 0.1, 0.3], atol=1e-12)
        np.testing.assert_allclose(quat_error(out.quat, Q0), [0, 0, 0.4 * s], atol=1e-12)
        np.testing.assert_allclose(out.omega, [0, 0, 2.0 if s < 1 else 0.0], atol=1e-12)  # holds at the end
        assert out.wrench[2] == pytest.approx(40 * s)


def test_minjerk_velocity_matches_finite_difference_and_is_continuous():
    rng = np.random.default_rng(2)
    tr = _layer()
    tr.set_chunk(_random_chunk(rng, 8), 0.0, 0.1)
    ts = np.arange(0.0, 0.8, 0.002)
    P = np.array([tr.sample(t).pos for t in ts])
    V = np.array([tr.sample(t).vel for t in ts])
    fd = np.gradient(P, ts, axis=0)
    np.testing.assert_allclose(V[1:-1], fd[1:-1], atol=5e-3)
    # C¹: no velocity jump larger than what 2 ms of the local acceleration explains
    A = np.array([tr.sample(t).acc for t in ts])
    dv = np.abs(np.diff(V, axis=0))
    assert np.all(dv <= np.abs(A[:-1]) * 0.002 + np.abs(A[1:]) * 0.002 + 1e-6)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.01, 0.79), st.sampled_from(["minjerk", "linear"]))
def test_new_chunk_mid_execution_gives_no_jump(seed, t_switch, interp):
    rng = np.random.default_rng(seed)
    tr = _layer(interp)
    tr.set_chunk(_random_chunk(rng, 8), 0.0, 0.1)
    before = tr.sample(t_switch)
    tr.set_chunk(_random_chunk(rng, 8, start=before.pos + 0.05), t_switch, 0.1)
    after = tr.sample(t_switch)
    np.testing.assert_allclose(after.pos, before.pos, atol=1e-12)
    np.testing.assert_allclose(quat_error(after.quat, before.quat), 0.0, atol=1e-12)
    assert after.gripper == pytest.approx(before.gripper, abs=1e-12)
    np.testing.assert_allclose(after.wrench, before.wrench, atol=1e-9)
    if interp == "minjerk":  # velocity and acceleration carry over too
        np.testing.assert_allclose(after.vel, before.vel, atol=1e-9)
        np.testing.assert_allclose(after.acc, before.acc, atol=1e-6)
    # and the next 2 ms move by no more than a plausible step
    nxt = tr.sample(t_switch + 0.002)
    assert np.linalg.norm(nxt.pos - after.pos) < 0.002 * (np.linalg.norm(after.vel) + 1.0) + 1e-4


def test_validation():
    tr = TrajectoryLayer()
    with pytest.raises(RuntimeError, match="reset"):
        tr.set_chunk(np.zeros((2, 13)), 0.0, 0.1)
    tr = _layer()
    with pytest.raises(ValueError, match=r"\(N >= 1, 13\)"):
        tr.set_chunk(np.zeros((2, 12)), 0.0, 0.1)
    with pytest.raises(ValueError, match=r"\(N >= 1, 13\)"):
        tr.set_chunk(np.zeros(13), 0.0, 0.1)
    bad = np.zeros((3, 13))
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match=r"NaN/Inf at \(row, col\) \[\[1, 4\]\]"):
        tr.set_chunk(bad, 0.0, 0.1)
    with pytest.raises(ValueError, match="dt must be > 0"):
        tr.set_chunk(np.zeros((3, 13)), 0.0, 0.0)
    with pytest.raises(ValueError, match="interpolation"):
        TrajectoryLayer("cubic")
    with pytest.raises(ValueError, match="pos"):
        tr.reset(0.0, [0, 0], Q0, 0.0)
    # a rejected chunk keeps the old plan
    np.testing.assert_allclose(tr.sample(1.0).pos, [0.4, 0.1, 0.3])


@pytest.mark.parametrize("late_ticks", [0, 1])
def test_streamed_single_actions_cruise_without_stop_and_go(late_ticks):
    """One action per policy period (how send_action streams them): constant speed stays constant."""
    tr = _layer()
    v, period, tick = 0.05, 0.1, 0.002
    t = 0.0
    speeds = []
    for i in range(12):
        a = np.zeros((1, 13))
        a[0, :3] = [0.4 + v * period * (i + 1) + v * late_ticks * tick * i, 0.1, 0.3]
        tr.set_chunk(a, t, period)
        for k in range(50):
            speeds.append(tr.sample(t + k * tick).vel[0])
        t += period + late_ticks * tick
    speeds = np.array(speeds[150:])  # after the start-up transient
    assert speeds.min() > 0.8 * v and speeds.max() < 1.2 * v


@settings(max_examples=30, deadline=None)
@given(
    st.integers(1, 6),
    st.floats(0.03, 0.3),
    st.floats(-0.05, 0.4),
    st.integers(0, 2**31 - 1),
    st.sampled_from(["minjerk", "linear"]),
)
def test_vectorised_block_equals_the_per_tick_samples(n, dt, t0, seed, interpolation):
    """VG-ACC reads the plan through sample_block (one matrix pass per segment); it must equal _sample."""
    rng = np.random.default_rng(seed)
    tr = TrajectoryLayer(interpolation)
    tr.reset(0.0, [0.4, 0.1, 0.3], Q0, 0.05)
    a = np.zeros((n, 13))
    a[:, :3] = [0.4, 0.1, 0.3] + rng.normal(0.0, 0.03, (n, 3))
    a[:, 3:6] = rng.normal(0.0, 0.5, (n, 3))
    a[:, 6:] = rng.normal(0.0, 10.0, (n, 7))
    tr.set_chunk(a, 0.01, dt)
    ts = t0 + 0.002 * np.arange(400)
    got: list = []
    while len(got) < len(ts):
        block = tr.sample_block(float(ts[len(got)]), 0.002, 50)
        assert 1 <= len(block) <= 50
        got.extend(block)
    ref = [tr._sample(float(t)) for t in ts]
    np.testing.assert_allclose(np.array(got[: len(ts)]), np.array(ref), atol=1e-9)
