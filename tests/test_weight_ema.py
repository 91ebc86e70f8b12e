"""``--policy.ema_decay``: the EMA of the trainable weights, what checkpoints save, and ``--resume``.

The math on a plain module (warm-up, frozen parameters untouched, the swap restores); on the tiny CC-VLA:
``update()`` after optimizer steps, ``save_pretrained`` writes the average as the model and the online
weights beside it, ``from_pretrained`` evaluates with the average and the first ``train()`` continues from the
online weights; through ``lerobot-train``: a run with the EMA, then ``--resume=true`` from its checkpoint.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from policy_data import history_task, raw_batch, tiny_policy, write_dataset
from safetensors.torch import load_file
from torch import nn

from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.weight_ema import (
    ONLINE_WEIGHTS_FILE,
    WeightEMA,
    load_online,
    resume_online,
    warmed_decay,
)

torch.set_num_threads(2)
H, T = 10, 4


def test_ema_math_warm_up_frozen_parameters_and_swap():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(3, 4), nn.Linear(4, 2))
    net[1].weight.requires_grad_(False)
    ema = WeightEMA(net, decay=0.99)
    assert set(ema.shadow) == {"0.weight", "0.bias", "1.bias"}  # the frozen weight is not tracked
    expected = {n: p.detach().clone() for n, p in net.named_parameters() if p.requires_grad}
    frozen = net[1].weight.detach().clone()
    used = []
    for _ in range(30):
        with torch.no_grad():
            for p in net.parameters():
                if p.requires_grad:
                    p.add_(torch.randn_like(p))
        used.append(ema.update())
        for n, p in net.named_parameters():
            if n in expected:
                expected[n] = used[-1] * expected[n] + (1 - used[-1]) * p.detach()
    assert used[0] == pytest.approx(0.1) and used[10] == pytest.approx(11 / 20)
    assert used == [pytest.approx(min(0.99, (1 + n) / (10 + n))) for n in range(30)]
    assert warmed_decay(0.99, 10_000) == 0.99 and ema.updates == 30
    for n, avg in ema.shadow.items():
        torch.testing.assert_close(avg, expected[n])
    online = {n: p.detach().clone() for n, p in net.named_parameters()}
    with ema.averaged():
        for n, p in net.named_parameters():
            torch.testing.assert_close(p.detach(), expected.get(n, frozen))
    for n, p in net.named_parameters():
        assert torch.equal(p.detach(), online[n])  # back to the online weights


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.5, 1.5, float("nan"), float("inf")])
def test_ema_decay_outside_zero_one_is_refused(bad):
    with pytest.raises(ValueError, match="ema_decay"):
        CCVLAConfig(model_size="tiny", device="cpu", ema_decay=bad)
    with pytest.raises(ValueError, match="ema_decay"):
        WeightEMA(nn.Linear(2, 2), bad)


def _train_steps(policy, pre, data, steps: int) -> None:
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    policy.train()
    for step in range(steps):
        torch.manual_seed(step)
        loss, _ = policy.forward(pre(raw_batch(data, range(4))))
        loss.backward()
        opt.step()
        opt.zero_grad()
        policy.update()  # as lerobot-train's update_policy does after the optimizer step


def test_policy_saves_the_average_and_resumes_the_online_weights(tmp_path):
    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    data = history_task(8, H, T, 16, seed=0)
    policy, pre, _ = tiny_policy(H, chunk=T, stage=1, ema_decay=0.9)
    _train_steps(policy, pre, data, 4)
    online = {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}
    shadow = {n: t.clone() for n, t in policy._ema.shadow.items()}
    assert set(shadow) == set(online)
    assert max((shadow[n] - online[n]).abs().max().item() for n in online) > 1e-4  # they differ

    policy.save_pretrained(tmp_path / "ckpt")
    for n, p in policy.named_parameters():  # saving leaves the online weights in place
        if n in online:
            assert torch.equal(p.detach(), online[n])
    saved = load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    for n, avg in shadow.items():
        torch.testing.assert_close(saved[n], avg)  # model.safetensors = the average
    side, updates = load_online(tmp_path / "ckpt" / ONLINE_WEIGHTS_FILE)
    assert updates == 4 and set(side) == set(online)
    for n, t in side.items():
        assert torch.equal(t, online[n])

    loaded = CCVLAPolicy.from_pretrained(tmp_path / "ckpt")  # evaluation: the average
    for n, p in loaded.named_parameters():
        if n in shadow:
            torch.testing.assert_close(p.detach(), shadow[n])
    loaded.eval()
    assert loaded._ema is None  # eval() never swaps
    loaded.train()  # lerobot-train --resume: the online weights come back, the average is the shadow
    for n, p in loaded.named_parameters():
        if n in online:
            assert torch.equal(p.detach(), online[n])
    assert loaded._ema.updates == 4
    for n, avg in loaded._ema.shadow.items():
        torch.testing.assert_close(avg, shadow[n])
    loaded.update()
    assert loaded._ema.updates == 5


def test_without_ema_nothing_changes_and_a_foreign_online_file_is_refused(tmp_path):
    data = history_task(8, H, T, 16, seed=0)
    policy, pre, _ = tiny_policy(H, chunk=T, stage=1)
    _train_steps(policy, pre, data, 2)
    assert policy._ema is None
    policy.save_pretrained(tmp_path / "plain")
    assert not (tmp_path / "plain" / ONLINE_WEIGHTS_FILE).exists()
    with pytest.raises(ValueError, match="does not match this model"):
        resume_online(policy, 0.9, {"model.nope": torch.zeros(2)}, 3)


def test_lerobot_train_with_ema_then_resume(tmp_path):
    dataset = write_dataset(tmp_path / "ds", n_episodes=2, n_frames=16, image_size=32)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "2"}
    out = tmp_path / "run"
    cli = Path(sys.executable).parent / "lerobot-train"
    cmd = [
        str(cli),
        "--policy.type=ccvla",
        "--policy.model_size=tiny",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.chunk_size=8",
        "--policy.n_action_steps=4",
        "--policy.stage=1",
        "--policy.ema_decay=0.9",
        "--dataset.repo_id=local/ccvla_ema",
        f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav",
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    _, updates = load_online(ckpt / ONLINE_WEIGHTS_FILE)
    assert updates == 2
    assert json.loads((ckpt / "config.json").read_text())["ema_decay"] == 0.9

    resume = [
        str(cli),
        f"--config_path={ckpt / 'train_config.json'}",
        "--resume=true",
        "--steps=3",
        "--save_freq=3",
    ]
    proc = subprocess.run(resume, env=env, capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "ema: resumed" in log
    _, updates = load_online(out / "checkpoints" / "last" / "pretrained_model" / ONLINE_WEIGHTS_FILE)
    assert updates == 3  # the resumed run continued the count, not a fresh average
