"""``ccvla_ur5e`` (the real UR5e backend) against the MuJoCo stand-in of ur_rtde, in process, at 500 Hz.

The stand-in (``lerobot_ccvla_sim.rtde_standin``) reports in UR's frames (UR base = sim base turned +90° about
z), so the robot's conversion to the project frame is exercised on every reading and command. Pacing follows
the stand-in's controller clock, so a loaded machine runs the same physics, only slower. ur_rtde is never
needed. The loop-period p99 is printed, not asserted.
"""

from __future__ import annotations

import gc
import importlib.util
import logging
import math
import socket
import sys
import time
from contextlib import contextmanager

import numpy as np
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla.robots.ur5e import CCVLAUR5e, CCVLAUR5eConfig, StartRefused, URFault
from lerobot_ccvla_sim.experts.wipe import PRESS_DEPTH
from lerobot_ccvla_sim.rtde_standin import StandInUR

pytestmark = pytest.mark.timeout(60)
TCP_OFFSET = [0.0, 0.0, 0.19, 0.0, 0.0, -math.pi / 2]  # the sim tool's axes on a UR flange


@pytest.fixture(scope="module")
def box():
    gc.collect()  # start from a collected heap: fewer long collections while the 500 Hz threads run
    b = StandInUR("wb_base", seed=0)
    yield b
    b.close()


def _config(box: StandInUR, **kw) -> CCVLAUR5eConfig:
    base = dict(ip="127.0.0.1", rtde_port=box.port, payload_kg=1.2, payload_cog=[0.0, 0.0, 0.06])
    # ur_rtde's controller-side watchdog at 2 Hz, not the robot's 10 Hz default: late in a full test session
    # this process's threads stall for > 100 ms at times (a large heap's garbage collections), which tripped
    # the stand-in's watchdog and stopped its script mid-test; a controller PC running only the robot does not
    base["rtde_watchdog_hz"] = 2.0
    base["tcp_offset"] = TCP_OFFSET
    base.update(kw)
    return CCVLAUR5eConfig(**base)


@contextmanager
def _connected(box: StandInUR, seed: int | None = 0, **kw):
    if seed is not None:
        box.reset(seed)
    robot = CCVLAUR5e(_config(box, **kw), rtde=box)
    robot.connect()
    try:
        yield robot
    finally:
        if robot.is_connected:
            robot.disconnect()


def _hold(obs: dict) -> np.ndarray:
    """The 13-D action holding the observed pose and gripper, no feed-forward wrench."""
    return np.array([obs[n] for n in schema.POSE_NAMES] + [obs[schema.GRIPPER_NAME]] + [0.0] * 6)


def _send(robot: CCVLAUR5e, action: np.ndarray) -> dict:
    return robot.send_action(dict(zip(schema.ACTION_NAMES, action.tolist(), strict=True)))


def _run(robot: CCVLAUR5e, box: StandInUR, action: np.ndarray, seconds: float) -> list[dict]:
    """lerobot's loop at the robot's fps, paced by the stand-in's clock: observe, act, wait one period."""
    out = []
    period = 1.0 / robot.config.fps
    for _ in range(round(seconds / period)):
        out.append(robot.get_observation())
        _send(robot, action)
        box.wait_sim_time(period)
    out.append(robot.get_observation())
    return out


def _wait_for(predicate, seconds: float = 2.0) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def _board_targets(box: StandInUR, obs: dict) -> tuple[np.ndarray, np.ndarray]:
    """(above, pressing) actions over the ink centre: 1 cm above the board, then PRESS_DEPTH into it."""
    with box.locked() as s:
        p = s.task.privileged_state()
    above = _hold(obs)
    above[:2] = p["ink_center"]
    above[2] = p["board_top_z"] + p["face_offset"] + 0.01
    above[3:6] = 0.0
    press = above.copy()
    press[2] = p["board_top_z"] + p["face_offset"] - PRESS_DEPTH
    return above, press


def _report(capsys, robot: CCVLAUR5e, what: str) -> None:
    st = robot.loop_stats()
    with capsys.disabled():
        print(
            f"\n[ccvla_ur5e {what}] control loop {st['ticks']:.0f} ticks: period "
            f"p50 {st['period_p50_ms']:.3f} ms, p99 {st['period_p99_ms']:.3f} ms, "
            f"max {st['period_max_ms']:.2f} ms, {st['overruns']:.0f} overruns, "
            f"compute p99 {st['compute_p99_ms']:.3f} ms"
        )


# ------------------------------------------------------------------------------------------ features, config
def test_features_equal_the_sim_robot_and_cameras_come_from_lerobot_configs():
    from lerobot.cameras.opencv import OpenCVCameraConfig

    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    cams = {
        n: OpenCVCameraConfig(index_or_path=i, fps=30, width=640, height=480)
        for i, n in enumerate(("front", "wrist"))
    }
    real = CCVLAUR5e(CCVLAUR5eConfig(ip="127.0.0.1", history_len=4, cameras=cams))
    sim = CCVLAUR5eSim(CCVLAUR5eSimConfig(history_len=4))
    floats = [n for n, t in real.observation_features.items() if t is float]
    assert (
        floats
        == [n for n, t in sim.observation_features.items() if t is float]
        == list(schema.state_names(4))
    )
    assert real.action_features == sim.action_features
    assert real.observation_features["front"] == real.observation_features["wrist"] == (480, 640, 3)
    assert len(real.cameras) == 2 and not real.is_connected
    with pytest.raises(RuntimeError, match="not connected"):
        real.get_observation()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ip": ""}, "ip=''"),
        ({"ip": "http://192.168.1.10"}, "no port, no scheme"),
        ({"servo": "speedL"}, "servo='speedL'"),
        ({"lookahead_time": 0.5}, r"lookahead_time=0.5 must be in \[0.03, 0.2\]"),
        ({"gain": 50.0}, "gain=50.0"),
        ({"force_limit_n": 100.0}, r"force_limit_n=100.0 must be in \(0, 75\]"),
        ({"frequency": 1000.0}, "frequency=1000.0"),
        ({"payload_kg": 7.0}, "payload_kg=7.0"),
        ({"tcp_offset": [0.0, 0.0, 0.19]}, "tcp_offset="),
        ({"workspace": [0, 0, 0, -1, 1, 1]}, "workspace="),
        ({"watchdog_s": 0.05}, "watchdog_s=0.05 is shorter than one action period"),
        ({"controller_mode": "stiff"}, "controller_mode='stiff'"),
    ],
)
def test_config_validation_names_the_bad_value(kwargs, match):
    base = dict(ip="127.0.0.1")
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        CCVLAUR5eConfig(**base)


# ------------------------------------------------------------------------------------------ conventions
def test_sign_frame_and_torque_point_of_the_wrench(box):
    """An external force on the tool reads as itself in the project frame (environment on tool), the arm
    yields along it, and the torque is about the TCP."""
    with _connected(box, controller_mode="fixed_high") as r:
        obs = r.get_observation()
        w0 = np.array([obs[n] for n in schema.WRENCH_NAMES])
        assert np.abs(w0[:3]).max() < 0.5, f"not tared at connect (stand-in offset 5 N): {w0}"
        hold = _hold(obs)
        z0 = obs["tcp.z"]
        box.push([0.0, 0.0, 40.0])  # pushing the tool up = what a table does when the tool presses down on it
        obs = _run(r, box, hold, 1.0)[-1]
        assert obs["wrench.fz"] == pytest.approx(40.0, abs=1.5)
        assert abs(obs["wrench.fx"]) < 1.5 and abs(obs["wrench.fy"]) < 1.5
        assert obs["tcp.z"] - z0 > 0.005, "the admittance must yield along the measured force"
        # project +x is UR +y (base yaw −90°); applied 5 cm above the TCP: torque about the TCP = d × F
        tcp_ur = np.array(box.state[1][:3])
        box.push([0.0, 15.0, 0.0], at_ur=tcp_ur + [0.0, 0.0, 0.05])
        obs = _run(r, box, hold, 1.0)[-1]
        box.push([0.0, 0.0, 0.0])
        assert obs["wrench.fx"] == pytest.approx(15.0, abs=1.5)
        assert abs(obs["wrench.fy"]) < 1.5 and abs(obs["wrench.fz"]) < 1.5
        assert obs["wrench.ty"] == pytest.approx(0.05 * 15.0, abs=0.15)
        assert abs(obs["wrench.tx"]) < 0.15 and abs(obs["wrench.tz"]) < 0.15


def test_40N_hold_on_the_board_matches_the_sim_tolerance(box, capsys):
    """Pressing down on the WB board with F_d = 40 N reads wrench.fz ≈ +40 and holds within the sim's 3 %."""
    with _connected(box) as r:
        above, press = _board_targets(box, r.get_observation())
        _run(r, box, above, 1.0)
        press[9] = 40.0
        obs = _run(r, box, press, 3.5)
        fz = np.array([o["wrench.fz"] for o in obs])
        settled = fz[15:]  # after 1.5 s
        err = np.mean(np.abs(settled - 40.0)) / 40.0
        assert err < 0.03, f"mean hold error {100 * err:.2f}% (fz {settled.mean():.2f} N)"
        with box.locked() as s:
            gt = s.task.pad_normal_force(s.sim)
        assert abs(gt - r.get_observation()["wrench.fz"]) < 2.0, gt
        assert r.fault is None and not r.protective_stop
        _report(capsys, r, "40 N hold")


def test_watchdog_holds_the_measured_pose_without_feed_forward(box, caplog):
    with _connected(box, watchdog_s=0.3) as r:
        above, press = _board_targets(box, r.get_observation())
        _run(r, box, above, 1.0)
        press[9] = 40.0
        assert _run(r, box, press, 1.5)[-1]["wrench.fz"] > 30.0
        with caplog.at_level(logging.WARNING, logger="lerobot_ccvla.robots.ur5e.control_loop"):
            box.wait_sim_time(1.0)  # the policy died: no more actions
        obs = r.get_observation()
        assert r.loop.watchdog_trips == 1 and r.loop.holding
        assert "WATCHDOG: no action" in caplog.text
        assert obs["wrench.fz"] < 10.0, "the hold releases the 40 N feed-forward"
        assert abs(obs["tcp.x"] - press[0]) < 0.005 and abs(obs["tcp.z"] - press[2]) < 0.01
        _send(r, _hold(obs))
        assert _wait_for(lambda: not r.loop.holding)


# ------------------------------------------------------------------------------------------ stop paths
def test_force_limit_stop_backs_off_holds_and_ignores_actions(box, caplog):
    from lerobot_ccvla.control.rotations import action_rotvec_to_quat
    from lerobot_ccvla.control.shared_teleop import shared_controller_config

    with _connected(box, force_limit_n=30.0) as r, caplog.at_level(logging.WARNING):
        above, press = _board_targets(box, r.get_observation())
        _run(r, box, above, 1.0)
        press[9] = 40.0  # more than the (lowered) 30 N limit
        for _ in range(30):
            _run(r, box, press, 0.1)
            if r.protective_stop:
                break
        assert r.protective_stop and r.fault is None
        assert "filtered |F|" in r.stop_reason and "> 30 N" in r.stop_reason
        z_stop = r.get_observation()["tcp.z"]
        deeper = press.copy()
        deeper[2] -= 0.05
        obs = _run(r, box, deeper, 0.8)
        assert 0.0 < obs[-1]["tcp.z"] - z_stop <= 0.012, "backs off along the contact normal, never follows"
        assert caplog.text.count("PROTECTIVE STOP") == 1
        shared = shared_controller_config(1000.0, base=r.controller_config)  # a teleop taking over
        r.get_observation()
        r.execute_shared(deeper[:3], action_rotvec_to_quat(deeper[3:6]), deeper[6], shared)
        box.wait_sim_time(0.3)
        assert r.protective_stop and r.get_observation()["tcp.z"] > z_stop, "the stop outlives a controller"
        r.clear_protective_stop()
        assert _wait_for(lambda: not r.protective_stop)


@pytest.mark.parametrize(
    "trigger, kind, mode",
    [
        ("trigger_protective_stop", "UR protective stop", "PROTECTIVE_STOP"),
        ("trigger_emergency_stop", "UR emergency stop", "ROBOT_EMERGENCY_STOP"),
        ("trigger_safeguard_stop", "UR safeguard stop", "SAFEGUARD_STOP"),
    ],
)
def test_ur_safety_stops_are_surfaced_with_a_reason(box, trigger, kind, mode):
    with _connected(box) as r:
        obs = r.get_observation()
        _send(r, _hold(obs))
        getattr(box, trigger)()
        assert _wait_for(lambda: r.fault is not None), "the stop was not noticed"
        assert kind in r.fault and mode in r.fault and r.stop_reason == r.fault
        assert box.calls["servoStop"] >= 1
        n = box.calls["servoL"]
        time.sleep(0.1)
        assert box.calls["servoL"] == n, "streaming must stop on a robot fault"
        obs = r.get_observation()
        assert np.isfinite([obs[k] for k in r.state_names]).all()
        _send(r, _hold(obs))  # ignored, does not raise


def test_stalled_rtde_data_faults_and_blocked_calls_count_as_overruns(box, capsys):
    with _connected(box, stale_s=0.1) as r:
        box.stall(0.5)
        assert _wait_for(lambda: r.fault is not None)
        assert "stopped updating" in r.fault and box.calls["servoStop"] >= 1
    with _connected(box, stale_s=0.3) as r:
        before = r.loop_stats()
        box.stall(0.08, block_calls=True)
        time.sleep(0.3)
        st = r.loop_stats()
        assert st["overruns"] > before["overruns"] and st["missed"] - before["missed"] >= 20
        assert st["period_max_ms"] >= 60.0 and r.fault is None
        _report(capsys, r, "after an 80 ms stall")


# ------------------------------------------------------------------------------------------ shutdown
def test_disconnect_and_ctrl_c_stop_servo_and_join_the_thread(box):
    from lerobot_ccvla_sim.robot import connected_robot

    interval = sys.getswitchinterval()
    box.reset(0)
    r = CCVLAUR5e(_config(box), rtde=box)
    r.connect()
    loop = r.loop
    assert loop.alive and connected_robot("default") is r and sys.getswitchinterval() <= 0.001
    r.disconnect()
    assert not loop.alive and not r.is_connected
    assert box.calls["servoStop"] == 1 and box.calls["stopScript"] == 1 and box.calls["disconnect"] == 3
    assert not box.script_running and connected_robot("default") is None
    assert sys.getswitchinterval() == interval
    box.reset(0)
    r = CCVLAUR5e(_config(box), rtde=box)
    with pytest.raises(KeyboardInterrupt), r:  # Robot.__exit__ disconnects, as lerobot's finally does
        _send(r, _hold(r.get_observation()))
        raise KeyboardInterrupt
    assert not r.loop.alive and box.calls["servoStop"] == 1 and box.calls["stopScript"] == 1


def test_an_exception_in_the_control_thread_stops_servo_and_is_raised(box):
    with _connected(box) as r:
        box.fail_next("servoL", RuntimeError("RTDE connection lost"))
        assert _wait_for(lambda: not r.loop.alive)
        assert box.calls["servoStop"] == 1
        with pytest.raises(URFault, match="RTDE connection lost"):
            r.get_observation()
        with pytest.raises(URFault):
            _send(r, np.zeros(13))
        assert r.is_connected
    assert box.calls["stopScript"] == 1 and not r.is_connected


# ------------------------------------------------------------------------------------------ refusals
def test_refuses_when_nothing_answers_on_loopback(box):
    with socket.socket() as s:  # a port that was free a moment ago and has no listener
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    box.reset(0)
    r = CCVLAUR5e(_config(box, rtde_port=port, connect_timeout_s=0.5), rtde=box)
    with pytest.raises(StartRefused, match=f"nothing answers at 127.0.0.1:{port}"):
        r.connect()
    assert not r.is_connected and sum(box.calls.values()) == 0


def test_refuses_without_payload_and_tcp_config(box):
    box.reset(0)
    r = CCVLAUR5e(_config(box, payload_kg=None, tcp_offset=None), rtde=box)
    with pytest.raises(StartRefused, match="tool is not configured") as e:
        r.connect()
    assert "--robot.payload_kg" in str(e.value) and "--robot.tcp_offset" in str(e.value)
    assert "payload_cog" not in str(e.value) and sum(box.calls.values()) == 0


@pytest.mark.parametrize(
    "setup, match",
    [
        (lambda b: setattr(b, "remote_control", False), "is in Local control"),
        (lambda b: setattr(b, "robot_mode", 3), "robot mode 3 POWER_OFF"),
        (lambda b: b.trigger_protective_stop(), "UR protective stop"),
        (lambda b: b.trigger_emergency_stop(), "UR emergency stop"),
    ],
)
def test_refuses_on_the_robots_state(box, setup, match):
    box.reset(0)
    setup(box)
    r = CCVLAUR5e(_config(box), rtde=box)
    with pytest.raises(StartRefused, match=match):
        r.connect()
    assert not r.is_connected and box.calls["setTcp"] == 0 and box.calls["servoL"] == 0
    assert box.calls["disconnect"] >= 1, "the interfaces opened so far are closed again"


def test_refuses_without_ur_rtde_and_names_the_extra(box):
    if importlib.util.find_spec("rtde_control") is not None:
        pytest.skip("ur_rtde is installed here")
    r = CCVLAUR5e(_config(box))  # the default factory: ur_rtde
    with pytest.raises(StartRefused, match=r'pip install -e "\.\[ur\]"'):
        r.connect()
    assert not r.is_connected


# ------------------------------------------------------------------------------------------ paths and hooks
def test_rate_contract_is_written_from_lerobot_records_loop(box, tmp_path):
    class Dataset:
        root = tmp_path / "ds"

    def record_loop(robot, dataset, fps, control_time_s=1.0):  # the signature lerobot-record's loop has
        robot.get_observation()

    with _connected(box) as r:
        record_loop(r, Dataset(), 10)
        assert schema.read_rate_contract(Dataset.root) == schema.rate_contract(
            10, schema.DEFAULT_HISTORY_LEN, schema.DEFAULT_HISTORY_PERIOD_S
        )
    with _connected(box) as r, pytest.raises(ValueError, match="--dataset.fps=30"):
        record_loop(r, Dataset(), 30)


def test_servoJ_tracks_through_the_robots_inverse_kinematics(box):
    with _connected(box, servo="servoJ") as r:
        target = _hold(r.get_observation())
        target[2] += 0.02
        obs = _run(r, box, target, 1.0)[-1]
        assert abs(obs["tcp.z"] - target[2]) < 0.002
        assert (
            box.calls["getInverseKinematics"] > 100 and box.calls["servoJ"] > 100 and box.calls["servoL"] == 0
        )


def test_workspace_box_bounds_the_streamed_reference(box):
    box.reset(0)
    with box.locked() as s:
        x, y, z = s.tcp_pose_vector()[:3]
    ws = [x - 0.1, y - 0.1, z - 0.1, x + 0.1, y + 0.1, z + 0.01]
    with _connected(box, seed=None, workspace=ws) as r:
        target = _hold(r.get_observation())
        target[2] += 0.05
        obs = _run(r, box, target, 1.0)[-1]
        assert z + 0.005 < obs["tcp.z"] <= z + 0.012


class FakeFT:
    """An external F/T reader: a constant 12 N along UR +y (= project +x)."""

    last: FakeFT | None = None

    def __init__(self) -> None:
        self.zeroed = 0
        self.closed = False
        FakeFT.last = self

    def read(self, tcp_pose_ur):
        assert len(tcp_pose_ur) == 6
        return [0.0, 12.0, 0.0, 0.0, 0.0, 0.0]

    def zero(self) -> None:
        self.zeroed += 1

    def close(self) -> None:
        self.closed = True


class FakeGripper:
    last: FakeGripper | None = None

    def __init__(self) -> None:
        self.moves: list[float] = []
        FakeGripper.last = self

    def move(self, width_m: float) -> None:
        self.moves.append(width_m)

    def width(self) -> float:
        return self.moves[-1] if self.moves else 0.05

    def close(self) -> None:
        pass


def test_external_ft_reader_and_gripper_hooks(box):
    mod = __name__
    with _connected(
        box, ft_reader=f"{mod}:FakeFT", gripper=f"{mod}:FakeGripper", controller_mode="position"
    ) as r:
        assert FakeFT.last.zeroed == 1 and box.calls["zeroFtSensor"] == 0
        obs = r.get_observation()
        assert obs[schema.GRIPPER_NAME] == 0.05
        box.wait_sim_time(0.3)
        obs = r.get_observation()
        assert obs["wrench.fx"] == pytest.approx(12.0, abs=0.2) and abs(obs["wrench.fy"]) < 0.2
        a = _hold(obs)
        a[schema.GRIPPER_INDEX] = 0.03
        _send(r, a)
        assert FakeGripper.last.moves[-1] == 0.03 and r.get_observation()[schema.GRIPPER_NAME] == 0.03
    assert FakeFT.last.closed


def test_shared_teleop_drives_the_real_robot_type(box):
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig
    from lerobot_ccvla_sim.teleop_backends import InputBackend, OperatorCommand

    class Up(InputBackend):
        def read(self, session):
            return OperatorCommand(twist=np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))

    with _connected(box) as r:
        teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="keyboard"))
        teleop.backend = Up()  # a device without hardware
        teleop.connect()
        z0 = r.get_observation()["tcp.z"]
        for _ in range(8):
            r.get_observation()
            act = teleop.get_action()
            assert r.send_action(act) == act and list(act) == list(schema.ACTION_NAMES)
        nxt = r.get_observation()
        assert nxt["tcp.z"] - z0 > 0.01, "the operator's +z did not move the arm up"
        assert act["tcp.z"] == pytest.approx(nxt["tcp.z"], abs=2e-3), "label = the state after the tick"
        teleop.disconnect()
        scripted = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted"))
        scripted.connect()
        r.get_observation()
        with pytest.raises(RuntimeError, match="needs the simulator"):
            scripted.get_action()


# ---------------------------------------------------------------------------------------- the slow-fast loop
def test_ccvla_rollout_loop_drives_the_ur5e_and_holds_when_the_policy_dies(box):
    """``ccvla-rollout``'s episode loop on ``ccvla_ur5e``: chunks from a policy thread move the arm (VG-ACC in
    the 500 Hz thread underneath); once the policy raises, the loop holds, and nothing faults."""
    from types import SimpleNamespace

    from lerobot.utils.constants import OBS_STR
    from lerobot.utils.feature_utils import hw_to_dataset_features

    from lerobot_ccvla.deploy.policy_worker import LocalPolicyWorker
    from lerobot_ccvla.deploy.rollout import run_episode

    class RisingPolicy:  # 8-action chunks that raise the TCP 1 mm per step; dead after 4 chunks
        n_action_steps = 4
        calls = 0

        def infer(self, frame, task):
            self.calls += 1
            if self.calls > 4:
                raise RuntimeError("policy died")
            a = np.zeros((8, 13))
            a[:, :7] = frame["observation.state"][:7]
            a[:, 2] += 0.001 * np.arange(1, 9)
            return a

    cfg = SimpleNamespace(replan_steps=None, blend_steps=3, hold_ramp_s=0.5, episode_time_s=3.0)
    with _connected(box) as robot:
        z0 = robot.get_observation()["tcp.z"]
        features = hw_to_dataset_features(robot.observation_features, OBS_STR, use_video=False)
        worker = LocalPolicyWorker(RisingPolicy(), "lift")
        try:
            out = run_episode(robot, worker, features, cfg, robot.config.fps)
        finally:
            worker.close()
        z1 = robot.get_observation()["tcp.z"]
        assert robot.fault is None
    assert out["steps"] == 30 and out["chunks"] == 4 and out["policy_errors"] >= 1
    assert "policy died" in out["first_error"] and out["starved_steps"] >= 10
    assert out["protective_stop"] is False and out["fault"] is None
    assert z1 - z0 > 0.008  # four chunks of 4 executed steps at +1 mm each (plus the buffered tail)


def test_tcp_history_follows_the_measured_tcp(box):
    """With --robot.tcp_history the state ends with the TCP position at each history block's end: during a
    move along x the entries rise from oldest to newest and the newest is within one block of the TCP."""
    with _connected(box, tcp_history=True) as r:
        assert tuple(r.state_names) == schema.state_names(r.config.history_len, tcp_history=True)
        obs = r.get_observation()
        target = _hold(obs)
        target[0] += 0.03
        observed = _run(r, box, target, 0.8)
        last = observed[-1]
        h = r.config.history_len
        xs = np.array([last[f"tcp_history.{k}.x"] for k in range(h)])
        assert np.all(np.diff(xs) >= -1e-4), xs  # moving towards +x: older entries lie behind
        assert xs[-1] - xs[0] > 0.003, xs  # it moved during the last second
        assert abs(xs[-1] - last["tcp.x"]) < 0.01
        assert r.fault is None
