"""The shared frame of the per-sample training augmentations (``ccvla_height_augment``,
``ccvla_force_scale_augment``): what counts as a training batch, its checks, one uniform draw per sample."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ProcessorStep, TransitionKey
from lerobot.utils.constants import OBS_STATE


class PerSampleAugmentStep(ProcessorStep):
    """Base of a pre-processor step that changes each training sample by one draw ``u ~ U[−1, 1]``.

    It acts only on a transition that carries a ``(B, T, A)`` action chunk (lerobot-train's batches) and
    passes anything else (inference, ``lerobot-eval``, the policy server) through unchanged. Subclasses are
    dataclasses that call :meth:`_setup` from ``__post_init__`` and implement :meth:`_augment` on the raw
    state (before normalisation) and chunk; ``u`` comes from torch's global generator, which
    ``lerobot-train --seed`` seeds.
    """

    STEP_NAME: ClassVar[str]  # the registry name, in error messages
    FLAG: ClassVar[str]  # the config field that switches it on, in error messages

    def _setup(
        self, enabled: bool, state_names: list[str] | None, indices: Callable[[list[str]], list[int]]
    ) -> None:
        """Resolve the state indices the step changes (``None`` when off); refuse a state without names."""
        self._idx: torch.Tensor | None = None
        if enabled:
            if not state_names:
                raise ValueError(
                    f"{self.STEP_NAME}: {self.FLAG} needs the dataset's observation.state names (train "
                    "from a LeRobotDataset whose state has names, e.g. one of ccvla-generate-demos)"
                )
            self._idx = torch.as_tensor(indices(state_names))

    def _augment(
        self, state: torch.Tensor, action: torch.Tensor, u: torch.Tensor, idx: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """New ``(state (B, D), action (B, T, A))`` from copies of them and the draws ``u`` (B,)."""
        raise NotImplementedError

    def __call__(self, transition: Any) -> Any:
        action = transition.get(TransitionKey.ACTION)
        obs = transition.get(TransitionKey.OBSERVATION)
        if self._idx is None or not isinstance(action, torch.Tensor) or action.ndim != 3:
            return transition
        if not obs or OBS_STATE not in obs:
            raise ValueError(f"{self.STEP_NAME}: a training batch without observation.state")
        state = torch.as_tensor(obs[OBS_STATE])
        if state.ndim != 2 or state.shape[0] != action.shape[0]:
            raise ValueError(
                f"{self.STEP_NAME}: state {tuple(state.shape)} and action {tuple(action.shape)} must be "
                "(B, D) and (B, T, A) with the same B"
            )
        u = torch.rand(state.shape[0], device=state.device) * 2.0 - 1.0
        state, action = self._augment(state.clone(), action.clone(), u, self._idx.to(state.device))
        out = dict(transition)
        out[TransitionKey.OBSERVATION] = {**obs, OBS_STATE: state}
        out[TransitionKey.ACTION] = action
        return out

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
