"""Force-compensated shared teleop (paper §III-B): the formula, the sim behaviour, and replay fidelity.

* the numpy formula K_enew = K_e (I + K_e K_adm⁻¹)⁻¹ (scalar / diagonal / matrix forms agree, K_enew < K_e);
* the same operator motion into the (stiff) whiteboard: without compensation the position-controlled robot
  trips the 75 N stop; with it the force is K_enew · Δx_o within 20 %, where K_e is measured by a probe;
* a WB episode demonstrated through the scripted shared teleop and replayed through VG-ACC (the Robot's
  ``send_action`` with the recorded actions) reproduces the normal force (MAE < 10 %) and the TCP path (< 5
  mm).
"""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla.control.shared_teleop import (
    OperatorPose,
    equivalent_stiffness,
    operator_pose_for_wrench,
    shared_controller_config,
)


def test_equivalent_stiffness_forms_agree_and_soften():
    ke, ka = np.array([8e4, 5e4, 1e5]), np.array([1000.0, 2000.0, 500.0])
    diag = equivalent_stiffness(ke, ka)
    mat = equivalent_stiffness(np.diag(ke), np.diag(ka))
    np.testing.assert_allclose(np.diag(mat), diag, rtol=1e-12)
    np.testing.assert_allclose(diag, 1.0 / (1.0 / ke + 1.0 / ka), rtol=1e-12)  # springs in series
    assert np.all(diag < ke) and np.all(diag < ka)
    assert float(equivalent_stiffness(1e9, 1000.0)) == pytest.approx(1000.0, rel=1e-5)  # rigid: feels K_adm
    with pytest.raises(ValueError, match="stiffnesses must be > 0"):
        equivalent_stiffness(-1.0, 1000.0)


def test_shared_controller_config_and_operator_pose():
    cfg = shared_controller_config(1500.0)
    assert (cfg.mode, cfg.k_max, cfg.damping_reference) == ("fixed_high", 1500.0, "absolute")
    assert shared_controller_config(1500.0, compensated=False).mode == "position"
    with pytest.raises(ValueError, match="k_adm"):
        shared_controller_config(0.0)
    # pressing down with 40 N at K_adm = 1000 puts the operator 4 cm below the contact pose
    np.testing.assert_allclose(
        operator_pose_for_wrench([0.5, 0.1, 0.12], [0, 0, 40, 0, 0, 0], 1000.0), [0.5, 0.1, 0.08]
    )
    op = OperatorPose(0.05, 0.3, leash=0.06)
    op.reset([0.5, 0.1, 0.2], [0.0, 1.0, 0.0, 0.0])
    op.integrate([0, 0, -1, 0, 0, 0], 0.1)
    np.testing.assert_allclose(op.pos, [0.5, 0.1, 0.195])
    op.set([0.5, 0.1, 0.0], op.quat)
    op.leash_to([0.5, 0.1, 0.12], op.quat)  # the robot is blocked at 0.12: x_h may lead by 6 cm only
    np.testing.assert_allclose(op.pos, [0.5, 0.1, 0.06])


# ---------------------------------------------------------------------------------------- sim tests
@pytest.fixture
def rig(tmp_path, monkeypatch):
    """A connected robot + shared teleop pair (WB, tiny images, no automatic episode resets)."""
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", image_size=16, episode_signal="none", seed=3))
    robot.connect()
    yield robot
    robot.disconnect()


class _PathOperator:
    """A scripted operator that follows an absolute pose path x_h(t) (the same motion for every condition)."""

    name = "path"

    def __init__(self, path):
        self.path, self.k = path, 0

    def connect(self):
        pass

    def disconnect(self):
        pass

    def reset(self, session, rng):
        self.k = 0

    def read(self, session):
        from lerobot_ccvla_sim.teleop_backends import OperatorCommand

        p = self.path[min(self.k, len(self.path) - 1)]
        self.k += 1
        return OperatorCommand(pos=p, quat=np.array([0.0, 1.0, 0.0, 0.0]))


class _ProbeOperator(_PathOperator):
    """Goes down slowly along ``path`` but stops where the measured force first exceeds ``f_stop``."""

    def __init__(self, path, f_stop: float = 45.0):
        super().__init__(path)
        self.f_stop, self.hold = f_stop, None

    def read(self, session):
        cmd = super().read(session)
        if self.hold is None and session.current_wrench()[2] > self.f_stop:
            self.hold = cmd.pos
        if self.hold is not None:
            cmd.pos = self.hold
        return cmd


def _teleop(k_adm: float, compensation: bool, path, operator=None):
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    t = CCVLASharedTeleop(CCVLASharedTeleopConfig(k_adm=k_adm, compensation=compensation))
    t.backend = operator or _PathOperator(path)
    t.connect()
    return t


def _run(robot, teleop, n: int) -> dict[str, np.ndarray]:
    fz, zref, stop = [], [], []
    for _ in range(n):
        robot.get_observation()
        robot.send_action(teleop.get_action())
        fz.append(robot.session.current_wrench()[2])
        zref.append(robot.session.last_output.pos[2])
        stop.append(robot.protective_stop)
    return {"fz": np.array(fz), "zref": np.array(zref), "stop": np.array(stop)}


def _approach_path(start, xy, z_from, z_to, speed, fps=10, settle_s=1.5, hold_s=2.0):
    """Move above ``xy`` at ``z_from``, then go down at ``speed`` (m/s) to ``z_to`` and hold."""
    n_move = int(settle_s * fps)
    pts = [start + (np.array([*xy, z_from]) - start) * min(1.0, (i + 1) / n_move) for i in range(n_move + 5)]
    n_down = int(np.ceil(abs(z_from - z_to) / speed * fps))
    pts += [np.array([*xy, z_from + (z_to - z_from) * (i + 1) / n_down]) for i in range(n_down)]
    pts += [np.array([*xy, z_to])] * int(hold_s * fps)
    return pts


def test_compensation_softens_contact_as_the_paper_says(rig):
    robot = rig
    s = robot.session
    p = s.task.privileged_state()
    xy = np.asarray(p["ink_center"], dtype=float)
    top = p["board_top_z"] + p["face_offset"]  # TCP height where the pad face touches the board (nominal)
    start = s.sim.tcp_pose()[0]

    # 1) probe K_e of the sim contact: position-controlled, 0.5 mm/s down until 45 N
    probe_path = _approach_path(start, xy, top + 0.002, top - 0.003, 0.0005)
    probe = _run(robot, _teleop(1000.0, False, probe_path, _ProbeOperator(probe_path)), len(probe_path))
    assert not probe["stop"].any(), "the probe must stay below the stop"
    sel = (probe["fz"] > 5.0) & (probe["fz"] < 60.0)
    assert sel.sum() >= 3, f"probe saw too few contact samples: {probe['fz'].round(1).tolist()}"
    slope, intercept = np.polyfit(probe["zref"][sel], probe["fz"][sel], 1)
    k_env = -slope  # N/m, force rises as the reference goes down
    z_surface = intercept / k_env  # reference height where the contact force is zero
    assert 1e4 < k_env < 1e6, f"implausible contact stiffness {k_env:.0f} N/m"

    # 2) the same operator motion "into" the board, with and without the compensated impedance. K_adm = K_e,
    # so the paper's K_e (I + K_e K_adm⁻¹)⁻¹ = K_e / 2 is half of both K_adm and K_e: ±20 % tells them apart
    k_adm = k_env
    depth = 1.2 * 75.0 / k_env  # the plain K_e·Δx would be 90 N (a stop), the paper's K_e/2·Δx 45 N
    k_new = float(equivalent_stiffness(k_env, k_adm))
    assert k_new == pytest.approx(k_env / 2)
    path = _approach_path(start, xy, z_surface + 0.005, z_surface - depth, 0.01)
    n = len(path)
    robot.reset_scene(robot.scene_index)
    comp = _run(robot, _teleop(k_adm, True, path), n)
    robot.reset_scene(robot.scene_index)
    plain = _run(robot, _teleop(k_adm, False, path), n)

    assert plain["stop"].any(), "the uncompensated (position) teleop should trip the 75 N stop"
    assert not comp["stop"].any(), f"compensated teleop tripped the stop: max {comp['fz'].max():.1f} N"
    f_comp = comp["fz"][-5:].mean()
    expected = k_new * depth
    print(
        f"K_e {k_env:.0f} N/m, K_enew {k_new:.0f} N/m: compensated {f_comp:.2f} N, formula {expected:.2f} N "
        f"(ratio {f_comp / expected:.3f}); uncompensated max {plain['fz'].max():.1f} N, "
        f"stop {plain['stop'].any()}"
    )
    assert f_comp < 75.0 and f_comp < plain["fz"].max()
    assert f_comp == pytest.approx(expected, rel=0.2), (
        f"compensated {f_comp:.2f} N vs K_enew·Δx = {k_new:.0f}·{depth} = {expected:.2f} N (K_e {k_env:.0f})"
    )


def test_replay_reproduces_demonstrated_force_and_path(rig):
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    robot = rig
    teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted"))
    teleop.connect()
    idx = robot.state_names.index("wrench.fz")
    demo_state, actions = [], []
    for _ in range(170):
        obs = robot.get_observation()
        act = teleop.get_action()
        robot.send_action(act)
        demo_state.append([obs[n] for n in robot.state_names[:13]])
        actions.append([act[n] for n in schema.ACTION_NAMES])
        if teleop.operator_done:
            break
    demo = np.array(demo_state)
    assert not robot.protective_stop and robot.session.task.is_success()

    robot.reset_scene(robot.scene_index)  # the same scene (same episode index and seed)
    replay = []
    for a in actions:
        obs = robot.get_observation()
        robot.send_action(dict(zip(schema.ACTION_NAMES, a, strict=True)))
        replay.append([obs[n] for n in robot.state_names[:13]])
    rep = np.array(replay)
    contact = demo[:, idx] > 5.0
    assert contact.sum() > 50 and demo[contact, idx].mean() == pytest.approx(40.0, rel=0.1)
    mae = np.abs(rep[contact, idx] - demo[contact, idx]).mean() / demo[contact, idx].mean()
    path_err = np.linalg.norm(rep[:, :3] - demo[:, :3], axis=1).max()
    print(
        f"replay: force MAE {100 * mae:.2f} %, max path error {1e3 * path_err:.2f} mm, {len(actions)} frames"
    )
    assert mae < 0.10, f"replayed normal force MAE {100 * mae:.1f} % of the demonstrated force"
    assert path_err < 0.005, f"replayed TCP path deviates by up to {1e3 * path_err:.2f} mm"
    assert not robot.protective_stop


class _FakeSession:
    """Just what the scripted operator's drag lead reads: the measured TCP position and contact wrench."""

    def __init__(self, pos, wrench):
        pos = np.asarray(pos, dtype=float)
        self.sim = type("Sim", (), {"tcp_pose": lambda _self: (pos, np.array([0.0, 1.0, 0.0, 0.0]))})()
        self._w = np.asarray(wrench, dtype=float)

    def current_wrench(self):
        return self._w


def test_scripted_operator_leads_only_force_free_axes_in_contact():
    from lerobot_ccvla_sim.teleop_backends import LEAD_MAX, ScriptedBackend

    op = ScriptedBackend(1000.0, lead_gain=1.5)
    target, fd = np.array([0.503, 0.100, 0.120]), np.array([0.0, 0.0, 8.0])
    # sliding in contact, 2 mm behind in x and 1 mm in z: x leads by 1.5 × 2 mm; z carries the force demand
    lead = op._drag_lead(_FakeSession([0.501, 0.100, 0.121], [-2.7, 0.0, 9.0]), target, fd)
    np.testing.assert_allclose(lead, [0.003, 0.0, 0.0], atol=1e-12)
    # free motion (no contact force): no lead, whatever the lag
    assert not op._drag_lead(_FakeSession([0.48, 0.1, 0.15], [0.5, 0.0, 0.5]), target, fd).any()
    # a large lag is clipped per axis
    lead = op._drag_lead(_FakeSession([0.47, 0.13, 0.12], [-3.0, 0.0, 9.0]), target, fd)
    np.testing.assert_allclose(lead[:2], [LEAD_MAX, -LEAD_MAX])
    # gain 0 (the teleop's operator_lead=0) is the open-loop operator: read() adds nothing
    assert ScriptedBackend(1000.0).lead_gain == 0.0


def test_the_drag_lead_lets_the_teleoperated_plug_search_find_the_holes(tmp_path, monkeypatch):
    """Scene 3 of hidden PI (seed 0): through the compliant shared teleop, friction and the contact damping
    drag the tool a quarter turn behind the spiral, which then never crosses the holes (the open-loop operator
    searches until the episode ends); the operator that corrects the lag it sees finds them."""
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    robot = CCVLAUR5eSim(
        CCVLAUR5eSimConfig(task="pi_base", image_size=16, episode_signal="none", physics_variation="hidden")
    )
    results = {}
    for lead in (0.0, 1.5):
        teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted", operator_lead=lead))
        teleop.connect()
        if not robot.is_connected:
            robot.connect()
        robot.reset_scene(3)
        robot._start_episode(3)
        for _ in range(250):  # the generator's PI episode limit: 25 s at 10 fps
            robot.get_observation()
            robot.send_action(teleop.get_action())
            if teleop.operator_done or robot.protective_stop:
                break
        results[lead] = (robot.session.succeeded, robot.protective_stop, teleop.backend.expert.search_time)
        teleop.disconnect()
    robot.disconnect()
    print(f"(success, stop, search s) by operator_lead: {results}")
    assert results[0.0][:2] == (False, False), "the open-loop operator was expected to miss on this scene"
    assert results[1.5][:2] == (True, False)
