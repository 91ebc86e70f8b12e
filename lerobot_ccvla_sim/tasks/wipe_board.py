"""Whiteboard wiping (WB): wipe marker ink off a board while holding a 40 N normal force.

Scene: a whiteboard on a riser in front of the robot (WB-OOD: the board 6 cm lower), an eraser rigidly held in
the gripper (part of the F/T sensor's subtree, so its weight is tared away), and a patch of ink cells.

Ink model (Archard-like wear): every ``WEAR_EVERY`` control ticks, each ink cell whose centre lies under the
eraser pad loses ``WEAR_K · p · s`` of ink, with ``p`` the contact pressure (normal force / pad area, Pa) and
``s`` the pad's sliding distance since the last update (m). ``WEAR_K`` is chosen so one pass at 40 N removes
about 60 % of a cell's ink, i.e. a cell needs about two passes at 40 N; at 10 N the same strokes leave most
of the ink (a test checks both).

Success rule (documented, checked by :meth:`WipeBoardTask.is_success`): at least 90 % of the ink cells
cleared (ink < 0.1) and no protective stop (the session adds the latter).

Hidden physics variation (``physics_variation="hidden"``; ``"none"`` = the nominal board). The board is two
geoms: the collision board ``wb_board`` (unrendered geom group 3) and its visual copy ``wb_board_vis``
(contype 0) at the nominal height. Each reset draws, after every visible quantity
(:meth:`WipeBoardTask.hidden_parameters`): the collision surface's height offset from the visible board
~ U[−2.5, 2.5] mm (``HIDDEN_BOARD_HEIGHT``) and the surface stiffness, as a factor ~ U[0.7, 1.4]
(``HIDDEN_CONTACT_SOFTNESS``) on the time constant of the pad's solref, which governs the pad–board contact
(priority 1): 0.5–2× the nominal penetration at 40 N. The images are unchanged. A force-controlled press still
holds 40 N; a position-controlled replay of the average wiping height presses too little or trips the stop.

Force-tracking error (DESIGN.md §4, the paper's metric): mean over in-contact 500 Hz samples of
``|F_z − F_d| / F_d · 100 %`` (F_d = 40 N unless the task is built with another ``desired_force``), with
``F_z`` the measured (sensor) wrench's z component. "In contact" = the ground-truth pad–board normal force
exceeds 1 N. Every in-contact sample counts except the approach transient of a press: a press is one
uninterrupted contact; its samples before the force first reaches 90 % of F_d are held back, and dropped if
the press gets there within 0.5 s of touch-down. Samples later than 0.5 s after touch-down always count, and
a press that never reaches 90 % of F_d counts in full when it ends, so under-pressing is never hidden.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from lerobot_ccvla_sim.tasks.base import Task, TaskInfo, TaskReset, register_task

if TYPE_CHECKING:
    from lerobot_ccvla_sim.sim_core import MujocoUR5e

DESIRED_FORCE_N = 40.0
BOARD_CENTER_XY = (0.50, 0.13)  # m, base frame
BOARD_HALF = (0.16, 0.14, 0.01)  # half sizes (m): along x, along y, thickness
BOARD_TOP_Z = {"base": 0.10, "ood": 0.04}  # m; OOD = 6 cm lower
PAD_HALF = (0.02, 0.05, 0.008)  # eraser pad half sizes (m) in the tool frame (x, y, z)
HANDLE_HALF = (0.012, 0.03, 0.02)
PAD_GAP = 0.004  # m between the fingertips (TCP) and the pad's top face
PAD_SOLREF = (0.1, 1.0)  # soft felt-pad contact (time constant s, damping ratio): ≈ 1.6 mm at 40 N
CELL = 0.01  # ink cell edge (m)
INK_GRID = (12, 8)  # cells along x, along y
VIS_BLOCK = 2  # wear cells per visual patch edge
WEAR_EVERY = 5  # control ticks between wear updates (100 Hz)
WEAR_K = 0.6 * (4 * PAD_HALF[0] * PAD_HALF[1]) / (DESIRED_FORCE_N * 2 * PAD_HALF[0])
_PAD_HALF_XY = np.array(PAD_HALF[:2])
SUCCESS_CLEARED = 0.9
CONTACT_N = 1.0
SETTLE_S = 0.5
ESTABLISHED_FRACTION = 0.9
GROUP_PHYSICAL = 3  # geom group of the board's collision geom: not rendered (its visual copy is)
HIDDEN_BOARD_HEIGHT = (-0.0025, 0.0025)  # m, hidden offset of the board's contact surface (uniform)
HIDDEN_CONTACT_SOFTNESS = (0.7, 1.4)  # × the pad contact's solref time constant (uniform): surface stiffness


class WipeBoardTask(Task):
    """WB-base / WB-OOD. ``variant`` is ``"base"`` or ``"ood"``."""

    def __init__(
        self, variant: str = "base", desired_force: float = DESIRED_FORCE_N, physics_variation: str = "none"
    ) -> None:
        if variant not in BOARD_TOP_Z:
            raise ValueError(f"WB variant must be one of {sorted(BOARD_TOP_Z)}, got {variant!r}")
        if not (np.isfinite(desired_force) and 0.0 < desired_force < 75.0):
            raise ValueError(
                f"desired_force={desired_force!r} N must be in (0, 75) (the protective stop trips at 75 N)"
            )
        super().__init__(variant, physics_variation)
        self.desired_force = float(desired_force)
        self.board_top_z = BOARD_TOP_Z[variant]
        self.info = TaskInfo(
            task_id=f"wb_{variant}",
            family="wb",
            variant=variant,
            description="wipe the marker off the whiteboard with the eraser, pressing firmly",
            max_steps=220,
            extra={"desired_force": self.desired_force},
        )
        n = INK_GRID[0] * INK_GRID[1]
        self.ink = np.ones(n)
        self._cells_local = np.array(
            [((i + 0.5) * CELL, (j + 0.5) * CELL) for i in range(INK_GRID[0]) for j in range(INK_GRID[1])]
        ) - np.array([INK_GRID[0] * CELL / 2, INK_GRID[1] * CELL / 2])
        self.ink_center = np.array(BOARD_CENTER_XY, dtype=float)
        self._reset_metrics()

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        world = spec.worldbody
        cx, cy = BOARD_CENTER_XY
        top = self.board_top_z
        riser_h = (top - 2 * BOARD_HALF[2]) / 2
        riser = world.add_body(name="wb_riser", pos=[cx, cy, riser_h])
        riser.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[BOARD_HALF[0] * 0.9, BOARD_HALF[1] * 0.9, riser_h],
            rgba=[0.35, 0.3, 0.25, 1],
            contype=0,
            conaffinity=0,
        )
        board = world.add_body(name="wb_board", pos=[cx, cy, top - BOARD_HALF[2]])
        # The collision board (offset by the hidden board height) and its visual copy at the nominal height.
        board.add_geom(
            name="wb_board",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(BOARD_HALF),
            rgba=[0.95, 0.95, 0.97, 1],
            friction=[0.3, 0.005, 0.0001],
            contype=1,
            conaffinity=3,
            solref=[0.005, 1],
            group=GROUP_PHYSICAL,
        )
        board.add_geom(
            name="wb_board_vis",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(BOARD_HALF),
            rgba=[0.95, 0.95, 0.97, 1],
            contype=0,
            conaffinity=0,
        )
        self._ink_body_name = "wb_ink"
        ink = world.add_body(name=self._ink_body_name, pos=[cx, cy, top + 0.0004])
        # Rendering cost grows with the geom count (CPU GL), so one visual patch shows a VIS_BLOCK² block of
        # wear cells (its alpha = the block's mean ink); the wear itself stays per 1 cm cell.
        bx, by = INK_GRID[0] // VIS_BLOCK, INK_GRID[1] // VIS_BLOCK
        half = VIS_BLOCK * CELL / 2
        for k in range(bx * by):
            i, j = divmod(k, by)
            ink.add_geom(
                name=f"wb_ink_{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[
                    (2 * i + 1) * half - INK_GRID[0] * CELL / 2,
                    (2 * j + 1) * half - INK_GRID[1] * CELL / 2,
                    0,
                ],
                size=[half * 0.98, half * 0.98, 0.0003],
                rgba=[0.1, 0.2, 0.8, 1],
                contype=0,
                conaffinity=0,
                group=1,
            )
        mount = spec.body("tool_mount")
        eraser = mount.add_body(name="wb_eraser", pos=[0, 0, 0])
        eraser.add_geom(
            name="wb_eraser_handle",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(HANDLE_HALF),
            pos=[0, 0, -HANDLE_HALF[2] + PAD_GAP],
            rgba=[0.2, 0.2, 0.25, 1],
            mass=0.05,
            contype=0,
            conaffinity=0,
        )
        pad_z = PAD_GAP + PAD_HALF[2]
        eraser.add_geom(
            name="wb_eraser_pad",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(PAD_HALF),
            pos=[0, 0, pad_z],
            rgba=[0.9, 0.75, 0.3, 1],
            mass=0.05,
            contype=2,
            conaffinity=2,
            friction=[0.3, 0.005, 0.0001],
            solref=list(PAD_SOLREF),
            priority=1,
            condim=3,
        )
        eraser.add_site(name="wb_pad_face", pos=[0, 0, PAD_GAP + 2 * PAD_HALF[2]], size=[0.002, 0.002, 0.002])
        # A touch sensor over the whole pad: MuJoCo sums the normal forces of the pad's contacts inside this
        # volume during mj_step, so the per-tick ground truth costs one array read instead of a contact loop.
        eraser.add_site(
            name="wb_pad_touch",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, pad_z + 0.002],
            size=[PAD_HALF[0] + 0.002, PAD_HALF[1] + 0.002, PAD_HALF[2] + 0.003],
            rgba=[0, 0, 0, 0],
            group=5,
        )
        spec.add_sensor(
            name="wb_pad_touch",
            type=mujoco.mjtSensor.mjSENS_TOUCH,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname="wb_pad_touch",
        )

    def bind(self, sim: MujocoUR5e) -> None:
        m = sim.model
        self._pad_gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wb_eraser_pad")
        self._board_gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wb_board")
        self._face_sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "wb_pad_face")
        self._tcp_sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._ink_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self._ink_body_name)
        first = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wb_ink_0")
        self._ink_gids = np.arange(first, first + len(self.ink) // VIS_BLOCK**2)
        self._cforce = np.zeros(6)
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "wb_pad_touch")
        self._touch_adr = int(m.sensor_adr[sid])
        # views into the live data (fixed buffers): read every tick without re-wrapping the arrays
        self._sensordata = sim.data.sensordata
        self._geom_xpos = sim.data.geom_xpos
        self._geom_xmat = sim.data.geom_xmat
        # the pad centre can touch an ink cell only within this distance of the ink centre (per axis)
        half_diag = float(np.hypot(PAD_HALF[0], PAD_HALF[1]))
        self._reach = (INK_GRID[0] * CELL / 2 + half_diag, INK_GRID[1] * CELL / 2 + half_diag)
        # Distance from the TCP to the pad's contact face along the tool axis (m), from the compiled model.
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        tool_z = d.site_xmat[self._tcp_sid].reshape(3, 3)[:, 2]
        self.face_offset = float((d.site_xpos[self._face_sid] - d.site_xpos[self._tcp_sid]) @ tool_z)
        self._board_pos0 = m.geom_pos[self._board_gid].copy()
        m.geom_sameframe[self._board_gid] = 0  # kinematics must read geom_pos (the hidden height offset)
        self._pad_solref0 = m.geom_solref[self._pad_gid].copy()
        self.board_height_offset = 0.0
        self.contact_softness = 1.0

    # ------------------------------------------------------------------ episode
    def reset(self, sim: MujocoUR5e, rng: np.random.Generator) -> TaskReset:
        self.ink[:] = rng.uniform(0.7, 1.0, size=self.ink.shape)
        self.ink_center = np.array(BOARD_CENTER_XY) + rng.uniform([-0.03, -0.02], [0.03, 0.02])
        self._cells_world = self._cells_local + self.ink_center
        sim.model.body_pos[self._ink_bid][:2] = self.ink_center
        self._reset_metrics()
        start_xy = self.ink_center + rng.uniform([-0.02, -0.02], [0.02, 0.02])
        start_z = self.board_top_z + self.face_offset + rng.uniform(0.05, 0.08)
        q = sim.ik(np.array([start_xy[0], start_xy[1], start_z]), _tool_down_quat(rng.normal(0, 0.02, 3)))
        self.board_height_offset, self.contact_softness = 0.0, 1.0
        if self.hidden:  # drawn after every visible quantity: the same seed gives the same visible scene
            self.board_height_offset = float(rng.uniform(*HIDDEN_BOARD_HEIGHT))
            self.contact_softness = float(rng.uniform(*HIDDEN_CONTACT_SOFTNESS))
        m = sim.model
        m.geom_pos[self._board_gid] = self._board_pos0 + np.array([0.0, 0.0, self.board_height_offset])
        m.geom_solref[self._pad_gid] = self._pad_solref0 * np.array([self.contact_softness, 1.0])
        return TaskReset(arm_q=q, gripper_width=2 * HANDLE_HALF[1] + 0.002)

    def hidden_parameters(self) -> dict[str, float]:
        """Board contact-surface height offset from the visible board (m, + = higher) and the pad–board
        contact's solref time-constant factor (1 = nominal; larger = softer)."""
        return {"board_height_offset": self.board_height_offset, "contact_softness": self.contact_softness}

    def _reset_metrics(self) -> None:
        self._tick = 0
        self._acc = [0.0, 0, 0.0]  # counted samples: [sum |e|/F_d, n, sum F_z]
        self._pending = [0.0, 0, 0.0]  # this press's samples before it is established (approach transient)
        self._contact_since: float | None = None
        self._established = False
        self._last_pad_xy = None

    def _end_press(self) -> None:
        """Contact ended (or the episode ends): a press that never got established counts in full."""
        if not self._established and self._pending[1]:
            self._acc = [a + b for a, b in zip(self._acc, self._pending, strict=True)]
        self._pending = [0.0, 0, 0.0]
        self._contact_since = None
        self._established = False

    def pad_normal_force(self, sim: MujocoUR5e) -> float:
        """Ground-truth normal force on the eraser pad (N, >= 0), from the pad's touch sensor (the board is
        the only geom the pad can touch). Same value as :meth:`pad_normal_force_contacts`."""
        return float(self._sensordata[self._touch_adr])

    def pad_normal_force_contacts(self, sim: MujocoUR5e) -> float:
        """Ground-truth normal force between pad and board (N, >= 0), summed over the contact list."""
        d, m = sim.data, sim.model
        total = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            if (g1 == self._pad_gid and g2 == self._board_gid) or (
                g2 == self._pad_gid and g1 == self._board_gid
            ):
                mujoco.mj_contactForce(m, d, i, self._cforce)
                total += self._cforce[0]
        return total

    def on_control_step(self, sim: MujocoUR5e, wrench: np.ndarray) -> None:
        self._tick += 1
        fn = self.pad_normal_force(sim)
        if fn > CONTACT_N:
            t = sim.time
            if self._contact_since is None:
                self._contact_since = t
            fz = wrench[2]
            f_d = self.desired_force
            e = abs(fz - f_d) / f_d
            if not self._established and fz >= ESTABLISHED_FRACTION * f_d:
                self._established = True
                self._pending = [0.0, 0, 0.0]  # the approach transient of an established press
            acc = self._acc if (self._established or t - self._contact_since >= SETTLE_S) else self._pending
            acc[0] += e
            acc[1] += 1
            acc[2] += fz
        elif self._contact_since is not None:
            self._end_press()
        if self._tick % WEAR_EVERY:
            return
        px, py, _ = self._geom_xpos[self._pad_gid].tolist()
        last = self._last_pad_xy
        self._last_pad_xy = (px, py)
        if last is None or fn <= CONTACT_N:
            return
        slip = math.hypot(px - last[0], py - last[1])
        cx, cy = self.ink_center
        if slip <= 0.0 or abs(px - cx) > self._reach[0] or abs(py - cy) > self._reach[1]:
            return  # not sliding, or the pad cannot cover any ink cell
        r = self._geom_xmat[self._pad_gid]
        # cell centres in the pad frame (x, y): rel · R[:2, 0] and rel · R[:2, 1]
        uv = (self._cells_world - (px, py)) @ np.array(((r[0], r[1]), (r[3], r[4])))
        under = (np.abs(uv) <= _PAD_HALF_XY).all(axis=1)
        if under.any():
            pressure = fn / (4 * PAD_HALF[0] * PAD_HALF[1])
            ink = self.ink
            np.subtract(ink, WEAR_K * pressure * slip, out=ink, where=under)
            np.maximum(ink, 0.0, out=ink, where=under)

    def sync_visuals(self, sim: MujocoUR5e) -> None:
        gx, gy = INK_GRID[0] // VIS_BLOCK, INK_GRID[1] // VIS_BLOCK
        blocks = self.ink.reshape(gx, VIS_BLOCK, gy, VIS_BLOCK).mean(axis=(1, 3))
        sim.model.geom_rgba[self._ink_gids, 3] = np.clip(blocks.reshape(-1), 0.0, 1.0)

    # ------------------------------------------------------------------ outcome
    def cleared_fraction(self) -> float:
        return float(np.mean(self.ink < 0.1))

    def is_success(self) -> bool:
        return self.cleared_fraction() >= SUCCESS_CLEARED

    def _tracking_samples(self) -> list:
        """[sum |e|/F_d, n, sum F_z] over the counted samples, the current press's pending ones included if
        it has not been established (as if it ended now)."""
        if self._established or not self._pending[1]:
            return self._acc
        return [a + b for a, b in zip(self._acc, self._pending, strict=True)]

    def force_tracking_error(self) -> float:
        """Force-tracking error in % (nan if the pad never settled in contact)."""
        acc = self._tracking_samples()
        return 100.0 * acc[0] / acc[1] if acc[1] else float("nan")

    def metrics(self) -> dict[str, float]:
        acc = self._tracking_samples()
        return {
            "wiped_fraction": self.cleared_fraction(),
            "ink_removed": float(1.0 - np.mean(self.ink)),
            "force_tracking_error": self.force_tracking_error(),
            "mean_contact_fz": acc[2] / acc[1] if acc[1] else float("nan"),
            "tracked_contact_s": acc[1] * 0.002,
        }

    def privileged_state(self) -> dict[str, Any]:
        return {
            "board_top_z": self.board_top_z,
            "ink_center": self.ink_center.copy(),
            "ink_extent": np.array([INK_GRID[0] * CELL, INK_GRID[1] * CELL]),
            "face_offset": self.face_offset,
            "pad_half": np.array(PAD_HALF),
            "desired_force": self.desired_force,
        }


def _tool_down_quat(rotvec: np.ndarray) -> np.ndarray:
    from lerobot_ccvla.control.rotations import action_rotvec_to_quat

    return action_rotvec_to_quat(np.asarray(rotvec, dtype=float))


register_task("wb_base", WipeBoardTask, "base", aliases=("WB-base", "wb"))
register_task("wb_ood", WipeBoardTask, "ood", aliases=("WB-OOD",))
