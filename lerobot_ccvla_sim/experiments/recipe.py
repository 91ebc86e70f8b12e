"""The task families, methods, CPU training recipe and validated evaluation sampling of the experiments.

Shared by :mod:`.force_matters` (which plans the runs) and :mod:`.reproduce`; every value chosen by
experiment says where (README "Results").
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Family:
    """A task family: the condition its demonstrations come from and the conditions it is evaluated on."""

    demo_task: str
    demos: int
    eval_conditions: tuple[str, ...]


FAMILIES: dict[str, Family] = {
    "pb": Family("pb_base", 50, ("pb_base", "pb_ood")),
    "pi": Family("pi_base", 100, ("pi_base", "pi_pro")),
    "ow": Family("ow_base", 50, ("ow_base",)),
    "wb": Family("wb_base", 50, ("wb_base", "wb_ood")),
}
METHODS = ("ccvla", "pi0", "pi0_force")

# Chosen per family on the validation seeds 5000–5049, never on the reported ones (README "Results"): the
# evaluation sampling of the π0-family policies (--policy.inference_noise_scale, --policy.chunk_smoothing) and
# which families' demonstrations end on success. The CLIs use them unless a flag says otherwise.
VALIDATED_NOISE_SCALES: dict[str, float] = {"pb": 1.0, "pi": 0.5, "ow": 0.0, "wb": 0.0}
VALIDATED_SMOOTHING: dict[str, int] = {"pb": 7, "ow": 7, "wb": 7}
VALIDATED_END_ON_SUCCESS: tuple[str, ...] = ("wb",)
# --policy.n_action_steps at evaluation (actions run per inference; not in it: the recipe's, set in training)
VALIDATED_N_ACTION_STEPS: dict[str, int] = {}
# --policy.chunk_blend at evaluation (actions over which a replan's chunk is cross-faded in; not in it: off).
# Validation (stop 26): OW 28 → 54 (5) → 80 % (10), PI 32 → 40 (5) / 42 % (10), WB 96 → 94 % (5) with the
# force error 8.6 → 6.3 %; PB 8 → 0 % (5: no latch), so PB stays off. Stop 27: OW 88 % at 15 (the largest for
# 20-step chunks at 5 actions per inference), WB 92 % at 10 (not higher than 5's 94 %).
VALIDATED_CHUNK_BLEND: dict[str, int] = {"ow": 15, "pi": 10, "wb": 5}
# --policy.replan_on_drop_n at evaluation (N: a force drop that shows empties the queue and replans; not in
# it: off). Only the methods that see the wrench get it (π0 without force must not be scheduled by force).
# Training: --policy.mask_unforeseen_drop_n (N) per family, for the same variants. Validation (stop 27, PB,
# the stop-25 demonstrations): 8 % (neither) → 20 % (mask; stops 24 %) → 34 % (both; stops 6 %).
VALIDATED_REPLAN_ON_DROP: dict[str, float] = {"pb": 4.0}
VALIDATED_MASK_UNFORESEEN_DROP: dict[str, float] = {"pb": 4.0}


def sampling_with_defaults(
    noise_scales: dict[str, float] | None,
    smoothing: dict[str, int] | None,
    n_action_steps: dict[str, int] | None = None,
    chunk_blend: dict[str, int] | None = None,
    replan_on_drop: dict[str, float] | None = None,
) -> tuple[dict[str, float], dict[str, int], dict[str, int], dict[str, int], dict[str, float]]:
    """The validated per-family sampling (start-noise std, chunk smoothing, actions per inference, chunk
    cross-fade, replanning on a force drop), overridden family by family by what the flags gave."""
    return (
        {**VALIDATED_NOISE_SCALES, **(noise_scales or {})},
        {**VALIDATED_SMOOTHING, **(smoothing or {})},
        {**VALIDATED_N_ACTION_STEPS, **(n_action_steps or {})},
        {**VALIDATED_CHUNK_BLEND, **(chunk_blend or {})},
        {**VALIDATED_REPLAN_ON_DROP, **(replan_on_drop or {})},
    )


# Planned wall times on two cores, measured on this recipe (s per unit).
TRAIN_S_PER_STEP = 0.2
EVAL_S_PER_EPISODE = {"pb": 3.0, "pi": 6.0, "ow": 7.0, "wb": 6.0}
DEMO_S_PER_EPISODE = {"pb": 1.0, "pi": 1.5, "ow": 2.0, "wb": 2.0}


@dataclass
class Recipe:
    """The training recipe shared by every method (CLI flags of this module)."""

    model_size: str = "tiny"
    image_resolution: int | None = None  # --policy.image_resolution (square, px); None: the size preset's
    lr: float = 1e-3
    decay_lr: float = 1e-4
    warmup_steps: int = 200
    chunk_size: int = 20
    n_action_steps: int = 5
    batch_size: int = 8
    stage1_steps: int = 2000
    stage2_steps: int = 1000
    num_workers: int = 1
    history_len: int = 10  # wrench-history entries (dataset, policy, env)
    history_period_s: float = 0.1  # one history block mean (s): 10 × 0.1 s = the last second
    tcp_history: bool = False  # record the TCP history; the variants with a history encoder read it
    relative_position: bool = False  # --policy.relative_position for every method (an action representation)
    wrench_label_lead: int = 0  # frames the wrench targets lead the pose targets (--policy.wrench_label_lead)
    relative_wrench: bool = False  # --policy.relative_wrench for the variants that see the wrench (not π0)
    # family → --policy.mask_unforeseen_drop_n (N) of its trainings of those variants (not in it: off)
    mask_unforeseen_drop: dict[str, float] = field(default_factory=dict)
    end_on_success: tuple[str, ...] = ()  # families whose demonstrations end on the task's success frame
    # family → its scripted operator's expert, "module:Class" (ccvla-generate-demos --expert); others: default
    experts: dict[str, str] = field(default_factory=dict)
    ema_decay: float | None = None  # --policy.ema_decay of every training (None: off)
    height_augment_m: float = 0.0  # --policy.height_augment_m of every training (m; 0: off)
    # family → --policy.force_scale_augment of its wrench-seeing variants' trainings (not in it: off)
    force_scale_augment: dict[str, float] = field(default_factory=dict)
    # families whose demonstrations label the operator's demanded wrench (--wrench-label=commanded)
    commanded_wrench_label: tuple[str, ...] = ()
