"""``ccvla_ur5e_sim`` Robot and ``ccvla_shared_teleop`` Teleoperator, in process (no CLI): features, timing,
the shared-teleop tick, episode phases, protective stop and the optional device backends."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest

from lerobot_ccvla import schema


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    import os

    os.environ.setdefault("HF_HOME", str(tmp_path_factory.mktemp("hf")))
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    r = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", image_size=16, episode_signal="none", seed=1))
    r.connect()
    yield r
    r.disconnect()


def test_features_follow_the_schema_while_disconnected(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    r = CCVLAUR5eSim(CCVLAUR5eSimConfig(image_size=24, history_len=4))
    obs = r.observation_features
    assert list(obs)[: len(schema.state_names(4))] == list(schema.state_names(4))
    assert all(obs[n] is float for n in schema.state_names(4))
    assert obs["front"] == obs["wrist"] == (24, 24, 3)
    assert list(r.action_features) == list(schema.ACTION_NAMES) and len(r.cameras) == 2
    t = CCVLASharedTeleop(CCVLASharedTeleopConfig())
    assert t.action_features == r.action_features  # lerobot-record requires equal keys
    with pytest.raises(RuntimeError, match="not connected"):
        r.get_observation()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fps": 0}, "fps"),
        ({"episode_signal": "bogus"}, "episode_signal"),
        ({"controller_mode": "x"}, "controller_mode"),
        ({"task": "nope"}, "Unknown CC-VLA task"),
    ],
)
def test_robot_config_validation(kwargs, match):
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig

    with pytest.raises(ValueError, match=match):
        CCVLAUR5eSimConfig(**kwargs)


def test_teleop_config_validation_and_missing_robot(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    with pytest.raises(ValueError, match="k_adm"):
        CCVLASharedTeleopConfig(k_adm=-1.0)
    with pytest.raises(ValueError, match="backend"):
        CCVLASharedTeleopConfig(backend="joystick")
    with pytest.raises(ValueError, match=r"operator_lead=-0\.5 must be in \[0, 3\]"):
        CCVLASharedTeleopConfig(operator_lead=-0.5)
    t = CCVLASharedTeleop(CCVLASharedTeleopConfig(channel="nobody"))
    t.connect()
    with pytest.raises(RuntimeError, match="no connected ccvla_ur5e_sim robot on channel 'nobody'"):
        t.get_action()


@pytest.mark.parametrize(
    "backend, package", [("keyboard", "pynput"), ("gamepad", "pygame"), ("spacemouse", "pyspacemouse")]
)
def test_device_backends_name_the_missing_package(backend, package, tmp_path, monkeypatch):
    for name in [m for m in sys.modules if m == package or m.startswith(package + ".")] + [package]:
        monkeypatch.setitem(sys.modules, name, None)  # installed or not: the import fails as if missing
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig
    from lerobot_ccvla_sim.teleop_backends import BackendUnavailable

    t = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend=backend))
    with pytest.raises(BackendUnavailable, match=f"pip install {package}"):
        t.connect()


def test_each_tick_advances_exactly_one_period(robot):
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    robot.reset_scene(0)
    s = robot.session
    period = 1.0 / robot.config.fps
    t0 = s.sim.time
    robot.get_observation()
    robot.send_action(dict(zip(schema.ACTION_NAMES, s.hold_action().tolist(), strict=True)))
    assert s.sim.time - t0 == pytest.approx(period, abs=1e-9)
    teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted"))
    teleop.connect()
    for k in range(3):  # shared ticks: executed in get_action, committed (not re-run) by send_action
        obs = robot.get_observation()
        act = teleop.get_action()
        sent = robot.send_action(act)
        assert sent == act and set(act) == set(schema.ACTION_NAMES)
        assert s.sim.time - t0 == pytest.approx((k + 2) * period, abs=1e-9)
        assert np.isfinite([obs[n] for n in robot.state_names]).all() and obs["front"].dtype == np.uint8
    # the label is the actual pose and measured wrench after the tick, i.e. the next observation's values
    nxt = robot.get_observation()
    for n in (*schema.POSE_NAMES, *schema.WRENCH_NAMES):
        assert act[n] == pytest.approx(nxt[n], abs=1e-5)
    with pytest.raises(ValueError, match="action lacks"):
        robot.send_action({"tcp.x": 0.4})


def test_protective_stop_is_logged_and_the_robot_holds(robot, caplog):
    robot.reset_scene(0)
    s = robot.session
    p = s.task.privileged_state()
    pos, _ = s.sim.tcp_pose()
    target = s.hold_action()
    target[:2] = p["ink_center"]
    target[2] = p["board_top_z"] + p["face_offset"] - 0.03  # 3 cm into the board, 80 N feed-forward
    target[9] = 80.0
    with caplog.at_level(logging.WARNING, logger="lerobot_ccvla_sim.robot"):
        for _ in range(40):
            robot.get_observation()
            robot.send_action(dict(zip(schema.ACTION_NAMES, target.tolist(), strict=True)))
            if robot.protective_stop:
                break
        assert robot.protective_stop
        held_ref = s.last_output.pos.copy()
        refs = [held_ref]
        for _ in range(4):
            obs = robot.get_observation()
            robot.send_action(dict(zip(schema.ACTION_NAMES, target.tolist(), strict=True)))
            refs.append(s.last_output.pos.copy())
        refs = np.array(refs)
        # the reference backs off along the contact normal (up, ≤ 1 cm), never toward the action, then holds
        assert np.all(np.diff(refs[:, 2]) >= -1e-9)
        assert 0.0 < refs[-1, 2] - held_ref[2] <= s.controller.config.stop_backoff_m + 1e-6
        d = refs[-1] - held_ref  # along the measured contact force: mostly up (friction tilts it a little)
        assert np.linalg.norm(d[:2]) <= 0.5 * d[2]
        np.testing.assert_allclose(refs[-1], refs[-2], atol=1e-9)  # backed off, now frozen
    assert "PROTECTIVE STOP" in caplog.text
    assert caplog.text.count("PROTECTIVE STOP") == 1
    assert np.isfinite([obs[n] for n in robot.state_names]).all()
    assert s.sim.tcp_pose()[0][2] > target[2] + 0.02  # it never followed the action into the board
    robot.reset_scene(0)
    assert not robot.protective_stop


def _fake_lerobot_loop(robot, teleop, dataset, n: int, fps: int = 10, control_time_s: float = 1.0):
    """Stand-in with the signature lerobot-record's record_loop has (the robot reads its arguments)."""

    def record_loop(robot, dataset, fps, control_time_s, display_data=False):
        start_episode_t = float(np.random.default_rng().random())  # noqa: F841 - read by the robot
        for _ in range(n):
            robot.get_observation()
            robot.send_action(teleop.get_action())

    record_loop(robot, dataset, fps, control_time_s)


def test_auto_episode_signal_follows_the_record_loop(robot):
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    class _DS:
        num_episodes = 0

    robot.config.episode_signal = "auto"
    try:
        teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted"))
        teleop.connect()
        robot.reset_scene(0)
        robot._start_episode(0)
        ds = _DS()
        _fake_lerobot_loop(robot, teleop, ds, 8)  # episode 0 with the expert moving
        assert robot.phase == "episode" and robot.scene_index == 0
        moved = robot.session.sim.tcp_pose()[0]
        _fake_lerobot_loop(robot, teleop, None, 5)  # reset phase: fresh scene 1, held at its start pose
        assert robot.phase == "reset" and robot.scene_index == 1
        start1 = robot.session.hold_action()[:3]
        assert np.linalg.norm(robot.session.sim.tcp_pose()[0] - start1) < 1e-3
        assert np.linalg.norm(moved - start1) > 5e-3
        ds.num_episodes = 1
        serial = robot.episode_serial
        _fake_lerobot_loop(robot, teleop, ds, 2)
        assert robot.phase == "episode" and robot.episode_index == 1 and robot.episode_serial == serial + 1
        ds.num_episodes = 4  # e.g. --resume on a dataset with 4 episodes: the scene follows the index
        _fake_lerobot_loop(robot, teleop, ds, 1)
        assert robot.scene_index == 4 and robot.episode_index == 4
        with pytest.raises(ValueError, match="dataset.fps"):
            robot._fps_checked = False
            _fake_lerobot_loop(robot, teleop, ds, 1, fps=30)
    finally:
        robot.config.episode_signal = "none"
        robot._fps_checked = False


def test_clock_episode_signal(robot, monkeypatch):
    import lerobot_ccvla_sim.robot as rmod

    now = [100.0]

    class _Clock:
        @staticmethod
        def perf_counter():
            return now[0]

    monkeypatch.setattr(rmod, "time", _Clock)
    robot.config.episode_signal, robot.config.episode_time_s, robot.config.reset_time_s = "clock", 2.0, 1.0
    try:
        robot.reset_scene(0)
        robot._start_episode(0)
        robot._phase_t0 = None
        phases = []
        for _ in range(9):  # ticks at t = 100.0, 100.5, ...: episode for 2 s, reset for 1 s, then episode 1
            robot.get_observation()
            phases.append((robot.phase, robot.episode_index, robot.scene_index))
            now[0] += 0.5
        assert phases[0] == ("episode", 0, 0) and phases[3] == ("episode", 0, 0)
        assert phases[4] == ("reset", 0, 1) and phases[5] == ("reset", 0, 1)
        assert phases[6] == ("episode", 1, 1)
    finally:
        robot.config.episode_signal = "none"


def test_keyboard_keys_leave_lerobot_records_own_keys_alone(monkeypatch):
    """No teleop key may also be one of lerobot-record's keys (n/r/q letters: next, re-record, quit)."""
    from lerobot.utils import keyboard_input

    from lerobot_ccvla_sim.teleop_backends import KeyboardBackend

    seen = {}
    monkeypatch.setattr(
        keyboard_input, "create_key_listener", lambda on_key, **kw: seen.setdefault("cb", on_key)
    )
    monkeypatch.setattr(keyboard_input, "is_headless", lambda: False, raising=False)
    _, events = keyboard_input.init_keyboard_listener()
    assert "cb" in seen, "lerobot's listener factory changed: update this test"
    before = dict(events)
    seen["cb"]("r")
    assert events != before, "lerobot no longer reacts to 'r': the check below would pass vacuously"
    events.update(before)
    for key in [*KeyboardBackend._AXES, "c", "v"]:
        seen["cb"](key)
        assert events == before, f"teleop key {key!r} is also a lerobot-record key"
