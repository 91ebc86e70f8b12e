"""Tests of the MuJoCo UR5e sim core: model, FK vs the UR5e DH table, F/T signs, IK, servo, rendering."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla.control import quat_from_rotvec, quat_mul
from lerobot_ccvla_sim.sim_core import FLANGE_TO_TCP, HOME_Q, HOME_TCP_POS, TABLE_TOP_Z, MujocoUR5e, SimConfig

# UR5e DH table (UR's published values).
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def rot_z(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# The sim's world frame is the DH base frame turned by -90° about z; its flange (tool) frame is the DH flange
# frame turned by -90° about the flange z axis (so that tool x = world +x at home).
WORLD_FROM_DH = rot_z(-math.pi / 2)
DH_FLANGE_TO_TOOL = rot_z(-math.pi / 2)


def dh_fk(q: np.ndarray) -> np.ndarray:
    """4×4 flange pose in the DH base frame, standard DH convention."""
    t = np.eye(4)
    for qi, d, a, al in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(r, dtype=float).reshape(9))
    return q


def rot_angle(r_a: np.ndarray, r_b: np.ndarray) -> float:
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


@pytest.fixture(scope="module")
def sim() -> MujocoUR5e:
    s = MujocoUR5e(SimConfig())
    yield s
    s.close()


def configs(n: int, seed: int = 0, spread: float = math.pi) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [HOME_Q.copy()] + [HOME_Q + rng.uniform(-spread, spread, 6) for _ in range(n - 1)]


# ---------------------------------------------------------------------------------------------- model
def test_model_options_and_structure(sim: MujocoUR5e) -> None:
    m = sim.model
    assert sim.dt == pytest.approx(0.002)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == pytest.approx(10.0)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert m.nq == 8 and m.nu == 7  # 6 arm joints + 2 fingers; 6 arm servos + 1 gripper servo
    assert m.vis.quality.offsamples == 0
    assert not np.any(m.light_castshadow)
    for name in ("front", "wrist"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0
    assert m.cam_fovy[m.camera("wrist").id] == pytest.approx(90.0)
    # gravcomp on the arm links, none on the F/T subtree
    for name in ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3"):
        assert m.body_gravcomp[m.body(name).id] == 1.0
    for name in ("ft_body", "palm", "finger_left", "finger_right", "tool_mount"):
        assert m.body_gravcomp[m.body(name).id] == 0.0
    # the F/T body is jointless and directly below the flange; tool_mount is inside the sensor subtree
    ft = m.body("ft_body").id
    assert m.body_jntnum[ft] == 0 and m.body_parentid[ft] == m.body("flange").id
    assert m.geom("finger_left_pad").id in sim.tool_geom_ids()
    assert m.geom("forearm_link").id not in sim.tool_geom_ids()
    # servo kv resolved from dampratio (negative bias = damping)
    assert np.all(m.actuator_biasprm[:6, 2] < 0)


def test_home_has_no_contacts(sim: MujocoUR5e) -> None:
    sim.reset()
    assert sim.data.ncon == 0
    assert HOME_TCP_POS[2] - TABLE_TOP_Z == pytest.approx(0.2979, abs=1e-3)


# ---------------------------------------------------------------------------------------------- kinematics
def test_fk_matches_ur5e_dh_table(sim: MujocoUR5e) -> None:
    d = mujoco.MjData(sim.model)
    flange = sim.model.site("flange").id
    for q in configs(8):
        t = dh_fk(q)
        p_dh = WORLD_FROM_DH @ t[:3, 3]
        r_dh = WORLD_FROM_DH @ t[:3, :3] @ DH_FLANGE_TO_TOOL
        d.qpos[:6] = q
        mujoco.mj_kinematics(sim.model, d)
        np.testing.assert_allclose(d.site_xpos[flange], p_dh, atol=1e-6)
        np.testing.assert_allclose(d.site_xmat[flange].reshape(3, 3), r_dh, atol=1e-6)
        # TCP = flange + fixed offset along tool z, via the public fk()
        pos, quat = sim.fk(q)
        np.testing.assert_allclose(pos, p_dh + r_dh[:, 2] * FLANGE_TO_TCP, atol=1e-6)
        np.testing.assert_allclose(quat_to_mat(quat), r_dh, atol=1e-6)


def test_home_tcp_is_tool_down(sim: MujocoUR5e) -> None:
    pos, quat = sim.fk(HOME_Q)
    np.testing.assert_allclose(quat_to_mat(quat), schema.R_TOOL_DOWN, atol=1e-9)
    np.testing.assert_allclose(pos, HOME_TCP_POS, atol=1e-4)


def test_fk_does_not_touch_live_data(sim: MujocoUR5e) -> None:
    sim.reset()
    before = sim.data.qpos.copy(), sim.data.site_xpos.copy()
    sim.fk(HOME_Q + 0.3)
    np.testing.assert_array_equal(sim.data.qpos, before[0])
    np.testing.assert_array_equal(sim.data.site_xpos, before[1])


def test_ik_round_trip(sim: MujocoUR5e) -> None:
    for q in configs(6, seed=1, spread=0.5)[1:]:
        pos, quat = sim.fk(q)
        q_sol = sim.ik(pos, quat, q_init=HOME_Q)
        pos2, quat2 = sim.fk(q_sol)
        np.testing.assert_allclose(pos2, pos, atol=1e-6)
        assert rot_angle(quat_to_mat(quat2), quat_to_mat(quat)) < 1e-6


def test_ik_unreachable_raises(sim: MujocoUR5e) -> None:
    with pytest.raises(ValueError, match="out of reach"):
        sim.ik(np.array([2.0, 0.0, 0.3]), mat_to_quat(schema.R_TOOL_DOWN))
    with pytest.raises(ValueError, match="quaternion"):
        sim.ik(np.array([0.5, 0.1, 0.3]), np.zeros(4))


# ---------------------------------------------------------------------------------------------- F/T
def _apply_at_point(sim: MujocoUR5e, force: np.ndarray, point: np.ndarray) -> None:
    """Apply ``force`` (world) at ``point`` (world) on the palm via xfrc_applied (which acts at the CoM)."""
    palm = sim.model.body("palm").id
    sim.data.xfrc_applied[palm, :3] = force
    sim.data.xfrc_applied[palm, 3:] = np.cross(point - sim.data.xipos[palm], force)


@pytest.mark.parametrize("dq", [np.zeros(6), np.array([0.2, 0.1, -0.3, 0.5, 0.4, 0.8])])
def test_wrench_reads_applied_force_with_documented_sign(sim: MujocoUR5e, dq: np.ndarray) -> None:
    sim.reset(HOME_Q + dq)  # tool down, and tilted / rotated: the reading is in the base frame either way
    f_up = np.array([0.0, 0.0, 10.0])
    f_side = np.array([5.0, 0.0, 0.0])
    lever = np.array([0.0, 0.0, 0.024])  # the side force acts 2.4 cm above the TCP
    for _ in range(400):  # arm held by the servos; 0.8 s to settle the deflection
        p_tcp, _ = sim.tcp_pose()
        sim.data.xfrc_applied[:] = 0.0
        _apply_at_point(sim, f_up, p_tcp)
        palm = sim.model.body("palm").id
        extra = np.zeros(6)
        extra[:3] = f_side
        extra[3:] = np.cross(p_tcp + lever - sim.data.xipos[palm], f_side)
        sim.data.xfrc_applied[palm] += extra
        sim.step()
    w = sim.wrench()
    p_tcp, _ = sim.tcp_pose()
    expected = np.concatenate((f_up + f_side, np.cross(lever, f_side)))  # τ about the TCP: (0, +0.12, 0)
    assert expected[4] == pytest.approx(0.12)
    np.testing.assert_allclose(w[:3], expected[:3], atol=0.01 * 10.0)
    assert w[4] == pytest.approx(0.12, rel=0.01)
    np.testing.assert_allclose(w[[3, 5]], 0.0, atol=0.01 * 0.12)
    np.testing.assert_allclose(sim.contact_wrench_gt(), 0.0)  # no contact involved
    sim.data.xfrc_applied[:] = 0.0


@pytest.mark.parametrize("dq", [np.zeros(6), np.array([0.3, -0.2, 0.4, 0.6, 0.5, 1.0])])
def test_tool_weight_removed_without_tare(dq: np.ndarray) -> None:
    s = MujocoUR5e(SimConfig(ft_lpf_hz=0.0))
    s.reset(HOME_Q + dq, tare=False)
    s.step(50)
    assert np.abs(s.wrench()[:3]).max() < 0.02 * s.tool_mass * 9.81  # weight 8.8 N removed to < 2 %
    assert np.abs(s.wrench()[3:]).max() < 2e-3


def test_attached_tool_joins_sensor_subtree() -> None:
    def hook(spec: mujoco.MjSpec) -> None:
        pad = spec.body("tool_mount").add_body(name="eraser", pos=[0.0, 0.0, 0.03])
        pad.add_geom(name="eraser_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.04, 0.02, 0.01], mass=0.25)
        box = spec.worldbody.add_body(name="box", pos=[0.7, -0.2, 0.05])
        box.add_freejoint()
        box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, 0.03], mass=0.2)

    base = MujocoUR5e()
    s = MujocoUR5e(SimConfig(ft_lpf_hz=0.0), scene_hook=hook)
    assert s.model.nq == base.model.nq + 7
    assert s.tool_mass == pytest.approx(base.tool_mass + 0.25)
    assert s.model.geom("eraser_pad").id in s.tool_geom_ids()
    s.reset(HOME_Q + np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.7]), tare=False)
    s.step(50)
    np.testing.assert_allclose(s.arm_q(), HOME_Q + np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.7]), atol=2e-3)
    assert np.abs(s.wrench()[:3]).max() < 0.2


@pytest.mark.parametrize("table_z", [TABLE_TOP_Z, -0.06])
def test_press_on_table_sensor_matches_contact_ground_truth(table_z: float) -> None:
    s = MujocoUR5e(SimConfig(table_top_z=table_z))
    quat = mat_to_quat(schema.R_TOOL_DOWN)
    # pads reach 15 mm past the TCP; start 5 mm above the table, then descend 5.5 mm (≈0.5 mm interference)
    start = np.array([0.5, 0.13, table_z + 0.015 + 0.005])
    s.reset(s.ik(start, quat))
    for k in range(600):
        target = start.copy()
        target[2] -= min(k * s.dt * 0.02, 0.0055)
        s.command_pose(target, quat)
        s.step()
    w, gt = s.wrench(), s.contact_wrench_gt()
    assert gt[2] > 5.0  # the table pushes the tool up: +fz (schema sign)
    # the sensor pipeline reproduces the contact forces within 1 %, torques about the TCP on a 5 cm scale
    np.testing.assert_allclose(w[:3], gt[:3], atol=0.01 * gt[2])
    np.testing.assert_allclose(w[3:], gt[3:], atol=0.01 * gt[2] * 0.05)


def test_noise_and_low_pass_filter() -> None:
    raw = MujocoUR5e(SimConfig(ft_noise_std=1.0, ft_lpf_hz=0.0, seed=3))
    lpf = MujocoUR5e(SimConfig(ft_noise_std=1.0, ft_lpf_hz=20.0, seed=3))
    again = MujocoUR5e(SimConfig(ft_noise_std=1.0, ft_lpf_hz=0.0, seed=3))
    a, b, c = [], [], []
    for _ in range(1500):
        for s, out in ((raw, a), (lpf, b), (again, c)):
            s.step()
            out.append(s.wrench())
    a, b, c = np.array(a), np.array(b), np.array(c)
    assert np.std(a[:, :3]) == pytest.approx(1.0, rel=0.1)
    assert np.std(a[:, 3:]) == pytest.approx(0.01, rel=0.1)
    assert np.std(b[200:, :3]) < 0.4  # first-order LPF at 20 Hz, 500 Hz white noise → std ≈ 0.35
    np.testing.assert_array_equal(a, c)  # same seed, same noise


# ---------------------------------------------------------------------------------------------- servo
def _track(s: MujocoUR5e, use_twist: bool, speed: float = 0.1, duration: float = 0.8) -> float:
    """Follow a line at ``speed`` m/s (0.1 s ramp-up); max TCP error (m) after the ramp."""
    s.reset()
    p0, quat = s.fk(HOME_Q)
    direction = np.array([2.0, -1.0, -1.0]) / math.sqrt(6.0)
    x = p0.copy()
    worst = 0.0
    for k in range(int(duration / s.dt)):
        v = direction * speed * min(k * s.dt / 0.1, 1.0)
        x = x + v * s.dt
        s.command_pose(x, quat, np.concatenate((v, np.zeros(3))) if use_twist else None)
        s.step()
        if k * s.dt > 0.2:
            pos, q = s.tcp_pose()
            # site_xpos after mj_step belongs to the state at the start of that step, i.e. the previous target
            worst = max(worst, float(np.linalg.norm(pos - (x - v * s.dt))))
    return worst


def test_command_pose_tracks_moving_target() -> None:
    s = MujocoUR5e()
    err_twist = _track(s, use_twist=True)
    err_fd = _track(s, use_twist=False)
    no_ff = MujocoUR5e(SimConfig(velocity_ff=False))
    err_no_ff = _track(no_ff, use_twist=True)
    assert err_twist < 2e-3 and err_fd < 2e-3
    assert err_twist < err_no_ff  # the velocity feed-forward removes the servo's viscous lag


def test_joint_speed_is_clamped(sim: MujocoUR5e) -> None:
    sim.reset()
    pos, quat = sim.fk(HOME_Q + np.array([0.8, 0.3, -0.4, 0.2, 0.5, 0.9]))
    prev = sim.q_cmd
    for _ in range(20):
        sim.command_pose(pos, quat)
        sim.step()
        assert np.abs(sim.q_cmd - prev).max() <= math.pi * sim.dt + 1e-12
        prev = sim.q_cmd
    assert np.abs(sim.arm_qd()).max() < 1.1 * math.pi


def test_gripper_width_and_coupling(sim: MujocoUR5e) -> None:
    sim.reset(gripper_width=0.08)
    assert sim.gripper_width() == pytest.approx(0.08, abs=5e-4)
    sim.command_gripper(0.03)
    sim.step(300)
    assert sim.gripper_width() == pytest.approx(0.03, abs=1e-3)
    q = sim.data.qpos
    left, right = (sim.model.jnt_qposadr[sim.model.joint(n).id] for n in ("finger_left", "finger_right"))
    assert q[left] == pytest.approx(q[right], abs=2e-4)
    sim.command_gripper(1.0)  # clipped to the maximum
    sim.step(300)
    assert sim.gripper_width() == pytest.approx(schema.GRIPPER_MAX_WIDTH, abs=1e-3)


def test_tcp_twist_matches_finite_difference(sim: MujocoUR5e) -> None:
    sim.reset()
    p0, quat = sim.fk(HOME_Q)
    v = np.array([0.05, 0.03, -0.04])
    x = p0.copy()
    for _ in range(200):
        x = x + v * sim.dt
        sim.command_pose(x, quat, np.concatenate((v, np.zeros(3))))
        sim.step()
    tw = sim.tcp_twist()
    np.testing.assert_allclose(tw[:3], v, atol=3e-3)
    np.testing.assert_allclose(tw[3:], 0.0, atol=0.02)


def test_bad_inputs_raise(sim: MujocoUR5e) -> None:
    with pytest.raises(ValueError, match="pos"):
        sim.command_pose(np.zeros(2), np.array([0.0, 1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="non-finite"):
        sim.command_pose(np.array([np.nan, 0.0, 0.3]), np.array([0.0, 1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="joint limits"):
        sim.reset(np.full(6, 7.0))
    for bad in (
        dict(image_size=0),
        dict(cameras=()),
        dict(ft_noise_std=-1.0),
        dict(ft_lpf_hz=400.0),
        dict(ik_iterations=0),
        dict(joint_speed_limit=0.0),
    ):
        with pytest.raises(ValueError):
            SimConfig(**bad)
    with pytest.raises(ValueError, match="not in the scene"):
        MujocoUR5e(SimConfig(cameras=("front", "top")))


# ---------------------------------------------------------------------------------------------- rendering
def test_render_shapes() -> None:
    s = MujocoUR5e(SimConfig(image_size=64))
    try:
        try:
            imgs = s.render()
        except Exception as exc:  # no GL context on this machine
            pytest.skip(f"cannot create an offscreen GL context (MUJOCO_GL=egl): {exc}")
        assert list(imgs) == ["front", "wrist"]
        for img in imgs.values():
            assert img.shape == (64, 64, 3) and img.dtype == np.uint8
            assert img.std() > 5.0  # not a blank frame
        assert not np.array_equal(imgs["front"], imgs["wrist"])
        again = s.render()
        np.testing.assert_array_equal(again["front"], imgs["front"])  # deterministic, renderer reused
    finally:
        s.close()


def test_hold_freezes_at_measured_configuration(sim: MujocoUR5e) -> None:
    sim.reset()
    p0, quat = sim.fk(HOME_Q)
    for k in range(100):  # moving at 0.1 m/s, then stop dead
        sim.command_pose(p0 + np.array([0.1 * k * sim.dt, 0.0, 0.0]), quat, np.array([0.1, 0, 0, 0, 0, 0]))
        sim.step()
    sim.hold()
    q_hold = sim.q_cmd
    np.testing.assert_allclose(q_hold, sim.arm_q())
    sim.step(250)
    np.testing.assert_allclose(sim.arm_q(), q_hold, atol=2e-3)
    assert np.abs(sim.arm_qd()).max() < 1e-2


@pytest.mark.parametrize("full_every", [1, 4])
def test_servo_fast_path_matches_command_pose(full_every: int) -> None:
    """The session's servo() must command what command_pose() commands: exactly with a full DLS step every
    tick, and within micrometres with resolved-rate steps in between (the default)."""
    a, b = MujocoUR5e(), MujocoUR5e(SimConfig(ik_full_every=full_every))
    p0, q0 = a.tcp_pose()
    worst_q, worst_tcp = 0.0, 0.0
    for k in range(500):  # 1 s of a moving, turning target
        pos = p0 + np.array([0.05 * math.sin(0.02 * k), 0.03 * k / 200, -0.02 * k / 200])
        quat = quat_mul(quat_from_rotvec(np.array([0.0, 0.2 * math.sin(0.01 * k), 0.0])), q0)
        twist = np.array([0.05, 0.03, -0.02, 0.0, 0.1, 0.0])
        a.command_pose(pos, quat, twist)
        b.servo(tuple(pos), tuple(quat), tuple(twist))
        if full_every == 1:
            np.testing.assert_allclose(a.data.ctrl, b.data.ctrl, rtol=0, atol=1e-12)
        worst_q = max(worst_q, float(np.abs(a.q_cmd - b.q_cmd).max()))
        a.step()
        b.step_once()
        worst_tcp = max(worst_tcp, float(np.linalg.norm(a.tcp_pose()[0] - b.tcp_pose()[0])))
    # resolved-rate steps between full ones: within 0.2 mrad and 20 µm of the per-tick DLS while the target
    # moves at 5 cm/s and turns at up to 1 rad/s (the servo's own tracking lag is millimetres)
    assert worst_q < 2e-4 and worst_tcp < 2e-5, (worst_q, worst_tcp)
    with pytest.raises(ValueError, match="non-finite"):
        b.servo((0.4, float("nan"), 0.3), tuple(q0), (0.0,) * 6)


def test_servo_is_unaffected_by_an_ik_query() -> None:
    """A task calling sim.ik() mid-episode must not touch the resolved-rate state of servo()."""
    a, b = MujocoUR5e(), MujocoUR5e()
    p0, q0 = a.tcp_pose()
    for k in range(40):
        if k == 10:
            b.ik(p0 + np.array([0.1, 0.1, 0.0]), q0)  # overwrites the kinematics' Jacobian buffer
        target = (tuple(p0 + np.array([0.0005 * k, 0.0, 0.0])), tuple(q0), (0.025, 0.0, 0.0, 0.0, 0.0, 0.0))
        a.servo(*target)
        b.servo(*target)
        a.step_once()
        b.step_once()
    np.testing.assert_array_equal(a.q_cmd, b.q_cmd)
