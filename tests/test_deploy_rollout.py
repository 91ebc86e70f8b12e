"""``ccvla-rollout`` on the sim robot: the policy runs asynchronously under the wall-clock-paced loop, the
per-chunk latency is logged, and a crashing policy leads to a safe hold (no stop, no NaN) while the episode
runs to its end."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

TASK = "press the red emergency stop button until it clicks, then pull back"


@pytest.fixture(scope="module")
def checkpoint(trained_ccvla):
    return trained_ccvla  # lerobot-train's checkpoint: chunk 8, n_action_steps 4


def _rollout(tmp_path, checkpoint, *extra: str) -> tuple[int, str, list[dict]]:
    log = tmp_path / "rollout.jsonl"
    cmd = [sys.executable, "-m", "lerobot_ccvla.deploy.rollout", "--robot.type=ccvla_ur5e_sim",
           "--robot.task=pb_base", "--robot.image_size=32", f"--policy.path={checkpoint}",
           f"--task={TASK}", "--episodes=1", "--episode_time_s=2.0", f"--log_path={log}", *extra]  # fmt: skip
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    rows = [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []
    return proc.returncode, proc.stdout + proc.stderr, rows


def test_rollout_runs_the_policy_asynchronously_and_logs_latency(tmp_path, checkpoint):
    rc, log, rows = _rollout(tmp_path, checkpoint, "--extra_delay_s=0.3")
    assert rc == 0, log[-3000:]
    (row,) = rows
    assert row["steps"] == 20 and row["policy_errors"] == 0  # 2 s at 10 fps, no early end (untrained)
    # 8-step chunks at >= 0.3 s: a request every few steps, each answered no sooner than the added delay
    assert row["chunks"] >= 3 and 0.3 <= row["latency_s_median"] < 2.0
    assert row["starved_steps"] >= 3  # the first chunk cannot arrive before 0.3 s: the start pose is held
    assert row["protective_stop"] is False


def test_a_crashing_policy_is_held_safely_to_the_end_of_the_episode(tmp_path, checkpoint):
    rc, log, rows = _rollout(tmp_path, checkpoint, "--fail_after_steps=6")
    assert rc == 0, log[-3000:]
    (row,) = rows
    assert row["steps"] == 20 and row["policy_errors"] >= 1
    assert "policy crashed (--fail_after_steps=6)" in row["first_error"]
    # the last good chunk came from an observation before step 6 and plans 8 steps: steps 13-19 at least are
    # held (pose kept, the wrench ramped out), and nothing trips
    assert row["starved_steps"] >= 7 and row["protective_stop"] is False


def test_rollout_seed_loads_the_scene_lerobot_eval_gives_that_seed():
    """``--seed=S``: the rollout's episode k is the gym env's ``reset(seed=S + k)`` (lerobot-eval's episode
    k), hidden physics included, so a rollout and an eval run the same episodes."""
    import numpy as np

    from lerobot_ccvla_sim.env import CCVLASimEnv
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    env = CCVLASimEnv("pb_base", image_size=16, physics_variation="hidden")
    robot = CCVLAUR5eSim(
        CCVLAUR5eSimConfig(task="pb_base", image_size=16, episode_signal="none", physics_variation="hidden")
    )
    robot.connect()
    try:
        hidden = []
        for seed in (1000, 1001):
            obs, _ = env.reset(seed=seed)
            robot.reset_scene(7, eval_seed=seed)
            r = robot.get_observation()
            state = np.array([r[n] for n in env.state_names])
            np.testing.assert_allclose(state, obs["agent_pos"], atol=1e-6)
            for cam in ("front", "wrist"):
                np.testing.assert_array_equal(r[cam], obs["pixels"][cam])
            mine = robot.session.task.hidden_parameters()
            assert mine == {
                k[len("hidden.") :]: v for k, v in env.episode_metrics().items() if k.startswith("hidden.")
            }
            hidden.append(mine)
        assert hidden[0] != hidden[1]  # the seed matters: two seeds, two scenes
    finally:
        robot.disconnect()
        env.close()


def test_rollout_records_a_lerobot_dataset(tmp_path, checkpoint):
    """``--dataset.*``: one frame per control step (the observation read, the action sent), lerobot-record's
    features, fps and task string."""
    import numpy as np
    from lerobot.datasets import LeRobotDataset

    from lerobot_ccvla_sim.demo_recorder import dataset_features, feature_signature
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig

    root = tmp_path / "rollouts"
    rc, log, rows = _rollout(tmp_path, checkpoint, "--episodes=2", "--episode_time_s=1.0",
                             "--dataset.repo_id=local/pb_rollouts", f"--dataset.root={root}",
                             "--dataset.video=false")  # fmt: skip
    assert rc == 0, log[-3000:]
    assert [r["steps"] for r in rows] == [10, 10]
    ds = LeRobotDataset("local/pb_rollouts", root=root)
    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="pb_base", image_size=32, episode_signal="none"))
    assert feature_signature(ds.meta.features) == feature_signature(dataset_features(robot, use_videos=False))
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == 20 and ds.fps == 10
    assert ds.meta.robot_type == "ccvla_ur5e_sim" and list(ds.meta.tasks.index) == [TASK]
    first = ds[0]
    state, action = first["observation.state"].numpy(), first["action"].numpy()
    # step 0 comes before any chunk: the loop holds the measured pose and gripper with no feed-forward
    np.testing.assert_allclose(action[:7], state[:7], atol=1e-6)
    np.testing.assert_array_equal(action[7:], 0.0)
    assert np.all(np.isfinite(ds.hf_dataset["action"]))


def test_an_answer_from_the_last_episode_is_never_used_in_the_next():
    import time

    import numpy as np

    from lerobot_ccvla.deploy.policy_worker import LocalPolicyWorker

    class SlowRunner:
        n_action_steps = 4

        def infer(self, frame, task):
            time.sleep(0.3)
            return np.full((4, 13), frame["k"], dtype=float)

    worker = LocalPolicyWorker(SlowRunner(), TASK)
    try:
        worker.submit({"k": 1.0}, obs_step=9)  # episode 0's request, still in flight when episode 1 starts
        worker.new_episode()
        worker.submit({"k": 2.0}, obs_step=0)
        got, deadline = [], time.monotonic() + 10
        while len(got) < 1 and time.monotonic() < deadline:
            r = worker.poll()
            if r is not None:
                got.append(r)
            time.sleep(0.01)
        time.sleep(0.1)
        assert worker.poll() is None
        (r,) = got
        assert r.obs_step == 0 and r.chunk[0, 0] == 2.0 and r.latency_s >= 0.3
    finally:
        worker.close()
