"""End to end through lerobot's CLI: ``lerobot-train --policy.type=ccvla`` (stage I, then stage II
initialised from it) on a LeRobotDataset written by the test, then reload with ``from_pretrained``
and lerobot's ``make_pre_post_processors`` and predict 13-D chunks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from policy_data import checkpoint_processors, write_dataset

from lerobot_ccvla import schema

torch.set_num_threads(2)
CLI = Path(sys.executable).parent / "lerobot-train"
CHUNK = 8


def _train(dataset: Path, out: Path, *extra: str, steps: int = 3) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "2"}
    cmd = [
        str(CLI),
        "--policy.type=ccvla",
        "--policy.model_size=tiny",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--policy.chunk_size={CHUNK}",
        "--policy.n_action_steps=4",
        "--dataset.repo_id=local/ccvla_cli",
        f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav",
        f"--steps={steps}",
        "--batch_size=4",
        "--num_workers=0",
        f"--save_freq={steps}",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={out}",
        *extra,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    return log


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("data") / "ds", n_episodes=2, n_frames=16, image_size=32)


def test_train_stage1_then_stage2_and_reload(dataset, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import get_policy_class

    import lerobot_ccvla.policies.ccvla  # noqa: F401  (registers the config type, as lerobot's plugin discovery)

    log1 = _train(dataset, tmp_path / "stage1", "--policy.stage=1")
    assert "loss_wrench" in log1 and "expert_load_0" not in log1
    ckpt1 = tmp_path / "stage1" / "checkpoints" / "last" / "pretrained_model"
    log2 = _train(
        dataset,
        tmp_path / "stage2",
        "--policy.stage=2",
        f"--policy.init_from={ckpt1}",
        "--policy.freeze_vlm=true",
        steps=2,
    )
    assert "expert_load_0" in log2 and "moe_balance_loss" in log2 and "loss_gripper" in log2
    ckpt2 = tmp_path / "stage2" / "checkpoints" / "last" / "pretrained_model"

    cfg = PreTrainedConfig.from_pretrained(ckpt2)
    assert (cfg.type, cfg.stage, cfg.freeze_vlm, cfg.push_to_hub) == ("ccvla", 2, True, False)
    policy_cls = get_policy_class(cfg.type)
    policy = policy_cls.from_pretrained(ckpt2)  # strict: every key must match; init_from is not re-run
    assert policy.load_report.missing == [] and policy.model.force_history_encoder is not None
    pre, post = checkpoint_processors(ckpt2, cfg)
    ds = LeRobotDataset("local/ccvla_cli", root=dataset, video_backend="pyav")
    item = ds[5]
    obs = {k: v for k, v in item.items() if k.startswith("observation.")}
    obs["task"] = item["task"]
    batch = pre(obs)
    assert batch[schema.STATE_KEY].shape == (1, 13) and batch["observation.wrench_history"].shape == (
        1,
        10,
        6,
    )
    chunk = policy.predict_action_chunk(batch)
    actions = post(chunk)
    assert actions.shape == (1, CHUNK, schema.ACTION_DIM) and torch.isfinite(actions).all()
    policy.reset()
    assert policy.select_action(batch).shape == (1, schema.ACTION_DIM)


def test_train_stage2_with_gradient_checkpointing(dataset, tmp_path):
    """One real stage-II step with ``--policy.gradient_checkpointing=true`` (backward recomputes the MoE)."""
    log = _train(
        dataset, tmp_path / "gc", "--policy.stage=2", "--policy.gradient_checkpointing=true", steps=1
    )
    assert "expert_load_0" in log and "moe_balance_loss" in log
    assert (tmp_path / "gc" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
