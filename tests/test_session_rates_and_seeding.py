"""Review fixes of the 500 Hz session: exact time base for any fps, reproducible F/T noise, independent random
streams, and the rate contract shared by dataset, policy and env."""

import json

import numpy as np
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import make_task


@pytest.mark.parametrize("fps", [30, 15, 7])
def test_fps_that_does_not_divide_500hz_keeps_the_dataset_time_base(fps):
    s = SimSession(make_task("wb_base"), SessionConfig(fps=fps, render=False))
    s.reset(np.random.default_rng(0))
    hold = s.hold_action()
    for k in range(1, 2 * fps + 1):
        s.apply_action(hold)
        assert abs(s.sim.time - k / fps) <= 0.5 * s.dt + 1e-9  # within half a tick of frame k's timestamp
    assert s.sim.time == pytest.approx(2.0, abs=1e-9)  # no drift: 2 s of actions are exactly 2 s of sim
    s.close()


def _noisy_wrenches(env, seed: int, n: int = 5) -> np.ndarray:
    env.reset(seed=seed)
    out = []
    for _ in range(n):
        obs, *_ = env.step(env.unwrapped.session.hold_action())
        out.append(obs["agent_pos"][7:13])
    return np.array(out)


def test_ft_noise_is_reseeded_by_env_reset():
    from lerobot_ccvla_sim.env import CCVLASimEnv

    env = CCVLASimEnv("wb_base", render_mode=None, ft_noise_std=0.5)
    env.session.config.render = False
    a = _noisy_wrenches(env, 7)
    _noisy_wrenches(env, 8)
    b = _noisy_wrenches(env, 7)
    np.testing.assert_array_equal(a, b)  # same seed, same noise, whatever ran in between
    other = CCVLASimEnv("wb_base", render_mode=None, ft_noise_std=0.5)
    other.session.config.render = False
    c = _noisy_wrenches(other, 8)
    assert not np.allclose(a, c)  # another seed (e.g. another vector-env worker): other noise
    env.close()
    other.close()


def test_scene_operator_and_sensor_streams_are_independent():
    s = SimSession(make_task("wb_base"), SessionConfig(render=False))
    seed = 11
    s.reset(np.random.default_rng(seed))
    scene_first = np.random.default_rng(seed).random(4)  # what a scene generator built from the seed draws
    op_first = s.operator_rng.random(4)
    assert not np.allclose(op_first, scene_first)
    s.reset(np.random.default_rng(seed))
    np.testing.assert_array_equal(s.operator_rng.random(4), op_first)  # reproducible from the seed
    s.close()


def test_robot_teleop_operator_stream_is_not_the_scene_stream():
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", image_size=32, episode_signal="none"))
    robot.connect()
    try:
        scene = robot.episode_rng(robot.episode_index).random(4)
        assert not np.allclose(robot.session.operator_rng.random(4), scene)
    finally:
        robot.disconnect()


def test_env_uses_the_configured_history_period():
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    cfg = CCVLASimEnvConfig(task="wb_base", history_period_s=0.05)
    assert cfg.gym_kwargs["history_period_s"] == 0.05
    from lerobot_ccvla_sim.env import CCVLASimEnv

    env = CCVLASimEnv("wb_base", render_mode=None, history_period_s=0.05)
    assert env.session.config.history_period_s == 0.05
    assert env.session._ticks_per_block == 25
    env.close()


def _checkpoint(tmp_path, **rates) -> str:
    d = tmp_path / "pretrained_model"
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"type": "ccvla", **rates}))
    return str(d)


def test_env_refuses_a_policy_trained_at_other_rates(tmp_path, monkeypatch):
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    path = _checkpoint(tmp_path, dataset_fps=10, history_len=10, history_period_s=0.1)
    monkeypatch.setattr("sys.argv", ["lerobot-eval", f"--policy.path={path}", "--env.type=ccvla_sim"])
    CCVLASimEnvConfig(task="wb_base")  # the same rates: fine
    with pytest.raises(ValueError, match=r"fps=10 .*--env.fps=10"):
        CCVLASimEnvConfig(task="wb_base", fps=20)
    with pytest.raises(ValueError, match=r"--env.history_period_s=0.1"):
        CCVLASimEnvConfig(task="wb_base", history_period_s=0.2)


def test_policy_config_takes_the_rates_from_the_dataset_and_rejects_a_clash():
    cfg = CCVLAConfig(model_size="tiny")
    info = schema.rate_contract(10, 10, 0.1)
    cfg.set_dataset_rates(10, info)
    assert (cfg.dataset_fps, cfg.history_period_s) == (10, 0.1)
    clash = CCVLAConfig(model_size="tiny", history_period_s=0.2)
    with pytest.raises(ValueError, match="history_period_s: dataset 0.1 vs policy 0.2"):
        clash.set_dataset_rates(10, info)


def test_robot_writes_the_rate_contract_and_refuses_a_resume_at_other_rates(tmp_path):
    from types import SimpleNamespace

    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", history_period_s=0.05))
    ds = SimpleNamespace(root=tmp_path)  # what the robot reads of a LeRobotDataset
    robot.write_rate_contract(ds)
    assert schema.read_rate_contract(tmp_path)["history_period_s"] == 0.05
    other = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", history_period_s=0.1))
    with pytest.raises(ValueError, match="history_period_s"):
        other.write_rate_contract(ds)


def test_policy_reads_the_contract_from_the_training_dataset(tmp_path):
    from types import SimpleNamespace

    from policy_data import tiny_policy

    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    schema.write_rate_contract(tmp_path, schema.rate_contract(10, 10, 0.1))
    cfg = tiny_policy()[0].config
    assert cfg.dataset_fps is None and cfg.history_period_s is None
    CCVLAPolicy(cfg, dataset_meta=SimpleNamespace(fps=10, root=tmp_path))  # what lerobot's make_policy passes
    assert (cfg.dataset_fps, cfg.history_period_s) == (10, 0.1)
