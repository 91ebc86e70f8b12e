"""Scripted experts: privileged-state operators that act only through VG-ACC, like the policy.

An expert emits one 13-D action (schema.ACTION_NAMES) per policy step. It may read the privileged scene state
(object poses) and the measured wrench, but it never writes to the simulator: every motion goes through the
session's trajectory layer, admittance and stiffness law.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from lerobot_ccvla.control.rotations import slerp
from lerobot_ccvla_sim.session import SimSession


@dataclass
class Waypoint:
    """Reach ``pos``/``quat`` (base frame), ``gripper`` (m) and desired ``wrench`` after ``duration`` s."""

    duration: float
    pos: np.ndarray
    quat: np.ndarray
    gripper: float
    wrench: np.ndarray


class Expert(ABC):
    """Base class: :meth:`reset` once per episode, then :meth:`act` once per policy step."""

    # True when reset() may be called in any state of the arm and the task (a takeover after a policy ran
    # part of the episode) and continues the task from there; False: reset() assumes the episode's start.
    takes_over = False

    @abstractmethod
    def reset(self, session: SimSession, rng: np.random.Generator) -> None: ...

    @abstractmethod
    def act(self, session: SimSession) -> np.ndarray:
        """The next 13-D action (the target to reach at the end of this policy step)."""

    @property
    def done(self) -> bool:
        return False


class WaypointExpert(Expert):
    """Follows a list of timed waypoints with min-jerk timing; subclasses plan them in :meth:`plan`."""

    def __init__(self) -> None:
        self.waypoints: list[Waypoint] = []
        self._t = 0.0

    @abstractmethod
    def plan(self, session: SimSession, rng: np.random.Generator) -> list[Waypoint]: ...

    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        self._t = 0.0
        pos, quat = session.sim.tcp_pose()
        self._start = Waypoint(0.0, pos, quat, session.sim.gripper_width(), np.zeros(6))
        self.waypoints = self.plan(session, rng)
        self._ends = np.cumsum([w.duration for w in self.waypoints])

    @property
    def done(self) -> bool:
        return bool(self._t >= self._ends[-1]) if len(self.waypoints) else True

    def target_at(self, t: float) -> np.ndarray:
        """13-D action at plan time ``t`` (s): min-jerk blend between consecutive waypoints."""
        from lerobot_ccvla_sim.session import action_from_pose

        i = int(np.searchsorted(self._ends, t, side="right"))
        if i >= len(self.waypoints):
            w = self.waypoints[-1]
            return action_from_pose(w.pos, w.quat, w.gripper, w.wrench)
        a = self._start if i == 0 else self.waypoints[i - 1]
        b = self.waypoints[i]
        t0 = self._ends[i] - b.duration
        s = 1.0 if b.duration <= 0 else float(np.clip((t - t0) / b.duration, 0.0, 1.0))
        s = s * s * s * (10 - 15 * s + 6 * s * s)
        pos = a.pos + s * (b.pos - a.pos)
        quat = slerp(a.quat, b.quat, s)
        return action_from_pose(
            pos, quat, a.gripper + s * (b.gripper - a.gripper), a.wrench + s * (b.wrench - a.wrench)
        )

    def act(self, session: SimSession) -> np.ndarray:
        self._t += 1.0 / session.config.fps
        return self.target_at(self._t)


def run_episode(
    session: SimSession,
    expert: Expert,
    rng: np.random.Generator,
    max_steps: int | None = None,
    observe: bool = False,
) -> dict[str, float]:
    """Reset the session and roll the expert out; returns the session's per-episode metrics."""
    session.reset(rng)
    expert.reset(session, session.operator_rng)
    n = max_steps or session.task.info.max_steps
    for _ in range(n):
        session.apply_action(expert.act(session))
        if observe:
            session.observation()
        if session.protective_stop or (expert.done and session.task.is_success()):
            break
    return session.metrics()
