"""``--policy.force_scale_augment=a``: training samples with their forces scaled, so the level is no cue.

Why. On PB-base the trained policies press to a force near the demonstrations' typical one and stop
there, not at the hidden latch force of the episode (stop 21: median peak / latch force 0.80–0.92; stop 33,
validation: every episode with a latch deeper than 7 mm fails, the tool stalls at 20–30 N). In a
demonstration the force at which the operator stops pressing is the latch force, and where the latch is weak
the press stops early: the absolute level of the force predicts the release about as well as the click
itself, and a small model learns the easier cue. This step makes the level uninformative: each sample of a
batch gets one factor ``s ~ U[1 − a, 1 + a]``, applied to every wrench it carries (the state's
``wrench.*``, each ``wrench_history.{k}.*`` and the ``wrench.*`` targets of every step of its chunk), so
the sample stays a consistent demonstration of a press against a stiffer or softer, stronger or weaker
button, and the release can only be read from the *shape* of the force (the click's drop), which scaling
keeps.

Training only, like :mod:`~lerobot_ccvla.policies.ccvla.height_augment`: the step acts on a transition that
carries a ``(B, T, A)`` action chunk and passes anything else (inference, ``lerobot-eval``, the policy server)
through unchanged. It reads the raw state before normalisation (N, N·m); ``s`` is drawn from torch's global
generator, which ``lerobot-train --seed`` seeds. It runs before the wrench-event step, so the drop mask sees
the scaled forces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from lerobot.processor import ProcessorStepRegistry

from lerobot_ccvla import schema
from lerobot_ccvla.policies.ccvla.sample_augment import PerSampleAugmentStep


def check_force_scale_augment(value: Any) -> None:
    """Raise ``ValueError`` unless ``value`` is a finite relative spread in [0, 1) (0 = off)."""
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 <= value < 1.0):
        raise ValueError(
            f"force_scale_augment={value!r} must be a finite relative spread, 0 <= a < 1 (0 = off; the "
            "forces of a sample are scaled by one U[1-a, 1+a] draw, e.g. 0.3)"
        )


def wrench_state_indices(state_names: list[str]) -> list[int]:
    """Indices in ``observation.state`` of every wrench value: ``wrench.*`` and each ``wrench_history.{k}.*``.

    Raises ``ValueError`` when the state has no ``wrench.fz`` (the dataset must follow DESIGN §4's names).
    """
    names = [str(n) for n in state_names]
    if "wrench.fz" not in names:
        raise ValueError(
            f"ccvla_force_scale_augment: observation.state names lack 'wrench.fz' (got {names[:4]}...); "
            "force_scale_augment needs the state of lerobot_ccvla.schema (DESIGN §4)"
        )
    return [i for i, n in enumerate(names) if n.startswith(("wrench.", "wrench_history."))]


@ProcessorStepRegistry.register(name="ccvla_force_scale_augment")
@dataclass
class CCVLAForceScaleAugmentProcessorStep(PerSampleAugmentStep):
    """Scale each training sample's wrenches (state, history, chunk targets) by one ``U[1 − a, 1 + a]`` draw
    (see the module docstring). A no-op when ``max_rel`` is 0 or the transition has no ``(B, T, A)`` chunk."""

    STEP_NAME: ClassVar[str] = "ccvla_force_scale_augment"
    FLAG: ClassVar[str] = "force_scale_augment"
    state_names: list[str] | None = None
    max_rel: float = 0.0

    def __post_init__(self) -> None:
        check_force_scale_augment(self.max_rel)
        self._setup(self.max_rel > 0, self.state_names, wrench_state_indices)

    def _augment(self, state, action, u, idx):
        scale = 1.0 + u * self.max_rel
        state[:, idx] *= scale.to(state.dtype)[:, None]
        action[:, :, schema.WRENCH_SLICE] *= scale.to(action.device, action.dtype)[:, None, None]
        return state, action

    def get_config(self) -> dict[str, Any]:
        return {"state_names": list(self.state_names or []), "max_rel": self.max_rel}
