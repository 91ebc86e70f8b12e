"""lerobot's generic policy contract, checked on ccvla: classes and names, defaults, the factory, save/load.

These mirror what lerobot checks for its own policies (its test suite is not shipped in the wheel): the
policy class names its config class, the ``config`` annotation of ``__init__`` is that class (not a string
left by postponed annotations), the factory resolves ``ccvla`` by lerobot's naming convention, default
configs build, and a saved policy (also one saved from a pre-gathered state dict, as under FSDP) loads back
to the same function.
"""

from __future__ import annotations

import inspect
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_policy_config
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla.policies.ccvla import CCVLAConfig, CCVLAPolicy
from lerobot_ccvla.policies.ccvla.configuration_ccvla import VARIANTS

torch.set_num_threads(2)
H, T = 10, 4


def test_policy_and_config_classes_follow_lerobots_contract():
    assert CCVLAPolicy.name == "ccvla" and CCVLAPolicy.config_class is CCVLAConfig
    annotation = inspect.signature(CCVLAPolicy.__init__).parameters["config"].annotation
    assert isinstance(annotation, type) and issubclass(CCVLAPolicy.config_class, annotation)
    assert "ccvla" in PreTrainedConfig.get_known_choices()
    assert PreTrainedConfig.get_choice_class("ccvla") is CCVLAConfig
    assert get_policy_class("ccvla") is CCVLAPolicy
    cfg = make_policy_config("ccvla", model_size="tiny")
    assert isinstance(cfg, CCVLAConfig) and cfg.type == "ccvla"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_default_configs_build_with_optimizer_and_scheduler(variant):
    cfg = CCVLAConfig(model_size="tiny", variant=variant)
    assert cfg.push_to_hub is False
    assert cfg.get_optimizer_preset().lr == cfg.optimizer_lr
    assert cfg.get_scheduler_preset() is not None
    assert cfg.observation_delta_indices is None
    assert list(cfg.action_delta_indices) == list(range(cfg.chunk_size))
    paper = CCVLAConfig(variant=variant)  # the paper size: config only, nothing is downloaded
    assert paper.image_resolution == (224, 224)


@pytest.mark.parametrize("pre_gathered", [False, True])
def test_save_and_load_round_trip(tmp_path, pre_gathered):
    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, seed=3)
    with torch.no_grad():
        for p in policy.parameters():  # non-trivial weights, incl. the zero-initialised force paths
            p.add_(0.02 * torch.randn_like(p))
    state = {k: v.clone() for k, v in policy.state_dict().items()} if pre_gathered else None
    policy.save_pretrained(tmp_path, state_dict=state)
    loaded = CCVLAPolicy.from_pretrained(tmp_path)
    s0, s1 = policy.state_dict(), loaded.state_dict()
    assert s0.keys() == s1.keys() and all(torch.equal(s0[k], s1[k]) for k in s0)
    assert loaded.config.variant == "ccvla" and loaded.config.stage == 2

    batch = pre(raw_batch(history_task(2, H, T, 16, seed=5), range(2)))
    noise = torch.randn(2, T, policy.config.max_action_dim)
    torch.testing.assert_close(
        loaded.predict_action_chunk(batch, noise=noise), policy.predict_action_chunk(batch, noise=noise)
    )
