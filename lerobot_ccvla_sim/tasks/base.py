"""The interface every contact-rich task implements, and the task registry.

A task adds its objects to the MjSpec before compilation (:meth:`Task.build`), resolves ids after
compilation (:meth:`Task.bind`), randomises its scene from a seeded generator (:meth:`Task.reset`), runs a
500 Hz hook inside the control loop (:meth:`Task.on_control_step`: ink wear, button latch, ...), and reports
success, metrics and privileged state (for scripted experts only; never in observations).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from lerobot_ccvla_sim.sim_core import UR5eSim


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


class Task(ABC):
    """One contact-rich task condition. Subclasses set :attr:`info` and implement the hooks."""

    info: TaskInfo

    def __init__(self, variant: str = "base") -> None:
        self.variant = variant

    @abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, geoms, joints and sites to the scene before compilation."""

    def bind(self, sim: UR5eSim) -> None:  # noqa: B027 - optional hook
        """Resolve model ids after compilation (called once)."""

    @abstractmethod
    def reset(self, sim: UR5eSim, rng: np.random.Generator) -> TaskReset:
        """Randomise the scene (object poses, marks) and return the arm's start configuration."""

    def on_control_step(self, sim: UR5eSim, wrench: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Called after every 500 Hz physics step with the measured wrench (6,) (schema convention).

        Keep it cheap: it runs 500 times per sim second.
        """

    def sync_visuals(self, sim: UR5eSim) -> None:  # noqa: B027 - optional hook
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


def make_task(name: str) -> Task:
    """Instantiate a registered task condition by (canonical or alias) name."""
    cls, variant = _REGISTRY[canonical_task_id(name)]
    return cls(variant=variant)


def available_tasks() -> list[str]:
    return sorted(_REGISTRY)
