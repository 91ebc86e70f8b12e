"""Blind scripted baselines: the force experts with their force sensing replaced by demonstration averages.

Why: under ``physics_variation="hidden"`` each episode has physical parameters the cameras do not resolve
(latch depth/force, a socket offset behind its visible markers, board height/stiffness, hinge friction). A
*blind* robot knows the visible scene exactly but cannot feel, so the best it can do is replay what worked
on average. It fails where force decides.

Definition (the same for every family):

1. *Demonstrations*: the force-using expert (:mod:`lerobot_ccvla_sim.experts`) runs N episodes of the same
   condition and physics variation; :class:`DecisionRecorder` records, per episode, the quantities its
   force- (or depth-) triggered decisions produced, in the frame of the *visible* scene: when the click came
   and how deep the TCP was (PB); where the pins met the face, how long the search took and how deep the plug
   went (PI); how deep the TCP sat while wiping at 40 N (WB); how far the pull and the push opened the sash
   and how deep the fingers sat against it (OW). :func:`~lerobot_ccvla_sim.metrics_log.summarize` averages
   them.
2. *Replay*: the blind expert is the noise-free version of the same expert (its operator randomisation at
   the nominal, i.e. average, values) that takes every sensed decision from those averages instead: fixed
   times, fixed depths, fixed positions, never a force reading.
3. *Robot*: it runs with VG-ACC in ``"position"`` mode (:data:`BLIND_CONTROLLER_MODE`, the paper's
   "wo VG-ACC": a stiff position servo, the feed-forward wrench ignored), because the admittance of the other
   modes is itself force feedback. The protective stop stays armed (a safety monitor, not a control input).

Units: SI (m, s, N, deg where named ``*_deg``); positions in the base frame unless stated otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lerobot_ccvla.control import VGACCConfig
from lerobot_ccvla.control.rotations import slerp
from lerobot_ccvla_sim.experts.base import Expert
from lerobot_ccvla_sim.experts.insert_plug import HOLD_S, PUSH_S, SETTLE_S, InsertPlugExpert
from lerobot_ccvla_sim.experts.open_window import OpenWindowExpert
from lerobot_ccvla_sim.experts.push_button import PushButtonExpert, _minjerk
from lerobot_ccvla_sim.experts.wipe import PRESS_DEPTH, WipeExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose

BLIND_CONTROLLER_MODE = "position"
DECISION_KEYS: dict[str, tuple[str, ...]] = {
    "pb": ("press_time", "press_depth"),
    "pi": ("contact_offset", "descend_time", "search_time", "final_depth"),
    "wb": ("press_offset",),
    "ow": ("pull_deg", "push_deg", "push_press"),
}


def blind_session_config(**kwargs) -> SessionConfig:
    """A session config for the blind baseline: no rendering, VG-ACC in ``"position"`` mode."""
    kwargs.setdefault("render", False)
    return SessionConfig(controller=VGACCConfig(mode=BLIND_CONTROLLER_MODE), **kwargs)


def family_of(session: SimSession) -> str:
    """The task family ("pb", "pi", "wb", "ow") of the session's task."""
    return session.task.info.family


# ---------------------------------------------------------------------------------------------- recording
@dataclass
class DecisionRecorder:
    """Collects one force-expert demonstration's decision quantities (see the module docstring).

    Call :meth:`reset` after the session and the expert were reset, :meth:`step` after every applied action
    (with that action), :meth:`result` at the end; keys per family are :data:`DECISION_KEYS` (nan where the
    decision never happened, e.g. no click).
    """

    family: str
    _samples: list[float] = field(default_factory=list)

    def reset(self, session: SimSession, expert: Expert) -> None:
        self._samples = []
        p = session.task.privileged_state()
        if self.family == "wb":
            self._z_nominal = p["board_top_z"] + p["face_offset"] - PRESS_DEPTH
            self._force = p["desired_force"]

    def step(self, session: SimSession, expert: Expert, action: np.ndarray) -> None:
        if self.family == "wb" and action[9] >= 0.999 * self._force:  # full press demanded: wiping
            self._samples.append(float(session.sim.tcp_pose()[0][2]) - self._z_nominal)
        elif self.family == "ow" and getattr(expert, "segment", "") == "push":
            self._samples.append(_sash_normal_offset(session, expert))

    def result(self, session: SimSession, expert: Expert) -> dict[str, float]:
        nan = float("nan")
        dt = 1.0 / session.config.fps
        if self.family == "pb":
            ok = expert.click_step is not None and expert.press_start_step is not None
            return {
                "press_time": (expert.click_step - expert.press_start_step) * dt if ok else nan,
                "press_depth": expert.click_depth if ok else nan,
            }
        if self.family == "pi":
            p = session.task.privileged_state()
            z_touch = p["socket_pos"][2] + p["tip_offset"]  # TCP z with the pin tips on the visible face
            seated = session.task.is_success()
            return {
                "contact_offset": expert.z_contact - z_touch,
                "descend_time": expert.descend_time,
                "search_time": expert.search_time,
                "final_depth": z_touch - float(session.sim.tcp_pose()[0][2]) if seated else nan,
            }
        if self.family == "wb":
            return {"press_offset": float(np.mean(self._samples)) if self._samples else nan}
        if self.family == "ow":
            m = session.task.metrics()
            return {
                "pull_deg": expert.pull_reached_deg,
                "push_deg": m["window_angle"],
                "push_press": float(np.mean(self._samples)) if self._samples else nan,
            }
        raise ValueError(f"unknown task family {self.family!r}")


def _sash_normal_offset(session: SimSession, expert: OpenWindowExpert) -> float:
    """How far the TCP sits inside the sash's bracing plane (m; + = pressed into the outer face)."""
    task, p = session.task, expert.p
    th = task.window_angle(session.sim)
    a = p["frame_yaw"] + th
    rel = session.sim.tcp_pose()[0][:2] - p["hinge_xy"]
    u = rel[0] * math.cos(a) + rel[1] * math.sin(a)  # along the sash's outer normal
    return p["sash_half_thickness"] + expert.finger_half_y - u


def run_demo(
    session: SimSession,
    expert: Expert,
    rng: np.random.Generator,
    max_steps: int | None = None,
    record: bool = True,
) -> tuple[dict[str, float], dict[str, float]]:
    """Like :func:`~lerobot_ccvla_sim.experts.base.run_episode`, also recording a force expert's decisions:
    returns (the session's metrics, the :class:`DecisionRecorder` result, ``{}`` with ``record=False``)."""
    rec = DecisionRecorder(family_of(session)) if record else None
    session.reset(rng)
    expert.reset(session, getattr(session, "operator_rng", rng))  # the operator stream, as run_episode
    if rec is not None:
        rec.reset(session, expert)
    for _ in range(max_steps or session.task.info.max_steps):
        action = expert.act(session)
        session.apply_action(action)
        if rec is not None:
            rec.step(session, expert, action)
        if session.protective_stop or (expert.done and session.task.is_success()):
            break
    return session.metrics(), ({} if rec is None else rec.result(session, expert))


# ---------------------------------------------------------------------------------------------- blind experts
class BlindPushButtonExpert(PushButtonExpert):
    """PB blind: the nominal approach and descent, then the pose target goes (min-jerk) from 2 mm above the
    cap to ``press_depth`` (m, TCP below the visible cap-contact height) in ``press_time`` (s), where the
    force expert would have felt the click, then release and withdraw like the expert. No feed-forward."""

    def __init__(self, press_time: float, press_depth: float) -> None:
        super().__init__(noise=False)
        self.press_time = float(press_time)
        self.press_depth = float(press_depth)

    def _press(self, session: SimSession, t: float) -> np.ndarray:
        if t >= self.press_time:
            return self._release(session)
        pos = self._hover.copy()
        z_goal = self._z_touch - self.press_depth
        pos[2] = self._z_pre + _minjerk(t / self.press_time) * (z_goal - self._z_pre)
        return self._action(pos, self._quat, 0.0)


class BlindInsertPlugExpert(Expert):
    """PI blind: the expert's nominal approach over the *visible* holes (a demonstration's aim error averages
    to zero), then straight down, never a force reading: to the average contact height in the average descent
    time, a wait for the average settle + search time (a blind robot cannot search), the push to the average
    final depth in the expert's push time, a hold."""

    def __init__(
        self, contact_offset: float, descend_time: float, search_time: float, final_depth: float
    ) -> None:
        self.contact_offset = float(contact_offset)  # m, contact TCP z above the visible-face touch height
        self.descend_time = float(descend_time)  # s
        self.search_time = float(search_time)  # s
        self.final_depth = float(final_depth)  # m, final TCP depth below the visible-face touch height
        self._done = False

    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        nominal = InsertPlugExpert(hole_error=np.zeros(2), noise=False)
        nominal.reset(session, rng)  # plans the approach waypoint over the visible holes; nothing sensed
        p = session.task.privileged_state()
        z_touch = p["socket_pos"][2] + p["tip_offset"]  # TCP z with the pin tips on the visible face
        self._start, self._start_quat = nominal.start_pos, nominal.start_quat
        self._above, self._quat, self._grip = nominal.above, nominal.quat, nominal.grip
        self._t_app = nominal.t_approach + 0.3
        self._dt = 1.0 / session.config.fps
        self._t = 0.0
        self._done = False
        z_contact = z_touch + self.contact_offset
        t = self._t_app + max(self.descend_time, self._dt)
        self._knots = [(self._t_app, self._above[2]), (t, z_contact)]  # (time s, TCP z m), linear between
        t += SETTLE_S + self.search_time
        self._knots.append((t, z_contact))
        t += PUSH_S
        self._knots.append((t, z_touch - self.final_depth))
        self._knots.append((t + HOLD_S, z_touch - self.final_depth))

    @property
    def done(self) -> bool:
        return self._done

    def act(self, session: SimSession) -> np.ndarray:
        self._t += self._dt
        t = self._t
        if t <= self._t_app:  # the expert's min-jerk approach (no sensing in it)
            s = _minjerk(t / max(self._t_app - 0.3, self._dt))
            pos = self._start + s * (self._above - self._start)
            return action_from_pose(pos, slerp(self._start_quat, self._quat, s), self._grip)
        times, zs = zip(*self._knots, strict=True)
        z = float(np.interp(t, times, zs))
        self._done = t >= times[-1]
        return action_from_pose(np.array([self._above[0], self._above[1], z]), self._quat, self._grip)


class BlindWipeExpert(WipeExpert):
    """WB blind: the noise-free wipe with every contact target at the demonstrations' average TCP height
    while wiping (``press_offset`` m relative to the nominal contact height of the *visible* board)."""

    def __init__(self, press_offset: float) -> None:
        super().__init__(misplace_z=float(press_offset), noise=False)


class BlindOpenWindowExpert(OpenWindowExpert):
    """OW blind: the noise-free opener with the measured window angle replaced by the plan (the pull ends at
    the demonstrations' average pull angle, the push at their average final angle), no force adaptation, and
    the fingers braced ``push_press`` (m) into the sash as the demonstrations measured on average."""

    def __init__(self, pull_deg: float, push_deg: float, push_press: float) -> None:
        super().__init__(noise=False, pull_deg=pull_deg, push_deg=push_deg, blind=True)
        self.push_press = float(push_press)


def make_blind_expert(task_id: str, averages: dict[str, float]) -> Expert:
    """The blind baseline of a task condition, from the averaged decisions of its demonstrations
    (:func:`~lerobot_ccvla_sim.metrics_log.summarize`)."""
    from lerobot_ccvla_sim.tasks import canonical_task_id

    family = canonical_task_id(task_id).split("_")[0]
    a = averages
    if family == "pb":
        return BlindPushButtonExpert(a["press_time"], a["press_depth"])
    if family == "pi":
        keys = ("contact_offset", "descend_time", "search_time", "final_depth")
        return BlindInsertPlugExpert(*(a[k] for k in keys))
    if family == "wb":
        return BlindWipeExpert(a["press_offset"])
    if family == "ow":
        return BlindOpenWindowExpert(a["pull_deg"], a["push_deg"], a["push_press"])
    raise ValueError(f"no blind baseline for task {task_id!r}")


__all__ = [
    "BLIND_CONTROLLER_MODE",
    "DECISION_KEYS",
    "BlindInsertPlugExpert",
    "BlindOpenWindowExpert",
    "BlindPushButtonExpert",
    "BlindWipeExpert",
    "DecisionRecorder",
    "blind_session_config",
    "make_blind_expert",
    "run_demo",
]
