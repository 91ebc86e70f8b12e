"""Scripted PI expert: approach a noisy hole estimate, feel the face, spiral-search with force, push home.

It acts only through 13-D actions (pose target, gripper, feed-forward wrench F_d) executed by VG-ACC, one
per policy step, and reacts to the **measured** signals of the session.

What it uses, exactly
---------------------
* At reset, once, from the privileged state: the socket's face centre and yaw, perturbed like an operator's
  visual estimate: the hole-pattern centre gets a lateral error of ``|e| ∈ [2, 4]`` mm in a random
  direction (well beyond the 0.75 mm clearance, so straight descent fails and the search is needed), the
  face height ±2 mm, the yaw N(0, 0.25°). This estimate places the *approach* waypoint: pin tips 12 mm above
  the estimated face, over the estimated hole centre. The privileged state is the *visible* socket: under the
  task's hidden variation the real holes sit another 3–4.5 mm away, which only the search below finds (up to
  ≈ 8.5 mm of total error, inside the 9 mm spiral).
* Below that waypoint (the last centimetre) nothing privileged: the descent moves straight down at
  15 mm/s until the measured (30 Hz filtered) wrench ``session.current_wrench()`` reads ``fz > 3 N``; the
  face height is then the *measured* TCP z after 0.3 s of pressing (``z_contact``). The spiral is centred on
  the measured TCP xy at contact. The drop into the holes is detected from the measured TCP z
  (``z < z_contact − 2.5 mm``; rigid pins on a flat face can only sink once all three are over their
  holes), seating from ``z < z_contact − 16.5 mm``.

Force strategy (notes §9: "search needs a low normal force and a stiff lateral axis")
-----------------------------------------------------------------------------------
Contact phases command ``F_d,z = +8 N`` (search) and ``+10 N`` (push) with the pose target at (search) or
below (push) the contact height, so the normal force is ≈ F_d and friction (μ 0.3 → ≈ 2.4 N) stays far below
``K_xy · r``. Search: an Archimedean spiral ``r = p·θ/2π`` with pitch ``p`` = 1 mm at 0.6 turn/s in the face
plane, up to ``SPIRAL_MAX_R`` = 9 mm, then it starts over half a turn rotated.

Controller: the default ``"variable"`` mode (directional law) suits this search as is: x/y carry no F_d
and see no large unexpected force (friction ≪ ``f_contact_on`` = 30 N), so they stay at K_max = 2500 N/m,
while z is force-demanded and adapts down to K_min = 400 N/m (measured: :attr:`InsertPlugExpert.log`
records ``session.last_output.stiffness`` per step).
"""

from __future__ import annotations

import math

import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat, slerp
from lerobot_ccvla_sim.experts.base import Expert
from lerobot_ccvla_sim.session import SimSession, action_from_pose

EST_ERR_RANGE = (0.002, 0.004)  # m, lateral error of the operator's hole estimate
EST_Z_ERR = 0.002  # m, ± error of the face-height estimate
EST_YAW_STD = math.radians(0.25)  # rad
APPROACH_GAP = 0.012  # m, pin tips above the estimated face at the end of the approach
APPROACH_SPEED = 0.06  # m/s, mean speed of the min-jerk approach
DESCEND_SPEED = 0.01  # m/s
DESCEND_MAX = 0.045  # m, give up if no contact this far below the approach waypoint
SELF_SEATED = 0.021  # m: contact felt this far below the approach waypoint = pins already slid home
F_CONTACT = 3.0  # N, measured fz that counts as touching the face
F_SEARCH = 8.0  # N, feed-forward normal force while searching
F_PUSH = 10.0  # N, feed-forward normal force while pushing home
SETTLE_S = 0.3  # s of pressing before the contact height is read
SPIRAL_PITCH = 0.001  # m per turn
SPIRAL_RATE = 0.6  # turn/s
SPIRAL_MAX_R = 0.009  # m
DROP = 0.0025  # m below z_contact that means "the pins are in the holes"
SEATED = 0.0165  # m below z_contact that means "pushed home" (success depth is 15 mm)
PUSH_S = 1.0  # s to move the target down to the push depth
PUSH_DEPTH = 0.018  # m below z_contact (the head's stops seat at 19 mm)
HOLD_S = 0.5  # s
# m, TCP distance from the visible socket centre within which a takeover continues (PI-pro starts >= 12 mm)
TAKEOVER_NEAR_XY = 0.010


class InsertPlugExpert(Expert):
    """Force-searching plug insertion through VG-ACC (see the module docstring).

    ``takes_over``: :meth:`reset` continues from the plug's present state (see :meth:`_enter_at_state`), so a
    takeover after a policy drove part of the episode (:mod:`lerobot_ccvla_sim.takeover`) finishes the task.

    Args:
        hole_error: fixed lateral error (2,) m of the hole estimate (base frame), or None for a random one
            (``EST_ERR_RANGE``, random direction) drawn from the episode rng. Yaw and height errors stay
            random unless ``noise`` is False.
        search: spiral-search after contact; False = straight push at the estimate (for ablations/tests).
        noise: False = exact yaw and face height (the lateral error still follows ``hole_error``).
    """

    takes_over = True  # reset() continues from any state of the plug (see _enter_at_state)

    def __init__(self, hole_error: np.ndarray | None = None, search: bool = True, noise: bool = True) -> None:
        self.hole_error = None if hole_error is None else np.asarray(hole_error, dtype=float)
        self.search = search
        self.noise = noise
        self.log: list[dict] = []
        self.phase = "idle"

    # ------------------------------------------------------------------ episode
    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        p = session.task.privileged_state()
        if self.hole_error is None:
            ang = rng.uniform(0, 2 * math.pi)
            err = rng.uniform(*EST_ERR_RANGE) * np.array([math.cos(ang), math.sin(ang)])
        else:
            err = self.hole_error.copy()
        n = 1.0 if self.noise else 0.0
        self.est_error = err
        self.est_xy = p["socket_pos"][:2] + err
        est_face = p["socket_pos"][2] + n * rng.uniform(-EST_Z_ERR, EST_Z_ERR)
        self.est_yaw = p["socket_yaw"] + n * rng.normal(0.0, EST_YAW_STD)
        self.quat = action_rotvec_to_quat(np.array([0.0, 0.0, self.est_yaw]))
        self.grip = session.sim.gripper_width()
        self.start_pos, self.start_quat = session.sim.tcp_pose()
        self.above = np.array([*self.est_xy, est_face + p["tip_offset"] + APPROACH_GAP])
        dist = float(np.linalg.norm(self.above - self.start_pos))
        self.t_approach = float(np.clip(dist / APPROACH_SPEED, 0.8, 3.0))
        self.fps = session.config.fps
        self.phase = "approach"
        self._t = 0.0  # time in the current phase (s)
        self._target = self.start_pos.copy()
        self.z_contact = float("nan")
        self.contact_xy = self.est_xy.copy()
        self.spiral_r = 0.0
        self.search_time = 0.0
        self.descend_time = float("nan")  # s from the end of the approach to the felt contact
        self._phase_offset = 0.0
        self.log = []
        self._done = False
        self.entry = self._enter_at_state(session, p)

    def _enter_at_state(self, session: SimSession, p: dict) -> str:
        """The first phase from the plug's present state (a takeover; at an episode's start: the approach).

        Near the socket: seated → ``hold``; pins in the holes → ``push`` home from the present depth; touching
        the face → ``settle`` and search around here; above the socket, at most 1 cm over the approach
        waypoint → ``descend`` straight down from here. Elsewhere → ``approach``."""
        pos = self.start_pos
        if float(np.linalg.norm(pos[:2] - p["socket_pos"][:2])) > TAKEOVER_NEAR_XY:
            return "approach"
        self._target = pos.copy()
        self.contact_xy = pos[:2].copy()
        if session.task.is_success():
            self._goto("hold")
            return "hold"
        face_tcp_z = float(p["socket_pos"][2] + p["tip_offset"])  # TCP height with the pin tips on the face
        if float(session.task.pin_depths().min()) > DROP:  # in the holes: push home from where the plug is
            self.z_contact = face_tcp_z
            self._goto("push")
            s0 = (self.z_contact - 0.001 - float(pos[2])) / (PUSH_DEPTH - 0.001)
            self._t = float(np.clip(s0, 0.0, 1.0)) * PUSH_S
            return "push"
        if float(session.current_wrench()[2]) > F_CONTACT:
            self._goto("settle")
            return "settle"
        if pos[2] <= self.above[2] + 0.01:
            self.above = pos.copy()
            self._goto("descend")
            return "descend"
        return "approach"

    @property
    def done(self) -> bool:
        return self._done

    def _goto(self, phase: str) -> None:
        self.phase = phase
        self._t = 0.0

    # ------------------------------------------------------------------ policy
    def _search_xy(self, dt: float) -> np.ndarray:
        """The search's lateral target (2,) m this step: the spiral around the contact point (``self._t`` is
        the time in the phase, already advanced by ``dt``)."""
        turns = SPIRAL_RATE * self._t
        r = SPIRAL_PITCH * turns
        if r > SPIRAL_MAX_R:  # start over, half a turn rotated
            self._t = 0.0
            self._phase_offset += math.pi
            turns, r = 0.0, 0.0
        th = 2 * math.pi * turns + self._phase_offset
        self.spiral_r = max(self.spiral_r, r)
        return self.contact_xy + r * np.array([math.cos(th), math.sin(th)])

    def act(self, session: SimSession) -> np.ndarray:
        dt = 1.0 / self.fps
        self._t += dt
        pos = session.sim.tcp_pose()[0]
        fz = float(session.current_wrench()[2])
        wrench = np.zeros(6)
        quat = self.quat
        if self.phase == "approach":
            s = min(1.0, self._t / self.t_approach)
            s = s * s * s * (10 - 15 * s + 6 * s * s)
            self._target = self.start_pos + s * (self.above - self.start_pos)
            quat = slerp(self.start_quat, self.quat, s)
            if self._t >= self.t_approach + 0.3:
                self._goto("descend")
        elif self.phase == "descend":
            self._target = self.above - np.array([0.0, 0.0, min(DESCEND_SPEED * self._t, DESCEND_MAX)])
            if fz > F_CONTACT:
                self.descend_time = self._t
                self._target = pos.copy()
                self.contact_xy = pos[:2].copy()
                self._goto("hold" if self.above[2] - pos[2] > SELF_SEATED else "settle")
            elif DESCEND_SPEED * self._t > DESCEND_MAX + 0.5 * DESCEND_SPEED:
                self._goto("failed")
        elif self.phase == "settle":
            wrench[2] = F_SEARCH
            if self._t >= SETTLE_S:
                self.z_contact = float(pos[2])
                self._goto("search" if self.search else "push")
        elif self.phase == "search":
            wrench[2] = F_SEARCH
            self.search_time += dt
            self._target = np.array([*self._search_xy(dt), self.z_contact - 0.001])
            if pos[2] < self.z_contact - DROP:
                self._target = np.array([pos[0], pos[1], self.z_contact - 0.001])
                self._goto("push")
        elif self.phase == "push":
            wrench[2] = F_PUSH
            s = min(1.0, self._t / PUSH_S)
            z = self.z_contact - 0.001 - s * (PUSH_DEPTH - 0.001)
            self._target = np.array([self._target[0], self._target[1], z])
            if pos[2] < self.z_contact - SEATED:
                self._goto("hold")
        elif self.phase == "hold":
            wrench[2] = F_PUSH
            if self._t >= HOLD_S:
                self._done = True
        # "failed": hold the last target without force
        out = session.last_output
        self.log.append(
            {
                "phase": self.phase,
                "fz": fz,
                "z": float(pos[2]),
                "stiffness": None if out is None else np.array(out.stiffness[:3]),
            }
        )
        return action_from_pose(self._target, quat, self.grip, wrench)


HOP_S = 0.5  # s per hop of HoppingInsertPlugExpert's search (= 5 actions at 10 fps, one policy inference)
HOP_MAX = 0.012  # m, its longest hop (a goal further from the previous one is drawn again)


class HoppingInsertPlugExpert(InsertPlugExpert):
    """PI expert whose search has no memory: random hops over the face instead of the spiral.

    Every ``HOP_S`` (0.5 s) the lateral target starts moving in a straight line, at constant speed, to a new
    goal drawn uniformly in the ``SPIRAL_MAX_R`` (9 mm) disc around the contact point, at most ``HOP_MAX``
    (12 mm) from the previous goal; everything else (approach, descent, settle, the drop test, push, hold, the
    normal force) is :class:`InsertPlugExpert`'s.

    Why: the spiral's next target depends on how long the search has run, which a policy that sees the
    present state and 1 s of force cannot know, so a trained policy's "search" is the jitter of its sampled
    chunks (stop 28: it wanders at 5–7 mm/s against the spiral's 2.9 mm/s). A hop's next goal depends on
    nothing but the contact point: the demonstrated chunks are samples from one fixed distribution, which a
    flow-matching policy can learn to sample. The hop rng is drawn from the episode rng after
    :meth:`InsertPlugExpert.reset`'s draws, so the approach is the spiral expert's. Select it with
    ``--teleop.expert=lerobot_ccvla_sim.experts.insert_plug:HoppingInsertPlugExpert`` (lerobot-record) or
    ``ccvla-generate-demos --expert`` (the same string).
    """

    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        super().reset(session, rng)
        self._hop_rng = np.random.default_rng(int(rng.integers(1 << 62)))
        self._hop_t = HOP_S  # a new hop at the search's first step
        self._hop_from = self._hop_to = None

    def _search_xy(self, dt: float) -> np.ndarray:
        if self._hop_to is None or self._hop_t >= HOP_S - 1e-9:
            start = self._target[:2].copy() if self._hop_to is None else self._hop_to
            while True:
                r = SPIRAL_MAX_R * math.sqrt(self._hop_rng.uniform())
                th = self._hop_rng.uniform(0.0, 2 * math.pi)
                goal = self.contact_xy + r * np.array([math.cos(th), math.sin(th)])
                if float(np.linalg.norm(goal - start)) <= HOP_MAX:
                    break
            self._hop_from, self._hop_to, self._hop_t = start, goal, 0.0
            self.spiral_r = max(self.spiral_r, float(np.linalg.norm(goal - self.contact_xy)))
        self._hop_t += dt
        return self._hop_from + min(1.0, self._hop_t / HOP_S) * (self._hop_to - self._hop_from)
