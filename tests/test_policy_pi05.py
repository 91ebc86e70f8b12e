"""The π0.5 baseline at CC-VLA's sizes (``--policy.type=ccvla_pi05``): config, prompt, model, and end to end
through ``lerobot-train`` on a dataset the test writes, strict reload, ``lerobot-eval`` in position mode."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from policy_data import checkpoint_processors, write_dataset

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla_pi05 import CCVLAPi05Config, make_ccvla_pi05_pre_post_processors

BIN = Path(sys.executable).parent
CHUNK = 8
ENV = {
    **os.environ,
    "HF_HUB_OFFLINE": "1",
    "WANDB_MODE": "disabled",
    "OMP_NUM_THREADS": "2",
    "MUJOCO_GL": "egl",
}


def test_config_takes_the_presets_inputs_and_checks_the_prompt_names():
    cfg = CCVLAPi05Config(device="cpu")
    assert (cfg.model_size, cfg.image_resolution, cfg.tokenizer_name) == ("cpu", (96, 96), "builtin:byt5")
    assert cfg.prompt_state_names == [*schema.POSE_NAMES, schema.GRIPPER_NAME] and not cfg.push_to_hub
    with pytest.raises(ValueError, match="model_size must be one of"):
        CCVLAPi05Config(model_size="huge")
    with pytest.raises(ValueError, match="needs tokenizer_name='builtin:byt5'"):
        CCVLAPi05Config(model_size="tiny", tokenizer_name="google/paligemma-3b-pt-224")
    with pytest.raises(ValueError, match=r"\['tcp.q'\] are not in the dataset's observation.state"):
        CCVLAPi05Config(
            prompt_state_names=["tcp.x", "tcp.q"], state_feature_names=list(schema.state_names(10))
        )
    cfg = CCVLAPi05Config()
    with pytest.raises(ValueError, match="has no 'names'"):
        cfg.set_dataset_feature_metadata({schema.STATE_KEY: {"shape": (73,)}})
    cfg.set_dataset_feature_metadata({schema.STATE_KEY: {"names": list(schema.state_names(10))}})
    assert cfg.prompt_state_indices() == list(range(7))  # pose + gripper lead the DESIGN state


def _stats(dim: int) -> dict[str, torch.Tensor]:
    return {"q01": -torch.ones(dim), "q99": torch.ones(dim), "mean": torch.zeros(dim), "std": torch.ones(dim)}


def _tiny(chunk: int = CHUNK):
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_ccvla.policies.ccvla_pi05 import CCVLAPi05Policy

    names = list(schema.state_names(10))
    cfg = CCVLAPi05Config(
        model_size="tiny",
        device="cpu",
        chunk_size=chunk,
        n_action_steps=chunk // 2,
        state_feature_names=names,
    )
    cfg.input_features = {
        **{
            f"{schema.IMAGE_KEY_PREFIX}{c}": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))
            for c in schema.CAMERA_NAMES
        },
        schema.STATE_KEY: PolicyFeature(FeatureType.STATE, (len(names),)),
    }
    cfg.output_features = {schema.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (schema.ACTION_DIM,))}
    stats = {schema.STATE_KEY: _stats(len(names)), schema.ACTION_KEY: _stats(schema.ACTION_DIM)}
    pre, post = make_ccvla_pi05_pre_post_processors(cfg, stats)
    return CCVLAPi05Policy(cfg), pre, post


def test_prompt_holds_the_pose_and_gripper_bins_only_and_fits_every_task():
    from lerobot_ccvla_sim.tasks import available_tasks, make_task

    policy, pre, _ = _tiny()
    state = torch.zeros(len(schema.state_names(10)))
    state[:7] = torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0, 3.0, -7.0])  # beyond ±1: clipped into bins 0 / 255
    state[7:] = 0.9  # wrench and history must not reach the prompt
    obs = {f"{schema.IMAGE_KEY_PREFIX}{c}": torch.rand(3, 32, 32) for c in schema.CAMERA_NAMES}
    tok = pre.steps[-2].input_tokenizer
    for task in available_tasks():
        desc = make_task(task).info.description
        batch = pre({**obs, schema.STATE_KEY: state, "task": desc})
        ids = batch["observation.language.tokens"][0][batch["observation.language.attention_mask"][0]]
        prompt = tok.decode(ids.tolist(), skip_special_tokens=True)
        assert prompt.startswith(f"Task: {desc}, State: ") and prompt.endswith(";\nAction: "), prompt
        bins = prompt.split("State: ")[1].split(";")[0].split()
        assert bins == ["0", "64", "128", "192", "255", "255", "0"], (task, prompt)
    assert sum(p.numel() for p in policy.parameters()) < 1_000_000


def test_model_uses_adarms_expert_and_trains():
    policy, pre, _ = _tiny()
    expert = policy.model.paligemma_with_expert.gemma_expert
    assert (
        expert.config.use_adarms
        and not policy.model.paligemma_with_expert.paligemma.config.text_config.use_adarms
    )
    batch = {
        **{f"{schema.IMAGE_KEY_PREFIX}{c}": torch.rand(2, 3, 32, 32) for c in schema.CAMERA_NAMES},
        schema.STATE_KEY: torch.randn(2, len(schema.state_names(10))),
        schema.ACTION_KEY: torch.randn(2, CHUNK, schema.ACTION_DIM),
        "task": ["press the button", "wipe the board"],
    }
    batch = pre(batch)
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and len(info["loss_per_dim"]) == schema.ACTION_DIM
    loss.backward()
    adarms = {n: p for n, p in expert.named_parameters() if "layernorm.dense" in n}
    assert adarms and all(p.grad.abs().sum() > 0 for p in adarms.values())  # the time-conditioned norms learn
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (2, CHUNK, schema.ACTION_DIM) and torch.isfinite(chunk).all()


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pi05")
    data = write_dataset(root / "data", n_episodes=2, n_frames=16, image_size=32)
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=ccvla_pi05",
        "--policy.model_size=tiny",
        "--policy.device=cpu",
        f"--policy.chunk_size={CHUNK}",
        "--policy.n_action_steps=4",
        "--dataset.repo_id=local/ccvla_pi05",
        f"--dataset.root={data}",
        "--dataset.video_backend=pyav",
        "--steps=3",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=3",
        "--log_freq=1",
        "--wandb.enable=false",
        f"--output_dir={root / 'train'}",
    ]
    proc = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    return root / "train" / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_then_strict_reload_and_predict(trained):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    cfg = PreTrainedConfig.from_pretrained(trained)
    assert cfg.type == "ccvla_pi05" and cfg.state_feature_names == list(schema.state_names(10))
    assert cfg.normalization_mapping["STATE"].value == "QUANTILES"
    policy = get_policy_class(cfg.type).from_pretrained(trained)
    pre, post = checkpoint_processors(trained, cfg)
    names = [type(s).__name__ for s in pre.steps]
    assert names.index("NormalizerProcessorStep") < names.index("CCVLAPromptStateProcessorStep")
    obs = {f"{schema.IMAGE_KEY_PREFIX}{c}": torch.rand(3, 32, 32) for c in schema.CAMERA_NAMES}
    obs[schema.STATE_KEY] = torch.randn(len(schema.state_names(10)))
    obs["task"] = "press the red emergency stop button until it clicks, then pull back"
    actions = post(policy.predict_action_chunk(pre(obs)))
    assert actions.shape == (1, CHUNK, schema.ACTION_DIM) and torch.isfinite(actions).all()

    cfg.model_size = "cpu"  # another size: the weights do not fit, and loading says so
    cfg.image_resolution = (96, 96)
    with pytest.raises(ValueError, match="do not fit a ccvla_pi05 policy"):
        get_policy_class(cfg.type).from_pretrained(trained, config=cfg)


def test_lerobot_eval_in_position_control(trained, tmp_path):
    metrics = tmp_path / "metrics.jsonl"
    cmd = [
        str(BIN / "lerobot-eval"),
        f"--policy.path={trained}",
        "--policy.device=cpu",
        "--env.type=ccvla_sim",
        "--env.task=pb_base",
        "--env.controller_mode=position",
        "--env.episode_length=6",
        "--env.image_size=32",
        f"--env.metrics_path={metrics}",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    proc = subprocess.run(
        cmd, env={**ENV, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    row = json.loads(metrics.read_text().splitlines()[0])
    assert row["task"] == "pb_base" and row["episode_steps"] == 6.0


def test_sampling_flags_match_the_ccvla_types():
    with pytest.raises(ValueError, match="chunk_smoothing=4 must be 0"):
        CCVLAPi05Config(chunk_smoothing=4)
    policy, pre, _ = _tiny()
    obs = {f"{schema.IMAGE_KEY_PREFIX}{c}": torch.rand(3, 32, 32) for c in schema.CAMERA_NAMES}
    batch = pre({**obs, schema.STATE_KEY: torch.zeros(len(schema.state_names(10))), "task": "wipe the board"})
    policy.config.inference_noise_scale = 0.0  # one deterministic chunk per observation
    a, b = policy.predict_action_chunk(batch), policy.predict_action_chunk(batch)
    torch.testing.assert_close(a, b)
    policy.config.chunk_smoothing = 7
    smooth = policy.predict_action_chunk(batch)
    rough = (a[:, 2:] - 2 * a[:, 1:-1] + a[:, :-2]).abs().mean()
    assert (smooth[:, 2:] - 2 * smooth[:, 1:-1] + smooth[:, :-2]).abs().mean() < rough


def test_chunk_blend_cross_fades_each_replan_like_the_ccvla_types(monkeypatch):
    with pytest.raises(ValueError, match="chunk_blend=99"):
        CCVLAPi05Config(chunk_blend=99)
    policy, pre, _ = _tiny()
    obs = {f"{schema.IMAGE_KEY_PREFIX}{c}": torch.rand(3, 32, 32) for c in schema.CAMERA_NAMES}
    batch = pre({**obs, schema.STATE_KEY: torch.zeros(len(schema.state_names(10))), "task": "wipe the board"})
    policy.config.chunk_blend = 2
    policy.reset()
    chunks = iter([torch.zeros(1, CHUNK, schema.ACTION_DIM), torch.ones(1, CHUNK, schema.ACTION_DIM)])
    monkeypatch.setattr(policy, "predict_action_chunk", lambda b, **kw: next(chunks))
    n = policy.config.n_action_steps
    actions = torch.stack([policy.select_action(batch) for _ in range(2 * n)])  # two replans
    assert torch.all(actions[:n] == 0.0)
    assert torch.allclose(actions[n:, 0, 0], torch.tensor([1 / 3, 2 / 3, 1.0, 1.0]))
