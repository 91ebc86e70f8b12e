"""Scripted WB expert: approach, press to 40 N through VG-ACC's feed-forward, wipe back and forth, lift.

The pose targets follow the "demonstrated" contact height: the TCP height at which the eraser face sits
``PRESS_DEPTH`` below the board surface, i.e. where a 40 N press settles with this pad and servo compliance.
The desired wrench carries the 40 N (``fz = +40``: the board pushes up on the tool). ``misplace_z`` shifts
every
contact target along the board normal (the benchmark's perception-error columns).

Taking over mid-episode (:attr:`WipeExpert.takes_over`, for :mod:`lerobot_ccvla_sim.takeover`): the plan
starts from the arm's present state. At an episode's start that is the approach above. Otherwise: the board
already clear (the task's success rule) → ``lift`` (let go of the force, lift 5 cm); the pad loaded on the
board (measured fz ≥ ``TAKEOVER_CONTACT_N`` with the TCP over the stroke lane's x span, within
``TAKEOVER_LANE_Y`` of it in y) → ``wipe``: the full ``N_STROKES`` strokes at once, starting toward the
farther end, the feed-forward ramping from the measured fz to the demonstrated force during the first (no
pause in place: it would label a stalled policy's states "keep pressing here"); over the lane, below the
approach height → ``descend`` from there. :attr:`WipeExpert.entry` names which.
"""

from __future__ import annotations

import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat
from lerobot_ccvla_sim.experts.base import Waypoint, WaypointExpert
from lerobot_ccvla_sim.session import SimSession

PRESS_DEPTH = 0.0007  # m below the surface where the pad face settles at 40 N (felt pad + servo compliance)
STROKE_SPEED = 0.05  # m/s
N_STROKES = 3
TAKEOVER_CONTACT_N = 3.0  # N, measured fz above which a takeover on the board keeps wiping from there
TAKEOVER_LANE_Y = 0.02  # m, TCP distance in y from the stroke lane that counts as over the board
APPROACH_HEIGHT = 0.03  # m above the contact height: the approach waypoint


class WipeExpert(WaypointExpert):
    """Operator-like wiping: randomised speed, lane jitter and a small tilt; acts only through VG-ACC."""

    takes_over = True  # plan() continues from any state of the arm and the board (see the module docstring)

    def __init__(self, misplace_z: float = 0.0, noise: bool = True, force: float | None = None) -> None:
        super().__init__()
        self.misplace_z = misplace_z
        self.noise = noise
        self.force = force

    def plan(self, session: SimSession, rng: np.random.Generator) -> list[Waypoint]:
        p = session.task.privileged_state()
        force = p["desired_force"] if self.force is None else self.force
        noise = 1.0 if self.noise else 0.0
        cx, cy = p["ink_center"]
        ext_x = p["ink_extent"][0] / 2 + p["pad_half"][0] + 0.01
        z_contact = p["board_top_z"] + p["face_offset"] - PRESS_DEPTH + self.misplace_z
        speed = STROKE_SPEED * (1.0 + noise * rng.uniform(-0.2, 0.2))
        y = cy + noise * rng.uniform(-0.004, 0.004)
        quat = action_rotvec_to_quat(noise * rng.normal(0.0, 0.01, 3))
        grip = session.sim.gripper_width()
        f_press = np.array([0, 0, force, 0, 0, 0], dtype=float)
        zero = np.zeros(6)
        x0, x1 = cx - ext_x, cx + ext_x
        pos = session.sim.tcp_pose()[0]
        fz = float(session.current_wrench()[2])
        over = x0 - 0.01 <= pos[0] <= x1 + 0.01 and abs(pos[1] - y) <= TAKEOVER_LANE_Y
        ends = (x0, x1)
        if session.task.is_success():  # a takeover after the board is clear: let go and lift
            self.entry, wps = "lift", []
            last = pos
        else:
            if over and fz >= TAKEOVER_CONTACT_N:  # loaded on the board: wipe on from here at once
                self.entry, x_start = "wipe", float(pos[0])
                # the feed-forward ramps from the present force, not from zero, during the first stroke: a
                # pause here would label the very states a stalled policy is in with "press in place"
                self._start.wrench = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])
                wps = []
            elif over and pos[2] < z_contact + APPROACH_HEIGHT:  # above the board: down from here
                self.entry, x_start = "descend", float(pos[0])
                wps = [Waypoint(1.0, np.array([x_start, y, z_contact + 0.004]), quat, grip, zero)]
                wps.append(Waypoint(0.8, np.array([x_start, y, z_contact]), quat, grip, f_press))
            else:  # the demonstration: approach the lane's start, descend, press
                self.entry, x_start = "approach", x0
                wps = [
                    Waypoint(1.5, np.array([x0, y, z_contact + APPROACH_HEIGHT]), quat, grip, zero),
                    Waypoint(1.0, np.array([x0, y, z_contact + 0.004]), quat, grip, zero),
                    Waypoint(0.8, np.array([x0, y, z_contact]), quat, grip, f_press),
                ]
            if self.entry != "wipe":  # settle before the first stroke (not on a takeover that is pressing)
                wps.append(Waypoint(0.4, np.array([x_start, y, z_contact]), quat, grip, f_press))
            first = 1 if abs(x1 - x_start) >= abs(x_start - x0) else 0  # stroke toward the farther end first
            x_from = x_start
            for k in range(N_STROKES):
                x = ends[(first + k) % 2]
                jitter = noise * rng.uniform(-0.002, 0.002)
                dur = max(abs(x - x_from), 1e-3) / speed
                wps.append(Waypoint(dur, np.array([x, y + jitter, z_contact]), quat, grip, f_press))
                x_from = x
            last = wps[-1].pos
        # Release and lift together: the feed-forward drops at once, the pad leaves the board.
        wps.append(Waypoint(0.3, last + np.array([0, 0, 0.01]), quat, grip, zero))
        wps.append(Waypoint(1.0, last + np.array([0, 0, 0.05 - self.misplace_z]), quat, grip, zero))
        return wps
