"""The shared part of the processor steps that express a slice of the action relative to a measured state.

``--policy.relative_wrench`` (``ccvla_wrench_reference``) and ``--policy.relative_position``
(``ccvla_position_reference``) both read a few raw ``observation.state`` entries by name, bring them into the
units of lerobot's normalised action (the action statistics' std + eps, and for positions the mean), and
write them into the observation for the model to subtract from its chunk targets. This base resolves the
names, keeps those statistics, saves and loads them with the processor, and reads the measured entries; each
step writes its own observation keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from lerobot.processor import ObservationProcessorStep
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor


@dataclass
class ActionSliceReferenceStep(ObservationProcessorStep):
    """Base step: ``STATE_NAMES`` of the raw state ↔ ``ACTION_SLICE`` of the action (subclass constants).

    A no-op unless ``enabled``. With ``USES_MEAN`` the action mean of the slice is kept too (for absolute
    quantities such as positions; a wrench reference only rescales).
    """

    STEP_NAME: ClassVar[str] = ""
    STATE_NAMES: ClassVar[tuple[str, ...]] = ()
    ACTION_SLICE: ClassVar[slice] = slice(0, 0)
    USES_MEAN: ClassVar[bool] = False

    enabled: bool = False
    state_names: list[str] | None = None
    eps: float = 1e-8
    stats: dict[str, dict[str, Any]] | None = field(default=None, repr=False)
    _mean: Tensor | None = field(default=None, init=False, repr=False)
    _denom: Tensor | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.enabled:
            return
        names = [str(n) for n in (self.state_names or [])]
        missing = [n for n in self.STATE_NAMES if n not in names]
        if missing:
            raise ValueError(f"{self.STEP_NAME}: observation.state names lack {missing}")
        self._idx = torch.as_tensor([names.index(n) for n in self.STATE_NAMES])
        action = (self.stats or {}).get(ACTION) or {}
        if "std" in action and (not self.USES_MEAN or "mean" in action):
            std = torch.as_tensor(action["std"], dtype=torch.float32).reshape(-1)[self.ACTION_SLICE]
            self._denom = std + self.eps
            if self.USES_MEAN:
                mean = torch.as_tensor(action["mean"], dtype=torch.float32).reshape(-1)
                self._mean = mean[self.ACTION_SLICE].clone()

    def measured(self, observation: dict[str, Any]) -> tuple[Tensor, Tensor, Tensor | None]:
        """The raw ``STATE_NAMES`` entries ``(B, n)`` of ``observation.state``, with the slice's std + eps and
        (``USES_MEAN``) mean on their device; raises when the step has no action statistics."""
        if self._denom is None or (self.USES_MEAN and self._mean is None):
            raise ValueError(
                f"{self.STEP_NAME} has no action statistics: build the processors with dataset_stats "
                "(lerobot-train does) or load them from a checkpoint"
            )
        state = torch.as_tensor(observation[OBS_STATE])
        values = state.index_select(-1, self._idx.to(state.device)).float()
        mean = None if self._mean is None else self._mean.to(values.device)
        return values, self._denom.to(values.device), mean

    def get_config(self) -> dict[str, Any]:
        return {"enabled": self.enabled, "state_names": list(self.state_names or []), "eps": self.eps}

    def state_dict(self) -> dict[str, Tensor]:
        if self._denom is None or (self.USES_MEAN and self._mean is None):
            return {}
        out = {"denom": self._denom.clone()}
        if self._mean is not None:
            out["mean"] = self._mean.clone()
        return out

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        if "denom" not in state or (self.USES_MEAN and "mean" not in state):
            return
        self._denom = torch.as_tensor(state["denom"], dtype=torch.float32).cpu()
        if self.USES_MEAN:
            self._mean = torch.as_tensor(state["mean"], dtype=torch.float32).cpu()
