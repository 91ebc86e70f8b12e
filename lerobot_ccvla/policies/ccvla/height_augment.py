"""``--policy.height_augment_m``: training samples shifted in height, so the height comes from the images.

Why. PB-OOD and WB-OOD put the button / the board 6 cm lower than anything demonstrated. A policy trained at
one height reads the press height from the proprioceptive ``tcp.z`` (its most precise cue), goes to the
demonstrated height, finds nothing there and hovers: 0 % on PB-OOD through stop 31, whatever else changed.
The physics of a press does not depend on where in the workspace it happens; only the absolute height in the
state does. This step makes that invariance part of the training: each sample of a batch gets one height shift
``Δz ~ U[−a, a]``, added to every absolute height it carries (the state's ``tcp.z``, each
``tcp_history.{k}.z`` when the state has the TCP history, and the ``tcp.z`` of every step of its action
chunk), so the sample stays a consistent demonstration of the same motion, ``Δz`` higher or lower. Images,
forces, orientation and gripper are untouched: the cameras still show the scene at the demonstrated height, so
the proprioceptive height stops being a reliable cue of where the contact is, and the policy must place the
approach from what it sees (the wrist camera's view of the target, the front camera) and from the force.

Training only: the step acts on a transition that carries a ``(B, T, A)`` action chunk (what lerobot-train's
batches carry) and passes anything else (inference, ``lerobot-eval``, the policy server) through unchanged.
It reads the raw state, before normalisation, in metres; ``Δz`` is drawn from torch's global generator, which
``lerobot-train --seed`` seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from lerobot.processor import ProcessorStepRegistry

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.sample_augment import PerSampleAugmentStep

ACTION_Z = schema.ACTION_NAMES.index("tcp.z")


def check_height_augment(value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is a finite shift in metres in [0, 0.5) (0 = off)."""
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value < 0.5):
        raise ValueError(
            f"height_augment_m={value!r} must be a finite height in metres, 0 <= a < 0.5 (0 = off; "
            "e.g. 0.07 covers the OOD conditions' 6 cm)"
        )


def height_indices(state_names: list[str]) -> list[int]:
    """Indices in ``observation.state`` of every absolute height: ``tcp.z`` and each ``tcp_history.{k}.z``.

    Raises ``ValueError`` when the state has no ``tcp.z`` (the dataset must follow DESIGN §4's state names).
    """
    names = [str(n) for n in state_names]
    if "tcp.z" not in names:
        raise ValueError(
            f"ccvla_height_augment: observation.state names lack 'tcp.z' (got {names[:4]}...); "
            "height_augment_m needs the state of lerobot_ccvla.schema (DESIGN §4)"
        )
    hist = [i for i, n in enumerate(names) if n.startswith("tcp_history.") and n.endswith(".z")]
    return [names.index("tcp.z"), *hist]


@ProcessorStepRegistry.register(name="ccvla_height_augment")
@dataclass
class CCVLAHeightAugmentProcessorStep(PerSampleAugmentStep):
    """Shift each training sample's absolute heights (state, TCP history, action chunk) by one ``U[−a, a]``
    draw, in metres (see the module docstring). A no-op when ``max_shift_m`` is 0 or the transition has no
    ``(B, T, A)`` action chunk."""

    STEP_NAME: ClassVar[str] = "ccvla_height_augment"
    FLAG: ClassVar[str] = "height_augment_m"
    state_names: list[str] | None = None
    max_shift_m: float = 0.0

    def __post_init__(self) -> None:
        check_height_augment(self.max_shift_m)
        self._setup(self.max_shift_m > 0, self.state_names, height_indices)

    def _augment(self, state, action, u, idx):
        shift = u * self.max_shift_m
        state[:, idx] += shift.to(state.dtype)[:, None]
        action[:, :, ACTION_Z] += shift.to(action.device, action.dtype)[:, None]
        return state, action

    def get_config(self) -> dict[str, Any]:
        return {"state_names": list(self.state_names or []), "max_shift_m": self.max_shift_m}
