"""Force is used: on a task where only the force *history* decides the action (identical images,
pose and current wrench), the tiny CC-VLA fits it and the no-force pi0 ablation cannot."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import torch
from policy_data import history_task, raw_batch, stats_from_arrays, tiny_policy

torch.set_num_threads(2)
H, T, S = 10, 4, 16
STEPS, BATCH = 120, 16
GRIPPER, FZ = 6, 9  # action dims decided by the history


def _train_and_eval(
    variant: str, stage: int, train: dict, test: dict, stats: dict, **kw: object
) -> tuple[float, float]:
    policy, pre, _ = tiny_policy(H, S, T, stats=stats, seed=0, variant=variant, stage=stage, **kw)
    gen = torch.Generator().manual_seed(0)
    batches = [
        pre(raw_batch(train, torch.randperm(len(train["label"]), generator=gen)[:BATCH].numpy()))
        for _ in range(16)
    ]
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=5e-3)
    policy.train()
    losses = []
    for step in range(STEPS):
        torch.manual_seed(step)
        loss, info = policy.forward(batches[step % len(batches)])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(info["loss_fm"])
    test_batch = pre(raw_batch(test, np.arange(len(test["label"]))))
    torch.manual_seed(1234)
    pred = policy.predict_action_chunk(test_batch)
    err = ((pred[..., [GRIPPER, FZ]] - test_batch["action"][..., [GRIPPER, FZ]]) ** 2).mean().item()
    return float(np.mean(losses[-20:])), err


def test_ccvla_fits_history_task_and_no_force_ablation_does_not():
    train = history_task(256, H, T, S, seed=0)
    test = history_task(64, H, T, S, seed=1)
    stats = stats_from_arrays(
        **{"observation.state": train["state"], "action": train["action"].reshape(-1, 13)}
    )
    # from scratch, so stage II trains the whole network here (its default trains only the force branch)
    cc_loss, cc_err = _train_and_eval("ccvla", 2, train, test, stats, stage2_trainable="all")
    pi_loss, pi_err = _train_and_eval("pi0", 1, train, test, stats)
    print(
        f"\nhistory task ({STEPS} steps, batch {BATCH}): ccvla train loss_fm {cc_loss:.4f}, eval MSE "
        f"(gripper, fz; normalised) {cc_err:.4f} | pi0 (no force) train loss_fm {pi_loss:.4f}, "
        f"eval MSE {pi_err:.4f}"
    )
    # the targets are ±1 in normalised units: guessing gives MSE ≈ 1 (mean) to 2 (random class)
    assert cc_err < 0.25, cc_err
    assert pi_err > 0.6, pi_err
    assert pi_err > 4 * cc_err
    assert cc_loss < pi_loss
