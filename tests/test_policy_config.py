"""CC-VLA config validation and the processor steps (split by names, normalisation, tokenizer)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline
from policy_data import dataset_features, stats_from_arrays

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_HISTORY, VARIANTS, CCVLAConfig
from lerobot_ccvla.policies.ccvla.processor_ccvla import (
    CCVLASplitStateProcessorStep,
    CCVLATokenizerProcessorStep,
    make_ccvla_pre_post_processors,
)

torch.set_num_threads(1)
H = 4


def tiny(**kw) -> CCVLAConfig:
    return CCVLAConfig(**{"model_size": "tiny", "device": "cpu", "history_len": H, **kw})


def test_defaults_follow_design():
    cfg = CCVLAConfig(device="cpu")
    assert (cfg.chunk_size, cfg.n_action_steps, cfg.push_to_hub) == (40, 10, False)
    assert cfg.moe_num_experts == 4 and cfg.image_resolution == (224, 224)
    assert cfg.tokenizer_name == "google/paligemma-3b-pt-224"
    t = tiny()
    assert t.tokenizer_name == "builtin:byt5" and t.image_resolution == (64, 64)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"variant": "bogus"}, "variant must be one of"),
        ({"stage": 3}, "stage must be 1 or 2"),
        ({"variant": "forcevla", "stage": 2}, "single-stage"),
        ({"moe_top_k": 5}, "moe_top_k"),
        ({"force_patch_len": 3}, "multiple of force_patch_len"),
        ({"tokenizer_name": "google/paligemma-3b-pt-224"}, "builtin:byt5"),
        ({"wrench_loss_weight": -1.0}, "wrench_loss_weight"),
        ({"torque_scale_floor": 0.0}, "torque_scale_floor"),
        ({"use_relative_actions": True}, "use_relative_actions"),
        ({"image_resolution": (32, 48)}, "square"),
        ({"model_size": "huge"}, "model_size"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tiny(**kwargs)


def test_variant_switches():
    on = {v: tiny(variant=v, stage=2 if VARIANTS[v][2] else 1) for v in VARIANTS}
    assert on["ccvla"].use_history_encoder and on["ccvla"].force_modules_enabled
    assert not tiny(variant="ccvla", stage=1).force_modules_enabled  # stage I = pi0 fine-tuning
    assert on["ccvla_no_history"].force_modules_enabled and not on["ccvla_no_history"].use_history_encoder
    # ForceVLA: its own FVLMoE force path, none of CC-VLA's modules, pose + gripper state, one stage
    assert on["forcevla"].uses_fvlmoe and not on["forcevla"].force_modules_enabled
    assert not on["forcevla"].state_includes_wrench and not on["forcevla"].is_two_stage
    assert not any(on[v].uses_fvlmoe for v in VARIANTS if v != "forcevla")
    assert on["ccvla_single_stage"].use_history_encoder and not on["ccvla_single_stage"].is_two_stage
    assert not on["pi0_force_state"].force_modules_enabled and on["pi0_force_state"].state_includes_wrench
    assert not on["pi0"].state_includes_wrench
    assert tiny(freeze_vlm=True).train_expert_only


def test_state_names_come_from_dataset_and_are_checked():
    cfg = tiny()
    cfg.set_dataset_feature_metadata(dataset_features(16, H))
    assert cfg.state_feature_names == list(schema.state_names(H))
    with pytest.raises(ValueError, match="no 'names'"):
        tiny().set_dataset_feature_metadata(
            {"observation.state": {"dtype": "float32", "shape": (37,), "names": None}}
        )
    names = [n for n in schema.state_names(H) if n != "wrench.tz"]
    with pytest.raises(ValueError, match="wrench.tz"):
        tiny().set_dataset_feature_metadata({"observation.state": {"names": names}})
    wrong_h = CCVLAConfig(model_size="tiny", device="cpu", history_len=8)
    with pytest.raises(ValueError, match="history_len=7"):
        wrong_h.set_dataset_feature_metadata({"observation.state": {"names": list(schema.state_names(7))}})


def _stats(names: list[str], rng: np.random.Generator, n: int = 200):
    data = rng.normal(size=(n, len(names))) * 5.0 + 1.0
    torque_cols = [i for i, nm in enumerate(names) if nm.split(".")[-1] in ("tx", "ty", "tz")]
    data[:, torque_cols] *= 1e-3  # torques barely vary in demos
    return data, stats_from_arrays(**{"observation.state": data})


def test_split_state_by_names_normalises_with_floor_and_clip():
    rng = np.random.default_rng(0)
    names = list(schema.state_names(H))
    perm = rng.permutation(len(names))  # a dataset with another order: the split must follow the names
    shuffled = [names[i] for i in perm]
    data, stats = _stats(shuffled, rng)
    step = CCVLASplitStateProcessorStep(state_names=shuffled, history_len=H, stats=stats)
    x = torch.tensor(data[:3], dtype=torch.float32)
    out = step.observation({"observation.state": x})
    assert out["observation.state"].shape == (3, 13) and out[OBS_WRENCH_HISTORY].shape == (3, H, 6)

    pos = {n: i for i, n in enumerate(shuffled)}
    fz = x[:, pos["wrench.fz"]]
    mean, std = (
        stats["observation.state"]["mean"][pos["wrench.fz"]],
        stats["observation.state"]["std"][pos["wrench.fz"]],
    )
    torch.testing.assert_close(out["observation.state"][:, 9], (fz - mean) / max(float(std), 2.0))
    # torque std ~5e-3 N·m is floored at 0.2 N·m: a 1 N·m closed-loop reading gives ~5 sigma, not ~200
    x2 = x.clone()
    x2[:, pos["wrench.tx"]] += 1.0
    out2 = step.observation({"observation.state": x2})
    delta = (out2["observation.state"][:, 10] - out["observation.state"][:, 10]).abs()
    torch.testing.assert_close(delta, torch.full_like(delta, 5.0), atol=1e-4, rtol=1e-4)
    x2[:, pos["wrench_history.2.fy"]] += 1e4
    assert out2[OBS_WRENCH_HISTORY].abs().max() <= 10.0
    assert step.observation({"observation.state": x2})[OBS_WRENCH_HISTORY][:, 2, 1].eq(10.0).all()
    # the history entry k comes from the names wrench_history.k.*
    hk = step.observation({"observation.state": x})[OBS_WRENCH_HISTORY][:, 3, 2]
    raw = x[:, pos["wrench_history.3.fz"]]
    assert torch.corrcoef(torch.stack([hk, raw]))[0, 1] > 0.999


def test_split_state_errors_are_clear():
    with pytest.raises(ValueError, match="state_feature_names"):
        CCVLASplitStateProcessorStep(state_names=None, history_len=H)
    names = list(schema.state_names(H))
    step = CCVLASplitStateProcessorStep(state_names=names, history_len=H)
    with pytest.raises(ValueError, match="no normalisation statistics"):
        step.observation({"observation.state": torch.zeros(1, len(names))})
    _, stats = _stats(names, np.random.default_rng(1))
    step = CCVLASplitStateProcessorStep(state_names=names, history_len=H, stats=stats)
    with pytest.raises(ValueError, match="expected 37"):
        step.observation({"observation.state": torch.zeros(1, 13)})


def test_processors_save_and_reload_offline(tmp_path):
    cfg = tiny()
    cfg.set_dataset_feature_metadata(dataset_features(16, H))
    from lerobot.configs import FeatureType, PolicyFeature

    cfg.input_features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (13 + 6 * H,)),
        "observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 16, 16)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (13,))}
    rng = np.random.default_rng(2)
    data, stats = _stats(cfg.state_feature_names, rng)
    stats.update(stats_from_arrays(action=rng.normal(size=(50, 13))))
    pre, post = make_ccvla_pre_post_processors(cfg, stats)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    pre2 = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    names = [type(s).__name__ for s in pre2.steps]
    assert "CCVLASplitStateProcessorStep" in names and "CCVLATokenizerProcessorStep" in names
    obs = {
        "observation.state": torch.tensor(data[0], dtype=torch.float32),
        "observation.images.front": torch.rand(3, 16, 16),
        "task": "wipe the board",
    }
    a, b = pre(dict(obs)), pre2(dict(obs))
    for key in ("observation.state", OBS_WRENCH_HISTORY, "observation.language.tokens"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert a["observation.language.tokens"].shape == (1, cfg.tokenizer_max_length)
    tok = CCVLATokenizerProcessorStep(tokenizer_name="builtin:byt5", max_length=8)
    assert tok.get_config()["tokenizer_name"] == "builtin:byt5"
