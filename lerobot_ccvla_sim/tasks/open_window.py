"""Rotary window (OW): pull a hinged sash open by its handle (OW-1), then brace the gripper against the sash's
free edge and push it fully open (OW-2).

Geometry (base frame, SI units; ``φ`` = the frame's random yaw, ``θ`` = the window angle)
-----------------------------------------------------------------------------------------
A small casement window stands on the table in front of the robot: a frame (sill + two jambs, open at the
top) whose closed sash lies in a vertical plane facing the robot, hinged on a **vertical** axis at its
−y jamb. The sash opens *toward* the robot (about +z). In the sash frame (origin on the hinge axis,
rotating with the joint) local +y runs along the sash from the hinge to the free edge and local +x is
the outer face's normal (away from the robot when closed); a sash point (u, v) is at
``hinge + Rz(φ + θ)·(u, v)``.

* **Handle:** a horizontal bar (capsule, radius ``HANDLE_RADIUS``) running *along* the sash on two
  standoffs on top of the top rail, centred ``HANDLE_R`` from the hinge. It is grasped from above with the
  tool pointing down and the fingers closing *across* the sash (tool y ∥ the opening direction), so the
  arm needs only a yaw ``ψ = φ + θ − 90°`` about base z while it pulls: no large reorientation for the DLS
  IK, the whole task stays near tool-down. Why this layout (and not a roof light): a horizontal hinge
  would tilt a rigidly grasped handle by the full opening angle (tens of degrees of tool tilt); a vertical
  hinge with a handle on the top rail keeps the tool vertical. The pull along the arc is carried by the
  pads' *normal* force (form closure; the gripper servo holds up to its ≈30 N closing force), and the
  standoffs — wider than the gripped bar — stop the fingers from sliding along the bar: a *radial* load,
  which a straight, stiff pull produces as soon as the handle leaves the straight line, reaches the arm
  instead of slipping, so a straight pull at K = 2500 trips the 75 N protective stop (as on the real
  arm), while the compliant modes yield.
* **Edge (OW-2):** the sash's outer face near the free edge is the push surface, and a dedicated lip
  geom ``ow_edge`` (a flat bar standing ``EDGE_PROUD`` proud of the outer face along the free edge)
  keeps a bracing gripper from sliding off the edge. After OW-1 the gap between sash and frame lets the
  closed fingers dip in behind the sash (its outer side) and push it tangentially, along the arc,
  toward the robot until ≥ ``OW2_DEG``.

Hinge (``ow_hinge``): damping ``HINGE_DAMPING`` N·m·s/rad, frictionloss ``HINGE_FRICTIONLOSS`` N·m (a
stiff casement stay: about 11 N at the handle), armature 0.01 kg·m², range 0 … ``HINGE_RANGE_DEG`` (the
joint limits are the closed stop and the fully-open stay). No spring: an opened sash stays open.

Contacts and compliance (deliberate): the frame and the sash are rigid (solref 0.005 1, μ = 0.5); the
finger pads keep their soft contact (solref 0.05 1, μ = 1, priority 1, from the scene XML), so pad
friction and pad compliance govern the grasp and the push. ``<exclude>`` frame–sash so the hinge edge never
rubs against the jambs (the joint range provides the stops).

Grasp: **friction grasp** (no weld, no ``eq_active``): the soft pads (μ = 1) close on the bar with the
gripper servo's force (kp 2000 N/m × the finger travel left at the bar, ≈ 30 N in total; the servo's
force limit is 40 N). Pad friction holds the bar vertically; the pull itself is along the pad normal.

Randomised at reset (from the reset rng): the hinge position (±2.5 cm in x and y), the frame yaw
(±4°), and the arm's start pose (TCP ±3 cm, ±2 cm height, small tilt).

Hidden physics variation (``physics_variation="hidden"``): each reset draws, after every visible quantity,
the hinge's dry friction ``frictionloss`` ~ U[1, 4] N·m (``HIDDEN_FRICTIONLOSS``; nominal 2 N·m, i.e. about
5–21 N at the handle and 3.4–14 N at the push radius), invisible by construction
(:meth:`OpenWindowTask.hidden_parameters`).

Success rules
-------------
* ``window_angle`` = θ in degrees (hinge qpos).
* OW-1 (phase 1) is reached, and latched, the first time θ ≥ ``OW1_DEG`` (25°).
* OW-2 (phase 2, the full task) holds while θ ≥ ``OW2_DEG`` (80°) after OW-1 was reached;
  :meth:`OpenWindowTask.is_success` = OW-2. The session adds "no protective stop" to its own ``success``.
* ``phase`` = 1 until OW-1 is latched, then 2.
* Diagnostics: ``max_window_angle`` (deg), ``handle_angle`` (the largest θ, deg, seen while a tool geom
  touched the handle bar: how far the *pull* got), ``ow1_time_s``, ``sash_contact_time_s`` (tool touching
  any sash part; both sampled at 50 Hz).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat
from lerobot_ccvla_sim.tasks.base import Task, TaskInfo, TaskReset, register_task

if TYPE_CHECKING:
    from lerobot_ccvla_sim.sim_core import MujocoUR5e

# --- nominal placement (base frame, m) and randomisation
HINGE_XY = (0.62, -0.05)  # hinge axis position at the nominal pose
HINGE_JITTER = (0.025, 0.025)  # ± uniform, m
YAW_JITTER_DEG = 4.0  # ± uniform frame yaw, deg
# --- sash (local frame: +y along the sash from the hinge, +x the outer normal)
SASH_WIDTH = 0.34  # hinge axis to free edge, m
SASH_HALF_T = 0.01  # half thickness, m
SASH_Z = (0.025, 0.205)  # bottom / top of the sash above the table, m
SASH_MASS = 0.8  # kg
HANDLE_R = 0.19  # handle post distance from the hinge, m
HANDLE_RADIUS = 0.015  # bar radius, m (grasp force ≈ kp 2000 N/m × the finger travel left ≈ 30 N in total)
HANDLE_HALF_LEN = 0.03  # half the bar's free length between the standoffs, m
HANDLE_HEIGHT = 0.03  # bar axis above the top rail, m
STANDOFF_HALF = (
    0.028,
    0.006,
    0.045 / 2,
)  # half sizes (across, along the sash, up), m: wider than the gripped bar
EDGE_PROUD = 0.012  # lip height above the outer face, m
EDGE_WIDTH = 0.012  # lip width along the sash, m
PUSH_R = SASH_WIDTH - 0.045  # where a bracing gripper's centre should sit along the sash, m
# --- hinge
HINGE_DAMPING = 1.0  # N·m·s/rad
HINGE_FRICTIONLOSS = 2.0  # N·m
HINGE_ARMATURE = 0.01  # kg·m²
HINGE_RANGE_DEG = 100.0
HIDDEN_FRICTIONLOSS = (1.0, 4.0)  # N·m, uniform range of the hidden hinge friction (hidden variation)
# --- success
OW1_DEG = 25.0
OW2_DEG = 80.0
RIGID = (0.005, 1.0)


class OpenWindowTask(Task):
    """OW-base: a hinged casement window with an upright handle; see the module docstring."""

    def __init__(self, variant: str = "base", physics_variation: str = "none") -> None:
        if variant != "base":
            raise ValueError(f"OW variant must be 'base', got {variant!r}")
        super().__init__(variant, physics_variation)
        self.info = TaskInfo(
            task_id="ow_base",
            family="ow",
            variant=variant,
            description="open the window: pull the handle, then push the sash fully open",
            max_steps=300,
            extra={"ow1_deg": OW1_DEG, "ow2_deg": OW2_DEG},
        )
        self.hinge_xy = np.array(HINGE_XY, dtype=float)
        self.frame_yaw = 0.0
        self.hinge_friction = HINGE_FRICTIONLOSS
        self._reset_metrics()

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        box, cap, cyl = (
            mujoco.mjtGeom.mjGEOM_BOX,
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
        )
        frame = spec.worldbody.add_body(name="ow_frame", pos=[HINGE_XY[0], HINGE_XY[1], 0.0])
        wood = [0.55, 0.42, 0.3, 1]
        z0, z1 = SASH_Z
        zc, zh = (z0 + z1) / 2, (z1 - z0) / 2
        common = dict(contype=1, conaffinity=1, solref=list(RIGID), friction=[0.5, 0.005, 0.0001], rgba=wood)
        sill_len = SASH_WIDTH + 0.08
        frame.add_geom(
            name="ow_sill",
            type=box,
            pos=[0, SASH_WIDTH / 2, (z0 - 0.004) / 2],
            size=[0.04, sill_len / 2, (z0 - 0.004) / 2],
            **common,
        )
        frame.add_geom(
            name="ow_jamb_hinge", type=box, pos=[0.005, -0.025, zc], size=[0.015, 0.015, zh], **common
        )
        frame.add_geom(
            name="ow_jamb_free",
            type=box,
            pos=[0.005, SASH_WIDTH + 0.02, zc],
            size=[0.015, 0.015, zh],
            **common,
        )
        # the stop strips the sash closes against (visual only: the joint range is the stop)
        for y, name in ((0.005, "ow_stop_hinge"), (SASH_WIDTH - 0.005, "ow_stop_free")):
            frame.add_geom(
                name=name,
                type=box,
                pos=[SASH_HALF_T + 0.004, y, zc],
                size=[0.004, 0.006, zh],
                contype=0,
                conaffinity=0,
                rgba=[0.45, 0.33, 0.22, 1],
            )
        sash = frame.add_body(name="ow_sash", pos=[0, 0, 0])
        sash.add_joint(
            name="ow_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[0.0, math.radians(HINGE_RANGE_DEG)],
            damping=HINGE_DAMPING,
            frictionloss=HINGE_FRICTIONLOSS,
            armature=HINGE_ARMATURE,
        )
        sash.add_geom(
            name="ow_sash",
            type=box,
            pos=[0, 0.005 + (SASH_WIDTH - 0.005) / 2, zc],
            size=[SASH_HALF_T, (SASH_WIDTH - 0.005) / 2, zh],
            mass=SASH_MASS,
            contype=1,
            conaffinity=1,
            solref=list(RIGID),
            friction=[0.5, 0.005, 0.0001],
            rgba=[0.7, 0.85, 0.95, 0.55],
        )
        # visual rails and stiles around the glass
        rail = [0.92, 0.92, 0.9, 1]
        for pz in (z0 + 0.01, z1 - 0.01):
            sash.add_geom(
                type=box,
                pos=[0, SASH_WIDTH / 2, pz],
                size=[SASH_HALF_T + 0.001, SASH_WIDTH / 2, 0.01],
                contype=0,
                conaffinity=0,
                rgba=rail,
                mass=0,
            )
        for py in (0.015, SASH_WIDTH - 0.01):
            sash.add_geom(
                type=box,
                pos=[0, py, zc],
                size=[SASH_HALF_T + 0.001, 0.01, zh],
                contype=0,
                conaffinity=0,
                rgba=rail,
                mass=0,
            )
        sash.add_geom(
            name="ow_knuckle",
            type=cyl,
            pos=[0, 0, zc],
            size=[0.008, zh],
            contype=0,
            conaffinity=0,
            rgba=[0.3, 0.3, 0.32, 1],
            mass=0,
        )
        sash.add_geom(
            name="ow_edge",
            type=box,
            pos=[SASH_HALF_T + EDGE_PROUD / 2, SASH_WIDTH - EDGE_WIDTH / 2, zc],
            size=[EDGE_PROUD / 2, EDGE_WIDTH / 2, zh],
            mass=0.02,
            contype=1,
            conaffinity=1,
            solref=list(RIGID),
            friction=[0.5, 0.005, 0.0001],
            rgba=[0.85, 0.2, 0.15, 1],
        )
        # handle: a horizontal bar along the sash on two standoffs, on top of the top rail
        zb = z1 + HANDLE_HEIGHT
        sash.add_geom(
            name="ow_handle",
            type=cap,
            fromto=[0, HANDLE_R - HANDLE_HALF_LEN, zb, 0, HANDLE_R + HANDLE_HALF_LEN, zb],
            size=[HANDLE_RADIUS, 0, 0],
            mass=0.05,
            contype=1,
            conaffinity=1,
            solref=list(RIGID),
            friction=[1.0, 0.005, 0.0001],
            rgba=[0.15, 0.15, 0.17, 1],
        )
        for k, sgn in enumerate((-1.0, 1.0)):
            sash.add_geom(
                name=f"ow_standoff_{k}",
                type=box,
                pos=[0, HANDLE_R + sgn * (HANDLE_HALF_LEN + STANDOFF_HALF[1]), z1 + STANDOFF_HALF[2]],
                size=list(STANDOFF_HALF),
                mass=0.01,
                contype=1,
                conaffinity=1,
                solref=list(RIGID),
                friction=[0.5, 0.005, 0.0001],
                rgba=[0.25, 0.25, 0.27, 1],
            )
        sash.add_site(name="ow_handle_site", pos=[0, HANDLE_R, zb], size=[0.004] * 3)
        spec.add_exclude(bodyname1="ow_frame", bodyname2="ow_sash")

    def bind(self, sim: MujocoUR5e) -> None:
        m = sim.model
        jid = m.joint("ow_hinge").id
        self._qadr = int(m.jnt_qposadr[jid])
        self._dadr = int(m.jnt_dofadr[jid])
        self._frame_bid = m.body("ow_frame").id
        self._sash_gids = {
            m.geom(n).id for n in ("ow_sash", "ow_edge", "ow_handle", "ow_standoff_0", "ow_standoff_1")
        }
        self._handle_gid = m.geom("ow_handle").id
        self._tool_gids = sim.tool_geom_ids()

    # ------------------------------------------------------------------ episode
    def reset(self, sim: MujocoUR5e, rng: np.random.Generator) -> TaskReset:
        jit = np.array(HINGE_JITTER)
        self.hinge_xy = np.array(HINGE_XY) + rng.uniform(-jit, jit)
        self.frame_yaw = math.radians(rng.uniform(-YAW_JITTER_DEG, YAW_JITTER_DEG))
        m = sim.model
        m.body_pos[self._frame_bid][:2] = self.hinge_xy
        m.body_quat[self._frame_bid] = [math.cos(self.frame_yaw / 2), 0.0, 0.0, math.sin(self.frame_yaw / 2)]
        self._reset_metrics()
        handle = self.handle_point(0.0, self.handle_grasp_z())
        start = np.array([0.44, handle[1], SASH_Z[1] + 0.13]) + rng.uniform(
            [-0.03, -0.03, -0.02], [0.03, 0.03, 0.02]
        )
        q = sim.ik(start, action_rotvec_to_quat(rng.normal(0.0, 0.02, 3)))
        self.hinge_friction = HINGE_FRICTIONLOSS
        if self.hidden:  # drawn after every visible quantity: the same seed gives the same visible scene
            self.hinge_friction = float(rng.uniform(*HIDDEN_FRICTIONLOSS))
        m.dof_frictionloss[self._dadr] = self.hinge_friction
        # The sim's reset (called by the session right after this) zeroes qpos: the window starts closed.
        return TaskReset(arm_q=q, gripper_width=0.07)

    def hidden_parameters(self) -> dict[str, float]:
        """The hinge's dry friction this episode (``frictionloss``, N·m)."""
        return {"hinge_friction": float(self.hinge_friction)}

    def _reset_metrics(self) -> None:
        self._angle_now = 0.0
        self._max_angle = 0.0
        self._ow1 = False
        self._ow1_time = float("nan")
        self._tick = 0
        self._contact_ticks = 0
        self._handle_angle = 0.0

    def on_control_step(self, sim: MujocoUR5e, wrench: np.ndarray) -> None:
        self._tick += 1
        a = float(sim.data.qpos[self._qadr])
        self._angle_now = a
        if a > self._max_angle:
            self._max_angle = a
        if not self._ow1 and a >= math.radians(OW1_DEG):
            self._ow1 = True
            self._ow1_time = sim.time
        if self._tick % 10 == 0:
            touching, on_handle = self.tool_contacts(sim)
            if touching:
                self._contact_ticks += 10
            if on_handle and a > self._handle_angle:
                self._handle_angle = a

    def tool_contacts(self, sim: MujocoUR5e) -> tuple[bool, bool]:
        """(touches the sash or its edge/handle/standoffs, touches the handle bar) for any tool geom, now."""
        d = sim.data
        n = d.ncon
        if n == 0:
            return False, False
        tool, sash, handle = self._tool_gids, self._sash_gids, self._handle_gid
        any_sash = on_handle = False
        for a, b in zip(d.contact.geom1[:n].tolist(), d.contact.geom2[:n].tolist(), strict=True):
            other = b if a in tool else a if b in tool else -1
            if other in sash:
                any_sash = True
                on_handle = on_handle or other == handle
        return any_sash, on_handle

    # ------------------------------------------------------------------ geometry helpers (base frame)
    def window_angle(self, sim: MujocoUR5e) -> float:
        """Current sash angle θ (rad, 0 = closed)."""
        return float(sim.data.qpos[self._qadr])

    def sash_point(self, theta: float, u: float, v: float, z: float) -> np.ndarray:
        """(3,) base-frame position of sash-local point (u: outer normal, v: along the sash; m) at θ (rad)."""
        a = self.frame_yaw + theta
        c, s = math.cos(a), math.sin(a)
        return np.array([self.hinge_xy[0] + c * u - s * v, self.hinge_xy[1] + s * u + c * v, z])

    def handle_point(self, theta: float, z: float) -> np.ndarray:
        """(3,) handle-axis position at height ``z`` for sash angle θ (rad)."""
        return self.sash_point(theta, 0.0, HANDLE_R, z)

    @staticmethod
    def handle_grasp_z() -> float:
        """TCP height (m) that centres the finger pads on the handle bar."""
        return SASH_Z[1] + HANDLE_HEIGHT

    # ------------------------------------------------------------------ outcome
    def is_success(self) -> bool:
        return self._ow1 and self._last_angle_deg() >= OW2_DEG

    def _last_angle_deg(self) -> float:
        return math.degrees(self._angle_now)

    def metrics(self) -> dict[str, float]:
        ang = self._last_angle_deg()
        return {
            "window_angle": ang,
            "max_window_angle": math.degrees(self._max_angle),
            "ow1_success": float(self._ow1),
            "ow2_success": float(self._ow1 and ang >= OW2_DEG),
            "phase": 2.0 if self._ow1 else 1.0,
            "ow1_time_s": self._ow1_time,
            "handle_angle": math.degrees(self._handle_angle),
            "sash_contact_time_s": self._contact_ticks * 0.002,
        }

    def privileged_state(self) -> dict[str, Any]:
        return {
            "hinge_xy": self.hinge_xy.copy(),
            "frame_yaw": self.frame_yaw,
            "window_angle": self._angle_now,
            "sash_width": SASH_WIDTH,
            "sash_half_thickness": SASH_HALF_T,
            "sash_top_z": SASH_Z[1],
            "handle_r": HANDLE_R,
            "handle_radius": HANDLE_RADIUS,
            "handle_grasp_z": self.handle_grasp_z(),
            "push_r": PUSH_R,
            "edge_proud": EDGE_PROUD,
            "ow1_deg": OW1_DEG,
            "ow2_deg": OW2_DEG,
            "open_limit_deg": HINGE_RANGE_DEG,
        }


register_task("ow_base", OpenWindowTask, "base", aliases=("OW-base", "ow"))
