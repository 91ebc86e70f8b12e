"""Multi-process training: ``accelerate launch`` of lerobot-train, 2 processes (DDP, gloo on CPU), ccvla
stage II (frozen VLM, sparse-MoE residual) initialised from a one-process stage-I run.

Checks that the run exits 0 with world size 2, that both ranks end with bit-identical weights (each rank
dumps its own final ``state_dict`` and the batch indices it trained on, so the check also shows that the
ranks saw different data: identical weights then come from DDP's gradient all-reduce, not from identical
inputs), that the logged MoE expert load is the mean of the ranks' own routing (lerobot reduces the policy's
logged scalars across ranks), that the checkpoint rank 0 writes is exactly what both ranks hold, that the
frozen VLM kept the stage-I weights while the trained modules moved, and that the checkpoint loads with
``CCVLAPolicy.from_pretrained`` and predicts.

Why ``--multi_gpu`` and not ``--cpu --num_processes 2``: accelerate 1.x's ``--cpu`` uses its single-process
launcher unless an MPI hostfile is given, so ``--cpu --num_processes 2`` silently trains *one* process.
``--multi_gpu`` starts the processes through torchrun; ``--policy.device=cpu`` makes lerobot build its
``Accelerator(cpu=True)``, i.e. DDP over gloo on the CPU, on machines with or without GPUs.

The launched script is this file (``__main__`` below): lerobot-train's own entry point
(``lerobot.scripts.lerobot_train.main``, what the ``lerobot-train`` console script runs), unchanged, plus
a probe that records per rank what the sync check needs.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

BIN = Path(sys.executable).parent
PROBE_ENV = "CCVLA_DDP_PROBE_DIR"
CHUNK = 4
STEPS = 3
BATCH = 2  # per process
VLM_PREFIX = "model.paligemma_with_expert.paligemma."


# ------------------------------------------------------------------------------ the launched script
def _run_lerobot_train_with_probe() -> None:
    """lerobot-train, recording per rank the batch indices it trains on and the MoE expert load of each step
    and, at ``end_training`` (every rank calls it after the last step and checkpoint), its final weights."""
    import accelerate
    import lerobot.scripts.lerobot_train as lerobot_train
    from safetensors.torch import save_file

    out = Path(os.environ[PROBE_ENV])
    seen: list[int] = []
    loads: list[list[float]] = []
    prepare, end_training, update_policy = (
        accelerate.Accelerator.prepare,
        accelerate.Accelerator.end_training,
        lerobot_train.update_policy,
    )

    def probed_prepare(self, *args, **kwargs):
        prepared = prepare(self, *args, **kwargs)
        self._ccvla_probe_model = prepared[0]  # the (DDP-wrapped) policy is prepare's first argument
        return prepared

    def probed_update_policy(tracker, policy, batch, *args, **kwargs):
        seen.extend(int(i) for i in batch["index"].reshape(-1).tolist())
        tracker, output = update_policy(tracker, policy, batch, *args, **kwargs)
        loads.append([v for k, v in output.items() if k.startswith("expert_load_")])
        return tracker, output

    def probed_end_training(self) -> None:
        import torch.distributed as dist

        model = self.unwrap_model(self._ccvla_probe_model)
        state = {k: v.detach().cpu().clone().contiguous() for k, v in model.state_dict().items()}
        rank = self.process_index
        save_file(state, str(out / f"rank{rank}.safetensors"))
        info = {
            "rank": rank,
            "world_size": self.num_processes,
            "backend": dist.get_backend() if dist.is_initialized() else None,
            "wrapper": type(self._ccvla_probe_model).__name__,
            "indices": seen,
            "expert_load": loads,
        }
        (out / f"rank{rank}.json").write_text(json.dumps(info))
        end_training(self)

    accelerate.Accelerator.prepare = probed_prepare
    accelerate.Accelerator.end_training = probed_end_training
    lerobot_train.update_policy = probed_update_policy  # train() looks it up in the module at call time
    lerobot_train.main()


if __name__ == "__main__":
    _run_lerobot_train_with_probe()
    sys.exit(0)


# ------------------------------------------------------------------------------------------- the test
def _env(**extra: str) -> dict[str, str]:
    # one thread per process: the two ranks share the CPU cores
    return {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1", **extra}


def _train_args(dataset: Path, out: Path, steps: int, *extra: str) -> list[str]:
    return [
        "--policy.type=ccvla",
        "--policy.model_size=tiny",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--policy.chunk_size={CHUNK}",
        f"--policy.n_action_steps={CHUNK}",
        "--policy.image_resolution=[16,16]",
        "--dataset.repo_id=local/ccvla_ddp",
        f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav",
        f"--steps={steps}",
        f"--batch_size={BATCH}",
        "--num_workers=0",
        f"--save_freq={steps}",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={out}",
        *extra,
    ]


def _run(cmd: list[str], env: dict[str, str]) -> str:
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{log[-6000:]}"
    return log


def test_accelerate_two_process_stage2_stays_in_sync_and_reloads(tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from policy_data import checkpoint_processors, write_dataset
    from safetensors.torch import load_file

    from lerobot_ccvla import schema
    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    dataset = write_dataset(tmp_path / "ds", n_episodes=2, n_frames=12, image_size=16, use_videos=False)
    # stage I: one process, one step; its checkpoint starts stage II
    _run([str(BIN / "lerobot-train"), *_train_args(dataset, tmp_path / "s1", 1, "--policy.stage=1")], _env())
    ckpt1 = tmp_path / "s1" / "checkpoints" / "last" / "pretrained_model"

    probe = tmp_path / "probe"
    probe.mkdir()
    launch = [
        str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1",
        "--mixed_precision=no", "--dynamo_backend=no", "--main_process_port=0", __file__,
    ]  # fmt: skip
    # stage2_trainable=expert (the default): VLM frozen. Seed 1: the ranks route differently at some steps.
    stage2 = ["--policy.stage=2", f"--policy.init_from={ckpt1}", "--seed=1"]
    log = _run(
        launch + _train_args(dataset, tmp_path / "s2", STEPS, *stage2), _env(**{PROBE_ENV: str(probe)})
    )

    # (a) a real 2-process DDP run over gloo, every step done
    assert f"Effective batch size: {BATCH} x 2 = {2 * BATCH}" in log, log[-4000:]
    assert f"step:{STEPS} " in log and "expert_load_0" in log and "moe_balance_loss" in log
    info = [json.loads((probe / f"rank{r}.json").read_text()) for r in (0, 1)]
    for r, i in enumerate(info):
        assert (i["rank"], i["world_size"], i["backend"]) == (r, 2, "gloo")
        assert i["wrapper"] == "DistributedDataParallel" and len(i["indices"]) == STEPS * BATCH
    # the ranks trained on disjoint samples, so their local gradients differed at every step
    assert not set(info[0]["indices"]) & set(info[1]["indices"])
    # the logged MoE expert load is the mean over the ranks' routing, not rank 0's alone
    assert info[0]["expert_load"] != info[1]["expert_load"], "same routing on both ranks: pick another seed"
    for step in range(1, STEPS + 1):
        line = re.search(rf"step:{step} .*", log).group(0)
        logged = [float(v) for v in re.findall(r"expert_load_\d+:([-\d.]+)", line)]
        local = [i["expert_load"][step - 1] for i in info]
        assert len(logged) == len(local[0]) == len(local[1]) > 0
        assert logged == pytest.approx([(a + b) / 2 for a, b in zip(*local, strict=True)], abs=6e-4), line

    # (b) in sync: both ranks hold bit-identical final weights, and they are what rank 0 saved
    ranks = [load_file(str(probe / f"rank{r}.safetensors")) for r in (0, 1)]
    assert ranks[0].keys() == ranks[1].keys()
    diverged = [k for k in ranks[0] if not torch.equal(ranks[0][k], ranks[1][k])]
    assert not diverged, f"{len(diverged)} tensors differ between rank 0 and rank 1: {diverged[:8]}"
    ckpt2 = tmp_path / "s2" / "checkpoints" / "last" / "pretrained_model"
    saved = load_file(str(ckpt2 / "model.safetensors"))
    policy = CCVLAPolicy.from_pretrained(ckpt2)  # (c) below: strict, every key must match
    assert {n for n, _ in policy.named_parameters()} <= saved.keys() <= ranks[1].keys()
    assert all(torch.equal(saved[k], ranks[1][k]) for k in saved)
    # ... and the sync is not vacuous: stage II froze the VLM and trained the rest
    stage1 = load_file(str(ckpt1 / "model.safetensors"))
    vlm = [k for k in stage1 if k.startswith(VLM_PREFIX) and k in saved]
    assert vlm and all(torch.equal(saved[k], stage1[k]) for k in vlm)
    moved = [
        k
        for k in stage1
        if not k.startswith(VLM_PREFIX) and k in saved and not torch.equal(saved[k], stage1[k])
    ]
    assert any(k.startswith("model.paligemma_with_expert.gemma_expert.") for k in moved), moved[:8]
    # the experts' zero-initialised output layers (…experts.<e>.2.weight) trained
    out_layers = [
        v
        for k, v in saved.items()
        if re.fullmatch(r"model\.action_out_proj\.moe\.experts\.\d+\.2\.weight", k)
    ]
    assert len(out_layers) == 4 and any(v.abs().sum() > 0 for v in out_layers)

    # (c) the checkpoint loads strictly and predicts
    assert policy.load_report.missing == [] and policy.model.force_history_encoder is not None
    assert all(torch.equal(p, ranks[0][n]) for n, p in policy.named_parameters())
    cfg = PreTrainedConfig.from_pretrained(ckpt2)
    assert (cfg.type, cfg.stage, cfg.stage2_trainable) == ("ccvla", 2, "expert")
    pre, post = checkpoint_processors(ckpt2, cfg)
    item = LeRobotDataset("local/ccvla_ddp", root=dataset, video_backend="pyav")[3]
    obs = {k: v for k, v in item.items() if k.startswith("observation.")}
    obs["task"] = item["task"]
    actions = post(policy.predict_action_chunk(pre(obs)))
    assert actions.shape == (1, CHUNK, schema.ACTION_DIM) and torch.isfinite(actions).all()
