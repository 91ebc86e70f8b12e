"""OW (rotary window) task and its scripted expert, on the real MuJoCo scene and the real VG-ACC."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lerobot_ccvla.control import VGACCConfig
from lerobot_ccvla_sim.experts.base import run_episode
from lerobot_ccvla_sim.experts.open_window import OpenWindowExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose
from lerobot_ccvla_sim.tasks.base import canonical_task_id, make_task
from lerobot_ccvla_sim.tasks.open_window import OW1_DEG, OW2_DEG, OpenWindowTask

METRIC_KEYS = {"window_angle", "ow1_success", "ow2_success", "phase"}


def _session(mode: str) -> SimSession:
    return SimSession(OpenWindowTask(), SessionConfig(render=False, controller=VGACCConfig(mode=mode)))


@pytest.fixture(scope="module")
def variable_session():
    s = _session("variable")
    yield s
    s.close()


@pytest.fixture(scope="module")
def stiff_session():
    s = _session("fixed_high")  # K = 2500 N/m on every translational axis
    yield s
    s.close()


def _grasp(session: SimSession, seed: int) -> np.ndarray:
    """Reset, then let the expert approach and close on the handle; returns the last (grasp) action."""
    rng = np.random.default_rng(seed)
    session.reset(rng)
    expert = OpenWindowExpert(noise=False)
    expert.reset(session, session.operator_rng)
    a = session.hold_action()
    for _ in range(120):
        if expert.segment == "pull":
            break
        a = expert.act(session)
        session.apply_action(a)
    assert expert.segment == "pull", "the expert never finished the grasp"
    assert session.sim.gripper_width() < 0.03, "the fingers did not close on the bar"
    return a


def test_registered_under_its_names():
    assert canonical_task_id("OW-base") == "ow_base"
    assert canonical_task_id("ow") == "ow_base"
    task = make_task("ow_base")
    assert isinstance(task, OpenWindowTask)
    assert task.info.family == "ow" and "window" in task.info.description
    with pytest.raises(ValueError):
        OpenWindowTask(variant="ood")


def test_seeded_reset_is_deterministic(variable_session):
    s = variable_session
    states = []
    for seed in (3, 3, 4):
        s.reset(np.random.default_rng(seed))
        p = s.task.privileged_state()
        states.append((p["hinge_xy"].copy(), p["frame_yaw"], s.sim.arm_q(), s.state_vector()))
    for a, b in zip(states[0], states[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(states[0][0], states[2][0]) and not np.allclose(states[0][2], states[2][2])
    m = s.metrics()
    assert METRIC_KEYS <= set(m)
    assert m["window_angle"] == 0.0 and m["phase"] == 1.0 and m["ow1_success"] == 0.0


def test_holding_still_never_succeeds(variable_session):
    s = variable_session
    s.reset(np.random.default_rng(5))
    hold = s.hold_action()
    for _ in range(80):  # 8 s
        s.apply_action(hold)
    m = s.metrics()
    assert m["window_angle"] < 1.0
    assert m["ow1_success"] == 0.0 and m["ow2_success"] == 0.0 and m["phase"] == 1.0
    assert not s.task.is_success() and m["success"] == 0.0


def test_pull_along_the_arc_opens_the_hinge_even_when_stiff(stiff_session):
    s = stiff_session
    a0 = _grasp(s, seed=7)
    task = s.task
    th_end = math.radians(35.0)
    z = a0[2]
    n = 40  # 4 s for 35° (handle speed ≈ 3 cm/s)
    for k in range(1, n + 1):
        th = th_end * (k / n)
        pos = task.handle_point(th, z)
        quat_yaw = task.frame_yaw + th - math.pi / 2
        a = action_from_pose(pos, _yaw_quat(quat_yaw), 0.0)
        s.apply_action(a)
    for _ in range(5):
        s.apply_action(a)
    m = s.metrics()
    assert not s.protective_stop
    assert m["window_angle"] >= 30.0
    assert m["ow1_success"] == 1.0 and m["phase"] == 2.0
    assert m["handle_angle"] >= 30.0  # the sash moved with the hand on the bar
    assert m["max_filtered_force"] < 40.0
    assert s.sim.gripper_width() < 0.03  # still holding the bar


def test_straight_stiff_pull_trips_the_protective_stop(stiff_session):
    s = stiff_session
    a0 = _grasp(s, seed=7)
    opening = np.array([-math.cos(s.task.frame_yaw), -math.sin(s.task.frame_yaw), 0.0])
    for k in range(60):  # straight back 25 cm at 5 cm/s, orientation held
        a = a0.copy()
        a[:3] = a0[:3] + opening * min(0.25, 0.005 * (k + 1))
        s.apply_action(a)
        if s.protective_stop:
            break
    m = s.metrics()
    assert s.protective_stop and m["protective_stop"] == 1.0
    assert m["max_filtered_force"] > 75.0
    assert m["window_angle"] < 45.0
    assert m["success"] == 0.0


@pytest.mark.parametrize("seed", [0, 11])
def test_expert_opens_the_window_in_both_phases(variable_session, seed):
    s = variable_session
    expert = OpenWindowExpert()
    m = run_episode(s, expert, np.random.default_rng(seed))
    assert m["protective_stop"] == 0.0
    assert m["ow1_success"] == 1.0 and m["phase"] == 2.0
    assert m["handle_angle"] >= OW1_DEG  # OW-1 came from the pull on the handle
    assert m["handle_angle"] < 60.0  # ... and OW-2 from the push, not from dragging the handle along
    assert m["ow2_success"] == 1.0 and m["window_angle"] >= OW2_DEG > OW1_DEG
    assert m["success"] == 1.0 and s.task.is_success()
    assert m["episode_steps"] <= 300  # ≤ 30 s of sim at 10 fps
    assert m["max_filtered_force"] < 50.0


def _yaw_quat(yaw: float) -> np.ndarray:
    from lerobot_ccvla.control.rotations import action_rotvec_to_quat

    return action_rotvec_to_quat(np.array([0.0, 0.0, yaw]))
