"""Backbone size presets of CC-VLA and the backbone class for the non-stock sizes.

Three sizes (``--policy.model_size``):

* ``paper``: lerobot's stock :class:`PaliGemmaWithExpertModel` (PaliGemma ``gemma_2b`` + a
  ``gemma_300m`` action expert, SigLIP So400m at 224 px), weight-compatible with ``lerobot/pi0_base``.
* ``small``: ``gemma_300m`` + ``gemma_300m`` with the multi-modal projector sized to the 1024-wide
  VLM (lerobot's own ``gemma_300m`` preset keeps a 2048-wide projector and crashes in forward).
  Keeps the PaliGemma vocabulary, so the PaliGemma tokenizer works; weights are not pi0_base's.
* ``cpu``: ≈ 0.8 M parameters, still minutes of training on two CPU cores (≈ 1.8× tiny's step time on
  synthetic batches): a 2-layer, 64-wide vision tower on 96 px images (12 px patches), 3-layer, 96-wide towers
  and the ByT5 vocabulary.
* ``tiny``: a few hundred thousand parameters for CPU tests, with a file-free ByT5 vocabulary (384).

The non-stock sizes reuse every method of lerobot's backbone and only replace its ``__init__``,
which in lerobot hard-codes the vocabulary, the SigLIP size and the projector width.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.policies.pi0.modeling_pi0 import GemmaConfig, PaliGemmaWithExpertModel, get_gemma_config
from lerobot.policies.pi_gemma import PaliGemmaForConditionalGenerationWithPiGemma, PiGemmaForCausalLM
from torch import nn
from transformers.models.auto import CONFIG_MAPPING

MODEL_SIZES = ("paper", "small", "cpu", "tiny")
PALIGEMMA_VOCAB = 257152
BYT5_VOCAB = 384  # transformers.ByT5Tokenizer(): 256 bytes + 3 specials + 125 extra ids


@dataclass(frozen=True)
class VisionSpec:
    """SigLIP tower size."""

    hidden_size: int
    num_layers: int
    num_heads: int
    intermediate_size: int
    patch_size: int


@dataclass(frozen=True)
class BackboneSpec:
    """Everything that sizes the VLM + action-expert backbone.

    lerobot's fused attention (``compute_layer_complete``) concatenates both towers per layer, so
    both need 8 heads, the same head_dim, kv heads and depth; ``projection_dim`` equals the VLM width.
    """

    vlm: GemmaConfig
    expert: GemmaConfig
    vocab_size: int
    vision: VisionSpec
    default_image_size: int
    default_tokenizer: str

    @property
    def projection_dim(self) -> int:
        return self.vlm.width


SIGLIP_SO400M = VisionSpec(
    hidden_size=1152, num_layers=27, num_heads=16, intermediate_size=4304, patch_size=14
)


def _tiny_gemma(width: int, depth: int = 2, head_dim: int = 8) -> GemmaConfig:
    return GemmaConfig(
        width=width, depth=depth, mlp_dim=2 * width, num_heads=8, num_kv_heads=1, head_dim=head_dim
    )


PRESETS: dict[str, BackboneSpec] = {
    "paper": BackboneSpec(
        vlm=get_gemma_config("gemma_2b"),
        expert=get_gemma_config("gemma_300m"),
        vocab_size=PALIGEMMA_VOCAB,
        vision=SIGLIP_SO400M,
        default_image_size=224,
        default_tokenizer="google/paligemma-3b-pt-224",
    ),
    "small": BackboneSpec(
        vlm=get_gemma_config("gemma_300m"),
        expert=get_gemma_config("gemma_300m"),
        vocab_size=PALIGEMMA_VOCAB,
        vision=SIGLIP_SO400M,
        default_image_size=224,
        default_tokenizer="google/paligemma-3b-pt-224",
    ),
    "cpu": BackboneSpec(
        vlm=_tiny_gemma(96, depth=3, head_dim=12),
        expert=_tiny_gemma(96, depth=3, head_dim=12),
        vocab_size=BYT5_VOCAB,
        vision=VisionSpec(hidden_size=64, num_layers=2, num_heads=4, intermediate_size=128, patch_size=12),
        default_image_size=96,
        default_tokenizer="builtin:byt5",
    ),
    "tiny": BackboneSpec(
        vlm=_tiny_gemma(64),
        expert=_tiny_gemma(64),
        vocab_size=BYT5_VOCAB,
        vision=VisionSpec(hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64, patch_size=8),
        default_image_size=64,
        default_tokenizer="builtin:byt5",
    ),
}


class CCVLABackbone(PaliGemmaWithExpertModel):
    """lerobot's PaliGemma + action expert, sized by a :class:`BackboneSpec` instead of constants.

    Only ``__init__`` differs; embedding, the fused forward, dtype handling and freezing are lerobot's.
    """

    def __init__(
        self,
        spec: BackboneSpec,
        precision: str = "float32",
        image_size: int = 224,
        freeze_vision_encoder: bool = False,
        train_expert_only: bool = False,
        expert_adarms: bool = False,
    ) -> None:
        nn.Module.__init__(self)
        self.freeze_vision_encoder = freeze_vision_encoder
        self.train_expert_only = train_expert_only

        vlm_hf = CONFIG_MAPPING["paligemma"]()
        vlm_hf._vocab_size = spec.vocab_size  # noqa: SLF001
        vlm_hf.image_token_index = spec.vocab_size
        text = vlm_hf.text_config
        text.hidden_size = spec.vlm.width
        text.intermediate_size = spec.vlm.mlp_dim
        text.num_attention_heads = spec.vlm.num_heads
        text.head_dim = spec.vlm.head_dim
        text.num_hidden_layers = spec.vlm.depth
        text.num_key_value_heads = spec.vlm.num_kv_heads
        text.hidden_activation = "gelu_pytorch_tanh"
        text.dtype = "float32"
        text.vocab_size = spec.vocab_size
        text.use_adarms = False
        text.adarms_cond_dim = None
        vision = vlm_hf.vision_config
        vision.image_size = image_size
        vision.hidden_size = spec.vision.hidden_size
        vision.num_hidden_layers = spec.vision.num_layers
        vision.num_attention_heads = spec.vision.num_heads
        vision.intermediate_size = spec.vision.intermediate_size
        vision.patch_size = spec.vision.patch_size
        vision.projection_dim = spec.projection_dim
        vision.projector_hidden_act = "gelu_fast"
        vision.dtype = "float32"
        vlm_hf.projection_dim = spec.projection_dim
        vlm_hf.hidden_size = spec.vlm.width

        expert_hf = CONFIG_MAPPING["gemma"](
            head_dim=spec.expert.head_dim,
            hidden_size=spec.expert.width,
            intermediate_size=spec.expert.mlp_dim,
            num_attention_heads=spec.expert.num_heads,
            num_hidden_layers=spec.expert.depth,
            num_key_value_heads=spec.expert.num_kv_heads,
            vocab_size=spec.vocab_size,
            hidden_activation="gelu_pytorch_tanh",
            dtype="float32",
            use_adarms=expert_adarms,  # π0.5: the flow-matching time conditions the expert's norms
            adarms_cond_dim=spec.expert.width if expert_adarms else None,
        )
        self.paligemma = PaliGemmaForConditionalGenerationWithPiGemma(config=vlm_hf)
        self.gemma_expert = PiGemmaForCausalLM(config=expert_hf)
        self.gemma_expert.model.embed_tokens = None
        self.to_bfloat16_for_selected_params(precision)
        self._set_requires_grad()


def build_backbone(
    model_size: str,
    precision: str,
    image_size: int,
    freeze_vision_encoder: bool,
    train_expert_only: bool,
    expert_adarms: bool = False,
) -> PaliGemmaWithExpertModel:
    """The backbone for a size preset: lerobot's stock class for ``paper`` (pi0_base keys), else ours.
    ``expert_adarms``: the action expert's RMS norms are adaptive (π0.5's time conditioning; π0: plain)."""
    if model_size not in PRESETS:
        raise ValueError(f"model_size must be one of {MODEL_SIZES}, got {model_size!r}")
    spec = PRESETS[model_size]
    if model_size == "paper":
        return PaliGemmaWithExpertModel(
            spec.vlm,
            spec.expert,
            use_adarms=[False, expert_adarms],
            precision=precision,
            image_size=image_size,
            freeze_vision_encoder=freeze_vision_encoder,
            train_expert_only=train_expert_only,
        )
    return CCVLABackbone(
        spec,
        precision=precision,
        image_size=image_size,
        freeze_vision_encoder=freeze_vision_encoder,
        train_expert_only=train_expert_only,
        expert_adarms=expert_adarms,
    )


def resolve_preset_inputs(
    model_size: str, image_resolution: tuple[int, int] | None, tokenizer_name: str | None
) -> tuple[tuple[int, int], str]:
    """``(image_resolution, tokenizer_name)`` of a config: ``None`` takes the size preset's default.
    Raises ``ValueError`` for an unknown size, a non-square resolution, one smaller than a vision patch or a
    Hub tokenizer on a ByT5 size."""
    if model_size not in PRESETS:
        raise ValueError(f"model_size must be one of {MODEL_SIZES}, got {model_size!r}")
    preset = PRESETS[model_size]
    if image_resolution is None:
        image_resolution = (preset.default_image_size, preset.default_image_size)
    resolution = tuple(int(v) for v in image_resolution)
    if len(resolution) != 2 or resolution[0] != resolution[1]:
        raise ValueError(f"image_resolution must be square (H, W), got {image_resolution}")
    if resolution[0] < preset.vision.patch_size:
        raise ValueError(
            f"image_resolution {resolution} is smaller than one {preset.vision.patch_size} px patch of the "
            f"{model_size!r} vision tower: give at least {preset.vision.patch_size} (default "
            f"{preset.default_image_size})"
        )
    tokenizer = preset.default_tokenizer if tokenizer_name is None else tokenizer_name
    if preset.vocab_size == BYT5_VOCAB and not str(tokenizer).startswith("builtin:"):
        raise ValueError(
            f"model_size={model_size!r} has a {preset.vocab_size}-token vocabulary and needs "
            f"tokenizer_name='builtin:byt5', got {tokenizer!r}"
        )
    return resolution, str(tokenizer)  # type: ignore[return-value]


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (works on the meta device; shared tensors counted once)."""
    seen: set[int] = set()
    total = 0
    for p in module.parameters():
        if id(p) not in seen:
            seen.add(id(p))
            total += p.numel()
    return total


__all__ = [
    "BYT5_VOCAB",
    "MODEL_SIZES",
    "PRESETS",
    "BackboneSpec",
    "CCVLABackbone",
    "VisionSpec",
    "build_backbone",
    "count_parameters",
    "resolve_preset_inputs",
]
