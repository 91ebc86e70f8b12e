"""Pre/post-processors of CC-VLA and the registered ``ccvla_*`` processor steps.

Pre-processor (order is part of the saved JSON contract)::

    rename_observations -> add_batch_dim -> pi0_new_line -> ccvla_tokenizer -> device
        -> ccvla_wrench_events -> ccvla_wrench_reference (no-op unless --policy.relative_wrench)
        -> ccvla_position_reference (no-op unless --policy.relative_position)
        -> ccvla_split_state
        -> normalizer (actions; images identity) ...
    ... unnormalizer (actions) -> device(cpu)

lerobot's default steps keep their registry names, so lerobot-eval's overrides of
``device_processor`` / ``rename_observations_processor`` and lerobot-train's of
``normalizer_processor`` / ``unnormalizer_processor`` work unchanged.

``ccvla_split_state`` splits ``observation.state`` (DESIGN §4: pose, gripper, wrench, then the
flattened wrench history) **by names** into the 13-D proprio state (``observation.state``) and the
``(h, 6)`` history (``observation.wrench_history``), and normalises both with mean/std whose scale
has a per-axis floor (force 2 N, torque 0.2 N·m by default) and clips at ±10 scales: torque
channels barely vary in demonstrations, so plain mean/std would blow closed-loop readings up to
tens of sigmas (DESIGN §5). The history uses one mean/scale per axis, pooled over its h entries. With
``--policy.tcp_history`` it also writes ``observation.tcp_history`` ``(h, 3)``: the state's TCP-position
history as displacements from the current TCP position, divided by ``tcp_history_scale_m`` and clipped
alike (translation-invariant: it says where the tool has been, not where the scene is).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.policies.pi0.processor_pi0 import Pi0NewLineProcessor
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    TokenizerProcessorStep,
    TransitionKey,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_STATE
from transformers import ByT5Tokenizer

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.action_reference import ActionSliceReferenceStep
from lerobot_ccvla.policies.ccvla.configuration_ccvla import (
    OBS_TCP_HISTORY,
    OBS_WRENCH_DROP,
    OBS_WRENCH_HISTORY,
    OBS_WRENCH_REFERENCE,
    CCVLAConfig,
)
from lerobot_ccvla.policies.ccvla.force_scale_augment import CCVLAForceScaleAugmentProcessorStep
from lerobot_ccvla.policies.ccvla.height_augment import CCVLAHeightAugmentProcessorStep
from lerobot_ccvla.policies.ccvla.relative_position import CCVLAPositionReferenceProcessorStep
from lerobot_ccvla.policies.ccvla.wrench_events import (
    force_indices,
    label_forces,
    unforeseen_drop_mask,
    visible_drop,
)

BUILTIN_TOKENIZERS = ("builtin:byt5",)


def build_builtin_tokenizer(name: str) -> Any:
    """A tokenizer that needs no files (works offline, saves as its name)."""
    if name == "builtin:byt5":
        return ByT5Tokenizer()
    raise ValueError(f"unknown builtin tokenizer {name!r}; known: {BUILTIN_TOKENIZERS}")


@ProcessorStepRegistry.register(name="ccvla_tokenizer_processor")
@dataclass
class CCVLATokenizerProcessorStep(TokenizerProcessorStep):
    """lerobot's tokenizer step that also accepts ``tokenizer_name="builtin:byt5"`` (file-free)."""

    def __post_init__(self) -> None:
        if self.tokenizer is None and str(self.tokenizer_name).startswith("builtin:"):
            self.input_tokenizer = build_builtin_tokenizer(str(self.tokenizer_name))
            return
        try:
            super().__post_init__()
        except (OSError, ValueError) as e:  # transformers: not on the Hub, not cached offline, no tokenizer
            if self.tokenizer is not None:
                raise
            offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False")
            cache = ""
            if offline:
                cache = "HF_HUB_OFFLINE is set, so it must already be in the Hugging Face cache; "
            raise ValueError(
                f"ccvla: cannot load the tokenizer --policy.tokenizer_name={self.tokenizer_name!r} "
                f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else e!r}). "
                + cache
                + "check the name (a Hub repo id or a local folder with tokenizer files), or use "
                f"{BUILTIN_TOKENIZERS[0]!r} (no files; the tiny preset's tokenizer)"
            ) from e


def _axis_floor(axis: str, force_floor: float, torque_floor: float) -> float:
    return force_floor if axis.startswith("f") else torque_floor


@ProcessorStepRegistry.register(name="ccvla_split_state")
@dataclass
class CCVLASplitStateProcessorStep(ObservationProcessorStep):
    """Split ``observation.state`` by names into proprio ``(B, 13)`` and history ``(B, h, 6)``; normalise.

    Args:
        state_names: names of the incoming ``observation.state`` (from the dataset features).
        history_len: ``h``; must match the ``wrench_history.*`` names.
        force_scale_floor / torque_scale_floor / pose_scale_floor: lower bounds of the scale (N, N·m, m|rad).
        clip_sigma: normalised values are clipped to ``[-clip_sigma, clip_sigma]``.
        tcp_history: also write ``observation.tcp_history`` ``(B, h, 3)`` from the ``tcp_history.*`` names.
        tcp_history_scale_m: displacement (m) that maps to 1 in ``observation.tcp_history``.
        stats: dataset statistics (``{"observation.state": {"mean", "std"}}``), per element;
            not part of the saved config (the derived tensors are saved as the step's state).
    """

    state_names: list[str] | None = None
    history_len: int = schema.DEFAULT_HISTORY_LEN
    force_scale_floor: float = 2.0
    torque_scale_floor: float = 0.2
    pose_scale_floor: float = 1e-3
    clip_sigma: float = 10.0
    tcp_history: bool = False
    tcp_history_scale_m: float = 0.005
    stats: dict[str, dict[str, Any]] | None = field(default=None, repr=False)
    _norm: dict[str, torch.Tensor] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.state_names:
            raise ValueError(
                "ccvla_split_state needs the names of observation.state "
                "(lerobot_ccvla.schema.state_names(h)); the policy config has no state_feature_names. "
                "Train on a dataset whose observation.state feature has names."
            )
        self.state_names = [str(n) for n in self.state_names]
        proprio_idx, hist_idx = schema.state_indices(self.state_names, self.history_len)
        self._proprio_idx = torch.as_tensor(proprio_idx)
        self._hist_idx = torch.as_tensor(hist_idx)
        if self.tcp_history:
            self._tcp_idx = torch.as_tensor(schema.tcp_history_indices(self.state_names, self.history_len))
            self._tcp_now_idx = torch.as_tensor(proprio_idx[:3])  # tcp.x, tcp.y, tcp.z
        self._cache: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, ...]] = {}
        state_stats = (self.stats or {}).get(OBS_STATE)
        if state_stats is not None and "mean" in state_stats and "std" in state_stats:
            self._norm = self._derive_norm(state_stats["mean"], state_stats["std"])

    def _derive_norm(self, mean: Any, std: Any) -> dict[str, torch.Tensor]:
        mean = np.asarray(torch.as_tensor(mean).double().cpu(), dtype=np.float64).reshape(-1)
        std = np.asarray(torch.as_tensor(std).double().cpu(), dtype=np.float64).reshape(-1)
        if mean.shape[0] != len(self.state_names) or std.shape[0] != len(self.state_names):
            raise ValueError(
                f"observation.state stats have {mean.shape[0]} entries but the state has "
                f"{len(self.state_names)} names"
            )
        p_idx, h_idx = self._proprio_idx.numpy(), self._hist_idx.numpy()
        floors = []
        for name in schema.PROPRIO_NAMES:
            if name.startswith("wrench."):
                floors.append(
                    _axis_floor(name.split(".")[1], self.force_scale_floor, self.torque_scale_floor)
                )
            else:
                floors.append(self.pose_scale_floor)
        p_mean, p_scale = mean[p_idx], np.maximum(std[p_idx], np.asarray(floors))
        h_mean_k = mean[h_idx].reshape(self.history_len, 6)
        h_std_k = std[h_idx].reshape(self.history_len, 6)
        h_mean = h_mean_k.mean(axis=0)  # pooled over the h entries: same signal at different lags
        h_var = (h_std_k**2 + (h_mean_k - h_mean) ** 2).mean(axis=0)
        h_floor = np.asarray(
            [_axis_floor(a, self.force_scale_floor, self.torque_scale_floor) for a in schema.AXES]
        )
        h_scale = np.maximum(np.sqrt(h_var), h_floor)
        return {
            "proprio_mean": torch.tensor(p_mean, dtype=torch.float32),
            "proprio_scale": torch.tensor(p_scale, dtype=torch.float32),
            "history_mean": torch.tensor(h_mean, dtype=torch.float32),
            "history_scale": torch.tensor(h_scale, dtype=torch.float32),
        }

    def _tensors(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        key = (device, dtype)
        if key not in self._cache:
            if not self._norm:
                raise ValueError(
                    "ccvla_split_state has no normalisation statistics: build the processors with "
                    "dataset_stats (lerobot-train does) or load them from a checkpoint"
                )
            n = self._norm
            self._cache[key] = (
                self._proprio_idx.to(device),
                self._hist_idx.to(device),
                *(n[k].to(device=device, dtype=dtype) for k in ("proprio_mean", "proprio_scale")),
                *(n[k].to(device=device, dtype=dtype) for k in ("history_mean", "history_scale")),
            )
        return self._cache[key]

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        """``observation.state`` ``(B, D)`` → proprio ``(B, 13)`` and ``wrench_history`` ``(B, h, 6)``."""
        state = observation.get(OBS_STATE)
        if state is None:
            raise ValueError("ccvla_split_state: the observation has no 'observation.state'")
        state = torch.as_tensor(state)
        if not state.is_floating_point():
            state = state.float()
        if state.shape[-1] != len(self.state_names):
            tcp = schema.has_tcp_history(self.state_names)
            hint = " and the TCP history (evaluate with --env.tcp_history=true)" if tcp else ""
            raise ValueError(
                f"ccvla_split_state: observation.state has {state.shape[-1]} entries, expected "
                f"{len(self.state_names)} (pose, gripper, wrench and a {self.history_len}-step history{hint})"
            )
        p_idx, h_idx, p_mean, p_scale, h_mean, h_scale = self._tensors(state.device, state.dtype)
        proprio = ((state.index_select(-1, p_idx) - p_mean) / p_scale).clamp(
            -self.clip_sigma, self.clip_sigma
        )
        hist = state.index_select(-1, h_idx).reshape(*state.shape[:-1], self.history_len, 6)
        hist = ((hist - h_mean) / h_scale).clamp(-self.clip_sigma, self.clip_sigma)
        observation = dict(observation)
        observation[OBS_STATE] = proprio
        observation[OBS_WRENCH_HISTORY] = hist
        if self.tcp_history:
            past = state.index_select(-1, self._tcp_idx.to(state.device))
            past = past.reshape(*state.shape[:-1], self.history_len, 3)
            now = state.index_select(-1, self._tcp_now_idx.to(state.device)).unsqueeze(-2)
            observation[OBS_TCP_HISTORY] = ((past - now) / self.tcp_history_scale_m).clamp(
                -self.clip_sigma, self.clip_sigma
            )
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "state_names": list(self.state_names),
            "history_len": self.history_len,
            "force_scale_floor": self.force_scale_floor,
            "torque_scale_floor": self.torque_scale_floor,
            "pose_scale_floor": self.pose_scale_floor,
            "clip_sigma": self.clip_sigma,
            "tcp_history": self.tcp_history,
            "tcp_history_scale_m": self.tcp_history_scale_m,
        }

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self._norm.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self._norm = {k: torch.as_tensor(v, dtype=torch.float32).cpu() for k, v in state.items()}
        self._cache = {}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = features.get(PipelineFeatureType.OBSERVATION)
        if obs is not None and OBS_STATE in obs:
            obs[OBS_STATE] = PolicyFeature(type=FeatureType.STATE, shape=(schema.PROPRIO_DIM,))
            obs[OBS_WRENCH_HISTORY] = PolicyFeature(type=FeatureType.STATE, shape=(self.history_len, 6))
            if self.tcp_history:
                obs[OBS_TCP_HISTORY] = PolicyFeature(type=FeatureType.STATE, shape=(self.history_len, 3))
        return features


@ProcessorStepRegistry.register(name="ccvla_wrench_events")
@dataclass
class CCVLAWrenchEventsProcessorStep(ProcessorStep):
    """Sudden force drops (:mod:`.wrench_events`), read from the raw state before normalisation.

    Always writes ``observation.wrench_drop`` ``(B,)`` (N below the history's peak;
    ``--policy.replan_on_drop_n`` reads it at inference). With ``mask_drop_n`` > 0 and a ``(B, T, 13)``
    action chunk in the transition (training), ORs the steps after an unforeseen drop into ``action_is_pad``.
    A no-op without state names (processors built before a dataset filled them).
    """

    state_names: list[str] | None = None
    history_len: int = 0
    mask_drop_n: float = 0.0

    def __post_init__(self) -> None:
        self._idx: tuple[list[int], list[list[int]]] | None = None
        if self.state_names and self.history_len > 0:
            self._idx = force_indices([str(n) for n in self.state_names], self.history_len)
        elif self.mask_drop_n > 0:
            raise ValueError(
                "ccvla_wrench_events: mask_unforeseen_drop_n needs the dataset's observation.state names and "
                "its wrench history (history_len > 0)"
            )

    def __call__(self, transition: Any) -> Any:
        obs = transition.get(TransitionKey.OBSERVATION)
        if self._idx is None or not obs or OBS_STATE not in obs:
            return transition
        state = torch.as_tensor(obs[OBS_STATE]).float()
        now_idx, hist_idx = self._idx
        dev = state.device
        f_now = state[..., torch.as_tensor(now_idx, device=dev)]
        f_hist = state[..., torch.as_tensor(hist_idx, device=dev)]  # (..., h, 3)
        drop = visible_drop(f_now, f_hist)
        out = dict(transition)
        out[TransitionKey.OBSERVATION] = {**obs, OBS_WRENCH_DROP: drop}
        action = transition.get(TransitionKey.ACTION)
        if self.mask_drop_n > 0 and isinstance(action, torch.Tensor) and action.ndim == 3:
            mask = unforeseen_drop_mask(label_forces(action.float()), f_now, drop, self.mask_drop_n)
            comp = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            pad = comp.get("action_is_pad")
            comp["action_is_pad"] = mask if pad is None else (pad.bool() | mask.to(pad.device))
            out[TransitionKey.COMPLEMENTARY_DATA] = comp
        return out

    def get_config(self) -> dict[str, Any]:
        return {
            "state_names": list(self.state_names or []),
            "history_len": self.history_len,
            "mask_drop_n": self.mask_drop_n,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # observation.wrench_drop feeds the policy's replanning, not the network


@ProcessorStepRegistry.register(name="ccvla_wrench_reference")
@dataclass
class CCVLAWrenchReferenceProcessorStep(ActionSliceReferenceStep):
    """``--policy.relative_wrench``: the current measured wrench in the units of the normalised action.

    Writes ``observation.wrench_reference`` ``(B, 6)`` = raw current wrench / (action wrench std + eps), eps
    being lerobot's normaliser's, so that ``normalised(a) − reference = normalised(a − F_now)`` exactly: the
    policy trains on, and predicts, the wrench relative to the wrench measured when the chunk starts, and adds
    the reference back before it queues the chunk (the same at evaluation and in deployment). Runs before
    ``ccvla_split_state`` (it reads the raw state); off (a no-op) unless ``enabled``.
    """

    STEP_NAME: ClassVar[str] = "ccvla_wrench_reference"
    STATE_NAMES: ClassVar[tuple[str, ...]] = schema.WRENCH_NAMES
    ACTION_SLICE: ClassVar[slice] = schema.WRENCH_SLICE

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if not self.enabled:
            return observation
        wrench, denom, _ = self.measured(observation)
        observation = dict(observation)
        observation[OBS_WRENCH_REFERENCE] = wrench / denom
        return observation

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = features.get(PipelineFeatureType.OBSERVATION)
        if self.enabled and obs is not None:
            obs[OBS_WRENCH_REFERENCE] = PolicyFeature(type=FeatureType.STATE, shape=(6,))
        return features


def make_ccvla_pre_post_processors(
    config: CCVLAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Build CC-VLA's pre/post-processors (lerobot's default steps + tokenizer + ``ccvla_split_state``)."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps: list[ProcessorStep] = [
        steps.rename_observations,
        steps.add_batch_dim,
        Pi0NewLineProcessor(),
        CCVLATokenizerProcessorStep(
            tokenizer_name=config.tokenizer_name,
            max_length=config.tokenizer_max_length,
            padding_side="right",
            padding="max_length",
        ),
        steps.to_device,
        CCVLAHeightAugmentProcessorStep(
            state_names=config.state_feature_names, max_shift_m=config.height_augment_m
        ),
        CCVLAForceScaleAugmentProcessorStep(
            state_names=config.state_feature_names, max_rel=config.force_scale_augment
        ),
        CCVLAWrenchEventsProcessorStep(
            state_names=config.state_feature_names,
            history_len=config.history_len,
            mask_drop_n=config.mask_unforeseen_drop_n,
        ),
        CCVLAWrenchReferenceProcessorStep(
            enabled=config.relative_wrench, state_names=config.state_feature_names, stats=dataset_stats
        ),
        CCVLAPositionReferenceProcessorStep(
            enabled=config.relative_position,
            state_names=config.state_feature_names,
            scale_m=config.relative_position_scale_m,
            stats=dataset_stats,
        ),
        CCVLASplitStateProcessorStep(
            state_names=config.state_feature_names,
            history_len=config.history_len,
            force_scale_floor=config.force_scale_floor,
            torque_scale_floor=config.torque_scale_floor,
            pose_scale_floor=config.pose_scale_floor,
            clip_sigma=config.state_clip_sigma,
            tcp_history=config.tcp_history,
            tcp_history_scale_m=config.tcp_history_scale_m,
            stats=dataset_stats,
        ),
        steps.normalize,
    ]
    output_steps: list[ProcessorStep] = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
