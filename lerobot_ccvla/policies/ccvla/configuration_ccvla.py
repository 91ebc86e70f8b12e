"""Configuration of the CC-VLA policy (``--policy.type=ccvla``), built on lerobot's ``PI0Config``.

Two-stage recipe (paper §III-D)::

    # stage I: pi0 fine-tuning, force modules off (state = pose, gripper, current wrench)
    lerobot-train --policy.type=ccvla --policy.stage=1 --policy.init_from=lerobot/pi0_base ...
    # stage II: + history encoder, real-time force mapper and the MoE residual (fresh, zero-initialised)
    lerobot-train --policy.type=ccvla --policy.stage=2 \
        --policy.init_from=<stage-I run>/checkpoints/last/pretrained_model [--policy.freeze_vlm=true] ...

Baselines and ablations of the paper run through the same code path via ``--policy.variant``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.utils.constants import OBS_STATE

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.chunk_blending import check_chunk_blend
from lerobot_ccvla.policies.ccvla.chunk_smoothing import check_sampling_flags
from lerobot_ccvla.policies.ccvla.force_scale_augment import check_force_scale_augment
from lerobot_ccvla.policies.ccvla.height_augment import check_height_augment
from lerobot_ccvla.policies.ccvla.presets import resolve_preset_inputs
from lerobot_ccvla.policies.ccvla.weight_ema import check_ema_decay

# The (h, 6) wrench history written by the ccvla_split_state processor step, normalised.
OBS_WRENCH_HISTORY = "observation.wrench_history"
# (B, h, 3) TCP history as displacements from the current TCP position / tcp_history_scale_m, oldest first.
OBS_TCP_HISTORY = "observation.tcp_history"
# (B, 6) current wrench / action wrench std, written by ccvla_wrench_reference (--policy.relative_wrench).
OBS_WRENCH_REFERENCE = "observation.wrench_reference"
# (B,) N: how far the current force lies below the peak of its history, written by ccvla_wrench_events.
OBS_WRENCH_DROP = "observation.wrench_drop"

# variant -> (uses force modules, uses the history encoder, two-stage, current wrench in the state)
VARIANTS: dict[str, tuple[bool, bool, bool, bool]] = {
    "ccvla": (True, True, True, True),  # the paper's model
    "ccvla_no_history": (True, False, True, True),  # ablation: no historical force encoder
    "ccvla_single_stage": (True, True, False, True),  # ablation: no multi-stage training
    # ForceVLA: its own force path (FVLMoE over the VLM output + a force token, forcevla_fusion.py), one stage
    "forcevla": (False, False, False, False),
    "pi0_force_state": (False, False, False, True),  # "pi0 wi F": wrench concatenated to the state
    "pi0": (False, False, False, False),  # pi0 without force (state = pose + gripper)
}


def has_history_encoder(variant: str) -> bool:
    """Whether ``variant`` (a key of :data:`VARIANTS`) has the historical force encoder (in both stages)."""
    return VARIANTS[variant][1]


STAGE2_TRAINABLE = ("expert", "new", "all")  # what stage II trains (see CCVLAConfig.stage2_trainable)
# what the MoE router sees besides the force tokens: the pooled VLM output (the paper's fused feature) or, as
# an ablation, the pooled prefix input embeddings (image + language tokens before the VLM)
ROUTER_INPUTS = ("vlm_output", "prefix_embeddings")


def state_names_error(names: list[str], missing: list[str], history_len: int) -> str:
    """The one error for a dataset whose ``observation.state`` names lack CC-VLA's (``schema.state_names``):
    what is missing, the expected names and how to fix the dataset."""

    def show(items: list[str], k: int = 8) -> str:
        return ", ".join(items[:k]) + (f" … (+{len(items) - k} more)" if len(items) > k else "")

    last = history_len - 1
    return (
        f"ccvla cannot use this dataset: its observation.state lacks {len(missing)} of the "
        f"{schema.PROPRIO_DIM + 6 * history_len} names CC-VLA splits the state by (missing: {show(missing)}; "
        f"the dataset has {len(names)} names: {show(names, 6) or 'none'}). Expected (any order, "
        f"lerobot_ccvla.schema.state_names({history_len})): {', '.join(schema.PROPRIO_NAMES)}, then the "
        f"wrench history wrench_history.<k>.{{{','.join(schema.AXES)}}} for k = 0 (oldest) … {last}, i.e. "
        f"wrench_history.0.fx … wrench_history.{last}.tz. Fix: record the dataset with this plugin "
        "(lerobot-record --robot.type=ccvla_ur5e_sim --teleop.type=ccvla_shared_teleop, or "
        "ccvla-generate-demos), or, if the state already holds these quantities in the schema's units and "
        "frames (lerobot_ccvla.schema), rename its entries: edit features['observation.state']['names'] "
        "in <dataset root>/meta/info.json. A dataset with another history length needs "
        "--policy.history_len=<its h>."
    )


@PreTrainedConfig.register_subclass("ccvla")
@dataclass
class CCVLAConfig(PI0Config):
    """CC-VLA = pi0 + historical force encoder + real-time force mapper + sparse-MoE residual fusion."""

    # Backbone size: paper (gemma_2b + gemma_300m, pi0_base weights), small (300m + 300m), cpu (0.8 M), tiny.
    model_size: str = "paper"
    # Model variant: ccvla | ccvla_no_history | ccvla_single_stage | forcevla | pi0_force_state | pi0.
    variant: str = "ccvla"
    # Training stage of the two-stage variants: 1 = pi0 fine-tuning (force off), 2 = + force modules.
    stage: int = 1
    # Weights to start from (pretrained_model dir or Hub id, e.g. lerobot/pi0_base); non-strict, reported.
    init_from: str | None = None
    # Freeze the whole PaliGemma VLM (vision + language); trains the action expert and the new modules.
    freeze_vlm: bool = False
    # What stage II trains: "expert" = VLM + vision frozen, action expert + heads + force branch train (the
    # paper), "new" = only the force encoders, fusion and MoE branch, "all" = every parameter.
    stage2_trainable: str = "expert"

    # Samples in the wrench history (must match the dataset's wrench_history.* names).
    history_len: int = schema.DEFAULT_HISTORY_LEN
    # Also feed the TCP-position history (the state's tcp_history.* entries) to the history encoder.
    tcp_history: bool = False
    # Scale (m) of the TCP history's displacements from the current TCP position, before the encoder.
    tcp_history_scale_m: float = 0.005
    # Samples per segment of the history encoder (history_len must be a multiple).
    force_patch_len: int = 2
    # Width of the history encoder's segment embeddings and force token.
    force_embed_dim: int = 64
    # Width of the history token and of the real-time force feature.
    force_token_dim: int = 64
    # Attention heads of the history encoder's cross-attention.
    force_num_heads: int = 4
    # Hidden width of the history encoder's MLP as a multiple of force_embed_dim.
    force_mlp_ratio: float = 2.0
    # Dropout inside the history encoder.
    force_dropout: float = 0.0
    # Hidden width of the real-time force mapper MLP.
    rt_force_hidden_dim: int = 64

    # Experts of the sparse-MoE fusion branch.
    moe_num_experts: int = 4
    # Experts used per token.
    moe_top_k: int = 2
    # Hidden width of each expert (None = the action-expert width).
    moe_hidden_dim: int | None = None
    # Router input besides the force tokens: vlm_output (pooled fused VLM output) | prefix_embeddings.
    moe_router_input: str = "vlm_output"
    # Weight of the MoE load-balancing loss in the training loss.
    moe_balance_loss_weight: float = 0.01
    # Weight of the MoE router z-loss in the training loss.
    moe_z_loss_weight: float = 0.001
    # forcevla variant: attention heads of the FVLMoE fusion block (must divide the VLM width).
    fvlmoe_num_heads: int = 8

    # Weight of the wrench part (6 dims) of the flow-matching loss.
    wrench_loss_weight: float = 1.0
    # Training: the chunk's wrench targets are the recorded wrench this many frames later (0 = aligned).
    wrench_label_lead: int = 0
    # The chunk's wrench as offsets from the wrench measured at the chunk's start (wrench-seeing variants).
    relative_wrench: bool = False
    # The chunk's TCP positions as offsets from the TCP position at its start, in units of the scale below.
    relative_position: bool = False
    # Scale (m) of the relative positions: an offset of this length is 1 in the network's target.
    relative_position_scale_m: float = 0.01
    # Training: mask chunk targets after a force drop > this (N/frame) unseen in the observation (0 = off).
    mask_unforeseen_drop_n: float = 0.0
    # Training: shift each sample's tcp.z (state, TCP history, chunk) by one U[-a, a] draw (m; 0 = off).
    height_augment_m: float = 0.0
    # Training: scale each sample's wrenches (state, history, chunk) by one U[1-a, 1+a] draw (0 = off).
    force_scale_augment: float = 0.0
    # Training: an EMA of the trainable weights with this decay, saved as the model (openpi 0.99; None = off).
    ema_decay: float | None = None

    # Normalisation-scale floor of force channels (N), for the state's wrench and the history.
    force_scale_floor: float = 2.0
    # Normalisation-scale floor of torque channels (N·m).
    torque_scale_floor: float = 0.2
    # Normalisation-scale floor of pose and gripper channels (m, rad).
    pose_scale_floor: float = 1e-3
    # Normalised state and history values are clipped to ±this many scales.
    state_clip_sigma: float = 10.0
    # Names of observation.state, filled from the dataset (split by name into proprio + history).
    state_feature_names: list[str] | None = None
    # Policy rate (Hz) of the training data, filled from the dataset; lerobot-eval's env must match it.
    dataset_fps: int | None = None
    # Length (s) of one wrench-history block mean, filled from the dataset's ccvla metadata when recorded.
    history_period_s: float | None = None

    # Tokenizer: a Hub name or "builtin:byt5" (file-free, offline). None = the size preset's default.
    tokenizer_name: str | None = None
    # Square input image size (None = the size preset's default: 224, tiny 64).
    image_resolution: tuple[int, int] | None = None  # type: ignore[assignment]

    # Actions predicted per inference (DESIGN §4: 40 at 10 fps).
    chunk_size: int = 40
    # Actions executed per inference (≈1 Hz replanning at 10 fps).
    n_action_steps: int = 10
    # Inference: std of the flow-matching start noise (1 = pi0's sampling; 0 = one deterministic chunk).
    inference_noise_scale: float = 1.0
    # Inference: window (actions, odd) of a local-line Savitzky-Golay smoothing of each chunk; 0 = off.
    chunk_smoothing: int = 0
    # Inference: chunks sampled per replan; > 1 runs the one most coherent with the previous chunk (1 = off).
    coherent_samples: int = 1
    # Inference: actions over which a replan's new chunk is cross-faded with the previous plan (0 = off).
    chunk_blend: int = 0
    # Inference: replan at once when the measured force falls this far (N) below its history's peak (0 = off).
    replan_on_drop_n: float = 0.0
    # Never push to the Hub unless asked.
    push_to_hub: bool = False  # type: ignore[assignment]

    # STATE is IDENTITY: the ccvla_split_state step normalises state and history with scale floors.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self) -> None:
        self.image_resolution, self.tokenizer_name = resolve_preset_inputs(
            self.model_size, self.image_resolution, self.tokenizer_name
        )
        if self.model_size == "small":  # pi0's variant fields are informative only: model_size decides
            self.paligemma_variant = "gemma_300m"
        super().__post_init__()
        self._validate()

    def _validate(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {tuple(VARIANTS)}, got {self.variant!r}")
        if self.stage not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, got {self.stage}")
        if self.stage == 2 and not self.is_two_stage:
            raise ValueError(
                f"variant {self.variant!r} is single-stage: use --policy.stage=1 (got stage={self.stage}); "
                "two-stage variants are ccvla and ccvla_no_history"
            )
        if self.stage2_trainable not in STAGE2_TRAINABLE:
            raise ValueError(
                f"stage2_trainable must be one of {STAGE2_TRAINABLE}, got {self.stage2_trainable!r}"
            )
        if self.moe_router_input not in ROUTER_INPUTS:
            raise ValueError(
                f"moe_router_input must be one of {ROUTER_INPUTS}, got {self.moe_router_input!r}"
            )
        if self.history_len < 1 or self.history_len % self.force_patch_len:
            raise ValueError(
                f"history_len ({self.history_len}) must be >= 1 and a multiple of force_patch_len "
                f"({self.force_patch_len})"
            )
        if self.force_embed_dim % self.force_num_heads:
            raise ValueError(
                f"force_embed_dim ({self.force_embed_dim}) must be divisible by force_num_heads "
                f"({self.force_num_heads})"
            )
        if self.moe_num_experts < 1 or not 1 <= self.moe_top_k <= self.moe_num_experts:
            raise ValueError(
                f"need moe_num_experts >= 1 and 1 <= moe_top_k <= moe_num_experts, got "
                f"moe_num_experts={self.moe_num_experts}, moe_top_k={self.moe_top_k}"
            )
        for name in ("moe_balance_loss_weight", "moe_z_loss_weight", "wrench_loss_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.tcp_history and not has_history_encoder(self.variant):
            raise ValueError(
                f"tcp_history feeds the history encoder, which variant {self.variant!r} does not have; use "
                f"a variant with it ({', '.join(v for v in VARIANTS if has_history_encoder(v))}) or drop "
                "--policy.tcp_history"
            )
        floors = ("force_scale_floor", "torque_scale_floor", "pose_scale_floor", "state_clip_sigma")
        for name in (*floors, "tcp_history_scale_m", "relative_position_scale_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.use_relative_actions:
            raise ValueError(
                "ccvla predicts absolute TCP poses and wrenches; use_relative_actions must be False"
            )
        state_mode = self.normalization_mapping.get("STATE")
        if state_mode not in (NormalizationMode.IDENTITY, "IDENTITY"):
            raise ValueError(
                "normalization_mapping['STATE'] must be IDENTITY for ccvla: the ccvla_split_state processor "
                f"step normalises the state and the wrench history itself (got {state_mode})"
            )
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")
        check_sampling_flags(self.inference_noise_scale, self.chunk_smoothing, self.chunk_size)
        check_chunk_blend(self.chunk_blend, self.chunk_size, self.n_action_steps)
        for name in ("mask_unforeseen_drop_n", "replan_on_drop_n"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r} must be a finite force in N, >= 0 (0 = off)")
        check_ema_decay(self.ema_decay)
        check_height_augment(self.height_augment_m)
        check_force_scale_augment(self.force_scale_augment)
        if self.force_scale_augment and not self.sees_wrench:
            raise ValueError(
                f"force_scale_augment={self.force_scale_augment:g} needs a variant that sees the wrench; "
                f"{self.variant!r} does not (scaling only its wrench targets would be label noise)"
            )
        if self.relative_wrench and not self.sees_wrench:
            raise ValueError(
                f"relative_wrench needs a variant that sees the current wrench; {self.variant!r} does not "
                "(its executed F_d would feed the measured force back around a force-blind policy)"
            )
        if self.coherent_samples < 1 or (self.coherent_samples > 1 and self.inference_noise_scale == 0.0):
            raise ValueError(
                f"coherent_samples={self.coherent_samples} must be >= 1, and > 1 needs sampling noise "
                f"(inference_noise_scale={self.inference_noise_scale}: every sample would be the same chunk)"
            )
        if not (isinstance(self.wrench_label_lead, int) and 0 <= self.wrench_label_lead <= self.chunk_size):
            raise ValueError(
                f"wrench_label_lead={self.wrench_label_lead!r} must be an int in [0, chunk_size="
                f"{self.chunk_size}] (frames)"
            )
        if self.freeze_vlm:
            self.train_expert_only = True
        if self.state_feature_names is not None:
            self.check_state_names(self.state_feature_names)

    # ---- derived switches -------------------------------------------------------------------------
    @property
    def action_delta_indices(self) -> list[int]:
        """Action frames loaded per sample: the chunk, plus ``wrench_label_lead`` more for the led wrench."""
        return list(range(self.chunk_size + self.wrench_label_lead))

    @property
    def is_two_stage(self) -> bool:
        """True for variants trained in two stages (stage I pi0, stage II + force modules)."""
        return VARIANTS[self.variant][2]

    @property
    def force_modules_enabled(self) -> bool:
        """Whether the force encoders, the fusion projection and the MoE residual are built."""
        uses_force = VARIANTS[self.variant][0]
        return uses_force and (self.stage == 2 or not self.is_two_stage)

    @property
    def uses_fvlmoe(self) -> bool:
        """Whether the force enters through ForceVLA's FVLMoE fusion (the ``forcevla`` variant)."""
        return self.variant == "forcevla"

    @property
    def history_channels(self) -> int:
        """Channels per history sample the encoder reads: the wrench (6), plus the TCP displacement (3)."""
        return 6 + (3 if self.tcp_history else 0)

    @property
    def use_history_encoder(self) -> bool:
        """Whether the historical force-sequence encoder is part of the model."""
        return self.force_modules_enabled and has_history_encoder(self.variant)

    @property
    def state_includes_wrench(self) -> bool:
        """Whether the proprio state token sees the current wrench (False only for the no-force pi0)."""
        return VARIANTS[self.variant][3]

    @property
    def sees_wrench(self) -> bool:
        """Whether the policy sees the current wrench at all: in its state token or through FVLMoE."""
        return self.state_includes_wrench or self.uses_fvlmoe

    # ---- dataset metadata -------------------------------------------------------------------------
    def check_state_names(self, names: list[str]) -> None:
        """Raise ``ValueError`` unless ``names`` hold the 13 proprio and the ``history_len`` history names.

        A complete history of another length names the ``--policy.history_len`` to pass; any missing name
        (e.g. a dataset recorded without the wrench) gives one error that lists the expected names and the
        fix."""
        names = [str(n) for n in names]
        hist = [n for n in names if n.startswith("wrench_history.")]
        found_h = len(hist) // 6
        if hist and not len(hist) % 6 and found_h != self.history_len:
            raise ValueError(
                f"the dataset's observation.state holds a wrench history of h={found_h}, but "
                f"history_len={self.history_len}: pass --policy.history_len={found_h}"
            )
        have = set(names)
        missing = [n for n in schema.state_names(self.history_len) if n not in have]
        if missing:
            raise ValueError(state_names_error(names, missing, self.history_len))
        if self.tcp_history:
            schema.tcp_history_indices(names, self.history_len)

    def rate_contract(self) -> dict[str, Any]:
        """The rates this policy was trained at (None where the dataset did not record them)."""
        return {
            "fps": self.dataset_fps,
            "history_len": self.history_len,
            "history_period_s": self.history_period_s,
        }

    def set_dataset_rates(self, fps: int | None, contract: dict[str, Any] | None) -> None:
        """Record the dataset's fps and (if recorded, ``schema.read_rate_contract``) its history period; a
        clash with values already set (e.g. ``--policy.history_period_s``) raises ``ValueError``."""
        contract = dict(contract or {})
        data = {"fps": fps, "history_len": contract.get("history_len"),
                "history_period_s": contract.get("history_period_s")}  # fmt: skip
        bad = schema.contract_mismatch(self.rate_contract(), data)
        if bad:
            raise ValueError(
                "the dataset's rates differ from the policy config: "
                + ", ".join(f"{k}: dataset {data[k]} vs policy {self.rate_contract()[k]}" for k in bad)
                + "; drop the --policy.* override or record the dataset at the policy's rates"
            )
        if fps is not None:
            self.dataset_fps = int(fps)
        if data["history_period_s"] is not None:
            self.history_period_s = float(data["history_period_s"])

    def set_dataset_feature_metadata(self, features: dict[str, Any]) -> None:
        """Called by lerobot's ``make_policy``: record the state names that the processor splits by."""
        feature = features.get(OBS_STATE)
        if feature is None:
            raise ValueError(
                "ccvla needs 'observation.state' (pose, gripper, wrench and the wrench history, see "
                "lerobot_ccvla.schema.state_names); the dataset has none"
            )
        names = feature.get("names")
        if isinstance(names, dict) and len(names) == 1:
            names = next(iter(names.values()))
        if not names:
            raise ValueError(
                "the dataset's observation.state has no 'names'; ccvla splits the state by names "
                "(lerobot_ccvla.schema.state_names(h)) and never by position. Record it with the schema's "
                "names."
            )
        names = [str(n) for n in names]
        self.check_state_names(names)
        self.state_feature_names = names
