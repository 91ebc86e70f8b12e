"""Fault injection, part 2 (issue 13): bad files and names fail with one clear error that names the problem
and the fix, through ``CCVLAPolicy.from_pretrained``, ``lerobot-eval``'s env config, the robot and teleop
configs and the demo generator; and F/T faults injected into a real ``lerobot-record`` run leave no NaN/Inf
nor implausible value in the dataset it writes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from policy_data import tiny_policy

from lerobot_ccvla import schema

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A tiny ccvla checkpoint (config, weights, processors) as lerobot-train saves it."""
    out = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    policy, pre, post = tiny_policy(image_size=16, chunk=4)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def _copy_with_weights(ckpt: Path, dst: Path, data: bytes) -> Path:
    shutil.copytree(ckpt, dst)
    (dst / "model.safetensors").write_bytes(data)
    return dst


# ----------------------------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage", "header_only"])
def test_corrupt_weights_fail_with_one_clear_error(ckpt, tmp_path, damage):
    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    good = (ckpt / "model.safetensors").read_bytes()
    header = 8 + int.from_bytes(good[:8], "little")
    data = {
        "truncated": good[: len(good) // 2],
        "empty": b"",
        "garbage": b"\x00" * 64,
        "header_only": good[:header],
    }[damage]
    bad = _copy_with_weights(ckpt, tmp_path / damage, data)
    with pytest.raises(OSError, match=r"model\.safetensors is not a readable safetensors file") as err:
        CCVLAPolicy.from_pretrained(bad)
    msg = str(err.value)
    assert str(bad) in msg and "truncated or corrupt" in msg and "Save or copy it again" in msg
    (bad / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="refusing to continue with random weights"):
        CCVLAPolicy.from_pretrained(bad)


def test_weights_of_another_variant_fail_with_the_mismatch_and_the_fix(ckpt, tmp_path):
    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    other = tmp_path / "forcevla"
    tiny_policy(image_size=16, chunk=4, variant="forcevla")[0].save_pretrained(other)
    mixed = _copy_with_weights(ckpt, tmp_path / "mixed", (other / "model.safetensors").read_bytes())
    with pytest.raises(RuntimeError, match="checkpoint does not match the ccvla config") as err:
        CCVLAPolicy.from_pretrained(mixed)
    msg = str(err.value)
    assert "unexpected: model.forcevla_fusion." in msg and "--policy.init_from" in msg


def test_lerobot_eval_refuses_a_checkpoint_of_another_state_size(ckpt, monkeypatch):
    """The env of ``lerobot-eval --policy.path=...`` checks the checkpoint's history length (state size
    13 + 6h) before anything runs, and names the flag that fixes it."""
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    monkeypatch.setattr("sys.argv", ["lerobot-eval", f"--policy.path={ckpt}", "--env.type=ccvla_sim"])
    with pytest.raises(
        ValueError, match=r"history_len=10 but the env runs history_len=4; .*--env\.history_len=10"
    ):
        CCVLASimEnvConfig(task="pb_base", history_len=4)


def test_lerobot_eval_cli_with_a_truncated_checkpoint_exits_with_the_clear_error(ckpt, tmp_path):
    good = (ckpt / "model.safetensors").read_bytes()
    bad = _copy_with_weights(ckpt, tmp_path / "pretrained_model", good[: len(good) // 3])
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    cmd = [str(BIN / "lerobot-eval"), f"--policy.path={bad}", "--policy.device=cpu", "--env.type=ccvla_sim",
           "--env.task=pb_base", "--env.episode_length=2", "--env.image_size=16", "--eval.n_episodes=1",
           "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "model.safetensors is not a readable safetensors file" in proc.stderr, proc.stderr[-3000:]
    assert not (tmp_path / "eval" / "eval_info.json").exists()


# ------------------------------------------------------------------------------------------------ names
def test_unknown_task_lists_the_known_ones_at_every_entry_point(capsys, tmp_path):
    from lerobot_ccvla_sim.env import CCVLASimEnv
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig
    from lerobot_ccvla_sim.experts import make_expert
    from lerobot_ccvla_sim.generate_demos import main
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig

    known = "pb_base"
    for build in (
        lambda: CCVLASimEnv("wipe_table"),
        lambda: CCVLASimEnvConfig(task="wipe_table"),
        lambda: CCVLAUR5eSimConfig(task="wipe_table"),
        lambda: make_expert("wipe_table"),
    ):
        with pytest.raises(ValueError, match=f"Unknown CC-VLA task 'wipe_table'. Known tasks: .*{known}"):
            build()
    assert (
        main(
            ["--task", "wipe_table", "--num-episodes", "1", "--root", str(tmp_path / "d"), "--repo-id", "a/b"]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "unknown task 'wipe_table'" in err and known in err and "--task" in err
    assert not (tmp_path / "d").exists()


def test_unknown_controller_mode_teleop_backend_and_expert_list_the_choices(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    from lerobot_ccvla_sim.env import CCVLASimEnv
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig
    from lerobot_ccvla_sim.teleop_backends import BackendUnavailable, make_backend

    with pytest.raises(ValueError, match=r"mode='stiff' must be one of \('variable', 'fixed_low'"):
        CCVLASimEnv("pb_base", controller_mode="stiff")
    with pytest.raises(ValueError, match=r"backend='joystick' not in \('scripted', 'keyboard', 'gamepad'"):
        CCVLASharedTeleopConfig(backend="joystick")
    with pytest.raises(ValueError, match=r"unknown teleop backend 'joystick'; choose one of \('scripted'"):
        make_backend("joystick", k_adm=1000.0)
    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="pb_base", image_size=16, episode_signal="none"))
    robot.connect()
    teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(expert="no_such_module:NoExpert"))
    teleop.connect()
    try:
        robot.get_observation()
        fix = r"No module named 'no_such_module'.*--teleop\.expert=module:Class \(families: \['ow', 'pb'"
        with pytest.raises(BackendUnavailable, match=fix):
            teleop.get_action()
    finally:
        teleop.disconnect()
        robot.disconnect()


def test_unknown_tokenizer_model_size_and_variant_name_the_choices():
    from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
    from lerobot_ccvla.policies.ccvla.processor_ccvla import make_ccvla_pre_post_processors

    with pytest.raises(
        ValueError, match=r"needs tokenizer_name='builtin:byt5', got 'google/paligemma-3b-pt-224'"
    ):
        CCVLAConfig(model_size="tiny", tokenizer_name="google/paligemma-3b-pt-224")
    cfg = tiny_policy(image_size=16, chunk=4)[0].config
    cfg.tokenizer_name = "builtin:nope"
    with pytest.raises(
        ValueError, match=r"unknown builtin tokenizer 'builtin:nope'; known: \('builtin:byt5',\)"
    ):
        make_ccvla_pre_post_processors(cfg, dataset_stats=None)
    with pytest.raises(
        ValueError, match=r"model_size must be one of \('paper', 'small', 'cpu', 'tiny'\), got 'huge'"
    ):
        CCVLAConfig(model_size="huge")
    with pytest.raises(ValueError, match=r"variant must be one of \('ccvla', .*'pi0'\), got 'ccvla2'"):
        CCVLAConfig(variant="ccvla2")


def test_unknown_hub_tokenizer_names_itself():
    from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
    from lerobot_ccvla.policies.ccvla.processor_ccvla import make_ccvla_pre_post_processors

    with pytest.raises(ValueError, match="no-such-org/no-such-tokenizer") as err:
        make_ccvla_pre_post_processors(
            CCVLAConfig(model_size="small", tokenizer_name="no-such-org/no-such-tokenizer"),
            dataset_stats=None,
        )
    msg = str(err.value)
    assert "--policy.tokenizer_name='no-such-org/no-such-tokenizer'" in msg and "'builtin:byt5'" in msg
    assert "HF_HUB_OFFLINE is set" in msg  # the suite runs offline: say why a real name would fail too


# ------------------------------------------------------------------------------ lerobot-record + faults
SITECUSTOMIZE = """
import lerobot_ccvla_sim
from lerobot_ccvla_sim import session as _session

_reset = _session.SimSession.reset


def _reset_with_faults(self, rng):  # every scene of the recording gets the same F/T faults
    _reset(self, rng)
    self.inject_ft_fault("nan", 0.301, 0.1)
    self.inject_ft_fault("spike", 0.601, 0.05, offset=(0.0, 0.0, 2000.0, 0.0, 0.0, 0.0))
    self.inject_ft_fault("freeze", 0.901, 0.2)
    self.inject_ft_fault("noise", 1.301, 0.2, std=400.0)


_session.SimSession.reset = _reset_with_faults
"""


def test_lerobot_record_with_ft_faults_writes_no_bad_value(tmp_path):
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(SITECUSTOMIZE)
    path = os.pathsep.join([str(shim), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf"), "MUJOCO_GL": "egl",
           "OMP_NUM_THREADS": "1", "PYTHONPATH": path}  # fmt: skip
    root = tmp_path / "ds"
    cmd = [str(BIN / "lerobot-record"), "--robot.type=ccvla_ur5e_sim", "--robot.task=pb_base",
           "--robot.image_size=16", "--robot.fps=10", "--teleop.type=ccvla_shared_teleop",
           "--teleop.backend=scripted", "--dataset.repo_id=local/ccvla_faults", f"--dataset.root={root}",
           "--dataset.single_task=press the button", "--dataset.fps=10", "--dataset.num_episodes=1",
           "--dataset.episode_time_s=2", "--dataset.reset_time_s=0", "--dataset.video=false",
           "--dataset.push_to_hub=false", "--display_data=false", "--play_sounds=false"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    log = proc.stdout + proc.stderr
    for kind in ("nonfinite_wrench", "implausible_wrench", "stale_wrench"):
        assert f": {kind}:" in log, log[-3000:]  # the robot logged each fault class
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("local/ccvla_faults", root=root)
    cols = ds.hf_dataset.with_format("numpy")
    state = np.stack(cols["observation.state"])
    action = np.stack(cols["action"])
    frames = np.asarray(cols["frame_index"])
    assert len(frames) >= 10 and np.array_equal(frames, np.arange(len(frames)))  # no frame dropped or doubled
    assert np.all(np.isfinite(state)) and np.all(np.isfinite(action))
    names = list(schema.state_names(schema.DEFAULT_HISTORY_LEN))
    wrench_cols = [i for i, n in enumerate(names) if n.split(".")[-1] in ("fx", "fy", "fz")]
    forces = state[:, wrench_cols].reshape(len(state), -1, 3)
    assert np.linalg.norm(forces, axis=2).max() <= 750.0  # no implausible reading recorded
    assert np.linalg.norm(action[:, 7:10], axis=1).max() <= 750.0
