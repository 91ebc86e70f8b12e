"""Pre/post-processors of the sized π0.5 baseline (``make_ccvla_pi05_pre_post_processors``).

lerobot's π0.5 order, with two of our steps::

    rename_observations -> add_batch_dim -> relative_actions -> normalizer (QUANTILES: state and
    action to [-1, 1]) -> ccvla_prompt_state (pick pose + gripper by name, clip to [-1, 1]) ->
    pi05_prepare_state_tokenizer (256-bin state in the prompt) -> ccvla_tokenizer (ByT5 offline) -> device
    ... unnormalizer -> absolute_actions -> device(cpu)

The clip keeps π0.5's 256-bin discretisation inside its bins: a state outside the demonstrations' 1–99 %
quantiles (PB-OOD's lower button) would otherwise be written as bin −1 or 256.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.policies.pi05.processor_pi05 import Pi05PrepareStateTokenizerProcessorStep
from lerobot.processor import (
    AbsoluteActionsProcessorStep,
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    RelativeActionsProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_STATE

from lerobot_ccvla.policies.ccvla.processor_ccvla import CCVLATokenizerProcessorStep
from lerobot_ccvla.policies.ccvla_pi05.configuration_ccvla_pi05 import CCVLAPi05Config


@ProcessorStepRegistry.register(name="ccvla_prompt_state")
@dataclass
class CCVLAPromptStateProcessorStep(ObservationProcessorStep):
    """Keep the entries ``indices`` of the normalised ``observation.state`` (B, D), clipped to [−1, 1]."""

    indices: list[int] = field(default_factory=list)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        state = observation.get(OBS_STATE)
        if state is None:
            raise ValueError("ccvla_pi05 needs observation.state (its pose and gripper go into the prompt)")
        if not self.indices or max(self.indices) >= state.shape[-1]:
            raise ValueError(
                f"observation.state has {state.shape[-1]} entries, the prompt picks {self.indices}: the "
                "policy was trained on another state layout"
            )
        out = dict(observation)
        out[OBS_STATE] = state[..., self.indices].clamp(-1.0, 1.0)
        return out

    def get_config(self) -> dict[str, Any]:
        return {"indices": list(self.indices)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = features.get(PipelineFeatureType.OBSERVATION, {})
        if OBS_STATE in obs:
            obs[OBS_STATE] = PolicyFeature(type=obs[OBS_STATE].type, shape=(len(self.indices),))
        return features


def make_ccvla_pi05_pre_post_processors(
    config: CCVLAPi05Config,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """lerobot's π0.5 pipelines with the prompt's state picked by name and the preset's tokenizer."""
    relative_step = RelativeActionsProcessorStep(
        enabled=config.use_relative_actions,
        exclude_joints=list(config.relative_exclude_joints),
        action_names=config.action_feature_names,
    )
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps: list[ProcessorStep] = [
        steps.rename_observations,
        steps.add_batch_dim,
        relative_step,
        steps.normalize,  # before the prompt: π0.5 discretises the normalised state
        CCVLAPromptStateProcessorStep(indices=config.prompt_state_indices()),
        Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim),
        CCVLATokenizerProcessorStep(
            tokenizer_name=config.tokenizer_name,
            max_length=config.tokenizer_max_length,
            padding_side="right",
            padding="max_length",
        ),
        steps.to_device,
    ]
    output_steps: list[ProcessorStep] = [
        steps.unnormalize,
        AbsoluteActionsProcessorStep(enabled=config.use_relative_actions, relative_step=relative_step),
        steps.to_cpu,
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
