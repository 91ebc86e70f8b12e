"""``ccvla-rollout`` on the sim robot: the policy runs asynchronously under the wall-clock-paced loop, the
per-chunk latency is logged, and a crashing policy leads to a safe hold (no stop, no NaN) while the episode
runs to its end."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from policy_data import tiny_policy

TASK = "press the red emergency stop button until it clicks, then pull back"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt")
    policy, pre, post = tiny_policy(10, image_size=16, chunk=8, stage=2)
    for part in (policy, pre, post):
        part.save_pretrained(out)
    return out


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
