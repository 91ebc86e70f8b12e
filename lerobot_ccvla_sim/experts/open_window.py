"""Scripted OW expert: grasp the handle, pull the sash open along its arc (OW-1), release, brace the
closed fingers against the sash's outer face next to the free-edge lip and push it tangentially to full
opening (OW-2).

It acts only through VG-ACC actions (13-D: TCP pose target, gripper width, desired wrench); it reads the
privileged scene state (hinge pose, sash dimensions) and the measured window angle (to re-plan phase 2 from
the angle phase 1 actually reached, and to keep the push target close to the sash), never writes to the sim.
Desired wrenches follow the schema's sign (environment on tool): resisting the motion along the opening
direction ``t`` reads ``−F·t``.

Motion plan (base frame; ``a = φ + θ`` is the sash's absolute yaw, see :mod:`..tasks.open_window`):

1. approach above the handle, tool down with yaw ``ψ = a − 90°`` (fingers close across the sash);
2. descend onto the bar and close the gripper (friction grasp, form closure along the pull);
3. pull: the TCP target runs *on the circle around the hinge* through the handle (``θ`` from 0 to
   ``pull_deg``, min-jerk in θ) while the yaw follows the sash; the desired wrench carries the hinge's
   expected resistance (the demonstrated contact wrench), tangential, against the motion;
4. release, lift clear of the bar, move over the gap behind the sash (its outer side) at the measured angle;
5. descend and push: the target rides the arc at ``PUSH_R`` with the finger block touching the outer face
   (``PRESS`` mm into it), ahead of the measured angle by at most ``MAX_LEAD_DEG`` (so a stuck sash never
   winds up a large spring force), until ``push_deg``; the desired wrench is the expected push force;
6. back off along the outer normal and lift.

Force adaptation (pull and push): the desired wrench's magnitude starts at the expected resistance
(``PULL_FORCE`` 8 N, ``PUSH_FORCE`` 6 N) and the operator leans in at ``FORCE_RATE`` (15 N/s, up to
``PULL_FORCE_MAX`` 35 N / ``PUSH_FORCE_MAX`` 25 N) while the measured angle lags the plan by more than
``LAG_DEG`` (2°), eases off once it caught up and stops pushing while the sash runs ahead of the plan (a
light hinge must not be flung against its stop); the pull target never leads the measured angle by more than
``MAX_LEAD_DEG`` either, and a pull / push may run up to
``EXTRA_S`` (4 s) past its planned end while the sash still lags its goal. So a stiffer hinge than expected
(the hidden variation's friction, or a controller that tracks F_d exactly) is opened by more force, not by a
larger position error. ``blind=True`` (the blind baseline, :mod:`.blind`) never reads the window angle:
every measured angle is replaced by the plan and there is no adaptation.

Operator-like noise (when ``noise=True``): speed ±20 %, grasp offsets of a few mm, pull angle 32–40°, final
angle 88–96°, push radius ±1 cm, small tilts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat, slerp
from lerobot_ccvla_sim.experts.base import Expert
from lerobot_ccvla_sim.session import SimSession, action_from_pose

if TYPE_CHECKING:
    from lerobot_ccvla_sim.sim_core import MujocoUR5e

FINGER_HALF_Y = 0.014  # m, half thickness of the closed finger block across the fingers (tool y)
PRESS = 0.004  # m the push target sits inside the sash's outer face
PUSH_Z_BELOW_TOP = 0.03  # m, TCP below the sash's top when pushing (palm stays above the sash)
LIFT = 0.085  # m above the sash top when moving over the handle / the gap
MAX_LEAD_DEG = 6.0  # the push target leads the measured window angle by at most this (deg)
PULL_FORCE = 8.0  # N, expected tangential resistance at the handle (the demonstrated contact wrench)
PUSH_FORCE = 6.0  # N, expected push force at the edge
PULL_FORCE_MAX = 35.0  # N, ceiling of the adaptive pull force (a stiff hinge needs more than expected)
PUSH_FORCE_MAX = 25.0  # N, ceiling of the adaptive push force
FORCE_RATE = 15.0  # N/s, how fast the operator leans in while the sash lags the plan (and eases off)
LAG_DEG = 2.0  # the sash lagging the plan by more than this (deg) means "push harder"
EXTRA_S = 4.0  # s a pull / push may run past its planned end while the sash still lags the goal
TAKEOVER_NEAR = 0.015  # m: a takeover this close to the handle (or the push point) continues from there
TAKEOVER_GRASPED_W = 0.04  # m: a gripper this closed near the handle holds it (closed on the bar: ≈ 0.023)
TAKEOVER_OW1_DEG = 25.0  # a takeover below this angle (the task's OW-1) pulls first, above it pushes

Pose = tuple[np.ndarray, np.ndarray, float, np.ndarray]  # pos (3,), quat (4,), gripper (m), wrench (6,)


@dataclass
class _Segment:
    """One motion segment: ``fn(s)`` gives the target for s ∈ [0, 1] (time fraction, min-jerk shaped)."""

    duration: float
    fn: Callable[[float], Pose]
    name: str
    shape: bool = True


def _minjerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _quat(yaw: float, tilt: np.ndarray) -> np.ndarray:
    return action_rotvec_to_quat(np.array([tilt[0], tilt[1], yaw]))


def _line(p0: Pose, p1: Pose) -> Callable[[float], Pose]:
    """Blend between two targets: straight line in position, SLERP in orientation, linear gripper/wrench."""

    def fn(s: float) -> Pose:
        return (
            p0[0] + s * (p1[0] - p0[0]),
            slerp(p0[1], p1[1], s),
            p0[2] + s * (p1[2] - p0[2]),
            p0[3] + s * (p1[3] - p0[3]),
        )

    return fn


class OpenWindowExpert(Expert):
    """Scripted two-phase window opener; see the module docstring.

    ``takes_over``: :meth:`reset` continues from the window's and the arm's present state (see
    :meth:`_enter_at_state`), so a takeover after a policy drove part of the episode
    (:mod:`lerobot_ccvla_sim.takeover`) finishes the task; on a closed window it is the demonstration.
    """

    takes_over = True

    def __init__(
        self,
        noise: bool = True,
        pull_deg: float | None = None,
        push_deg: float | None = None,
        blind: bool = False,
    ) -> None:
        self.noise = noise
        self.blind = blind  # True: never read the window angle, assume the plan (the blind baseline)
        self.press = PRESS  # m, how far the push target sits inside the sash's outer face
        self.finger_half_y = FINGER_HALF_Y
        self.pull_reached_deg = float("nan")  # measured angle at the end of the pull (deg)
        self._pull_deg = pull_deg
        self._push_deg = push_deg
        self._segments: list[_Segment] = []
        self._stage = 0
        self._done = False

    # ------------------------------------------------------------------ lifecycle
    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        self.session = session
        self.task = session.task
        p = self.task.privileged_state()
        self.p = p
        n = 1.0 if self.noise else 0.0
        self.speed = 1.0 + n * rng.uniform(-0.2, 0.2)
        self.grasp_off = n * rng.uniform(
            [-0.003, -0.002, -0.002], [0.003, 0.002, 0.002]
        )  # radial, tangential, z
        self.pull_deg = self._pull_deg if self._pull_deg is not None else 36.0 + n * rng.uniform(-4.0, 4.0)
        self.push_deg = self._push_deg if self._push_deg is not None else 92.0 + n * rng.uniform(-4.0, 4.0)
        self.push_r = p["push_r"] + n * rng.uniform(-0.01, 0.01)
        self.tilt = n * rng.normal(0.0, 0.01, 2)
        self.open_w = 0.07 + n * rng.uniform(-0.005, 0.005)
        self._t_seg = 0.0
        self._stage = 0
        self._done = False
        self._segments = []
        self._dt = 1.0 / session.config.fps
        self._force = PULL_FORCE  # N, the adaptive magnitude of the current pull / push
        self._extra = 0.0  # s the current pull / push has run past its planned end
        self.max_pull_force = 0.0  # N, largest adaptive pull force used (diagnostics)
        self.max_push_force = 0.0  # N, largest adaptive push force used
        self.entry = self._enter_at_state()

    def _enter_at_state(self) -> str:
        """Plan from the present state; returns the first segment's name.

        Window below ``TAKEOVER_OW1_DEG``: holding the handle → ``pull`` on from the present angle, else
        (re)grasp the handle where it is now and pull (on a closed window: the demonstration's approach).
        Between OW-1 and the push goal: at the handle → release and push as planned, elsewhere → rise and
        move over the gap, then push. Past the push goal → retreat."""
        sim = self.session.sim
        th = self.task.window_angle(sim)
        pos = sim.tcp_pose()[0]
        near_handle = float(np.linalg.norm(pos - self._handle(th))) < TAKEOVER_NEAR
        if math.degrees(th) < TAKEOVER_OW1_DEG:
            grasped = near_handle and sim.gripper_width() < TAKEOVER_GRASPED_W and th > 0.0
            self._plan_grasp_and_pull(th, grasped=grasped)
        elif math.degrees(th) < self.push_deg - LAG_DEG:
            self._stage = 1
            self._plan_release_and_push(from_elsewhere=not near_handle)
        else:
            self._stage = 2
            self._plan_retreat(from_measured=True)
        return self.segment

    @property
    def done(self) -> bool:
        return self._done

    @property
    def segment(self) -> str:
        """Name of the motion segment being executed ("approach", ..., "pull", ..., "push", ..., "done")."""
        return self._segments[0].name if self._segments else "done"

    # ------------------------------------------------------------------ geometry helpers
    def _yaw(self, theta: float) -> float:
        return self.p["frame_yaw"] + theta - math.pi / 2

    def _handle(self, theta: float, dz: float = 0.0) -> np.ndarray:
        r, t, z = self.grasp_off
        return self.task.sash_point(theta, t, self.p["handle_r"] + r, self.p["handle_grasp_z"] + z + dz)

    def _tangent(self, theta: float) -> np.ndarray:
        """(3,) unit opening direction of a sash point at angle θ (base frame)."""
        a = self.p["frame_yaw"] + theta
        return np.array([-math.cos(a), -math.sin(a), 0.0])

    def _measured(self) -> Pose:
        pos, quat = self.session.sim.tcp_pose()
        return pos, quat, self.session.sim.gripper_width(), np.zeros(6)

    def _dur(self, base: float) -> float:
        return base / self.speed

    def _angle(self, sim: MujocoUR5e, assumed: float) -> float:
        """The measured window angle (rad), or ``assumed`` when blind."""
        return assumed if self.blind else self.task.window_angle(sim)

    def _adapt(self, th_plan: float, lo: float, hi: float) -> float:
        """Lean in while the measured sash angle lags ``th_plan`` (rad) by more than ``LAG_DEG``, ease off
        once it has caught up; while it runs ahead, no force at all (the pose target, a few degrees behind,
        holds it back) and the next lean starts again from ``lo``. Returns the force magnitude (N): 0 or
        within [lo, hi]. Called once per action."""
        if self.blind:
            return lo
        lag = math.degrees(th_plan - self.task.window_angle(self.session.sim))
        if lag < 0.0:  # the sash runs ahead of the plan: stop pushing, the pose target holds it back
            self._force = lo
            return 0.0
        if lag > LAG_DEG:
            self._force += FORCE_RATE * self._dt
        elif lag < 0.5:
            self._force -= FORCE_RATE * self._dt
        self._force = min(max(self._force, lo), hi)
        return self._force

    # ------------------------------------------------------------------ planning
    def _plan_grasp_and_pull(self, th0: float = 0.0, grasped: bool = False) -> None:
        """Grasp the handle at sash angle ``th0`` (rad; 0 = closed) and pull to ``pull_deg``; ``grasped``: the
        tool already holds it, so settle and pull at once."""
        start = self._measured()
        q0 = _quat(self._yaw(th0), self.tilt)
        zero = np.zeros(6)
        above = (self._handle(th0, LIFT - 0.03), q0, self.open_w, zero)
        at = (self._handle(th0), q0, self.open_w, zero)
        closed = (self._handle(th0), q0, 0.0, zero)
        dist = float(np.linalg.norm(above[0] - start[0]))
        th1 = max(math.radians(self.pull_deg), th0)

        sim = self.session.sim
        max_lead = math.radians(MAX_LEAD_DEG)

        def pull(s: float) -> Pose:
            th_m = self._angle(sim, math.inf)
            th_plan = th0 + (th1 - th0) * s
            f = self._adapt(th_plan, PULL_FORCE, PULL_FORCE_MAX)
            self.max_pull_force = max(self.max_pull_force, f)
            th = min(th_plan, th_m + max_lead)
            w = np.concatenate([-f * self._tangent(th) * min(1.0, 4 * s), np.zeros(3)])
            return self._handle(th), _quat(self._yaw(th), self.tilt), 0.0, w

        pulling = _Segment(self._dur(0.6 + (th1 - th0) * self.p["handle_r"] / 0.05), pull, "pull")
        if grasped:
            self._segments = [
                _Segment(0.3, _line(start, (closed[0], closed[1], 0.0, zero)), "settle"),
                pulling,
            ]
            return
        self._segments = [
            _Segment(self._dur(max(1.2, dist / 0.12)), _line(start, above), "approach"),
            _Segment(self._dur(1.0), _line(above, at), "descend"),
            _Segment(self._dur(0.6), _line(at, closed), "close"),
            _Segment(0.3, _line(closed, closed), "settle"),
            pulling,
        ]

    def _plan_release_and_push(self, from_elsewhere: bool = False) -> None:
        """Let go of the handle, move over the gap behind the sash and push it open; ``from_elsewhere``:
        the tool is not at the handle (a takeover), so it opens, rises and moves over from where it is."""
        th = self._angle(self.session.sim, math.radians(self.pull_deg))
        self.pull_reached_deg = math.degrees(self.task.window_angle(self.session.sim))
        zero = np.zeros(6)
        q_th = _quat(self._yaw(th), self.tilt)
        hold = (self._handle(th), q_th, 0.0, zero)
        released = (self._handle(th), q_th, self.open_w, zero)
        lifted = (self._handle(th, LIFT), q_th, self.open_w, zero)
        top = self.p["sash_top_z"]
        u_touch = self.p["sash_half_thickness"] + FINGER_HALF_Y
        u_clear = u_touch + 0.02
        z_push = top - PUSH_Z_BELOW_TOP
        over = (self.task.sash_point(th, u_clear, self.push_r, top + LIFT), q_th, 0.0, zero)
        down = (self.task.sash_point(th, u_clear, self.push_r, z_push), q_th, 0.0, zero)
        touch = (self.task.sash_point(th, u_touch - self.press, self.push_r, z_push), q_th, 0.0, zero)
        th_goal = math.radians(self.push_deg)
        th_start = th
        max_lead = math.radians(MAX_LEAD_DEG)
        sim = self.session.sim

        def push(s: float) -> Pose:
            th_m = self._angle(sim, math.inf)
            th_plan = th_start + (th_goal - th_start) * _minjerk(s)
            f = self._adapt(th_plan, PUSH_FORCE, PUSH_FORCE_MAX)
            self.max_push_force = max(self.max_push_force, f)
            th_t = min(th_plan, th_m + max_lead)
            w = np.concatenate([-f * self._tangent(th_t) * min(1.0, 4 * s), np.zeros(3)])
            pos = self.task.sash_point(th_t, u_touch - self.press, self.push_r, z_push)
            return pos, _quat(self._yaw(th_t), self.tilt), 0.0, w

        arc = (th_goal - th) * self.push_r
        if from_elsewhere:
            pos, quat, _, _ = self._measured()
            up = np.array([pos[0], pos[1], max(float(pos[2]), float(lifted[0][2]))])
            first = [
                _Segment(self._dur(0.8), _line(self._measured(), (up, quat, self.open_w, zero)), "rise"),
                _Segment(self._dur(0.8), _line((up, quat, self.open_w, zero), lifted), "lift"),
            ]
        else:
            first = [
                _Segment(0.4, _line(hold, hold), "hold"),
                _Segment(self._dur(0.5), _line(hold, released), "release"),
                _Segment(self._dur(0.8), _line(released, lifted), "lift"),
            ]
        self._segments = [
            *first,
            _Segment(self._dur(1.2), _line(lifted, over), "move_over"),
            _Segment(self._dur(1.0), _line(over, down), "descend_gap"),
            _Segment(self._dur(0.6), _line(down, touch), "touch"),
            _Segment(self._dur(0.6 + arc / 0.05), push, "push", shape=False),
        ]

    def _plan_retreat(self, from_measured: bool = False) -> None:
        """Back off the sash's outer face and lift; ``from_measured``: a takeover, so away from the push point
        it just lifts from where it is."""
        th = self._angle(self.session.sim, math.radians(self.push_deg))
        zero = np.zeros(6)
        q_th = _quat(self._yaw(th), self.tilt)
        top = self.p["sash_top_z"]
        u_touch = self.p["sash_half_thickness"] + FINGER_HALF_Y
        here = (self.task.sash_point(th, u_touch, self.push_r, top - PUSH_Z_BELOW_TOP), q_th, 0.0, zero)
        back = (
            self.task.sash_point(th, u_touch + 0.03, self.push_r, top - PUSH_Z_BELOW_TOP),
            q_th,
            0.0,
            zero,
        )
        up = (self.task.sash_point(th, u_touch + 0.03, self.push_r, top + LIFT), q_th, 0.0, zero)
        if from_measured and float(np.linalg.norm(self._measured()[0] - here[0])) > TAKEOVER_NEAR:
            pos, quat, grip, _ = self._measured()
            raised = (pos + np.array([0.0, 0.0, 0.05]), quat, grip, zero)
            self._segments = [_Segment(self._dur(1.0), _line(self._measured(), raised), "lift_away")]
            return
        self._segments = [
            _Segment(self._dur(0.6), _line(here, back), "back_off"),
            _Segment(self._dur(0.8), _line(back, up), "lift_away"),
        ]

    # ------------------------------------------------------------------ acting
    def _lagging(self, seg: _Segment) -> bool:
        """A pull / push whose planned time is over but whose sash still lags its goal (and has time left)."""
        if self.blind or seg.name not in ("pull", "push") or self._extra >= EXTRA_S:
            return False
        goal = self.pull_deg if seg.name == "pull" else self.push_deg
        return math.degrees(self.task.window_angle(self.session.sim)) < goal - LAG_DEG

    def act(self, session: SimSession) -> np.ndarray:
        self._t_seg += 1.0 / session.config.fps
        while len(self._segments) > 1 and self._t_seg >= self._segments[0].duration:
            self._t_seg -= self._segments[0].duration
            self._segments.pop(0)
        seg = self._segments[0]
        s = min(1.0, self._t_seg / seg.duration) if seg.duration > 0 else 1.0
        # A pull / push whose sash still lags its goal keeps going (at the goal, within the lead limit).
        held = s >= 1.0 and self._lagging(seg)
        if held:
            self._extra += self._dt
        pos, quat, grip, wrench = seg.fn(_minjerk(s) if seg.shape else s)
        if s >= 1.0 and len(self._segments) == 1 and not held:
            self._advance_stage()
        return action_from_pose(pos, quat, grip, wrench)

    def _advance_stage(self) -> None:
        self._t_seg = 0.0
        self._extra = 0.0
        self._force = PUSH_FORCE
        self._stage += 1
        if self._stage == 1:
            self._plan_release_and_push()
        elif self._stage == 2:
            self._plan_retreat()
        else:
            self._done = True
            last = self._segments[-1]
            self._segments = [_Segment(1e9, _line(last.fn(1.0), last.fn(1.0)), "done")]
