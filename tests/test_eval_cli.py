"""The real ``lerobot-eval`` CLI on every task with a small randomly initialised CC-VLA saved to disk."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from policy_data import tiny_policy

from lerobot_ccvla_sim.tasks import available_tasks

CLI = Path(sys.executable).parent / "lerobot-eval"
TASK_KEYS = {
    "wb": {"force_tracking_error", "wiped_fraction"},
    "pb": {"latched"},
    "pi": {"insertion_depth"},
    "ow": {"window_angle", "phase", "ow1_success", "ow2_success"},
}


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("policy")
    policy, pre, post = tiny_policy(image_size=32, chunk=4)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


@pytest.mark.parametrize("task", available_tasks())
def test_lerobot_eval_runs_one_episode_and_exports_metrics(task, policy_dir, tmp_path):
    out = tmp_path / "eval"
    metrics = tmp_path / "metrics.jsonl"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    cmd = [
        str(CLI),
        f"--policy.path={policy_dir}",
        "--policy.device=cpu",
        "--env.type=ccvla_sim",
        f"--env.task={task}",
        "--env.episode_length=3",
        "--env.image_size=32",
        f"--env.metrics_path={metrics}",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert info["overall"]["pc_success"] == 0.0  # three random steps cannot solve a task
    rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    assert len(rows) == 1, rows
    row = rows[0]
    assert row["task"] == task and row["episode_steps"] == 3.0
    assert {"success", "protective_stop", "peak_force", "max_filtered_force"} <= set(row)
    assert TASK_KEYS[task.split("_")[0]] <= set(row), row
