"""The interface every contact-rich task implements, and the task registry.

A task adds its objects to the MjSpec before compilation (:meth:`Task.build`), resolves ids after
compilation (:meth:`Task.bind`), randomises its scene from a seeded generator (:meth:`Task.reset`), runs a
500 Hz hook inside the control loop (:meth:`Task.on_control_step`: ink wear, button latch, ...), and reports
success, metrics and privileged state (for scripted experts only; never in observations).

Physics variation (``physics_variation``, accepted by :func:`make_task`, ``--env.physics_variation`` and
``--robot.physics_variation``):

* ``"none"`` (default): today's conditions, every physical parameter at its documented nominal value;
* ``"hidden"``: each reset additionally draws *hidden* physical parameters (latch depth/force, a socket offset
  behind its visible markers, board height/stiffness, hinge friction; ranges in each task's docstring) that
  the cameras do not resolve at 96 × 96. They are drawn from the reset generator *after* every visible
  quantity, so a seed gives the same visible scene under both settings. They are reported by
  :meth:`Task.hidden_parameters` (ground truth for tests, metrics and logs) and never in
  :meth:`Task.privileged_state`, so a scripted expert has to sense them through the wrench.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from lerobot_ccvla_sim.sim_core import MujocoUR5e


@dataclass
class TaskReset:
    """What a task's reset hands back to the session.

    ``arm_q``: (6,) joint configuration the arm starts in (rad). ``gripper_width``: initial opening (m).
    """

    arm_q: np.ndarray
    gripper_width: float = 0.08


@dataclass
class TaskInfo:
    """Static description of one task condition (one gym id)."""

    task_id: str  # e.g. "wb_base"
    family: str  # "pb" | "pi" | "ow" | "wb"
    variant: str  # "base" | "ood" | "pro"
    description: str  # the natural-language instruction given to the policy
    max_steps: int  # episode length in policy steps (at the env fps)
    extra: dict[str, Any] = field(default_factory=dict)


PHYSICS_VARIATIONS = ("none", "hidden")


def check_physics_variation(value: str) -> str:
    """Validate a ``physics_variation`` value (``"none"`` or ``"hidden"``) and return it."""
    if value not in PHYSICS_VARIATIONS:
        raise ValueError(f"physics_variation must be one of {PHYSICS_VARIATIONS}, got {value!r}")
    return value


class Task(ABC):
    """One contact-rich task condition. Subclasses set :attr:`info` and implement the hooks.

    ``physics_variation``: ``"none"`` (nominal physics) or ``"hidden"`` (hidden per-episode physical
    parameters; see the module docstring).
    """

    info: TaskInfo

    def __init__(self, variant: str = "base", physics_variation: str = "none") -> None:
        self.variant = variant
        self.physics_variation = check_physics_variation(physics_variation)

    @property
    def hidden(self) -> bool:
        """Whether hidden physical parameters are drawn at every reset."""
        return self.physics_variation == "hidden"

    @abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, geoms, joints and sites to the scene before compilation."""

    def bind(self, sim: MujocoUR5e) -> None:  # noqa: B027 - optional hook
        """Resolve model ids after compilation (called once)."""

    @abstractmethod
    def reset(self, sim: MujocoUR5e, rng: np.random.Generator) -> TaskReset:
        """Randomise the scene (object poses, marks) and return the arm's start configuration."""

    def on_control_step(self, sim: MujocoUR5e, wrench: Sequence[float]) -> None:  # noqa: B027 - optional hook
        """Called after every 500 Hz physics step with the measured wrench, 6 floats (schema convention; a
        list on the session's hot path, not an array).

        Keep it cheap: it runs 500 times per sim second.
        """

    def sync_visuals(self, sim: MujocoUR5e) -> None:  # noqa: B027 - optional hook
        """Update visual-only state (e.g. ink alpha) right before rendering."""

    @abstractmethod
    def is_success(self) -> bool:
        """Whether the task's documented success rule holds now."""

    @abstractmethod
    def metrics(self) -> dict[str, float]:
        """Task-specific per-episode metrics (floats), e.g. ``wiped_fraction``."""

    def privileged_state(self) -> dict[str, Any]:
        """Ground-truth state for scripted experts (object poses, ...)."""
        return {}

    def hidden_parameters(self) -> dict[str, float]:
        """The current episode's hidden physical parameters (SI units; nominal values under ``"none"``).

        Ground truth for tests, metrics and logs only: experts and policies must not read it.
        """
        return {}


_REGISTRY: dict[str, tuple[type[Task], str]] = {}
_ALIASES: dict[str, str] = {}


def register_task(task_id: str, cls: type[Task], variant: str, aliases: tuple[str, ...] = ()) -> None:
    """Register a task condition under ``task_id`` (the gym id suffix and ``--env.task`` value)."""
    _REGISTRY[task_id] = (cls, variant)
    for alias in (task_id, *aliases):
        _ALIASES[alias.lower().replace("-", "_")] = task_id


def canonical_task_id(name: str) -> str:
    """Map ``"WB-base"``, ``"wb_base"`` ... to the canonical id; ``ValueError`` lists the known ones."""
    key = str(name).lower().replace("-", "_")
    if key not in _ALIASES:
        raise ValueError(f"Unknown CC-VLA task {name!r}. Known tasks: {', '.join(sorted(_REGISTRY))}")
    return _ALIASES[key]


def make_task(name: str, physics_variation: str = "none", **kwargs: Any) -> Task:
    """Instantiate a registered task condition by (canonical or alias) name.

    ``physics_variation``: ``"none"`` (today's conditions) or ``"hidden"`` (see the module docstring);
    ``kwargs`` go to the task's constructor.
    """
    cls, variant = _REGISTRY[canonical_task_id(name)]
    if check_physics_variation(physics_variation) != "none":
        kwargs["physics_variation"] = physics_variation
    return cls(variant=variant, **kwargs)


def available_tasks() -> list[str]:
    return sorted(_REGISTRY)
