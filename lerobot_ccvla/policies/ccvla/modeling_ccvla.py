"""CC-VLA policy: lerobot's pi0 extended by subclassing (no copied modeling code).

Where the force enters the network, and why
-------------------------------------------
pi0 runs a prefix (image + language tokens, PaliGemma) and a suffix (one state token, then one
token per action of the chunk, the Gemma action expert); the suffix attends to the prefix, never
the other way round, and ``action_out_proj`` maps each action token to a velocity.

1. **Proprio state token** (all variants): the 13-D proprio state (pose, gripper, current wrench)
   goes through pi0's ``state_proj`` (the ``pi0`` variant zeroes the wrench part).
2. **Force tokens → suffix state token** (force variants): the history token
   (:class:`ForceHistoryEncoder` over the ``(h, 6)`` history) and the real-time token
   (:class:`RealTimeForceMapper` over the current wrench) are concatenated and *added* to the
   suffix state token through ``force_fusion_proj``, a zero-initialised linear map to the expert
   width. Why additive and not extra tokens: a zero-valued extra key still takes softmax mass in
   every attention layer, so the stage-II model would not start at the stage-I policy; an exact
   zero added to an existing token does. Why the suffix: the action expert is where the paper fuses
   force (the VLM prefix stays a vision-language encoder and its KV cache is unchanged).
3. **Cross-modal fusion expert → action output** (force variants): ``action_out_proj`` becomes a
   :class:`MoEResidualLinear`: ``linear(x) + Σ_top-k gate_e · expert_e(x)`` per action token ``x``.
   The router sees ``[LayerNorm(pooled VLM output), LayerNorm(force tokens)]``: the pooled output is
   the mask-weighted mean of PaliGemma's last hidden states over the prefix, i.e. the image and
   language tokens *after* the VLM has fused them (the paper's "vision-language fused feature"),
   taken by a forward hook on the VLM's final norm in the same pass pi0 already runs (the joint
   prefix+suffix pass in training, the prefix pass that fills the KV cache at inference). Experts
   are thus picked by instruction and scene (vision-language) and by contact state (force). The
   experts' last layers are zero-initialised: the residual is exactly 0 at insertion.

The ``forcevla`` baseline has none of these: ForceVLA's FVLMoE (:mod:`.forcevla_fusion`) fuses a force
token with the VLM output tokens and adds its last chunk-length tokens to the action tokens before
``action_out_proj`` (a :class:`GuidedActionOutProj`); the same hooks supply the prefix output.

Both force paths are exact zeros at initialisation, so a stage-II model initialised from a stage-I
checkpoint predicts exactly the stage-I chunk for the same noise. The MoE load-balancing and
router z-losses are added to the flow-matching loss, and the expert load is logged.

Per-call inputs (force tokens, the prefix padding mask) are stashed on ``self.model`` by
:meth:`CCVLAPytorch.force_context` around ``forward`` / ``predict_action_chunk`` (pi0's methods
have no slot for extra inputs); every new module lives under ``self.model`` so checkpoints load.
With ``gradient_checkpointing``, the router context is pinned to each checkpointed call so that
backward's recomputation of ``action_out_proj`` routes exactly as the forward did
(:meth:`CCVLAPytorch._apply_checkpoint`).
"""

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.common.vla_utils import pad_vector
from lerobot.policies.pi0.modeling_pi0 import PI0Policy, PI0Pytorch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.rtc.modeling_rtc import RTCProcessor
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from safetensors import SafetensorError
from safetensors.torch import load_file
from torch import Tensor, nn

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.checkpoint_report import LoadReport, quiet_root_records_from
from lerobot_ccvla.policies.ccvla.chunk_coherence import CoherentChunkSelector, repeat_batch
from lerobot_ccvla.policies.ccvla.chunk_queue import ChunkQueue
from lerobot_ccvla.policies.ccvla.chunk_smoothing import smooth_chunk
from lerobot_ccvla.policies.ccvla.configuration_ccvla import (
    OBS_TCP_HISTORY,
    OBS_WRENCH_DROP,
    OBS_WRENCH_HISTORY,
    CCVLAConfig,
)
from lerobot_ccvla.policies.ccvla.force_encoder import ForceHistoryEncoder, RealTimeForceMapper
from lerobot_ccvla.policies.ccvla.forcevla_fusion import FVLMoEBlock, GuidedActionOutProj
from lerobot_ccvla.policies.ccvla.label_lead import lead_wrench_targets
from lerobot_ccvla.policies.ccvla.moe import FusionMoEResidualLinear, MoEResidualLinear, SparseMoE
from lerobot_ccvla.policies.ccvla.presets import PRESETS, build_backbone
from lerobot_ccvla.policies.ccvla.relative_position import position_chunk_absolute, position_targets_relative
from lerobot_ccvla.policies.ccvla.relative_wrench import wrench_chunk_absolute, wrench_targets_relative
from lerobot_ccvla.policies.ccvla.weight_ema import WeightEMAPolicyMixin
from lerobot_ccvla.policies.ccvla.wrench_events import DropReplanTrigger

logger = logging.getLogger(__name__)

# Keys of modules that do not exist in pi0 / a stage-I checkpoint (fresh when initialising stage II).
NEW_MODULE_PREFIXES = (
    "model.force_history_encoder.",
    "model.force_rt_mapper.",
    "model.force_fusion_proj.",
    "model.router_vl_norm.",
    "model.router_force_norm.",
    "model.action_out_proj.moe.",
    "model.forcevla_fusion.",
)
VLM_PREFIX = "model.paligemma_with_expert.paligemma."  # the VLM incl. vision tower and projector
# pi0 never calls its action expert's LM head (actions leave through action_out_proj): kept in checkpoints
# for compatibility, never trained (257k × 1024 at the paper size: optimizer state, DDP traffic for nothing)
UNUSED_PREFIX = "model.paligemma_with_expert.gemma_expert.lm_head."
_HUB_KWARGS = (
    "force_download",
    "resume_download",
    "proxies",
    "token",
    "cache_dir",
    "local_files_only",
    "revision",
)
_LOADING_CHECKPOINT: ContextVar[bool] = ContextVar("ccvla_loading_checkpoint", default=False)


class CCVLAPytorch(PI0Pytorch):
    """pi0's flow-matching model + force encoders + zero-initialised fusion + sparse-MoE residual."""

    def __init__(self, config: CCVLAConfig, rtc_processor: RTCProcessor | None = None) -> None:
        nn.Module.__init__(self)  # pi0's __init__ would build the stock backbone; we size it by preset
        self.config = config
        self.rtc_processor = rtc_processor
        spec = PRESETS[config.model_size]
        self.paligemma_with_expert = build_backbone(
            config.model_size,
            precision=config.dtype,
            image_size=config.image_resolution[0],
            freeze_vision_encoder=config.freeze_vision_encoder,
            train_expert_only=config.train_expert_only,
        )
        width = spec.expert.width
        # pi0's five heads, same names and shapes (pi0_base keys load)
        self.action_in_proj = nn.Linear(config.max_action_dim, width)
        self.action_out_proj: nn.Linear = nn.Linear(width, config.max_action_dim)
        self.state_proj = nn.Linear(config.max_state_dim, width)
        self.action_time_mlp_in = nn.Linear(2 * width, width)
        self.action_time_mlp_out = nn.Linear(width, width)
        self.gradient_checkpointing_enabled = False

        self.force_history_encoder: ForceHistoryEncoder | None = None
        self.force_rt_mapper: RealTimeForceMapper | None = None
        self.force_fusion_proj: nn.Linear | None = None
        if config.force_modules_enabled:
            n_tokens = 2 if config.use_history_encoder else 1
            if config.use_history_encoder:
                self.force_history_encoder = ForceHistoryEncoder(
                    history_len=config.history_len,
                    patch_len=config.force_patch_len,
                    in_channels=config.history_channels,
                    embed_dim=config.force_embed_dim,
                    out_dim=config.force_token_dim,
                    num_heads=config.force_num_heads,
                    mlp_ratio=config.force_mlp_ratio,
                    dropout=config.force_dropout,
                )
            self.force_rt_mapper = RealTimeForceMapper(
                out_dim=config.force_token_dim, hidden_dim=config.rt_force_hidden_dim
            )
            force_dim = n_tokens * config.force_token_dim
            self.force_fusion_proj = nn.Linear(force_dim, width)
            nn.init.zeros_(self.force_fusion_proj.weight)
            nn.init.zeros_(self.force_fusion_proj.bias)
            self.router_vl_norm = nn.LayerNorm(spec.vlm.width)
            self.router_force_norm = nn.LayerNorm(force_dim)
            self.action_out_proj = FusionMoEResidualLinear.from_linear(
                self.action_out_proj,
                router_dim=spec.vlm.width + force_dim,
                num_experts=config.moe_num_experts,
                top_k=config.moe_top_k,
                hidden_dim=config.moe_hidden_dim,
                zero_init_output=True,
            )
        self.forcevla_fusion: FVLMoEBlock | None = None
        if config.uses_fvlmoe:
            self.forcevla_fusion = FVLMoEBlock(
                spec.vlm.width, width, config.fvlmoe_num_heads, config.moe_num_experts, config.moe_top_k,
                config.moe_hidden_dim,
            )  # fmt: skip
            self.action_out_proj = GuidedActionOutProj.from_linear(self.action_out_proj)
        self._force_feature: Tensor | None = None
        self._prefix_pad_masks: Tensor | None = None
        self._fused_prefix: Tensor | None = None  # the VLM's normed prefix output of this call (B, L, W_vlm)
        self._suffix_delta: Tensor | None = None
        if self.force_enabled or self.forcevla_fusion is not None:
            # pi0 calls the backbone's forward() directly (no module hooks); its VLM's final norm is called
            # as a module in every pass that runs the prefix, and only there
            vlm_norm = self.paligemma_with_expert.paligemma.model.language_model.norm
            vlm_norm.register_forward_hook(self._route_on_fused_prefix)

        if config.compile_model:
            torch.set_float32_matmul_precision("high")
            self.sample_actions = torch.compile(self.sample_actions, mode=config.compile_mode)
            self.forward = torch.compile(self.forward, mode=config.compile_mode)

    @property
    def force_enabled(self) -> bool:
        return self.force_fusion_proj is not None

    def _apply_checkpoint(self, func, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202 - pi0's
        """pi0's gradient checkpointing, with the MoE routing of this call pinned for the recomputation.

        pi0 checkpoints ``action_out_proj``: backward runs it again, after :meth:`force_context` has
        cleared the router context, so the MoE residual would be skipped (a different graph: "A different
        number of tensors was saved"). The context set when the checkpoint is taken is restored around
        the recomputation (and the forward's ``aux`` kept), so both passes compute the same function.
        """
        layer = self.action_out_proj
        if self.force_enabled or self.forcevla_fusion is not None:
            self._ensure_router_context()
        if isinstance(layer, GuidedActionOutProj) and self.gradient_checkpointing_enabled and self.training:
            guidance = layer.guidance  # cleared by force_context before backward recomputes the layer

            def guided(*a: Any, **kw: Any) -> Any:
                old, layer.guidance = layer.guidance, guidance
                try:
                    return func(*a, **kw)
                finally:
                    layer.guidance = old

            return super()._apply_checkpoint(guided, *args, **kwargs)
        ctx = layer.router_context if isinstance(layer, MoEResidualLinear) else None
        if ctx is None or not (self.gradient_checkpointing_enabled and self.training):
            return super()._apply_checkpoint(func, *args, **kwargs)
        first_run = True

        def pinned(*a: Any, **kw: Any) -> Any:
            nonlocal first_run
            if first_run:
                first_run = False
                return func(*a, **kw)
            with layer.recomputing_with(ctx):
                return func(*a, **kw)

        return super()._apply_checkpoint(pinned, *args, **kwargs)

    @contextmanager
    def force_context(self, proprio: Tensor, history: Tensor | None) -> Iterator[None]:
        """Encode the force inputs once for this call; cleared on exit.

        Args:
            proprio: normalised proprio state ``(B, 13)`` (the current wrench is ``[:, 7:13]``).
            history: normalised wrench history ``(B, h, 6)``, oldest first (None if unused).
        """
        if self.forcevla_fusion is not None:  # ForceVLA: the raw (normalised) wrench becomes its force token
            self._force_feature = proprio[:, schema.WRENCH_SLICE].float()
            try:
                yield
            finally:
                self._force_feature = self._prefix_pad_masks = self._fused_prefix = None
                self.action_out_proj.guidance = None
            return
        if not self.force_enabled:
            yield
            return
        feats = []
        if self.force_history_encoder is not None:
            if history is None:
                raise ValueError(
                    f"this ccvla variant needs '{OBS_WRENCH_HISTORY}' (run the ccvla preprocessor)"
                )
            feats.append(self.force_history_encoder(history.float()))
        feats.append(self.force_rt_mapper(proprio[:, schema.WRENCH_SLICE].float()))
        self._force_feature = torch.cat(feats, dim=-1)
        try:
            yield
        finally:
            self._force_feature = self._prefix_pad_masks = self._fused_prefix = self._suffix_delta = None
            self.action_out_proj.set_router_context(None)
            self.action_out_proj._eval_cache = None

    def embed_prefix(self, images, img_masks, lang_tokens, lang_masks) -> tuple[Tensor, Tensor, Tensor]:
        """pi0's prefix; also stashes its padding mask ``(B, L)`` for pooling the VLM's output."""
        embs, pad_masks, att_masks = super().embed_prefix(images, img_masks, lang_tokens, lang_masks)
        if self.forcevla_fusion is not None:
            self._prefix_pad_masks = pad_masks
        if self.force_enabled:
            self._prefix_pad_masks = pad_masks
            if self.config.moe_router_input == "prefix_embeddings" and self._force_feature is not None:
                self._fused_prefix = embs  # ablation: route on the VLM's input instead of its output
        return embs, pad_masks, att_masks

    def pooled_prefix_output(self, prefix_out: Tensor) -> Tensor:
        """Mask-weighted mean ``(B, W_vlm)`` of the VLM's last hidden states ``(B, L, W_vlm)`` (float32)."""
        m = self._prefix_pad_masks.to(torch.float32)[..., None]
        return (prefix_out.float() * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)

    def _route_on_fused_prefix(self, module: nn.Module, args: Any, output: Any) -> None:
        """Forward hook of the VLM's final norm: set the MoE router context from the fused prefix output.

        ``output`` is the normed last hidden state of the prefix ``(B, L, W_vlm)`` (with the norm's gate
        when it returns a tuple). The denoising steps (cached prefix) never run this norm and keep the
        context of the chunk's prefix pass. Outside :meth:`force_context` (e.g. a gradient-checkpoint
        recomputation during backward) it does nothing.
        """
        on_output = self.forcevla_fusion is not None or self.config.moe_router_input == "vlm_output"
        if self._force_feature is not None and on_output:
            # only a reference: no autograd op inside a checkpointed region
            self._fused_prefix = output[0] if isinstance(output, tuple) else output

    def _ensure_router_context(self) -> None:
        """Once per call, after the prefix pass: router context = [norm(pooled fused prefix), norm(force)].

        Called where pi0 continues after the VLM has run (the next ``_apply_checkpoint`` in training,
        ``embed_suffix`` of the first denoising step at inference), outside any checkpointed region, so a
        gradient-checkpoint recomputation sees the same graph as the forward."""
        layer = self.action_out_proj
        if self.forcevla_fusion is not None:  # ForceVLA: its guidance tokens, once per call
            if self._fused_prefix is not None and self._force_feature is not None and layer.guidance is None:
                layer.guidance = self.forcevla_fusion(
                    self._fused_prefix, self._prefix_pad_masks, self._force_feature, self.config.chunk_size
                )
            return
        if self._fused_prefix is None or self._force_feature is None or layer.router_context is not None:
            return
        vl = self.router_vl_norm(self.pooled_prefix_output(self._fused_prefix))
        layer.set_router_context(torch.cat([vl, self.router_force_norm(self._force_feature)], dim=-1))

    def embed_suffix(self, state, noisy_actions, timestep):  # noqa: ANN001, ANN201 - pi0's signature
        """pi0's suffix; adds the fused force tokens to the state token (the router context is set by
        :meth:`_route_on_fused_prefix` once the VLM has run)."""
        embs, pad_masks, att_masks, adarms_cond = super().embed_suffix(state, noisy_actions, timestep)
        if self.forcevla_fusion is not None:
            self._ensure_router_context()  # inference: the prefix pass has just filled the KV cache
        if not self.force_enabled:
            return embs, pad_masks, att_masks, adarms_cond
        if self._force_feature is None:
            raise RuntimeError(
                "ccvla force modules need CCVLAPytorch.force_context (call through CCVLAPolicy)"
            )
        self._ensure_router_context()  # inference: the prefix pass has just filled the KV cache
        delta = self._suffix_delta
        if delta is None:  # once per call: constant over the denoising steps of a chunk
            force = self._force_feature
            delta = self.force_fusion_proj(force).to(embs.dtype)  # (B, W_expert); exactly 0 at init
            if not self.training:
                self._suffix_delta = delta
        if torch.is_grad_enabled():
            embs = torch.cat([embs[:, :1] + delta[:, None], embs[:, 1:]], dim=1)
        else:  # inference, once per denoising step: pi0's freshly built suffix can be updated in place
            embs[:, 0] += delta
        return embs, pad_masks, att_masks, adarms_cond


class CCVLAPolicy(WeightEMAPolicyMixin, PI0Policy):
    """CC-VLA policy (``--policy.type=ccvla``): pi0 + force history encoder + sparse-MoE fusion."""

    config_class = CCVLAConfig
    name = "ccvla"

    def __init__(self, config: CCVLAConfig, **kwargs: Any) -> None:
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        meta = kwargs.get("dataset_meta")  # lerobot's make_policy passes the training dataset's metadata
        if meta is not None:
            features = getattr(meta, "features", None)
            if config.state_feature_names is None and isinstance(features, dict):
                config.set_dataset_feature_metadata(features)  # make_policy does it first; direct callers too
            root = getattr(meta, "root", None)
            config.set_dataset_rates(
                getattr(meta, "fps", None), schema.read_rate_contract(root) if root is not None else None
            )
        self.config = config
        self.init_rtc_processor()
        self.model = CCVLAPytorch(config, rtc_processor=self.rtc_processor)
        if config.gradient_checkpointing:
            self.model.gradient_checkpointing_enable()
        self.load_report: LoadReport | None = None
        if config.init_from and not _LOADING_CHECKPOINT.get():
            self.load_report = self.load_weights(config.init_from, allow_partial=True)
        if config.stage == 2 and not config.init_from and not _LOADING_CHECKPOINT.get():
            logger.warning(
                "ccvla stage 2 without --policy.init_from: the backbone starts from random weights"
            )
        if config.stage == 2 and self.model.force_enabled:
            self.freeze_for_stage2(config.stage2_trainable)
        for name, param in self.named_parameters():
            if name.startswith(UNUSED_PREFIX):
                param.requires_grad_(False)
        self.model.to(config.device)
        self.reset()

    def freeze_for_stage2(self, trainable: str) -> None:
        """Stage-II freezing: ``"expert"`` (the paper) freezes the PaliGemma VLM and its vision tower and
        trains the action expert, pi0's heads and the force branch; ``"new"`` trains only the force branch
        (:data:`NEW_MODULE_PREFIXES`); ``"all"`` trains every parameter pi0 uses (:data:`UNUSED_PREFIX` never
        trains)."""
        if trainable == "all":
            return
        for name, param in self.named_parameters():
            if trainable == "new":
                param.requires_grad_(name.startswith(NEW_MODULE_PREFIXES))
            elif name.startswith(VLM_PREFIX):
                param.requires_grad_(False)

    # ---- weights --------------------------------------------------------------------------------
    @staticmethod
    def _resolve_weights(source: str | Path, **hub_kwargs: Any) -> Path:
        local = Path(source)
        if local.is_dir():
            file = local / "model.safetensors"
            if not file.is_file():
                raise FileNotFoundError(f"{file} does not exist: refusing to continue with random weights")
            return file
        from transformers.utils import cached_file

        try:
            resolved = cached_file(str(source), "model.safetensors", **hub_kwargs)
        except Exception as e:  # noqa: BLE001 - re-raised with context, never a silent random init
            raise OSError(f"could not fetch model.safetensors from {source!r}: {e}") from e
        if resolved is None:
            raise OSError(f"could not fetch model.safetensors from {source!r}")
        return Path(resolved)

    def load_weights(self, source: str | Path, allow_partial: bool, **hub_kwargs: Any) -> LoadReport:
        """Load weights non-strictly and report; raises if the file is absent or nothing matches.

        Args:
            source: a ``pretrained_model`` directory or a Hub id (pi0 or ccvla weights).
            allow_partial: if False (loading a ccvla checkpoint), any missing, unexpected or
                mismatched key raises.
        """
        file = self._resolve_weights(source, **hub_kwargs)
        try:
            raw = load_file(str(file))
        except (SafetensorError, OSError) as e:
            raise OSError(
                f"{file} is not a readable safetensors file ({e}): the checkpoint is truncated or corrupt "
                "(an interrupted save, copy or download?). Save or copy it again, or use another checkpoint"
            ) from e
        with quiet_root_records_from(PI0Policy._fix_pytorch_state_dict_keys.__name__):
            fixed = self._fix_pytorch_state_dict_keys(raw, self.config)  # warns about every patch embedding
        incoming = {k if k.startswith("model.") else f"model.{k}": v for k, v in fixed.items()}
        own = self.state_dict()
        report = LoadReport(source=str(source))
        usable = {}
        for key, value in incoming.items():
            if key not in own:
                report.unexpected.append(key)
            elif tuple(own[key].shape) != tuple(value.shape):
                report.mismatched.append(f"{key} {tuple(value.shape)}->{tuple(own[key].shape)}")
            else:
                usable[key] = value
        self.load_state_dict(usable, strict=False)
        loaded_ptrs = {own[k].data_ptr() for k in usable}
        for key, tensor in own.items():
            if key in usable or tensor.data_ptr() in loaded_ptrs:  # tied weights count as loaded
                continue
            target = report.fresh_new_modules if key.startswith(NEW_MODULE_PREFIXES) else report.missing
            target.append(key)
        report.loaded = len(usable)
        if report.loaded == 0:
            raise ValueError(f"no tensor of {source!r} matches this ccvla model:\n{report.summary()}")
        problems = report.missing or report.unexpected or report.mismatched
        if not allow_partial and (problems or report.fresh_new_modules):
            raise RuntimeError(
                f"checkpoint does not match the ccvla config:\n{report.summary()}\n"
                "To start a new stage from other weights use --policy.init_from=<pretrained_model dir>."
            )
        (logger.warning if problems else logger.info)(report.summary())
        return report

    @classmethod
    def from_pretrained(
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: PreTrainedConfig | None = None,
        strict: bool = True,
        **kwargs: Any,
    ) -> "CCVLAPolicy":
        """Load a ccvla checkpoint (``config.json`` + ``model.safetensors``); ``init_from`` is not re-applied.

        With ``strict`` (default) every key must match; otherwise the mismatch is reported in
        ``policy.load_report``. A missing file raises instead of returning random weights.
        """
        hub_kwargs = {k: kwargs.pop(k) for k in _HUB_KWARGS if k in kwargs and kwargs[k] is not None}
        if config is None:
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path, **hub_kwargs)
        token = _LOADING_CHECKPOINT.set(True)
        try:
            policy = cls(config, **kwargs)
        finally:
            _LOADING_CHECKPOINT.reset(token)
        cached_kwargs = {k: v for k, v in hub_kwargs.items() if k != "resume_download"}
        policy.load_report = policy.load_weights(
            pretrained_name_or_path, allow_partial=not strict, **cached_kwargs
        )
        policy.stash_online_weights(Path(pretrained_name_or_path))  # for lerobot-train --resume
        policy.to(config.device)
        policy.eval()
        return policy

    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    # ---- inputs ---------------------------------------------------------------------------------
    def _proprio(self, batch: dict[str, Tensor]) -> Tensor:
        state = batch[OBS_STATE]
        if state.shape[-1] != schema.PROPRIO_DIM:
            raise ValueError(
                f"ccvla expects the 13-D proprio observation.state produced by the ccvla_split_state "
                f"processor step, got {state.shape[-1]} entries: run the policy's preprocessor first"
            )
        return state

    def prepare_state(self, batch: dict[str, Tensor]) -> Tensor:
        """Pad the proprio state to ``max_state_dim``; the no-force ``pi0`` variant drops the wrench."""
        state = self._proprio(batch)
        if not self.config.state_includes_wrench:
            state = state[..., : schema.GRIPPER_INDEX + 1]
        return pad_vector(state, self.config.max_state_dim)

    def _force_inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """The proprio state and the history encoder's input ``(B, h, 6)``, or ``(B, h, 9)`` with the TCP
        history appended to the wrench history (``--policy.tcp_history``)."""
        history = batch.get(OBS_WRENCH_HISTORY)
        if self.config.tcp_history and history is not None and self.config.use_history_encoder:
            tcp = batch.get(OBS_TCP_HISTORY)
            if tcp is None:
                raise ValueError(
                    f"--policy.tcp_history needs '{OBS_TCP_HISTORY}' (run the ccvla preprocessor, whose "
                    "ccvla_split_state step writes it from the state's tcp_history.* entries)"
                )
            history = torch.cat([history, tcp.to(history.dtype)], dim=-1)
        return self._proprio(batch), history

    def _action_parts(self, action_dim: int) -> dict[str, list[int]]:
        names = self.config.action_feature_names or (list(schema.ACTION_NAMES) if action_dim == 13 else None)
        if names is None or len(names) != action_dim:
            raise ValueError(
                f"ccvla needs the 13 named actions of lerobot_ccvla.schema.ACTION_NAMES, got {names}"
            )
        pos = {n: i for i, n in enumerate(names)}
        missing = [n for n in schema.ACTION_NAMES if n not in pos]
        if missing:
            raise ValueError(
                f"the action feature lacks {missing}; expected lerobot_ccvla.schema.ACTION_NAMES"
            )
        return {
            "pose": [pos[n] for n in schema.POSE_NAMES],
            "gripper": [pos[schema.GRIPPER_NAME]],
            "wrench": [pos[n] for n in schema.WRENCH_NAMES],
        }

    # ---- inference ------------------------------------------------------------------------------
    def reset(self) -> None:
        super().reset()
        self._coherence = CoherentChunkSelector()
        self._queue = ChunkQueue(self.config.n_action_steps, self.config.chunk_blend)
        drop_n = self.config.replan_on_drop_n
        self._drop_trigger = DropReplanTrigger(drop_n) if drop_n else None

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        """The next action ``(B, 13)`` (normalised) from a queue of ``n_action_steps`` (:mod:`.chunk_queue`).

        As pi0's queue, refilled when empty; with ``coherent_samples`` K > 1 each refill samples K chunks and
        queues the one most coherent with the previous chunk (:mod:`.chunk_coherence`); with ``chunk_blend``
        m > 0 a refill's first m actions are cross-faded with the previous plan (:mod:`.chunk_blending`); with
        ``replan_on_drop_n`` > 0 a row whose force drops suddenly replans at once (:mod:`.wrench_events`),
        the batch's other rows keep their plans.
        """
        if self._rtc_enabled():
            raise ValueError("RTC is not supported by select_action; use predict_action_chunk with it")
        self.eval()
        fired = None
        if self._drop_trigger is not None:
            fired = self._drop_trigger(self._wrench_drop(batch))
        if len(self._queue) == 0:
            self._queue.refill(self._sample_chunk(batch))
        elif fired is not None and bool(fired.any()):
            self._queue.refill(self._sample_chunk(batch, rows=fired), rows=fired)
        return self._queue.pop()

    def _sample_chunk(self, batch: dict[str, Tensor], rows: Tensor | None = None) -> Tensor:
        """A chunk ``(B, T, 13)`` per row; with ``coherent_samples`` K > 1 the most coherent of K samples
        (``rows``: only those rows replan early, the others' coherence reference stays)."""
        k = self.config.coherent_samples
        if k <= 1:
            return self.predict_action_chunk(batch)
        chunks = self.predict_action_chunk(repeat_batch(batch, k))
        executed = self._queue.executed
        shift = self.config.n_action_steps if executed is None else executed
        return self._coherence.select(chunks.view(-1, k, *chunks.shape[1:]), shift, rows=rows)

    @staticmethod
    def _wrench_drop(batch: dict[str, Tensor]) -> Tensor:
        drop = batch.get(OBS_WRENCH_DROP)
        if drop is None:
            raise ValueError(
                f"replan_on_drop_n needs {OBS_WRENCH_DROP!r} from the ccvla_wrench_events pre-processor "
                "step; this checkpoint's saved pre-processor predates it: retrain, or leave "
                "--policy.replan_on_drop_n=0"
            )
        return drop

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Full chunk ``(B, chunk_size, 13)``: pose, gripper, feed-forward wrench (normalised).

        ``kwargs`` go to pi0's ``sample_actions`` (e.g. ``noise`` ``(B, chunk, max_action_dim)``); without an
        explicit ``noise`` the start noise is ``config.inference_noise_scale`` × N(0, I).
        """
        if self.training:  # eval before encoding the force inputs (pi0's method calls eval() again)
            self.eval()
        scale = self.config.inference_noise_scale
        if scale != 1.0 and kwargs.get("noise") is None:
            state = batch[OBS_STATE]
            shape = (state.shape[0], self.config.chunk_size, self.config.max_action_dim)
            kwargs["noise"] = scale * self.model.sample_noise(shape, state.device)
        with self.model.force_context(*self._force_inputs(batch)):
            chunk = super().predict_action_chunk(batch, **kwargs)
        if self.config.relative_wrench:
            chunk = wrench_chunk_absolute(chunk, batch)
        if self.config.relative_position:
            chunk = position_chunk_absolute(chunk, batch)
        return smooth_chunk(chunk, self.config.chunk_smoothing) if self.config.chunk_smoothing else chunk

    # ---- training -------------------------------------------------------------------------------
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Flow-matching loss masked by ``action_is_pad`` + MoE aux losses; logs part losses, expert load.

        Returns the scalar loss (``reduction="mean"``) or per-sample losses ``(B,)`` (``"none"``).
        """
        c = self.config
        if c.wrench_label_lead:
            wrench = self._action_parts(c.output_features[ACTION].shape[0])["wrench"]
            batch = lead_wrench_targets(batch, wrench, c.chunk_size, c.wrench_label_lead)
        if c.relative_wrench:
            batch = wrench_targets_relative(batch, ACTION)
        if c.relative_position:
            batch = position_targets_relative(batch, ACTION)
        images, img_masks = self._preprocess_images(batch)
        lang_tokens, lang_masks = batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]
        state = self.prepare_state(batch)
        actions = self.prepare_action(batch)
        noise = self.model.sample_noise(actions.shape, actions.device)
        time = self.model.sample_time(actions.shape[0], actions.device)
        aux_src = self.model.forcevla_fusion.moe if c.uses_fvlmoe else self.model.action_out_proj
        if isinstance(aux_src, MoEResidualLinear | SparseMoE):
            aux_src.aux = {}  # never report a previous call's routing
        with self.model.force_context(*self._force_inputs(batch)):
            losses = self.model.forward(
                images, img_masks, lang_tokens, lang_masks, state, actions, noise, time
            )
            aux = dict(getattr(aux_src, "aux", {}) or {})

        action_dim = self.config.output_features[ACTION].shape[0]
        losses = losses[:, :, :action_dim]  # (B, T, 13)
        parts = self._action_parts(action_dim)
        pad = batch.get("action_is_pad")
        valid = torch.ones(losses.shape[:2], device=losses.device) if pad is None else (~pad.bool()).float()
        weights = torch.ones(action_dim, device=losses.device)
        weights[parts["wrench"]] = self.config.wrench_loss_weight
        per_token = (losses * weights).mean(dim=-1) * valid  # (B, T)
        per_sample = per_token.sum(dim=1) / valid.sum(dim=1).clamp_min(1.0)
        n_valid = valid.sum().clamp_min(1.0)
        loss_fm = per_token.sum() / n_valid

        aux_loss = losses.new_zeros(())
        loss_dict: dict[str, Any] = {}
        for part, idx in parts.items():
            loss_dict[f"loss_{part}"] = ((losses[..., idx].mean(dim=-1) * valid).sum() / n_valid).item()
        if aux:
            aux_loss = (
                self.config.moe_balance_loss_weight * aux["balance_loss"]
                + self.config.moe_z_loss_weight * aux["z_loss"]
            )
            loss_dict["moe_balance_loss"] = aux["balance_loss"].item()
            loss_dict["moe_z_loss"] = aux["z_loss"].item()
            for e, load in enumerate(aux["expert_load"].tolist()):
                loss_dict[f"expert_load_{e}"] = load
        loss_dict["loss_fm"] = loss_fm.item()
        if reduction == "none":
            out = per_sample + aux_loss
            loss_dict["loss"] = out.mean().item()
            return out, loss_dict
        loss = loss_fm + aux_loss
        loss_dict["loss"] = loss.item()
        return loss, loss_dict
