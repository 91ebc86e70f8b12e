"""``--policy.relative_position``: the chunk's TCP positions as offsets from the TCP position at its start.

Absolute targets are normalised by the dataset's spread of TCP positions (a few cm: the scene is randomised by
±3 cm), so a network whose outputs are good to ≈ 0.1 normalised units places the tool to ≈ 2 mm, and must
carry the current position from its input to its output to hold still. Measured on the PI policies (stop 29):
on their own training frames of the spiral search their next five targets lie 2.3 mm (median) from the
demonstrated ones, no closer than holding the present position (2.1 mm), while the pins have 0.75 mm of
clearance. Relative targets ``(p(t + k) − p(t)) / s`` with a scale ``s`` of about a centimetre
(``--policy.relative_position_scale_m``) put the same output precision on the motion itself, and holding
still is the zero offset.

Exact in the normalised action space: the step ``ccvla_position_reference`` writes
``r = (p(t) − μ) / (σ + eps)`` and ``g = (σ + eps) / s`` (μ, σ: the action normaliser's statistics of
``tcp.{x,y,z}``, eps: its epsilon), so ``(normalised(a) − r) · g = (a − p(t)) / s`` and back
``normalised(a) = target / g + r``. Orientation, gripper and wrench stay as they were.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ProcessorStepRegistry
from torch import Tensor

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.action_reference import ActionSliceReferenceStep

# (B, 3): the TCP position at the chunk's start in the normalised action's units (ccvla_position_reference).
OBS_POSITION_REFERENCE = "observation.position_reference"
# (B, 3): (action std + eps) / relative_position_scale_m, the gain from normalised to relative targets.
OBS_POSITION_GAIN = "observation.position_gain"
POSITION = slice(0, 3)  # tcp.x, tcp.y, tcp.z in the action (schema.ACTION_NAMES)


@ProcessorStepRegistry.register(name="ccvla_position_reference")
@dataclass
class CCVLAPositionReferenceProcessorStep(ActionSliceReferenceStep):
    """Write :data:`OBS_POSITION_REFERENCE` and :data:`OBS_POSITION_GAIN` from the raw state's ``tcp.{x,y,z}``
    and the action statistics (see the module docstring). Runs before ``ccvla_split_state``; a no-op unless
    ``enabled``."""

    STEP_NAME: ClassVar[str] = "ccvla_position_reference"
    STATE_NAMES: ClassVar[tuple[str, ...]] = schema.POSE_NAMES[POSITION]
    ACTION_SLICE: ClassVar[slice] = POSITION
    USES_MEAN: ClassVar[bool] = True

    scale_m: float = 0.01

    def __post_init__(self) -> None:
        if self.enabled and not self.scale_m > 0:
            raise ValueError(f"ccvla_position_reference: scale_m must be > 0 m, got {self.scale_m!r}")
        super().__post_init__()

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if not self.enabled:
            return observation
        pos, denom, mean = self.measured(observation)
        observation = dict(observation)
        observation[OBS_POSITION_REFERENCE] = (pos - mean) / denom
        observation[OBS_POSITION_GAIN] = (denom / self.scale_m).expand_as(pos)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {**super().get_config(), "scale_m": self.scale_m}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # the reference converts targets; it is not a network input


def _parts(batch: dict[str, Any]) -> tuple[Tensor, Tensor]:
    ref, gain = batch.get(OBS_POSITION_REFERENCE), batch.get(OBS_POSITION_GAIN)
    if ref is None or gain is None:
        raise ValueError(
            f"relative_position needs {OBS_POSITION_REFERENCE!r} and {OBS_POSITION_GAIN!r} in the batch: run "
            "the policy's own pre-processor (its ccvla_position_reference step); a checkpoint trained "
            "without --policy.relative_position cannot switch it on"
        )
    return ref, gain


def position_targets_relative(batch: dict[str, Any], action_key: str) -> dict[str, Any]:
    """A copy of ``batch`` whose normalised chunk ``(B, T, D)`` holds ``(p(t + k) − p(t)) / s`` instead."""
    ref, gain = _parts(batch)
    actions = batch[action_key].clone()
    pos = actions[..., POSITION]
    actions[..., POSITION] = (pos - ref.to(pos.dtype).unsqueeze(-2)) * gain.to(pos.dtype).unsqueeze(-2)
    return {**batch, action_key: actions}


def position_chunk_absolute(chunk: Tensor, batch: dict[str, Any]) -> Tensor:
    """The normalised chunk ``(B, T, D)`` with its relative positions turned back into normalised absolute
    ones."""
    ref, gain = _parts(batch)
    chunk = chunk.clone()
    pos = chunk[..., POSITION]
    chunk[..., POSITION] = pos / gain.to(pos.dtype).unsqueeze(-2) + ref.to(pos.dtype).unsqueeze(-2)
    return chunk
