"""``python -m lerobot_ccvla_sim.generate_demos`` against the real ``lerobot-record`` on the same episodes.

Headless and offline: two short PB episodes at 10 fps with 32² video cameras, once through lerobot-record
(scripted shared teleop, ``--dataset.reset_time_s=0`` so every episode starts right after its scene reset,
as generated episodes do) and once through the generator with two worker processes. The datasets must have
the same features, fps, robot type and task strings (= the env's ``task_description``), and the same states
and actions frame by frame. Also: ``--resume`` appends the next scene without touching the finished
episodes, the episode ends a fixed hold after the operator is done, and bad input fails with a message
naming the fix.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_record_cli import BIN, _env  # the lerobot-record test's offline environment helper

from lerobot_ccvla import schema

TASK = "pb_base"
REPO = "local/ccvla_generate_test"
FPS = 10
EPISODE_S = 3
IMAGE = 32


def _description() -> str:
    from lerobot_ccvla_sim.env import CCVLASimEnv

    env = CCVLASimEnv(task=TASK, image_size=IMAGE)
    try:
        return env.task_description
    finally:
        env.close()


def _generate(tmp: Path, root: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "lerobot_ccvla_sim.generate_demos", "--task", TASK, "--root", str(root)]
    cmd += ["--repo-id", REPO, "--image-size", str(IMAGE), "--fps", str(FPS), "--no-progress", *args]
    return subprocess.run(cmd, env=_env(tmp), capture_output=True, text=True, timeout=300)


def _load(root: Path):
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    cols = ds.hf_dataset.with_format("numpy")
    ep = np.asarray(cols["episode_index"])
    state, action = np.stack(cols["observation.state"]), np.stack(cols["action"])
    return (
        ds,
        [state[ep == k] for k in range(ds.num_episodes)],
        [action[ep == k] for k in range(ds.num_episodes)],
    )


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("generate")
    description = _description()
    rec_root, gen_root = tmp / "record", tmp / "generate"
    rec = subprocess.run(
        [
            str(BIN / "lerobot-record"),
            "--robot.type=ccvla_ur5e_sim",
            f"--robot.task={TASK}",
            f"--robot.image_size={IMAGE}",
            f"--robot.fps={FPS}",
            "--teleop.type=ccvla_shared_teleop",
            "--teleop.backend=scripted",
            f"--dataset.repo_id={REPO}",
            f"--dataset.root={rec_root}",
            f"--dataset.single_task={description}",
            f"--dataset.fps={FPS}",
            "--dataset.num_episodes=2",
            f"--dataset.episode_time_s={EPISODE_S}",
            "--dataset.reset_time_s=0",
            "--dataset.push_to_hub=false",
            "--dataset.no_stamp=true",
            "--display_data=false",
            "--play_sounds=false",
        ],
        env=_env(tmp),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rec.returncode == 0, rec.stderr[-4000:]
    gen = _generate(tmp, gen_root, "--num-episodes", "2", "--max-episode-s", str(EPISODE_S), "--workers", "2")
    assert gen.returncode == 0, gen.stderr[-4000:]
    return tmp, rec_root, gen_root, description, gen


def test_generated_dataset_equals_lerobot_record_dataset(both):
    _, rec_root, gen_root, description, gen = both
    assert "2 episodes (scenes 0..1, seed 0)" in gen.stdout
    rec_ds, rec_state, rec_action = _load(rec_root)
    gen_ds, gen_state, gen_action = _load(gen_root)
    assert gen_ds.num_episodes == rec_ds.num_episodes == 2
    assert gen_ds.fps == rec_ds.fps == FPS
    assert gen_ds.meta.robot_type == rec_ds.meta.robot_type == "ccvla_ur5e_sim"
    assert gen_ds.features == rec_ds.features  # keys, dtypes, shapes, names, video info
    # all else lerobot (and the robot) put into info.json, except the frame count: a loaded machine makes
    # lerobot-record drop frames at the end of an episode
    rec_info, gen_info = (json.loads((r / "meta" / "info.json").read_text()) for r in (rec_root, gen_root))
    assert {k: v for k, v in gen_info.items() if k != "total_frames"} == {
        k: v for k, v in rec_info.items() if k != "total_frames"
    }
    # the rate contract (fps, history) travels with both datasets, through the generator's merge too
    assert schema.read_rate_contract(gen_root) == schema.read_rate_contract(rec_root) is not None
    assert list(gen_ds.features["observation.state"]["names"]) == list(schema.state_names())
    assert list(gen_ds.features["action"]["names"]) == list(schema.ACTION_NAMES)
    assert list(gen_ds.meta.tasks.index) == list(rec_ds.meta.tasks.index) == [description]
    assert gen_ds[0]["task"] == description
    for cam in schema.CAMERA_NAMES:
        key = f"observation.images.{cam}"
        assert gen_ds.features[key]["dtype"] == "video" and tuple(gen_ds[0][key].shape) == (3, IMAGE, IMAGE)
        np.testing.assert_allclose(gen_ds[0][key].numpy(), rec_ds[0][key].numpy(), atol=2 / 255)
    for k in range(2):
        # the generator's cap is lerobot-record's episode time; a loaded machine makes lerobot-record drop
        # frames at the end (wall-clock pacing), never shift them: frame i is sim time i/fps in both
        assert len(gen_state[k]) == FPS * EPISODE_S
        n = len(rec_state[k])
        assert n >= FPS * EPISODE_S // 2, n
        np.testing.assert_allclose(gen_state[k][:n], rec_state[k][:n], rtol=0, atol=1e-5)
        np.testing.assert_allclose(gen_action[k][:n], rec_action[k][:n], rtol=0, atol=1e-5)
    assert np.abs(gen_state[0][:, :3] - gen_state[1][:, :3]).max() > 1e-4  # two different scenes


def test_resume_appends_the_next_scene_and_keeps_finished_episodes(both):
    from lerobot_ccvla_sim.generate_demos import GenerateConfig, GenerationError, generate

    tmp, _, gen_root, _, _ = both
    _, before, _ = _load(gen_root)
    with pytest.raises(GenerationError, match="already exists: pass --resume"):
        generate(GenerateConfig(task=TASK, num_episodes=1, root=gen_root, repo_id=REPO, image_size=IMAGE))
    with pytest.raises(GenerationError, match="differs from this run.*image size"):
        generate(
            GenerateConfig(task=TASK, num_episodes=1, root=gen_root, repo_id=REPO, image_size=48, resume=True)
        )
    with pytest.raises(GenerationError, match="pass --seed 0"):
        generate(GenerateConfig(task=TASK, num_episodes=1, root=gen_root, repo_id=REPO, seed=7, resume=True))
    firm = "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert"
    with pytest.raises(GenerationError, match=r"expert the default \(drop --expert\)"):
        generate(
            GenerateConfig(task=TASK, num_episodes=1, root=gen_root, repo_id=REPO, resume=True, expert=firm)
        )
    proc = _generate(
        tmp, gen_root, "--num-episodes", "1", "--max-episode-s", "1", "--workers", "1", "--resume"
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    ds, after, _ = _load(gen_root)
    assert ds.num_episodes == 3 and len(after[2]) == FPS
    for k in range(2):
        np.testing.assert_array_equal(after[k], before[k])
    assert np.abs(after[2][:, :3] - after[0][:FPS, :3]).max() > 1e-4  # scene 2, not scene 0 again
    info = json.loads((gen_root / "meta" / "ccvla_generation.json").read_text())
    assert [e["episode_index"] for e in info["episodes"]] == [0, 1, 2] and info["seed"] == 0
    assert not list(gen_root.parent.glob(".generate.generating-*"))  # the temporary directory is gone


def test_episode_ends_a_fixed_hold_after_the_operator_is_done(tmp_path):
    from lerobot_ccvla_sim.generate_demos import EpisodeRecorder, GenerateConfig, validate

    cfg = validate(
        GenerateConfig(
            task=TASK, num_episodes=1, root=tmp_path / "x", repo_id=REPO, image_size=IMAGE, hold_s=0.3
        )
    )
    rec = EpisodeRecorder(cfg)
    try:
        ds = rec.create_dataset(tmp_path / "ds")
        res = rec.record(ds, 0)
        assert res.operator_done and res.done_frame is not None
        assert res.frames == res.done_frame + 1 + 3  # 0.3 s at 10 fps after the frame where it was done
        rec.max_ticks = 4
        short = rec.record(ds, 1)  # the cap ends an unfinished demonstration
        assert short.frames == 4 and not short.operator_done and short.done_frame is None
        ds.finalize()
    finally:
        rec.close()
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == res.frames + 4


def test_bad_input_names_the_fix(tmp_path, capsys):
    from lerobot_ccvla_sim.generate_demos import EVAL_SEED_START, main

    base = ["--num-episodes", "1", "--repo-id", REPO]
    assert main(["--task", "xy_base", "--root", str(tmp_path / "a"), *base]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'xy_base'" in err and "pb_base" in err and "--task" in err
    assert main(["--task", TASK, "--root", str(tmp_path / "a"), "--seed", str(EVAL_SEED_START), *base]) == 2
    err = capsys.readouterr().err
    assert "evaluation" in err and "Pick --seed in [0, 1000)" in err
    assert not (tmp_path / "a").exists()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "something").write_text("x")
    assert main(["--task", TASK, "--root", str(tmp_path / "b"), *base]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--resume" in err and "--overwrite" in err
    with pytest.raises(SystemExit):
        main(["--task", TASK, "--root", str(tmp_path / "b"), "--resume", "--overwrite", *base])
    assert (tmp_path / "b" / "something").read_text() == "x"


def test_expert_flag_records_the_named_expert_and_refuses_a_bad_one(tmp_path, capsys):
    from lerobot_ccvla_sim.experts.push_button import FIRM_PRESS_FORCE, FirmPushButtonExpert
    from lerobot_ccvla_sim.generate_demos import (
        EpisodeRecorder,
        GenerateConfig,
        check_expert,
        main,
        validate,
    )

    firm = "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert"
    assert check_expert(firm) is None
    assert "must be 'module:Class'" in check_expert("FirmPushButtonExpert")
    assert "cannot be imported" in check_expert("lerobot_ccvla_sim.experts.push_button:NoSuchExpert")
    assert "not a lerobot_ccvla_sim.experts.base.Expert" in check_expert("numpy:ndarray")
    args = ["--task", TASK, "--root", str(tmp_path / "a"), "--num-episodes", "1", "--repo-id", REPO]
    assert main([*args, "--expert", "numpy:ndarray"]) == 2
    assert "--expert 'numpy:ndarray'" in capsys.readouterr().err and not (tmp_path / "a").exists()

    cfg = validate(
        GenerateConfig(
            task=TASK,
            num_episodes=1,
            root=tmp_path / "x",
            repo_id=REPO,
            image_size=IMAGE,
            expert=firm,
        )
    )
    rec = EpisodeRecorder(cfg)
    try:
        ds = rec.create_dataset(tmp_path / "ds")
        res = rec.record(ds, 0)
        expert = rec.teleop.backend.expert
        ds.finalize()
    finally:
        rec.close()
    assert isinstance(expert, FirmPushButtonExpert) and res.success
    _, _, actions = _load(tmp_path / "ds")
    fz = actions[0][:, schema.ACTION_NAMES.index("wrench.fz")]
    # the wrench labels (the compensated contact force) climb from the seat's 12 N past 20 N within 0.3 s; the
    # default operator's ramp (<= 10 N/s) needs >= 0.7 s, and this nominal latch clicks at ≈ 23 N
    above_seat, above_20 = int(np.argmax(fz > 12.5)), int(np.argmax(fz > 20.0))
    assert fz.max() > 20.0 and 0 < above_20 - above_seat <= 3 and fz.max() <= FIRM_PRESS_FORCE + 1.0


def test_commanded_wrench_label_records_the_operators_demand_on_the_same_physics(tmp_path):
    from lerobot_ccvla_sim.generate_demos import EpisodeRecorder, GenerateConfig, validate
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleopConfig

    data = {}
    for label in ("measured", "commanded"):
        cfg = validate(
            GenerateConfig(task=TASK, num_episodes=1, root=tmp_path / label, repo_id=REPO, image_size=IMAGE,
                           wrench_label=label)
        )  # fmt: skip
        rec = EpisodeRecorder(cfg)
        try:
            ds = rec.create_dataset(tmp_path / f"ds_{label}")
            assert rec.record(ds, 0).success
            rate = rec.teleop.backend.expert._rate
            ds.finalize()
        finally:
            rec.close()
        _, states, actions = _load(tmp_path / f"ds_{label}")
        data[label] = (states[0], actions[0])
    (s_meas, a_meas), (s_cmd, a_cmd) = data["measured"], data["commanded"]
    np.testing.assert_array_equal(s_cmd, s_meas)  # the label changes what is written, not what happens
    np.testing.assert_array_equal(a_cmd[:, :7], a_meas[:, :7])  # actual pose and gripper labels unchanged
    fz = schema.ACTION_NAMES.index("wrench.fz")
    cmd, meas = a_cmd[:, fz], a_meas[:, fz]
    # the demand leads the touch: the seat commands force frames before the measured force rises
    first_cmd, first_meas = int(np.argmax(cmd > 2.5)), int(np.argmax(meas > 2.5))
    assert cmd[:first_cmd].max() == 0.0 and first_meas - first_cmd >= 2, (first_cmd, first_meas)
    # the push is the operator's ramp, exactly, and the release drops the demand to zero at once
    push = cmd[(cmd > 12.5) & (np.arange(len(cmd)) < int(np.argmax(cmd)) + 1)]
    np.testing.assert_allclose(np.diff(push), rate / FPS, atol=1e-3)
    peak = int(np.argmax(cmd))
    assert cmd[peak + 1] == 0.0 and meas[peak + 1] > 2.0
    with pytest.raises(ValueError, match="wrench_label='intent' not in"):
        CCVLASharedTeleopConfig(wrench_label="intent")
