"""The sized π0.5 baseline: lerobot's :class:`PI05Policy` with a backbone built from a size preset.

Only the model's ``__init__`` differs from lerobot's (it sizes the PaliGemma + adaRMS action expert by
:func:`lerobot_ccvla.policies.ccvla.presets.build_backbone` and the four heads by the expert's width); the
prefix/suffix embedding, flow-matching loss, sampling and action queue are lerobot's π0.5. Loading is strict:
lerobot's ``PI05Policy.from_pretrained`` prints and returns a randomly initialised model when the weights do
not fit, which would evaluate a random policy; here a checkpoint of another size or type is an error.
"""

from __future__ import annotations

import builtins
from pathlib import Path
from typing import Any, TypeVar

import torch
from lerobot.policies.pi05.modeling_pi05 import PI05Policy, PI05Pytorch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.rtc.modeling_rtc import RTCProcessor
from lerobot.utils.constants import OBS_LANGUAGE_TOKENS
from torch import Tensor, nn

from lerobot_ccvla.policies.ccvla.chunk_queue import ChunkQueue
from lerobot_ccvla.policies.ccvla.chunk_smoothing import smooth_chunk
from lerobot_ccvla.policies.ccvla.presets import PRESETS, build_backbone
from lerobot_ccvla.policies.ccvla_pi05.configuration_ccvla_pi05 import CCVLAPi05Config

T = TypeVar("T", bound="CCVLAPi05Policy")


class CCVLAPi05Pytorch(PI05Pytorch):
    """lerobot's π0.5 flow-matching model on a preset-sized backbone (adaRMS expert, no state projection)."""

    def __init__(self, config: CCVLAPi05Config, rtc_processor: RTCProcessor | None = None) -> None:
        nn.Module.__init__(self)  # π0.5's __init__ would build the stock 2B backbone
        self.config = config
        self.rtc_processor = rtc_processor
        self.paligemma_with_expert = build_backbone(
            config.model_size,
            precision=config.dtype,
            image_size=config.image_resolution[0],
            freeze_vision_encoder=config.freeze_vision_encoder,
            train_expert_only=config.train_expert_only,
            expert_adarms=True,
        )
        width = PRESETS[config.model_size].expert.width
        # π0.5's heads, same names and shapes as lerobot's
        self.action_in_proj = nn.Linear(config.max_action_dim, width)
        self.action_out_proj = nn.Linear(width, config.max_action_dim)
        self.time_mlp_in = nn.Linear(width, width)
        self.time_mlp_out = nn.Linear(width, width)
        self.gradient_checkpointing_enabled = False
        if config.compile_model:
            torch.set_float32_matmul_precision("high")
            self.sample_actions = torch.compile(self.sample_actions, mode=config.compile_mode)
            self.forward = torch.compile(self.forward, mode=config.compile_mode)


class CCVLAPi05Policy(PI05Policy):
    """π0.5 at a preset size (``--policy.type=ccvla_pi05``); see the module docstring."""

    config_class = CCVLAPi05Config
    name = "ccvla_pi05"

    def __init__(self, config: CCVLAPi05Config, **kwargs: Any) -> None:
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        meta = kwargs.get("dataset_meta")  # lerobot's make_policy passes the training dataset's metadata
        if meta is not None and config.state_feature_names is None:
            config.set_dataset_feature_metadata(meta.features)
        self.config = config
        self.init_rtc_processor()
        self.model = CCVLAPi05Pytorch(config, rtc_processor=self.rtc_processor)
        if config.gradient_checkpointing:
            self.model.gradient_checkpointing_enable()
        self.model.to(config.device)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._queue = ChunkQueue(self.config.n_action_steps, self.config.chunk_blend)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        """π0.5's queue of ``n_action_steps`` actions (``lerobot_ccvla.policies.ccvla.chunk_queue``); with
        ``chunk_blend`` m > 0 each refill's first m actions are cross-faded with the previous plan."""
        if self._rtc_enabled():
            raise ValueError("RTC is not supported by select_action; use predict_action_chunk with it")
        self.eval()
        if len(self._queue) == 0:
            self._queue.refill(self.predict_action_chunk(batch))
        return self._queue.pop()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """π0.5's normalised chunk ``(B, chunk_size, D)`` with the ccvla types' evaluation sampling flags:
        start noise × ``inference_noise_scale`` and ``chunk_smoothing``."""
        scale = self.config.inference_noise_scale
        if scale != 1.0 and kwargs.get("noise") is None:
            tokens = batch[OBS_LANGUAGE_TOKENS]
            shape = (tokens.shape[0], self.config.chunk_size, self.config.max_action_dim)
            kwargs["noise"] = scale * self.model.sample_noise(shape, tokens.device)
        chunk = super().predict_action_chunk(batch, **kwargs)
        return smooth_chunk(chunk, self.config.chunk_smoothing) if self.config.chunk_smoothing else chunk

    @classmethod
    def from_pretrained(
        cls: builtins.type[T], pretrained_name_or_path: str | Path, *, strict: bool = True, **kwargs: Any
    ) -> T:
        """lerobot's standard (strict) safetensors loading instead of π0.5's forgiving one."""
        try:
            return super(PI05Policy, cls).from_pretrained(pretrained_name_or_path, strict=strict, **kwargs)
        except RuntimeError as e:
            if "state_dict" not in str(e) and "size mismatch" not in str(e):
                raise
            raise ValueError(
                f"{pretrained_name_or_path}: the weights do not fit a ccvla_pi05 policy of this config "
                f"(another --policy.model_size or policy type?): {str(e).splitlines()[0]}"
            ) from e
