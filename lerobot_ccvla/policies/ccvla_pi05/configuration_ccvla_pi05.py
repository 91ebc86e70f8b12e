"""Configuration of the π0.5 baseline at CC-VLA's backbone sizes (``--policy.type=ccvla_pi05``).

lerobot's ``pi05`` hard-codes its backbone (``gemma_2b`` + ``gemma_300m``, SigLIP So400m) and the PaliGemma
tokenizer, which a two-core CPU can neither train nor download offline. This type is lerobot's π0.5 (its
flow-matching model with the adaRMS-conditioned action expert, the state discretised into 256 bins and written
into the prompt, QUANTILES normalisation) on the size presets of :mod:`lerobot_ccvla.policies.ccvla.presets`,
with the file-free ByT5 tokenizer on the ``cpu`` and ``tiny`` sizes. The paper's π0.5 baseline sees pose and
gripper only: ``prompt_state_names`` picks those entries of the dataset's ``observation.state`` by name (the
wrench and its history are never shown to it). Its 13-D actions include the wrench columns of the dataset; the
paper executes π0.5's poses in position control (``--env.controller_mode=position`` ignores the wrench).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.utils.constants import OBS_STATE

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.chunk_blending import check_chunk_blend
from lerobot_ccvla.policies.ccvla.chunk_smoothing import check_sampling_flags
from lerobot_ccvla.policies.ccvla.presets import resolve_preset_inputs


@PreTrainedConfig.register_subclass("ccvla_pi05")
@dataclass
class CCVLAPi05Config(PI05Config):
    """π0.5 (lerobot's ``pi05``) sized by ``model_size``; the paper's pose + gripper baseline by default."""

    # Backbone size: paper (lerobot's pi05: gemma_2b + gemma_300m, 224 px), small, cpu (≈0.8 M) or tiny.
    model_size: str = "cpu"
    # Tokenizer: a Hub name or "builtin:byt5" (file-free, offline). None = the size preset's default.
    tokenizer_name: str | None = None
    # Square input image size (None = the size preset's default: 224, cpu 96, tiny 64).
    image_resolution: tuple[int, int] | None = None  # type: ignore[assignment]
    # observation.state entries written into the prompt, by name (the paper's π0.5: pose + gripper).
    prompt_state_names: list[str] = field(default_factory=lambda: [*schema.POSE_NAMES, schema.GRIPPER_NAME])
    # Names of observation.state, filled from the dataset by lerobot's make_policy (do not set).
    state_feature_names: list[str] | None = None
    # Actions predicted per inference (the CPU recipe's chunk; lerobot's pi05: 50).
    chunk_size: int = 20
    # Actions executed per inference.
    n_action_steps: int = 5
    # Inference: std of the flow-matching start noise (1 = π0.5's sampling; 0 = one deterministic chunk).
    inference_noise_scale: float = 1.0
    # Inference: window (actions, odd) of the local-line Savitzky-Golay smoothing of each chunk; 0 = off.
    chunk_smoothing: int = 0
    # Inference: actions over which a replan's new chunk is cross-faded with the previous plan (0 = off).
    chunk_blend: int = 0
    # Prompt length in tokens (ByT5 is one token per byte: the task string + the discretised state fit).
    tokenizer_max_length: int = 200
    # Never push to the Hub unless asked.
    push_to_hub: bool = False  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.image_resolution, self.tokenizer_name = resolve_preset_inputs(
            self.model_size, self.image_resolution, self.tokenizer_name
        )
        super().__post_init__()
        check_sampling_flags(self.inference_noise_scale, self.chunk_smoothing, self.chunk_size)
        check_chunk_blend(self.chunk_blend, self.chunk_size, self.n_action_steps)
        if not self.prompt_state_names:
            raise ValueError("prompt_state_names is empty: name the observation.state entries of the prompt")
        if len(set(self.prompt_state_names)) != len(self.prompt_state_names):
            raise ValueError(f"prompt_state_names has duplicates: {self.prompt_state_names}")
        if self.state_feature_names is not None:
            self.prompt_state_indices()  # checks the names

    def prompt_state_indices(self) -> list[int]:
        """Indices of ``prompt_state_names`` in ``observation.state`` (needs ``state_feature_names``)."""
        if self.state_feature_names is None:
            raise ValueError(
                "ccvla_pi05 does not know the dataset's observation.state names yet: lerobot's "
                "make_policy fills them from the dataset (set_dataset_feature_metadata), or set "
                "--policy.state_feature_names"
            )
        missing = [n for n in self.prompt_state_names if n not in self.state_feature_names]
        if missing:
            raise ValueError(
                f"prompt_state_names {missing} are not in the dataset's observation.state names "
                f"({', '.join(self.state_feature_names[:8])}, …); fix --policy.prompt_state_names "
                f"(default: {', '.join((*schema.POSE_NAMES, schema.GRIPPER_NAME))})"
            )
        return [self.state_feature_names.index(n) for n in self.prompt_state_names]

    def set_dataset_feature_metadata(self, features: dict[str, Any]) -> None:
        """Called by lerobot's ``make_policy``: record the state names the prompt picks entries by."""
        feature = features.get(OBS_STATE)
        names = None if feature is None else feature.get("names")
        if isinstance(names, dict) and len(names) == 1:
            names = next(iter(names.values()))
        if not names:
            raise ValueError(
                "ccvla_pi05 picks the prompt's state entries from observation.state by name, and the "
                "dataset's observation.state is missing or has no 'names'; record it with this plugin "
                "(lerobot_ccvla.schema.state_names)"
            )
        self.state_feature_names = [str(n) for n in names]
        self.prompt_state_indices()
