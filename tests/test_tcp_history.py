"""The TCP-position history: recorded by the session at each wrench-history block's end, named in the state,
refused where a checkpoint and an env disagree on it, and read by CC-VLA's history encoder as displacements
from the current TCP position (``--policy.tcp_history``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from policy_data import history_task, raw_batch, stats_from_arrays, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_TCP_HISTORY, OBS_WRENCH_HISTORY, CCVLAConfig
from lerobot_ccvla.policies.ccvla.processor_ccvla import CCVLASplitStateProcessorStep
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import make_task

torch.set_num_threads(2)
H, T = 10, 4


def test_state_names_put_the_tcp_history_after_the_wrench_history():
    names = schema.state_names(4, tcp_history=True)
    assert len(names) == 13 + 6 * 4 + 3 * 4
    assert names[: 13 + 24] == schema.state_names(4)
    assert names[-3:] == ("tcp_history.3.x", "tcp_history.3.y", "tcp_history.3.z")
    assert schema.has_tcp_history(names) and not schema.has_tcp_history(schema.state_names(4))
    idx = schema.tcp_history_indices(list(reversed(names)), 4)  # found by name, in any order
    assert [list(reversed(names))[i] for i in idx] == list(schema.tcp_history_names(4))
    with pytest.raises(ValueError, match=r"lacks 12 of the 12 .*--tcp-history"):
        schema.tcp_history_indices(schema.state_names(4), 4)


def test_session_records_the_tcp_position_at_the_end_of_each_block():
    """Two 0.05 s blocks per 0.1 s action: after each action the newest entry is the TCP position now and the
    entry two blocks older is the position after the previous action; the state carries them last."""
    cfg = SessionConfig(render=False, history_len=4, history_period_s=0.05, tcp_history=True)
    s = SimSession(make_task("wb_base"), cfg)
    s.reset(np.random.default_rng(3))
    assert s.state_names == schema.state_names(4, tcp_history=True)
    start = s.sim.tcp_pose()[0]
    np.testing.assert_array_equal(s.tcp_history(), np.tile(start, (4, 1)))  # reset fills it with the start
    action = s.hold_action()
    positions = []
    for _ in range(4):
        action = action.copy()
        action[0] += 0.004  # move 4 mm along x per action
        s.apply_action(action)
        positions.append(s.sim.tcp_pose()[0])
        hist = s.tcp_history()
        np.testing.assert_array_equal(hist[-1], positions[-1])
        if len(positions) > 1:
            np.testing.assert_array_equal(hist[-3], positions[-2])
        state = s.state_vector()
        np.testing.assert_allclose(state[-12:], hist.reshape(-1).astype(np.float32))
    assert positions[-1][0] - start[0] > 0.005  # the arm did move, so the entries differ
    assert not np.allclose(s.tcp_history()[0], s.tcp_history()[-1])
    s.close()
    plain = SimSession(make_task("wb_base"), SessionConfig(render=False, history_len=4))
    plain.reset(np.random.default_rng(3))
    assert plain.state_vector().shape == (13 + 24,)  # off by default: the state stays as recorded before
    plain.close()


def test_robot_and_env_declare_the_tcp_history_and_refuse_a_checkpoint_that_disagrees(tmp_path, monkeypatch):
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="pb_base", tcp_history=True, id="tcp"))
    assert tuple(robot.state_names) == schema.state_names(10, tcp_history=True)
    cfg = CCVLASimEnvConfig(task="pi_base", tcp_history=True)
    assert cfg.features["agent_pos"].shape == (13 + 90,) and cfg.gym_kwargs["tcp_history"] is True

    d = tmp_path / "pretrained_model"
    d.mkdir()
    names = list(schema.state_names(10, tcp_history=True))
    trained = {"type": "ccvla", "dataset_fps": 10, "history_len": 10, "history_period_s": 0.1}
    (d / "config.json").write_text(json.dumps({**trained, "state_feature_names": names}))
    monkeypatch.setattr("sys.argv", ["lerobot-eval", f"--policy.path={d}", "--env.type=ccvla_sim"])
    CCVLASimEnvConfig(task="pi_base", tcp_history=True)  # as trained: fine
    with pytest.raises(ValueError, match=r"with the TCP history .*--env.tcp_history=true"):
        CCVLASimEnvConfig(task="pi_base")
    (d / "config.json").write_text(json.dumps({"type": "ccvla", "state_feature_names": names[: 13 + 60]}))
    with pytest.raises(ValueError, match=r"without the TCP history .*--env.tcp_history=false"):
        CCVLASimEnvConfig(task="pi_base", tcp_history=True)


def test_config_needs_a_history_encoder_and_the_dataset_names():
    with pytest.raises(ValueError, match="history encoder"):
        CCVLAConfig(model_size="tiny", variant="pi0", tcp_history=True)
    with pytest.raises(ValueError, match="tcp_history_scale_m"):
        CCVLAConfig(model_size="tiny", tcp_history=True, tcp_history_scale_m=0.0)
    cfg = CCVLAConfig(model_size="tiny", tcp_history=True)
    assert cfg.history_channels == 9 and CCVLAConfig(model_size="tiny").history_channels == 6
    with pytest.raises(ValueError, match="--tcp-history"):
        cfg.check_state_names(list(schema.state_names(10)))
    cfg.check_state_names(list(schema.state_names(10, tcp_history=True)))


def _split_step(tcp: bool, scale: float = 0.005) -> tuple[CCVLASplitStateProcessorStep, np.ndarray]:
    d = history_task(16, H, T, 16, seed=5, tcp_history=True)
    names = list(schema.state_names(H, tcp_history=True))
    stats = stats_from_arrays(**{schema.STATE_KEY: d["state"]})
    step = CCVLASplitStateProcessorStep(
        state_names=names, history_len=H, stats=stats, tcp_history=tcp, tcp_history_scale_m=scale
    )
    return step, d["state"]


def test_split_state_writes_translation_invariant_displacements():
    step, state = _split_step(True)
    x = torch.tensor(state[:3])
    out = step.observation({schema.STATE_KEY: x})
    assert out[OBS_WRENCH_HISTORY].shape == (3, H, 6) and out[OBS_TCP_HISTORY].shape == (3, H, 3)
    past = x[:, 13 + 6 * H :].reshape(3, H, 3)
    expected = ((past - x[:, None, :3]) / 0.005).clamp(-10, 10)
    torch.testing.assert_close(out[OBS_TCP_HISTORY], expected)
    assert out[OBS_TCP_HISTORY][:, -1].abs().max() == 0  # the newest entry is where the tool is now
    assert out[OBS_TCP_HISTORY].abs().max() > 0.1  # the earlier ones are not
    moved = x.clone()
    moved[:, 0] += 0.2  # the whole scene 20 cm along x: the same motion
    moved[:, 13 + 6 * H :: 3] += 0.2
    torch.testing.assert_close(step.observation({schema.STATE_KEY: moved})[OBS_TCP_HISTORY], expected)
    far = x.clone()
    far[:, 13 + 6 * H] += 1.0  # 1 m away: clipped at 10 scales
    assert step.observation({schema.STATE_KEY: far})[OBS_TCP_HISTORY][:, 0, 0].eq(10.0).all()
    assert step.get_config()["tcp_history"] is True
    with pytest.raises(ValueError, match=r"expected 103 .*--env.tcp_history=true"):
        step.observation({schema.STATE_KEY: x[:, : 13 + 6 * H]})  # an env that records no TCP history
    off, _ = _split_step(False)
    assert OBS_TCP_HISTORY not in off.observation({schema.STATE_KEY: x})  # off: the key is not written


def test_policy_history_encoder_reads_the_tcp_history():
    """After one training step, CC-VLA with --policy.tcp_history changes its chunk when only the TCP history
    changes; the same policy without the flag, on the same states, does not."""
    data = history_task(8, H, T, 16, seed=0, tcp_history=True)
    outcomes = {}
    for tcp in (True, False):
        policy, pre, _ = tiny_policy(H, chunk=T, variant="ccvla", stage=2, tcp_history=tcp, tcp_names=True)
        assert policy.model.force_history_encoder.in_channels == (9 if tcp else 6)
        opt = torch.optim.SGD(policy.get_optim_params(), lr=0.5)
        torch.manual_seed(0)
        loss, _ = policy.forward(pre(raw_batch(data, range(8))))
        loss.backward()
        opt.step()
        raw = raw_batch(data, range(2))
        other = dict(raw, **{schema.STATE_KEY: raw[schema.STATE_KEY].clone()})
        other[schema.STATE_KEY][:, 13 + 6 * H : -3] += 0.004  # every earlier position 4 mm off
        noise = torch.randn(2, T, policy.config.max_action_dim)
        base = policy.predict_action_chunk(pre(raw), noise=noise)
        outcomes[tcp] = not torch.equal(base, policy.predict_action_chunk(pre(other), noise=noise))
        if tcp:
            batch = pre(raw)
            del batch[OBS_TCP_HISTORY]
            with pytest.raises(ValueError, match="needs 'observation.tcp_history'"):
                policy.predict_action_chunk(batch, noise=noise)
    assert outcomes == {True: True, False: False}


def test_force_matters_passes_the_tcp_history_to_every_step(tmp_path):
    from lerobot_ccvla_sim.experiments import force_matters

    r = force_matters.Recipe(tcp_history=True)
    steps = force_matters.build_plan(tmp_path, ["pi"], ["ccvla", "pi0"], r, 50, 1000)
    by_name = {s.name: s.cmd for s in steps}
    assert "--tcp-history" in by_name["demos/pi"]
    assert "--policy.tcp_history=true" in by_name["train/pi/ccvla_stage2"]
    assert "--policy.tcp_history=true" not in by_name["train/pi/pi0"]  # π0 has no history encoder
    evals = [cmd for name, cmd in by_name.items() if name.startswith("eval/")]
    assert evals and all("--env.tcp_history=true" in cmd for cmd in evals)
    plain = force_matters.build_plan(tmp_path, ["pi"], ["ccvla"], force_matters.Recipe(), 50, 1000)
    assert not any("tcp" in arg for s in plain for arg in s.cmd)  # off: the commands stay as before
