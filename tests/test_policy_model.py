"""Policy-level behaviour of the tiny CC-VLA: losses, action queue, two-stage init, variants, sizes."""

from __future__ import annotations

import logging
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest
import torch
from policy_data import history_task, raw_batch, tiny_policy

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.modeling_ccvla import (
    NEW_MODULE_PREFIXES,
    UNUSED_PREFIX,
    VLM_PREFIX,
    CCVLAPolicy,
    CCVLAPytorch,
    FusionMoEResidualLinear,
)
from lerobot_ccvla.policies.ccvla.moe import MoEResidualLinear
from lerobot_ccvla.policies.ccvla.presets import count_parameters

torch.set_num_threads(2)
H, T = 10, 4


@pytest.fixture(scope="module")
def data():
    return history_task(8, H, T, 16, seed=0)


def _forward(policy, batch, seed=0):
    torch.manual_seed(seed)
    return policy.forward(batch)


def test_loss_dict_logs_parts_balance_loss_and_expert_load(data):
    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, moe_balance_loss_weight=0.5, moe_z_loss_weight=0.1)
    batch = pre(raw_batch(data, range(8)))
    loss, info = _forward(policy, batch)
    for key in ("loss_pose", "loss_gripper", "loss_wrench", "loss_fm", "moe_balance_loss", "moe_z_loss"):
        assert key in info and info[key] >= 0
    loads = [info[f"expert_load_{e}"] for e in range(4)]
    assert abs(sum(loads) - 1.0) < 1e-6
    expected = info["loss_fm"] + 0.5 * info["moe_balance_loss"] + 0.1 * info["moe_z_loss"]
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()
    router = policy.model.action_out_proj.moe.router.weight
    assert router.grad is not None and router.grad.abs().sum() > 0  # the aux losses train the router
    assert policy.model.force_fusion_proj.weight.grad.abs().sum() > 0
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (8,)


def test_stage1_has_no_moe_terms(data):
    policy, pre, _ = tiny_policy(H, chunk=T, stage=1)
    _, info = _forward(policy, pre(raw_batch(data, range(4))))
    assert "moe_balance_loss" not in info and info["loss"] == pytest.approx(info["loss_fm"])
    assert not isinstance(policy.model.action_out_proj, MoEResidualLinear)


def test_loss_is_masked_by_action_is_pad_and_weights_wrench(data, monkeypatch):
    policy, pre, _ = tiny_policy(H, chunk=T, stage=2)
    raw = raw_batch(data, range(4))
    raw["action_is_pad"][:, 2:] = True
    raw["action_is_pad"][0, 1:] = True
    batch = pre(raw)
    # the flow-matching model's element-wise loss, with padded steps made huge
    elementwise = torch.rand(4, T, policy.config.max_action_dim)
    elementwise[batch["action_is_pad"]] = 1e6
    monkeypatch.setattr(policy.model, "forward", lambda *args, **kw: elementwise.clone())
    _, info = policy.forward(batch)
    valid = elementwise[~batch["action_is_pad"]][:, :13]
    assert info["loss_fm"] == pytest.approx(valid.mean().item(), rel=1e-5)
    assert info["loss_pose"] == pytest.approx(valid[:, :6].mean().item(), rel=1e-5)
    assert info["loss_gripper"] == pytest.approx(valid[:, 6].mean().item(), rel=1e-5)
    assert info["loss_wrench"] == pytest.approx(valid[:, 7:].mean().item(), rel=1e-5)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample[0].item() == pytest.approx(elementwise[0, 0, :13].mean().item(), rel=1e-5)

    policy.config.wrench_loss_weight = 3.0
    _, info3 = policy.forward(batch)
    expected = (6 * info["loss_pose"] + info["loss_gripper"] + 3.0 * 6 * info["loss_wrench"]) / 13
    assert info3["loss_fm"] == pytest.approx(expected, rel=1e-5)


def test_select_action_queue_reset_and_full_chunk(data):
    policy, pre, post = tiny_policy(H, chunk=T, stage=2, n_action_steps=3)
    batch = pre(raw_batch(data, [0]))
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (1, T, 13) and torch.isfinite(chunk).all()
    assert post(chunk).shape == (1, T, 13)
    policy.reset()
    first = policy.select_action(batch)
    assert first.shape == (1, 13) and len(policy._queue) == 2
    policy.select_action(batch)
    policy.select_action(batch)
    assert len(policy._queue) == 0
    policy.select_action(batch)
    assert len(policy._queue) == 2
    policy.reset()
    assert len(policy._queue) == 0


def test_stage2_init_from_stage1_is_exact(tmp_path, data):
    stage1, pre, _ = tiny_policy(H, chunk=T, stage=1, seed=1)
    with torch.no_grad():  # make the stage-I weights non-trivial (as after fine-tuning)
        for p in stage1.parameters():
            p.add_(0.01 * torch.randn_like(p))
    stage1.save_pretrained(tmp_path / "stage1")
    stage2, _, _ = tiny_policy(
        H, chunk=T, stage=2, seed=2, init_from=str(tmp_path / "stage1"), freeze_vlm=True
    )

    s1, s2 = stage1.state_dict(), stage2.state_dict()
    assert all(torch.equal(s1[k], s2[k]) for k in s1), "stage-I weights must be copied bit-exactly"
    new = sorted(set(s2) - set(s1))
    assert new and all(k.startswith(NEW_MODULE_PREFIXES) for k in new)
    report = stage2.load_report
    assert report.missing == [] and report.unexpected == [] and sorted(report.fresh_new_modules) == new

    batch = pre(raw_batch(data, range(4)))
    noise = torch.randn(4, T, stage1.config.max_action_dim)
    a1 = stage1.predict_action_chunk(batch, noise=noise)
    a2 = stage2.predict_action_chunk(batch, noise=noise)
    assert torch.equal(a1, a2), "stage II must start exactly at the stage-I policy"
    assert _forward(stage1, batch)[1]["loss_fm"] == _forward(stage2, batch)[1]["loss_fm"]

    # freeze_vlm: only the action expert, heads and new modules train
    trainable = {id(p) for p in stage2.get_optim_params()}
    assert not any(id(p) in trainable for p in stage2.model.paligemma_with_expert.paligemma.parameters())
    assert all(id(p) in trainable for p in stage2.model.force_history_encoder.parameters())

    # one optimiser step later the force path is live: the chunk depends on the history
    opt = torch.optim.SGD(stage2.get_optim_params(), lr=0.5)
    stage2.train()
    loss, _ = _forward(stage2, batch)
    loss.backward()
    opt.step()
    other = dict(batch)
    other["observation.wrench_history"] = batch["observation.wrench_history"].flip(1)
    b1 = stage2.predict_action_chunk(batch, noise=noise)
    b2 = stage2.predict_action_chunk(other, noise=noise)
    assert not torch.equal(b1, a1) and not torch.allclose(b1, b2)


@pytest.mark.parametrize(
    "variant,stage",
    [("pi0", 1), ("pi0_force_state", 1), ("forcevla", 1), ("ccvla_single_stage", 1), ("ccvla_no_history", 2),
     ("ccvla", 2)],
)  # fmt: skip
def test_variants_use_force_where_they_should(data, variant, stage):
    """After one training step (the force paths start at exact zeros), every force variant's chunk depends
    on the current wrench, the history variants' also on the wrench history; pi0 depends on neither."""
    policy, pre, _ = tiny_policy(H, chunk=T, variant=variant, stage=stage)
    m = policy.model
    has_history = variant in ("ccvla_single_stage", "ccvla")
    assert (m.force_history_encoder is not None) == has_history
    assert (m.force_rt_mapper is not None) == (variant not in ("pi0", "pi0_force_state", "forcevla"))
    assert (m.forcevla_fusion is not None) == (variant == "forcevla")
    opt = torch.optim.SGD(policy.get_optim_params(), lr=0.5)
    loss, _ = _forward(policy, pre(raw_batch(data, range(8))))
    loss.backward()
    opt.step()

    batch = pre(raw_batch(data, range(2)))
    noise = torch.randn(2, T, policy.config.max_action_dim)
    base = policy.predict_action_chunk(batch, noise=noise)
    wrench = dict(batch, **{"observation.state": batch["observation.state"].clone()})
    wrench["observation.state"][:, 7:13] += 2.0
    history = dict(batch, **{"observation.wrench_history": batch["observation.wrench_history"].flip(1) + 1.0})
    sees_wrench = not torch.equal(base, policy.predict_action_chunk(wrench, noise=noise))
    sees_history = not torch.equal(base, policy.predict_action_chunk(history, noise=noise))
    assert sees_wrench == (variant != "pi0"), f"{variant}: depends on the wrench = {sees_wrench}"
    assert sees_history == has_history, f"{variant}: depends on the history = {sees_history}"


def test_paper_size_parameter_count_on_meta():
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch

    with torch.device("meta"):
        stock_model = PI0Pytorch(PI0Config(device="cpu"))
        stock = count_parameters(stock_model)
        pi0 = CCVLAPytorch(CCVLAConfig(device="cpu", variant="pi0"))
        ccvla = CCVLAPytorch(CCVLAConfig(device="cpu", variant="ccvla", stage=2))
    assert count_parameters(pi0) == stock  # same size as lerobot's pi0 (pi0_base's 4.03 B)
    assert 4.0e9 < stock < 4.1e9
    new = sum(p.numel() for n, p in ccvla.named_parameters() if f"model.{n}".startswith(NEW_MODULE_PREFIXES))
    assert new > 0 and count_parameters(ccvla) == stock + new
    assert new / stock < 0.03
    # weight-compatible with lerobot's pi0 (pi0_base): every pi0 key exists with the same shape
    stock_shapes = {f"model.{k}": tuple(v.shape) for k, v in stock_model.state_dict().items()}
    cc_shapes = {f"model.{k}": tuple(v.shape) for k, v in ccvla.state_dict().items()}
    assert all(cc_shapes.get(k) == shape for k, shape in stock_shapes.items())
    assert all(k.startswith(NEW_MODULE_PREFIXES) for k in set(cc_shapes) - set(stock_shapes))
    assert ccvla.force_fusion_proj.weight.device.type == "meta"


def test_small_preset_runs_forward_on_meta():
    """lerobot's gemma_300m VLM crashes (2048 vs 1024 projector); the small preset does not."""
    cfg = CCVLAConfig(
        device="cpu", model_size="small", variant="ccvla", stage=2, chunk_size=4, n_action_steps=4
    )
    with torch.device("meta"):
        model = CCVLAPytorch(cfg)
        # meta tensors have no values: skip the encoders' NaN check and the MoE's data-dependent routing
        model.force_history_encoder.check_finite = model.force_rt_mapper.check_finite = False
        model.action_out_proj.enabled = False
        img = torch.zeros(1, 3, 224, 224)
        mask = torch.ones(1, dtype=torch.bool)
        tokens = torch.zeros(1, 8, dtype=torch.long)
        state = torch.zeros(1, 32)
        actions = torch.zeros(1, 4, 32)
        with model.force_context(torch.zeros(1, 13), torch.zeros(1, 10, 6)):
            out = model.forward(
                [img],
                [mask],
                tokens,
                torch.ones(1, 8, dtype=torch.bool),
                state,
                actions,
                torch.zeros(1, 4, 32),
                torch.full((1,), 0.5),
            )
    assert out.shape == (1, 4, 32)
    assert 1.7e9 < count_parameters(model) < 2.0e9


def test_weight_loading_never_silently_random(tmp_path, data):
    with pytest.raises(FileNotFoundError):
        tiny_policy(H, chunk=T, init_from=str(tmp_path))
    stage1, _, _ = tiny_policy(H, chunk=T, stage=1)
    stage1.save_pretrained(tmp_path / "s1")
    cfg2 = CCVLAConfig(
        **{
            **{
                k: getattr(stage1.config, k)
                for k in (
                    "model_size",
                    "chunk_size",
                    "n_action_steps",
                    "image_resolution",
                    "tokenizer_max_length",
                )
            },
            "device": "cpu",
            "stage": 2,
        }
    )
    cfg2.input_features, cfg2.output_features = stage1.config.input_features, stage1.config.output_features
    cfg2.state_feature_names = stage1.config.state_feature_names
    with pytest.raises(RuntimeError, match="init_from"):
        CCVLAPolicy.from_pretrained(tmp_path / "s1", config=cfg2)
    loose = CCVLAPolicy.from_pretrained(tmp_path / "s1", config=cfg2, strict=False)
    assert loose.load_report.fresh_new_modules and loose.load_report.loaded > 0
    exact = CCVLAPolicy.from_pretrained(tmp_path / "s1")
    assert all(torch.equal(v, exact.state_dict()[k]) for k, v in stage1.state_dict().items())


def test_batched_eval_moe_matches_sparse_path():
    torch.manual_seed(0)
    linear = torch.nn.Linear(16, 8)
    layer = FusionMoEResidualLinear.from_linear(linear, router_dim=5, num_experts=4, top_k=2)
    for expert in layer.moe.experts:  # leave the zero init behind
        torch.nn.init.normal_(expert[-1].weight)
    x, ctx = torch.randn(3, 7, 16), torch.randn(3, 5)
    layer.set_router_context(ctx)
    layer.train()
    sparse = layer(x)
    assert "expert_load" in layer.aux
    layer.eval()
    batched = layer(x)
    torch.testing.assert_close(batched, sparse, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(sparse, linear(x))  # the residual is live


def _stage2_step(
    data, gradient_checkpointing: bool, variant: str = "ccvla"
) -> tuple[CCVLAPolicy, torch.Tensor, dict, dict]:
    """Stage-II loss, loss dict and gradients on a fixed batch, noise and (non-zero) weights."""
    stage = 1 if variant == "forcevla" else 2
    policy, pre, _ = tiny_policy(
        H, chunk=T, stage=stage, seed=3, variant=variant, gradient_checkpointing=gradient_checkpointing
    )
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():  # leave the zero-initialised fusion / expert outputs behind
        for p in policy.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen))
    policy.train()
    loss, info = _forward(policy, pre(raw_batch(data, range(4))), seed=11)
    loss.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    return policy, loss.detach(), info, grads


def test_stage2_gradient_checkpointing_matches_plain_backward(data):
    plain, loss0, info0, grads0 = _stage2_step(data, gradient_checkpointing=False)
    ckpt, loss1, info1, grads1 = _stage2_step(data, gradient_checkpointing=True)
    assert ckpt.model.gradient_checkpointing_enabled and not plain.model.gradient_checkpointing_enabled
    s0, s1 = plain.state_dict(), ckpt.state_dict()
    assert all(torch.equal(s0[k], s1[k]) for k in s0), "both runs must start from the same weights"

    torch.testing.assert_close(loss1, loss0, rtol=1e-5, atol=1e-6)
    assert info1.keys() == info0.keys() and "moe_balance_loss" in info1
    for key, value in info0.items():
        assert info1[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    assert grads1.keys() == grads0.keys()
    for name, grad in grads0.items():
        torch.testing.assert_close(grads1[name], grad, rtol=1e-4, atol=1e-6, msg=name)
    moe = "model.action_out_proj.moe."
    assert any(n.startswith(moe + "experts.") and g.abs().sum() > 0 for n, g in grads1.items())
    assert grads1[moe + "router.weight"].abs().sum() > 0
    assert any(n.startswith("model.force_history_encoder.") and g.abs().sum() > 0 for n, g in grads1.items())
    # the recomputation during backward leaves no routing state behind
    assert ckpt.model.action_out_proj.router_context is None


def test_forcevla_gradient_checkpointing_matches_plain_backward(data):
    """The FVLMoE guidance is pinned for backward's recomputation of ``action_out_proj``."""
    _, loss0, _, grads0 = _stage2_step(data, gradient_checkpointing=False, variant="forcevla")
    ckpt, loss1, _, grads1 = _stage2_step(data, gradient_checkpointing=True, variant="forcevla")
    torch.testing.assert_close(loss1, loss0, rtol=1e-5, atol=1e-6)
    assert grads1.keys() == grads0.keys()
    for name, grad in grads0.items():
        torch.testing.assert_close(grads1[name], grad, rtol=1e-4, atol=1e-6, msg=name)
    assert grads1["model.forcevla_fusion.force_in_proj.bias"].abs().sum() > 0  # (this data: wrench = mean)
    assert ckpt.model.action_out_proj.guidance is None


def test_loading_weights_keeps_the_users_logging_settings(tmp_path, caplog):
    stage1, _, _ = tiny_policy(H, chunk=T, stage=1)
    stage1.save_pretrained(tmp_path / "s1")
    root, ours = logging.getLogger(), logging.getLogger("lerobot_ccvla.policies.ccvla.modeling_ccvla")
    saved = (logging.root.manager.disable, root.level, ours.level)

    def settings() -> tuple:
        return logging.root.manager.disable, root.level, ours.level, list(root.handlers), list(root.filters)

    def messages() -> list[str]:
        return [r.getMessage() for r in caplog.records]

    try:
        logging.disable(logging.INFO)  # the user's choice: nothing at INFO or below, anywhere
        root.setLevel(logging.ERROR)
        ours.setLevel(logging.DEBUG)
        before = settings()
        tiny_policy(H, chunk=T, stage=2, init_from=str(tmp_path / "s1"))  # construction + non-strict load
        CCVLAPolicy.from_pretrained(tmp_path / "s1")  # strict load
        assert settings() == before
        assert not any(m.startswith("weights from") for m in messages()), "the INFO report must stay disabled"

        logging.disable(logging.NOTSET)
        root.setLevel(logging.DEBUG)  # the root logger itself would pass pi0's warnings now
        caplog.clear()
        before = settings()
        CCVLAPolicy.from_pretrained(tmp_path / "s1")
        assert settings() == before
        assert any(m.startswith("weights from") for m in messages()), "our own report is still logged"
        # pi0's key fixer's root-logger warnings about every patch-embedding key stay silenced
        assert not any("Vision embedding key" in m for m in messages())

        # an unconfigured process stays unconfigured (pi0's logging.warning would run basicConfig)
        handlers = list(root.handlers)
        for h in handlers:
            root.removeHandler(h)
        try:
            CCVLAPolicy.from_pretrained(tmp_path / "s1")
            assert root.handlers == []
        finally:
            for h in handlers:
                root.addHandler(h)
    finally:
        logging.disable(saved[0])
        root.setLevel(saved[1])
        ours.setLevel(saved[2])


def _routing_contexts(policy, fn):
    """Router contexts seen by action_out_proj during ``fn()``, one per call of the layer."""
    seen = []
    hook = policy.model.action_out_proj.register_forward_pre_hook(
        lambda mod, args: seen.append(mod.router_context)
    )
    try:
        fn()
    finally:
        hook.remove()
    return seen


def test_router_sees_the_vlm_fused_output_not_the_input_embeddings(data):
    from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch, make_att_2d_masks, prepare_attention_masks_4d

    policy, pre, _ = tiny_policy(H, chunk=T, stage=2)
    m = policy.model
    batch = pre(raw_batch(data, range(2)))
    noise = torch.randn(2, T, policy.config.max_action_dim)
    seen = _routing_contexts(policy, lambda: policy.predict_action_chunk(batch, noise=noise))
    assert len(seen) == policy.config.num_inference_steps and all(c is seen[0] for c in seen)
    ctx = seen[0]

    # the same prefix pass, done here by hand (outside force_context, so the hook stays out of it)
    images, img_masks = policy._preprocess_images(batch)
    tokens, masks = batch["observation.language.tokens"], batch["observation.language.attention_mask"]
    with torch.no_grad():
        embs, pad, att = PI0Pytorch.embed_prefix(m, images, img_masks, tokens, masks)
        (prefix_out, _), _ = m.paligemma_with_expert.forward(
            attention_mask=prepare_attention_masks_4d(make_att_2d_masks(pad, att)),
            position_ids=torch.cumsum(pad, dim=1) - 1,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=False,
        )
        w = prefix_out.shape[-1]
        mask = pad.float()[..., None]
        fused = m.router_vl_norm((prefix_out.float() * mask).sum(1) / mask.sum(1))
        raw = m.router_vl_norm((embs.float() * mask).sum(1) / mask.sum(1))
    torch.testing.assert_close(ctx[:, :w], fused, rtol=1e-4, atol=1e-5)
    assert (ctx[:, :w] - raw).abs().max() > 0.1, "the router must not see the un-fused input embeddings"

    # training routes on the same feature (prefix tokens never attend to the suffix in pi0's mask)
    policy.train()
    train_ctx = _routing_contexts(policy, lambda: policy.forward(batch))
    assert len(train_ctx) == 1
    torch.testing.assert_close(train_ctx[0][:, :w].detach(), fused, rtol=1e-4, atol=1e-4)
    assert m.action_out_proj.router_context is None  # cleared after the call


def test_router_input_ablation_routes_on_the_pooled_input_embeddings(data):
    """``moe_router_input=prefix_embeddings`` (the routing ablation) sees the VLM's input, not its output."""
    from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch

    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, moe_router_input="prefix_embeddings")
    m = policy.model
    batch = pre(raw_batch(data, range(2)))
    noise = torch.randn(2, T, policy.config.max_action_dim)
    ctx = _routing_contexts(policy, lambda: policy.predict_action_chunk(batch, noise=noise))[0]
    images, img_masks = policy._preprocess_images(batch)
    tokens, masks = batch["observation.language.tokens"], batch["observation.language.attention_mask"]
    with torch.no_grad():
        embs, pad, _ = PI0Pytorch.embed_prefix(m, images, img_masks, tokens, masks)
        mask = pad.float()[..., None]
        raw = m.router_vl_norm((embs.float() * mask).sum(1) / mask.sum(1))
    torch.testing.assert_close(ctx[:, : raw.shape[-1]], raw, rtol=1e-4, atol=1e-5)
    policy.train()
    train_ctx = _routing_contexts(policy, lambda: policy.forward(batch))[0]
    torch.testing.assert_close(train_ctx[:, : raw.shape[-1]].detach(), raw, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match=r"moe_router_input must be one of \('vlm_output', 'prefix_emb"):
        tiny_policy(H, chunk=T, stage=2, moe_router_input="pixels")


def test_stage2_freezes_the_vlm_by_default_and_the_stage1_network_on_request(data):
    default, _, _ = tiny_policy(H, chunk=T, stage=2)
    trainable = {n for n, p in default.named_parameters() if p.requires_grad}
    assert not any(n.startswith(VLM_PREFIX) for n in trainable)
    assert any(n.startswith("model.paligemma_with_expert.gemma_expert.") for n in trainable)
    assert {n for n in trainable if n.startswith(NEW_MODULE_PREFIXES)} == {
        n for n, _ in default.named_parameters() if n.startswith(NEW_MODULE_PREFIXES)
    }
    assert any(
        n.startswith("model.paligemma_with_expert.paligemma.model.vision_tower.")
        for n, _ in default.named_parameters()
    )

    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, stage2_trainable="new")
    trainable = {n for n, p in policy.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith(NEW_MODULE_PREFIXES) for n in trainable)
    assert {p for p in policy.get_optim_params()} == {
        p for n, p in policy.named_parameters() if n in trainable
    }
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    loss, _ = _forward(policy, pre(raw_batch(data, range(4))))
    loss.backward()
    opt.step()
    changed = {n for n, p in policy.named_parameters() if not torch.equal(p, before[n])}
    assert changed and changed <= trainable
    assert any(n.startswith("model.action_out_proj.moe.experts.") for n in changed)

    everything, pre, _ = tiny_policy(H, chunk=T, stage=2, stage2_trainable="all")
    unused = {n for n, _ in everything.named_parameters() if n.startswith(UNUSED_PREFIX)}
    assert unused and all(p.requires_grad != (n in unused) for n, p in everything.named_parameters())
    stage1, _, _ = tiny_policy(H, chunk=T, stage=1)
    assert all(p.requires_grad != n.startswith(UNUSED_PREFIX) for n, p in stage1.named_parameters())
    # the frozen LM head is really unused: trainable again, it gets no gradient from the loss
    for p in everything.parameters():
        p.requires_grad_(True)
    loss, _ = _forward(everything, pre(raw_batch(data, range(2))))
    loss.backward()
    grads = {n: p.grad for n, p in everything.named_parameters()}
    assert all(grads[n] is None for n in unused)
    assert sum(g is not None for g in grads.values()) > 0.9 * len(grads)
    with pytest.raises(ValueError, match="stage2_trainable must be one of"):
        CCVLAConfig(model_size="tiny", stage=2, stage2_trainable="backbone")


def test_inference_noise_scale_scales_the_flow_start_noise(data):
    """``--policy.inference_noise_scale``: the flow-matching integration starts from scale × N(0, I); 0 gives
    one deterministic chunk per observation, 1 is pi0's sampling."""
    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, inference_noise_scale=0.0)
    batch = pre(raw_batch(data, [0, 1]))
    shape = (2, T, policy.config.max_action_dim)

    def chunk(seed, **kw):
        torch.manual_seed(seed)
        return policy.predict_action_chunk(batch, **kw)

    assert torch.equal(chunk(0), chunk(1))  # no randomness left
    assert torch.allclose(chunk(0), chunk(0, noise=torch.zeros(shape)))
    policy.config.inference_noise_scale = 1.0
    assert not torch.allclose(chunk(0), chunk(1))
    policy.config.inference_noise_scale = 0.5
    torch.manual_seed(3)
    noise = policy.model.sample_noise(shape, torch.device("cpu"))
    assert torch.allclose(chunk(3), chunk(3, noise=0.5 * noise))
    assert torch.allclose(chunk(4, noise=noise), chunk(5, noise=noise))  # an explicit noise is used as given


def test_inference_noise_scale_must_be_non_negative():
    with pytest.raises(ValueError, match="inference_noise_scale=-0.1"):
        CCVLAConfig(inference_noise_scale=-0.1)


def test_savgol_matrix_keeps_quadratics_and_damps_jitter():
    from lerobot_ccvla.policies.ccvla.chunk_smoothing import savgol_matrix

    t = np.arange(20, dtype=float)
    quad, ramp = 0.3 - 0.02 * t + 0.004 * t**2, 0.1 + 0.8 * t
    np.testing.assert_allclose(savgol_matrix(20, 7, 2) @ quad, quad, atol=1e-12)  # the ends included
    s = savgol_matrix(20, 7)  # the default: a local line
    np.testing.assert_allclose(s @ ramp, ramp, atol=1e-12)  # a force ramp passes undelayed
    np.testing.assert_allclose(s.sum(axis=1), 1.0, atol=1e-12)
    rng = np.random.default_rng(0)
    jitter = rng.normal(0.0, 0.01, size=(4000, 20))
    out = jitter @ s.T
    step = np.diff(out[:, :6], axis=1).std() / np.diff(jitter[:, :6], axis=1).std()
    assert step < 0.2, f"step-to-step jitter over the executed actions passes {step:.2f}"
    assert out[:, 0].std() < 0.75 * jitter.std() and out[:, 10].std() < 0.45 * jitter.std()
    for bad, msg in (((20, 6), "odd"), ((20, 3, 3), "order 3"), ((5, 7), "longer than the chunk")):
        with pytest.raises(ValueError, match=msg):
            savgol_matrix(*bad)


def test_chunk_smoothing_smooths_the_sampled_chunk_but_not_the_gripper(data):
    """``--policy.chunk_smoothing=5``: the same start noise gives the chunk smoothed along time on the pose
    and wrench channels (less step-to-step jitter), the gripper channel unchanged."""
    chunk = 12
    policy, pre, _ = tiny_policy(H, chunk=chunk, stage=2)
    batch = pre(raw_batch(data, [0, 1]))
    torch.manual_seed(0)
    noise = policy.model.sample_noise((2, chunk, policy.config.max_action_dim), torch.device("cpu"))
    raw = policy.predict_action_chunk(batch, noise=noise)
    policy.config.chunk_smoothing = 5
    smooth = policy.predict_action_chunk(batch, noise=noise)
    g = schema.GRIPPER_INDEX
    assert torch.equal(smooth[..., g], raw[..., g])
    others = [i for i in range(raw.shape[-1]) if i != g]

    def roughness(x):
        return x[:, 2:, others] - 2 * x[:, 1:-1, others] + x[:, :-2, others]

    assert roughness(smooth).abs().mean() < 0.5 * roughness(raw).abs().mean()
    with pytest.raises(ValueError, match="chunk_smoothing=4 must be 0"):
        CCVLAConfig(chunk_smoothing=4)
    with pytest.raises(ValueError, match=r"chunk_smoothing=41 must be 0 .*chunk_size=40"):
        CCVLAConfig(chunk_smoothing=41)


def test_wrench_label_lead_trains_the_wrench_on_later_frames(monkeypatch):
    """``--policy.wrench_label_lead=2``: lerobot loads chunk + 2 action frames; the model is trained on the
    chunk's poses and gripper and on the wrench recorded 2 frames later; the chunk's own padding is kept."""
    lead = 2
    data = history_task(4, H, T + lead, 16, seed=1)
    policy, pre, _ = tiny_policy(H, chunk=T, stage=2, wrench_label_lead=lead)
    assert policy.config.action_delta_indices == list(range(T + lead))
    raw = raw_batch(data, range(4))
    raw["action_is_pad"][1, T - 1 :] = True
    raw["action"][..., 7:] += torch.arange(T + lead, dtype=raw["action"].dtype)[None, :, None]  # a ramp
    batch = pre(raw)
    seen = {}

    def fake_forward(images, img_masks, lang_tokens, lang_masks, state, actions, noise, time):
        seen["actions"] = actions.clone()
        return torch.ones(actions.shape[0], T, policy.config.max_action_dim)

    monkeypatch.setattr(policy.model, "forward", fake_forward)
    _, info = policy.forward(batch)
    got, full = seen["actions"][..., :13], batch["action"]
    assert got.shape == (4, T, 13)
    torch.testing.assert_close(got[..., :7], full[:, :T, :7])
    torch.testing.assert_close(got[..., 7:], full[:, lead : lead + T, 7:])
    assert not torch.allclose(got[..., 7:], full[:, :T, 7:])  # really shifted
    # padding = the chunk's: sample 1 has T - 1 valid frames, the others T
    per_sample, _ = policy.forward(batch, reduction="none")
    torch.testing.assert_close(per_sample, torch.ones(4))
    with pytest.raises(ValueError, match=r"chunk_size \+ lead = 6"):
        policy.forward({**batch, "action": batch["action"][:, :T]})
    with pytest.raises(ValueError, match="wrench_label_lead=-1 must be an int"):
        CCVLAConfig(wrench_label_lead=-1)


def test_cpu_preset_sits_between_tiny_and_small_and_trains_a_step():
    """``--policy.model_size=cpu``: 96 px images by default, ≈ 2.5× tiny's parameters, ByT5 only; one real
    forward/backward on a history-task batch."""
    policy, pre, _ = tiny_policy(H, image_size=96, chunk=T, stage=2, model_size="cpu")
    tiny, _, _ = tiny_policy(H, image_size=96, chunk=T, stage=2)
    assert CCVLAConfig(model_size="cpu").image_resolution == (96, 96)
    n_cpu, n_tiny = count_parameters(policy), count_parameters(tiny)
    assert 2.0 * n_tiny < n_cpu < 1.5e6
    data = history_task(4, H, T, 96, seed=2)
    loss, _ = _forward(policy, pre(raw_batch(data, range(4))))
    loss.backward()
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="model_size='cpu' has a 384-token vocabulary"):
        CCVLAConfig(model_size="cpu", tokenizer_name="google/paligemma-3b-pt-224")


def test_forcevla_fuses_a_force_token_with_the_vlm_output_and_starts_as_pi0(data, monkeypatch):
    """``variant=forcevla`` (FVLMoE): the untrained fusion adds exactly nothing (same chunk as pi0's path);
    its guidance is the last chunk-length tokens of one attention + sparse-MoE block over [VLM output tokens,
    force token]; the MoE's balance and z-losses enter the loss. (That the trained chunk follows the wrench:
    ``test_variants_use_force_where_they_should``.)"""
    from lerobot_ccvla.policies.ccvla.presets import PRESETS

    policy, pre, _ = tiny_policy(H, chunk=T, variant="forcevla", stage=1, moe_balance_loss_weight=0.5)
    m = policy.model
    assert m.force_history_encoder is None and m.force_fusion_proj is None
    batch = pre(raw_batch(data, range(2)))
    noise = torch.randn(2, T, policy.config.max_action_dim)
    seen = {}
    fusion_forward = m.forcevla_fusion.forward

    def spy(prefix_out, prefix_valid, wrench, horizon):
        out = fusion_forward(prefix_out, prefix_valid, wrench, horizon)
        seen.update(prefix=prefix_out.shape, valid=prefix_valid.shape, wrench=wrench.clone(), out=out.shape)
        return out

    monkeypatch.setattr(m.forcevla_fusion, "forward", spy)
    a = policy.predict_action_chunk(batch, noise=noise)
    assert seen["prefix"][0] == 2 and seen["prefix"][2] == PRESETS["tiny"].vlm.width
    assert seen["valid"] == seen["prefix"][:2] and seen["out"] == (2, T, PRESETS["tiny"].expert.width)
    torch.testing.assert_close(seen["wrench"], batch["observation.state"][:, 7:13].float())
    # the block computes only the tokens it returns: the same as running it over the whole sequence
    blk, gen = m.forcevla_fusion, torch.Generator().manual_seed(5)
    pre_out, valid = (
        torch.randn(2, 12, blk.force_in_proj.out_features, generator=gen),
        torch.ones(2, 12).bool(),
    )
    valid[1, 9:] = False
    wr = torch.randn(2, 6, generator=gen)
    with torch.no_grad():
        torch.nn.init.normal_(blk.out_proj.weight, generator=gen)
        x = torch.cat([pre_out, blk.force_in_proj(wr)[:, None]], 1)
        keep = torch.cat([valid, torch.ones(2, 1).bool()], 1)
        h = blk.attn_norm(x)
        x = x + blk.attn(h, h, h, key_padding_mask=~keep, need_weights=False)[0]
        full = blk.out_proj(x + blk.moe(blk.moe_norm(x), blk.moe_norm(x)))[:, -T:]
        torch.testing.assert_close(fusion_forward(pre_out, valid, wr, T), full)
        torch.nn.init.zeros_(blk.out_proj.weight)
    guided = m.action_out_proj
    assert guided.guidance is None  # cleared after the call
    plain = torch.nn.Linear(guided.in_features, guided.out_features)
    plain.load_state_dict(guided.state_dict())
    monkeypatch.undo()
    fusion = m.forcevla_fusion
    m.forcevla_fusion, m.action_out_proj = None, plain  # the same network without the fusion = pi0's path
    torch.testing.assert_close(policy.predict_action_chunk(batch, noise=noise), a)
    m.forcevla_fusion, m.action_out_proj = fusion, guided

    loss, info = _forward(policy, pre(raw_batch(data, range(8))))
    assert info["moe_balance_loss"] > 0 and "expert_load_0" in info
    assert loss.item() == pytest.approx(
        info["loss_fm"] + 0.5 * info["moe_balance_loss"] + 0.001 * info["moe_z_loss"], rel=1e-5
    )
    loss.backward()
    assert m.forcevla_fusion.out_proj.weight.grad.abs().sum() > 0
