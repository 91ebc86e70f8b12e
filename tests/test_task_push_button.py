"""PB task (e-stop button) and its scripted expert, with real MuJoCo and the real VG-ACC ("variable" mode).

Render criterion for "the latch is invisible" (also in the task's module docstring): the same scene after the
gripper withdrew is rendered with the cap latched and with the cap at its unlatched rest. Per camera (96²):
the cap's top rim moves ≤ 0.5 px (pinhole projection with the camera's pose and fovy; measured ≈0.2–0.3 px,
while the 7 mm hard-stop depth would move it 0.6–0.9 px), the mean absolute difference is < 0.25 grey levels
and at most 8 of the 9216 pixels change by more than 24 levels (sub-pixel silhouette-edge flips of the
aliased render; measured 0–6), while moving the button 1 cm sideways (a third of the reset randomisation)
changes at least 3× as many pixels.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from lerobot_ccvla.control.rotations import action_rotvec_to_quat
from lerobot_ccvla_sim.experts.base import run_episode
from lerobot_ccvla_sim.experts.push_button import PushButtonExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose
from lerobot_ccvla_sim.tasks.base import canonical_task_id, make_task
from lerobot_ccvla_sim.tasks.push_button import (
    HOLD_DEPTH,
    LATCH_DEPTH,
    PRELOAD_N,
    SPRING_K,
    TRAVEL,
    PushButtonTask,
)

TOOL_DOWN = action_rotvec_to_quat(np.zeros(3))


@pytest.fixture(scope="module")
def sessions():
    out = {v: SimSession(PushButtonTask(v), SessionConfig(log_profiles=True)) for v in ("base", "ood")}
    yield out
    for s in out.values():
        s.close()


def _go(session: SimSession, pos, fz: float = 0.0, n: int = 1) -> None:
    for _ in range(n):
        wrench = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])
        session.apply_action(action_from_pose(np.asarray(pos, float), TOOL_DOWN, 0.0, wrench))


def _press(session: SimSession, fz: float, seconds: float = 2.5) -> None:
    """Hover over the cap, descend to contact, then hold the pose target at the contact height, F_d = fz."""
    p = session.task.privileged_state()
    xy = p["housing_pos"][:2]
    z_touch = p["cap_top_z"] + p["pad_tip"]
    start = session.sim.tcp_pose()[0]
    hover = np.array([*xy, z_touch + 0.02])
    for k in range(15):
        _go(session, start + (k + 1) / 15 * (hover - start))
    for k in range(10):
        _go(session, [*xy, z_touch + 0.02 - 0.018 * (k + 1) / 10])
    _go(session, [*xy, z_touch - 0.001], fz, n=round(seconds * session.config.fps))


def _withdraw(session: SimSession) -> None:
    p = session.task.privileged_state()
    _go(session, [*p["housing_pos"][:2], p["cap_top_z"] + 0.06], 0.0, n=15)


def test_registry_and_variants():
    assert canonical_task_id("PB-base") == canonical_task_id("pb") == "pb_base"
    assert canonical_task_id("PB-OOD") == "pb_ood"
    base, ood = make_task("pb"), make_task("PB-OOD")
    assert isinstance(ood, PushButtonTask) and (base.variant, ood.variant) == ("base", "ood")
    assert math.isclose(base.cap_top_rest_z - ood.cap_top_rest_z, 0.06)
    assert "button" in base.info.description and base.info.family == "pb"
    with pytest.raises(ValueError):
        PushButtonTask("pro")


def test_feedforward_30n_latches_with_click_5n_does_not(sessions):
    s = sessions["base"]
    s.reset(np.random.default_rng(3))
    _press(s, 5.0)
    m = s.metrics()
    assert m["latched"] == 0.0 and m["press_depth_max"] < 0.001 and m["peak_button_force"] < PRELOAD_N + 3.0

    s.reset(np.random.default_rng(3))
    _press(s, 30.0)
    m = s.metrics()
    assert m["latched"] == 1.0 and m["protective_stop"] == 0.0
    assert 20.0 < m["latch_force"] < 26.0  # 8 N preload + 3 N/mm × 5 mm
    assert LATCH_DEPTH < m["press_depth_max"] < TRAVEL + 0.001  # bottomed out at the hard stop
    # the click: the measured force collapses right after the latch, then recovers at the hard stop
    t = np.array(s.profiles["t"])
    fz = np.array(s.profiles["wrench"])[:, 2]
    lt = m["latch_time"]
    before = fz[(t > lt - 0.03) & (t <= lt)].max()
    after = fz[(t > lt) & (t < lt + 0.05)].min()
    assert before - after > 10.0
    assert fz[-1] > 25.0


def test_latch_survives_withdrawal_and_reset_restores(sessions):
    s = sessions["ood"]
    s.reset(np.random.default_rng(5))
    _press(s, 30.0)
    assert s.task.latched and not s.task.is_success()  # still pressing: not withdrawn
    _withdraw(s)
    task, m = s.task, s.sim.model
    assert task.latched and task.is_success() and s.metrics()["success"] == 1.0
    assert abs(task.cap_depth(s.sim) - HOLD_DEPTH) < 3e-4  # held by the detent, not back at 0
    jid, adr = m.joint("pb_cap").id, m.jnt_qposadr[m.joint("pb_cap").id]
    assert m.jnt_range[jid, 0] == pytest.approx(HOLD_DEPTH)

    s.reset(np.random.default_rng(6))
    assert not task.latched and not task.is_success()
    assert m.jnt_range[jid, 0] == 0.0 and m.jnt_range[jid, 1] == pytest.approx(TRAVEL)
    assert m.jnt_stiffness[jid] == pytest.approx(SPRING_K)
    assert m.qpos_spring[adr] == pytest.approx(-PRELOAD_N / SPRING_K)
    assert abs(task.cap_depth(s.sim)) < 3e-4  # at the rest stop (0.2 mm into its soft limit)
    assert s.metrics()["press_depth_max"] == 0.0 and s.metrics()["latched"] == 0.0
    _go(s, s.hold_action()[:3], 0.0, n=3)  # with the spring restored, the cap stays up
    assert abs(task.cap_depth(s.sim)) < 3e-4


def _project(model, data, cam: str, pts: np.ndarray, size: int) -> np.ndarray:
    """Pinhole projection (MuJoCo camera: looks along −z, y up) of world points (N, 3) to pixels (N, 2)."""
    cid = model.camera(cam).id
    R = data.cam_xmat[cid].reshape(3, 3)
    pc = (pts - data.cam_xpos[cid]) @ R
    f = 0.5 * size / math.tan(math.radians(model.cam_fovy[cid]) / 2)
    return np.stack([f * pc[:, 0] / -pc[:, 2], f * pc[:, 1] / -pc[:, 2]], axis=1)


def test_latch_is_invisible_to_the_cameras(sessions):
    s = sessions["base"]
    m = run_episode(s, PushButtonExpert(), np.random.default_rng(0))
    assert m["success"] == 1.0
    task, model, data, size = s.task, s.sim.model, s.sim.data, s.sim.config.image_size
    adr = model.jnt_qposadr[model.joint("pb_cap").id]
    q_latched = float(data.qpos[adr])
    assert q_latched > HOLD_DEPTH - 3e-4

    def scene(q: float, shift: float = 0.0) -> dict:
        data.qpos[adr] = q
        model.body_pos[task._housing_bid][0] += shift
        mujoco.mj_forward(model, data)
        img = s.observation()["pixels"]
        model.body_pos[task._housing_bid][0] -= shift
        return img

    latched = scene(q_latched)
    rim_latched = _rim(task, data)
    unlatched = scene(0.0)
    rim_rest = _rim(task, data)
    shifted = scene(0.0, shift=0.01)
    scene(q_latched)
    for cam in ("front", "wrist"):
        uv_latched = _project(model, data, cam, rim_latched, size)
        move = np.linalg.norm(uv_latched - _project(model, data, cam, rim_rest, size), axis=1)
        assert move.max() <= 0.5, (cam, move.max())
        diff = np.abs(latched[cam].astype(int) - unlatched[cam].astype(int)).max(axis=2)
        nuisance = np.abs(shifted[cam].astype(int) - unlatched[cam].astype(int)).max(axis=2)
        n_latch, n_shift = int((diff > 24).sum()), int((nuisance > 24).sum())
        assert diff.mean() < 0.25 and n_latch <= 8, (cam, diff.mean(), n_latch)
        assert n_shift >= 3 * max(n_latch, 3), (cam, n_shift, n_latch)  # the render does show the button


def _rim(task: PushButtonTask, data) -> np.ndarray:
    """(8, 3) world points on the rim of the cap's top face (current pose)."""
    top = data.site_xpos[task._top_sid]
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    r = task.privileged_state()["cap_radius"]
    return top + np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)


@pytest.mark.parametrize("variant", ["base", "ood"])
def test_hold_action_never_succeeds(sessions, variant):
    s = sessions[variant]
    for seed in (0, 1):
        s.reset(np.random.default_rng(seed))
        for _ in range(40):
            s.apply_action(s.hold_action())
            assert not s.task.is_success()
        m = s.metrics()
        assert m["success"] == 0.0 and m["latched"] == 0.0 and m["peak_button_force"] == 0.0


@pytest.mark.parametrize("variant", ["base", "ood"])
def test_expert_succeeds_and_detects_the_click(sessions, variant):
    s = sessions[variant]
    for seed in (11, 12):
        e = PushButtonExpert()
        m = run_episode(s, e, np.random.default_rng(seed))
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0 and m["housing_contact"] == 0.0, m
        assert e.click_step is not None and not e.timed_out
        # the click was detected after (and within 0.3 s of) the latch, from the measured force alone
        t_click = (e.click_step - 1) / s.config.fps
        assert m["latch_time"] <= t_click <= m["latch_time"] + 0.3
        assert 0.04 <= m["withdraw_height"] and m["peak_button_force"] < 45.0
        assert all(isinstance(v, float) for v in m.values())


def test_seeded_reset_is_deterministic(sessions):
    s = sessions["base"]

    def snapshot(seed: int):
        s.reset(np.random.default_rng(seed))
        p = s.task.privileged_state()
        sim = s.sim
        return np.concatenate(
            [p["housing_pos"], p["cap_pos"], sim.arm_q(), [sim.gripper_width()], s.state_vector()]
        )

    a, b, c = snapshot(7), snapshot(7), snapshot(8)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:2] - c[:2]).max() > 1e-4  # another seed moves the button
    assert np.abs(a[6:12] - c[6:12]).max() > 1e-3  # ... and the arm's start
    p = s.task.privileged_state()
    assert {"housing_pos", "housing_quat", "cap_pos", "cap_quat"} <= set(p) and "latched" not in p
    assert np.abs(p["housing_pos"][:2] - np.array([0.50, 0.13])).max() <= 0.03


def test_firm_press_ramps_6n_per_step_to_40n_and_still_clicks_on_the_measured_force():
    from lerobot_ccvla_sim.experts.push_button import F_SEAT, FIRM_PRESS_FORCE, FirmPushButtonExpert

    s = SimSession(PushButtonTask("base", physics_variation="hidden"), SessionConfig(render=False))
    try:
        for seed in (3, 4):
            slow, firm = PushButtonExpert(), FirmPushButtonExpert()
            m_slow = run_episode(s, slow, np.random.default_rng(seed))
            m = run_episode(s, firm, np.random.default_rng(seed))
            # the same operator draws (aim, hover, dwell): only the ramp differs
            np.testing.assert_array_equal(firm._hover, slow._hover)
            assert firm._dwell == slow._dwell and firm._rate == 60.0 != slow._rate
            assert m["success"] == 1.0 and m["protective_stop"] == 0.0, m
            assert m_slow["success"] == 1.0 and firm.click_kind in ("drop", "bottom")
            commanded = np.array([row[4] for row in firm.press_log])
            slow_cmd = np.array([row[4] for row in slow.press_log])
            push = commanded[commanded > F_SEAT]  # after the seat: the ramp, then the ceiling
            rise = np.diff(push)
            assert push.max() <= FIRM_PRESS_FORCE + 1e-9
            assert np.allclose(rise[push[1:] < FIRM_PRESS_FORCE], 60.0 / s.config.fps)  # 6 N per step
            assert np.diff(slow_cmd[slow_cmd > F_SEAT]).max() <= 10.0 / s.config.fps + 1e-9  # ≤ 1 N per step
            # and the firm press clicks sooner
            assert firm.click_step - firm.press_start_step < slow.click_step - slow.press_start_step
    finally:
        s.close()
    with pytest.raises(ValueError, match="press_rate must be > 0"):
        PushButtonExpert(press_rate=0.0)


def test_ramp_press_rises_from_the_touch_without_the_seat_step_and_still_clicks():
    from lerobot_ccvla_sim.experts.push_button import F_SEAT, RampPushButtonExpert

    s = SimSession(PushButtonTask("base", physics_variation="hidden"), SessionConfig(render=False))
    try:
        for seed in (3, 4):
            step_op, ramp = PushButtonExpert(), RampPushButtonExpert()
            run_episode(s, step_op, np.random.default_rng(seed))
            m = run_episode(s, ramp, np.random.default_rng(seed))
            np.testing.assert_array_equal(ramp._hover, step_op._hover)  # the same operator draws
            assert ramp._rate == step_op._rate and ramp._dwell == step_op._dwell
            assert m["success"] == 1.0 and m["protective_stop"] == 0.0, m
            assert ramp.click_kind in ("drop", "bottom")
            rate_step = ramp._rate / s.config.fps
            cmd = np.array([row[4] for row in ramp.press_log])
            np.testing.assert_allclose(np.diff(cmd), rate_step, atol=1e-9)  # one ramp, from the first step
            assert cmd[0] == pytest.approx(rate_step)
            step_cmd = np.array([row[4] for row in step_op.press_log])
            assert step_cmd[:4].max() >= F_SEAT - 1e-9 > cmd[:4].max()  # the default seats at 12 N at once
            # the measured force follows: no frame of the ramp press jumps by more than a few newtons
            measured = np.array([row[2] for row in ramp.press_log])
            step_measured = np.array([row[2] for row in step_op.press_log])
            assert np.diff(measured[: len(measured) // 2]).max() < 0.5 * np.diff(step_measured[:6]).max()
    finally:
        s.close()
