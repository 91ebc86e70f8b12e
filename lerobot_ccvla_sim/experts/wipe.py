"""Scripted WB expert: approach, press to 40 N through VG-ACC's feed-forward, wipe back and forth, lift.

The pose targets follow the "demonstrated" contact height: the TCP height at which the eraser face sits
``PRESS_DEPTH`` below the board surface, i.e. where a 40 N press settles with this pad and servo compliance.
The desired wrench carries the 40 N (``fz = +40``: the board pushes up on the tool). ``misplace_z`` shifts
every
contact target along the board normal (the benchmark's perception-error columns).
"""

from __future__ import annotations

import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat
from lerobot_ccvla_sim.experts.base import Waypoint, WaypointExpert
from lerobot_ccvla_sim.session import SimSession

PRESS_DEPTH = 0.0007  # m below the surface where the pad face settles at 40 N (felt pad + servo compliance)
STROKE_SPEED = 0.05  # m/s
N_STROKES = 3


class WipeExpert(WaypointExpert):
    """Operator-like wiping: randomised speed, lane jitter and a small tilt; acts only through VG-ACC."""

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
        wps = [
            Waypoint(1.5, np.array([x0, y, z_contact + 0.03]), quat, grip, zero),
            Waypoint(1.0, np.array([x0, y, z_contact + 0.004]), quat, grip, zero),
            Waypoint(0.8, np.array([x0, y, z_contact]), quat, grip, f_press),
            Waypoint(0.4, np.array([x0, y, z_contact]), quat, grip, f_press),
        ]
        for k in range(N_STROKES):
            x = x1 if k % 2 == 0 else x0
            jitter = noise * rng.uniform(-0.002, 0.002)
            wps.append(Waypoint((x1 - x0) / speed, np.array([x, y + jitter, z_contact]), quat, grip, f_press))
        last = wps[-1].pos
        # Release and lift together: the feed-forward drops at once, the pad leaves the board.
        wps.append(Waypoint(0.3, last + np.array([0, 0, 0.01]), quat, grip, zero))
        wps.append(Waypoint(1.0, last + np.array([0, 0, 0.05 - self.misplace_z]), quat, grip, zero))
        return wps
