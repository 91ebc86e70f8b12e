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


def _eval(
    policy_dir: Path, task: str, out: Path, metrics: Path, n_episodes: int = 1, batch_size: int = 1
) -> dict:
    """Run ``lerobot-eval`` (3-step episodes, 32² images); returns its ``eval_info.json``."""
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
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={batch_size}",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    return json.loads((out / "eval_info.json").read_text())


@pytest.mark.parametrize("task", available_tasks())
def test_lerobot_eval_runs_one_episode_and_exports_metrics(task, policy_dir, tmp_path):
    metrics = tmp_path / "metrics.jsonl"
    info = _eval(policy_dir, task, tmp_path / "eval", metrics)
    assert info["overall"]["n_episodes"] == 1
    assert info["overall"]["pc_success"] == 0.0  # three random steps cannot solve a task
    rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    assert len(rows) == 1, rows
    row = rows[0]
    assert row["task"] == task and row["episode_steps"] == 3.0
    assert {"success", "protective_stop", "peak_force", "max_filtered_force"} <= set(row)
    assert TASK_KEYS[task.split("_")[0]] <= set(row), row


def test_lerobot_eval_two_async_workers_keep_their_metrics_apart(policy_dir, tmp_path):
    """``--eval.batch_size=2`` runs an AsyncVectorEnv: lerobot probes each worker's env for ``task`` and
    ``task_description``, and both workers append to one metrics file, here shared by two tasks' runs."""
    metrics = tmp_path / "metrics.jsonl"
    tasks = ("pb_base", "wb_base")
    for task in tasks:
        info = _eval(policy_dir, task, tmp_path / f"eval_{task}", metrics, n_episodes=2, batch_size=2)
        assert info["overall"]["n_episodes"] == 2
    lines = metrics.read_text().splitlines()
    rows = [json.loads(line) for line in lines]  # every line is one whole row
    assert len(rows) == 4, lines
    for task in tasks:
        mine = [r for r in rows if r["task"] == task]
        assert len(mine) == 2, rows
        assert len({r["pid"] for r in mine}) == 2, "one row from each worker process"
        assert sorted(r["seed"] for r in mine) == [1000, 1001]  # lerobot-eval's episodes 0 and 1
        for row in mine:
            assert row["episode"] == 0 and row["episode_steps"] == 3.0
            assert {"success", "protective_stop", "peak_force", "max_filtered_force"} <= set(row)
            assert TASK_KEYS[task.split("_")[0]] <= set(row), row
