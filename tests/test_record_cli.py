"""The real ``lerobot-record`` / ``lerobot-replay`` CLIs with ``ccvla_ur5e_sim`` + ``ccvla_shared_teleop``
(scripted).

Headless and offline: two short WB episodes at 10 fps with 32² video cameras, then the dataset is loaded with
``LeRobotDataset`` (pyav) and checked against the schema; ``--resume`` appends an episode without touching the
finished ones; ``lerobot-replay`` replays one episode through VG-ACC.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_ccvla import schema

BIN = Path(sys.executable).parent
REPO = "local/ccvla_cli_test"
FPS = 10
EPISODE_S = 4


def _env(tmp: Path) -> dict[str, str]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf"), "MUJOCO_GL": "egl"}
    import lerobot_ccvla_sim

    if not hasattr(lerobot_ccvla_sim, "CCVLAUR5eSim"):  # the package root does not export the devices (yet)
        shim = tmp / "shim"
        shim.mkdir(exist_ok=True)
        (shim / "sitecustomize.py").write_text(
            "import lerobot_ccvla_sim\n"
            "from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig\n"
            "from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig\n"
            "for c in (CCVLAUR5eSim, CCVLAUR5eSimConfig, CCVLASharedTeleop, CCVLASharedTeleopConfig):\n"
            "    setattr(lerobot_ccvla_sim, c.__name__, c)\n"
        )
        env["PYTHONPATH"] = os.pathsep.join([str(shim), env.get("PYTHONPATH", "")])
    return env


def _record(tmp: Path, root: Path, num_episodes: int, resume: bool = False) -> subprocess.CompletedProcess:
    cmd = [
        str(BIN / "lerobot-record"),
        "--robot.type=ccvla_ur5e_sim",
        "--robot.task=wb_base",
        "--robot.image_size=32",
        f"--robot.fps={FPS}",
        "--teleop.type=ccvla_shared_teleop",
        "--teleop.backend=scripted",
        f"--dataset.repo_id={REPO}",
        f"--dataset.root={root}",
        "--dataset.single_task=wipe the whiteboard",
        f"--dataset.fps={FPS}",
        f"--dataset.num_episodes={num_episodes}",
        f"--dataset.episode_time_s={EPISODE_S}",
        "--dataset.reset_time_s=1",
        "--dataset.push_to_hub=false",
        "--dataset.no_stamp=true",
        "--display_data=false",
        "--play_sounds=false",
        f"--resume={str(resume).lower()}",
    ]
    return subprocess.run(cmd, env=_env(tmp), capture_output=True, text=True, timeout=400)


def _frames(root: Path):
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    cols = ds.hf_dataset.with_format("numpy")
    return (
        ds,
        np.stack(cols["observation.state"]),
        np.stack(cols["action"]),
        np.asarray(cols["episode_index"]),
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("record")
    root = tmp / "ds"
    proc = _record(tmp, root, num_episodes=2)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return tmp, root, proc


def test_record_writes_the_schema_dataset(recorded):
    _, root, proc = recorded
    ds, state, action, ep = _frames(root)
    assert ds.num_episodes == 2 and ds.fps == FPS
    assert ds.meta.robot_type == "ccvla_ur5e_sim"
    assert list(ds.features["observation.state"]["names"]) == list(
        schema.state_names(schema.DEFAULT_HISTORY_LEN)
    )
    assert list(ds.features["action"]["names"]) == list(schema.ACTION_NAMES)
    # the rate contract (fps, history length and period) is stored with the dataset for training and eval
    assert schema.read_rate_contract(root) == schema.rate_contract(
        FPS, schema.DEFAULT_HISTORY_LEN, schema.DEFAULT_HISTORY_PERIOD_S
    )
    for cam in schema.CAMERA_NAMES:
        ft = ds.features[f"observation.images.{cam}"]
        assert ft["dtype"] == "video" and tuple(ft["shape"]) == (32, 32, 3)
        assert tuple(ds[0][f"observation.images.{cam}"].shape) == (3, 32, 32)
    n = np.bincount(ep)
    # a loaded CI machine records fewer frames (lerobot paces by wall clock), never more than fps·T
    assert np.all(n <= FPS * EPISODE_S) and np.all(n >= 0.5 * FPS * EPISODE_S), n
    assert "reset phase, fresh scene 1 loaded" in proc.stderr
    # the two episodes are different randomised scenes (different ink layouts → different wiping paths)
    e0, e1 = state[ep == 0, :2], state[ep == 1, :2]
    m = min(len(e0), len(e1))
    assert np.abs(e0[:m] - e1[:m]).max() > 1e-3


def test_wrench_history_is_consistent_with_the_wrench_stream(recorded):
    _, root, _ = recorded
    _, state, action, ep = _frames(root)
    names = list(schema.state_names(schema.DEFAULT_HISTORY_LEN))
    fz = state[:, names.index("wrench.fz")]
    hist = state[:, len(schema.PROPRIO_NAMES) :].reshape(len(state), schema.DEFAULT_HISTORY_LEN, 6)
    same = ep[1:] == ep[:-1]
    assert fz.max() > 20.0, "the recorded episodes should reach the 40 N wiping contact"
    # fps 10 and period 0.1 s: one new block per frame, older entries shift by one
    np.testing.assert_allclose(hist[1:, :-1][same], hist[:-1, 1:][same], atol=1e-6)
    # the newest block (mean of the 500 Hz wrench over the last 0.1 s) ≈ the mean of the filtered wrench over
    # that period, approximated by the trapezoid of its two endpoint samples
    err = np.abs(hist[1:, -1, 2] - 0.5 * (fz[1:] + fz[:-1]))[same]
    assert np.median(err) < 0.5 and err.max() < 6.0, (np.median(err), err.max())
    # the action label is the demonstrated contact: pose reached and wrench measured at the end of the tick
    np.testing.assert_allclose(action[:-1, 9][same], fz[1:][same], atol=1e-4)
    np.testing.assert_allclose(action[:-1, :3][same], state[1:, :3][same], atol=1e-5)


def test_resume_keeps_finished_episodes_and_replay_cli_runs(recorded):
    tmp, root, _ = recorded
    _, state0, _, ep0 = _frames(root)
    proc = _record(tmp, root, num_episodes=1, resume=True)
    assert proc.returncode == 0, proc.stderr[-4000:]
    ds, state, _, ep = _frames(root)
    assert ds.num_episodes == 3
    np.testing.assert_array_equal(state[ep < 2], state0)  # the finished episodes are untouched
    # the resumed episode got scene 2 (the robot follows the dataset's episode index), not scene 0 again
    e0, e2 = state[ep == 0, :2], state[ep == 2, :2]
    m = min(len(e0), len(e2))
    assert np.abs(e0[:m] - e2[:m]).max() > 1e-3

    replay = subprocess.run(
        [
            str(BIN / "lerobot-replay"),
            "--robot.type=ccvla_ur5e_sim",
            "--robot.task=wb_base",
            "--robot.image_size=32",
            "--robot.episode_index=1",
            f"--dataset.repo_id={REPO}",
            f"--dataset.root={root}",
            "--dataset.episode=1",
            f"--dataset.fps={FPS}",
            "--play_sounds=false",
        ],
        env=_env(tmp),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert replay.returncode == 0, replay.stderr[-4000:]
    assert "PROTECTIVE STOP" not in replay.stderr
