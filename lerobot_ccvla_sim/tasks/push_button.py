"""E-stop button pressing (PB): press the red mushroom button until it latches ("clicks"), then pull back.

Scene (base frame, m): a yellow e-stop housing (a 70 × 70 × 50 mm box) on a grey stand in front of the robot,
with a red mushroom cap (radius 20 mm, 12 mm tall, on a visual stem) on top. PB-base: housing top at
z = 0.10; PB-OOD: the same button on a stand 6 cm lower (housing top at z = 0.04). Reset randomises the
button's xy by ±3 cm around (0.50, 0.13) and the arm's start pose (TCP 3–7 cm off the button laterally,
6–10 cm above the *base* variant's cap, i.e. 6 cm higher above the cap in PB-OOD, small random tilt) and the
initial gripper opening, all from the reset generator.

Mechanism (a slide joint ``pb_cap`` along −z, q = press depth ≥ 0):

* spring: joint ``stiffness`` 3 N/mm with ``springref`` −8/3000 m, i.e. an 8 N preload at rest plus
  3 N/mm: pressing to the latch at 5 mm needs 23 N;
* hard stop: the joint's upper range, 7 mm of travel;
* detent/latch: the first control tick with q ≥ ``LATCH_DEPTH`` (5 mm) sets :attr:`PushButtonTask.latched`,
  raises the joint's *lower* range limit to ``HOLD_DEPTH`` (2.5 mm; the solver then holds the catch) and
  drops the spring to a weak 2 N preload (0.4 N/mm). The force on the tool therefore falls from ≈23 N to
  ≈2–4 N until the cap bottoms out at the hard stop: the "click". Reset restores the range and the spring.
* the cap has ``gravcomp`` so that only the spring acts along its axis; damping 2 N·s/m, armature 0.02 kg.

Deliberate compliance / clearances (documented on purpose): the cap's joint limits use
``solreflimit = 0.004 1`` with the default solimp: rubber-like end stops that the 8 N preload compresses by
0.2 mm at rest and a 30 N press by ≈0.5 mm past the 7 mm hard stop (stiffer stops, solimp 0.99/0.999 or 10×
armature, gave 60–130 N impact peaks on the tool at the hard stop); the cap and housing contacts use
solref 0.005 1 (rigid), the gripper's finger pads keep their own soft solref 0.05 1 (priority 1) so the
press is chatter-free; the cap is ``<exclude>``-d from the housing and from the world body (a jointed child of
a world-fixed body still collides with it); the cap's head hangs 8 mm above the housing top, more than the
7 mm travel, so it never sinks into the housing visually.

Cameras: the latched cap rests 2.5 mm lower than the unlatched one. At 96 × 96 the rim of its top face then
moves ≈0.2–0.3 px in both cameras once the gripper has withdrawn (front camera ≈0.75 m away; wrist camera at
the expert's 5–7 cm withdraw height), so the engagement state is not readable from the images; the force
profile is the cue. The render test (tests/test_task_push_button.py) checks it with real renders of the same
scene with the cap latched vs unlatched: per camera, projected rim motion ≤ 0.5 px (the 7 mm hard-stop depth
would give 0.6–0.9 px), mean |Δ| < 0.25 grey levels and at most 8 pixels (of 9216) whose largest channel
difference exceeds 24 levels (sub-pixel silhouette-edge flips of the aliased render; measured 0–6), while a
1 cm sideways shift of the button (positive control) changes at least 3× as many pixels.

Hidden physics variation (``physics_variation="hidden"``; ``"none"`` keeps the nominal button above). Each
reset draws, after every visible quantity (:class:`ButtonMechanism`,
:meth:`PushButtonTask.hidden_parameters`):

* latch depth ``d_L`` ~ U[3, 9.5] mm (``HIDDEN_LATCH_DEPTH``) and latch force ``F_L`` ~ U[15, 35] N
  (``HIDDEN_LATCH_FORCE``): the spring keeps its 8 N preload and gets the rate ``(F_L − 8 N) / d_L``
  (0.7–9 N/mm), so it reaches ``F_L`` exactly at ``d_L``;
* the hard stop sits ``HIDDEN_OVERTRAVEL`` = 1 mm behind the latch (an e-stop latches near the end of its
  stroke: the short snap-through makes the click show in the 10 Hz force history, a 10–25 N drop of the
  0.1 s block means, where 0.3 mm gave ≈ 1–3 N), and once the catch is engaged the end stops are
  ``HIDDEN_CATCH_STIFFENING`` = 30× stiffer
  (:class:`ButtonMechanism`; the rest position before the latch is unchanged);
* the preload, the rest position, the latched hold depth (2.5 mm) and everything visible stay as above, so
  the images at reset are pixel-identical to the nominal button's and the latched cap looks the same.

Deep latches (beyond the 8 mm ``CAP_GAP``) let the mushroom head sink up to 1.8 mm into the collar while it is
held down (visual only: the cap never collides with its housing, and the gripper hides the spot). Why this
decides: a force-controlled press ramps until the click whatever the latch, while a position-controlled
replay of the average press depth either stops short of the latch or drives into the stiff catch and trips the
75 N protective stop (:mod:`lerobot_ccvla_sim.experts.blind`).

Success rule (:meth:`PushButtonTask.is_success`): latched AND the TCP is at least ``WITHDRAW_CLEARANCE``
(3 cm) above the cap's *rest* top face (the closed finger pads, which reach 15 mm past the TCP, are then
≥ 15 mm clear) AND no protective stop (the session adds the last).

Metrics: ``latched`` (0/1), ``press_depth_max`` (m), ``peak_button_force`` (N, ground-truth normal contact
force of the tool on the cap), ``latch_force`` (N, that force on the tick of the latch), ``latch_time`` (s,
sim time of the latch, nan if never), ``housing_contact`` (0/1: the tool touched the housing or stand — a
false press), ``withdraw_height`` (m, TCP height above the cap's rest top at the end).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from lerobot_ccvla_sim.tasks.base import Task, TaskInfo, TaskReset, register_task

if TYPE_CHECKING:
    from lerobot_ccvla_sim.sim_core import MujocoUR5e

BUTTON_CENTER_XY = (0.50, 0.13)  # m, base frame: nominal button axis
BUTTON_XY_RANGE = 0.03  # m, ± uniform randomisation of the button's xy
HOUSING_TOP_Z = {"base": 0.10, "ood": 0.04}  # m; OOD = 6 cm lower
HOUSING_HALF = (0.035, 0.035, 0.025)  # m, half sizes of the yellow housing box
STAND_HALF_XY = (0.045, 0.045)  # m, half sizes of the stand under the housing
CAP_RADIUS = 0.020  # m, mushroom head radius
CAP_HALF_H = 0.006  # m, half height of the head
CAP_GAP = 0.008  # m, head bottom above the housing top at rest (> travel)
STEM_RADIUS = 0.011  # m, visual stem
CAP_MASS = 0.03  # kg
TRAVEL = 0.007  # m, hard stop (upper joint range)
LATCH_DEPTH = 0.005  # m, depth at which the detent catches
HOLD_DEPTH = 0.0025  # m, lower range limit after latching: where the latched cap rests
PRELOAD_N = 8.0  # N, spring force at rest
SPRING_K = 3000.0  # N/m
LATCHED_PRELOAD_N = 2.0  # N, weak spring force at the hold depth after latching
LATCHED_K = 400.0  # N/m
CAP_DAMPING = 2.0  # N·s/m
CAP_ARMATURE = 0.02  # kg
LIMIT_SOLREF = (0.004, 1.0)
HIDDEN_LATCH_DEPTH = (0.003, 0.0095)  # m, uniform range of the hidden latch depth
HIDDEN_LATCH_FORCE = (15.0, 35.0)  # N, uniform range of the hidden spring force at the latch
HIDDEN_OVERTRAVEL = 0.001  # m, hidden condition: the hard stop sits this far behind the latch
HIDDEN_CATCH_STIFFENING = 30.0  # hidden condition: end-stop stiffness factor once the catch is engaged
WITHDRAW_CLEARANCE = 0.03  # m, TCP above the cap's rest top face for success
PAD_TIP = 0.015  # m, closed finger pads reach this far past the TCP along the tool axis (sim_core)
CAP_TOP_ABOVE_HOUSING = CAP_GAP + 2 * CAP_HALF_H  # m, cap top above the housing top at rest (0.020)


@dataclass
class ButtonMechanism:
    """The cap's mechanical parameters for one episode (SI units; defaults = the nominal button).

    ``latch_depth`` (m) and ``latch_force`` (N, the spring force there) set the spring: stiffness
    ``(latch_force − PRELOAD_N) / latch_depth`` with the preload fixed; ``travel`` (m) is the hard stop;
    ``catch_stiffening`` (≥ 1) multiplies the end stops' stiffness once the catch is engaged (it divides the
    dof's constraint inverse weight ``dof_invweight0``, which scales MuJoCo's soft-constraint impedance; the
    solref time constant itself cannot go below 2 timesteps).
    """

    latch_depth: float = LATCH_DEPTH
    latch_force: float = PRELOAD_N + SPRING_K * LATCH_DEPTH
    travel: float = TRAVEL
    catch_stiffening: float = 1.0

    @property
    def spring_k(self) -> float:
        """Spring rate before the latch (N/m)."""
        return (self.latch_force - PRELOAD_N) / self.latch_depth


class PushButtonTask(Task):
    """PB-base / PB-OOD. ``variant`` is ``"base"`` or ``"ood"``; see the module docstring."""

    def __init__(self, variant: str = "base", physics_variation: str = "none") -> None:
        if variant not in HOUSING_TOP_Z:
            raise ValueError(f"PB variant must be one of {sorted(HOUSING_TOP_Z)}, got {variant!r}")
        super().__init__(variant, physics_variation)
        self.housing_top_z = HOUSING_TOP_Z[variant]
        self.mechanism = ButtonMechanism()
        self.info = TaskInfo(
            task_id=f"pb_{variant}",
            family="pb",
            variant=variant,
            description="press the red emergency stop button until it clicks, then pull back",
            max_steps=150,
            extra={"latch_depth": LATCH_DEPTH, "latch_force": PRELOAD_N + SPRING_K * LATCH_DEPTH},
        )
        self.button_xy = np.array(BUTTON_CENTER_XY, dtype=float)
        self.latched = False
        self._reset_metrics()

    # ------------------------------------------------------------------ scene
    @property
    def cap_top_rest_z(self) -> float:
        """World z of the unlatched cap's top face at rest (m)."""
        return self.housing_top_z + CAP_TOP_ABOVE_HOUSING

    def build(self, spec: mujoco.MjSpec) -> None:
        top = self.housing_top_z
        cx, cy = BUTTON_CENTER_XY
        box = mujoco.mjtGeom.mjGEOM_BOX
        cyl = mujoco.mjtGeom.mjGEOM_CYLINDER
        # The body frame sits on the housing top at the button axis; geoms hang below it.
        housing = spec.worldbody.add_body(name="pb_housing", pos=[cx, cy, top])
        stand_h = (top - 2 * HOUSING_HALF[2]) / 2
        if stand_h > 1e-4:
            housing.add_geom(
                name="pb_stand",
                type=box,
                size=[*STAND_HALF_XY, stand_h],
                pos=[0, 0, -2 * HOUSING_HALF[2] - stand_h],
                rgba=[0.45, 0.46, 0.5, 1],
                contype=1,
                conaffinity=1,
                solref=[0.005, 1],
            )
        housing.add_geom(
            name="pb_housing",
            type=box,
            size=list(HOUSING_HALF),
            pos=[0, 0, -HOUSING_HALF[2]],
            rgba=[0.95, 0.8, 0.1, 1],
            contype=1,
            conaffinity=1,
            solref=[0.005, 1],
        )
        housing.add_geom(
            name="pb_collar",
            type=cyl,
            size=[STEM_RADIUS + 0.006, 0.001],
            pos=[0, 0, 0.001],
            rgba=[0.2, 0.2, 0.2, 1],
            contype=0,
            conaffinity=0,
        )
        cap = housing.add_body(name="pb_cap", pos=[0, 0, 0], gravcomp=1)
        cap.add_joint(
            name="pb_cap",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, 0, -1],
            range=[0.0, TRAVEL],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            stiffness=SPRING_K,
            springref=-PRELOAD_N / SPRING_K,
            damping=CAP_DAMPING,
            armature=CAP_ARMATURE,
            solref_limit=list(LIMIT_SOLREF),
        )
        head_z = CAP_GAP + CAP_HALF_H
        cap.add_geom(
            name="pb_cap",
            type=cyl,
            size=[CAP_RADIUS, CAP_HALF_H],
            pos=[0, 0, head_z],
            rgba=[0.85, 0.08, 0.06, 1],
            mass=CAP_MASS,
            contype=1,
            conaffinity=1,
            friction=[0.8, 0.005, 0.0001],
            solref=[0.005, 1],
        )
        cap.add_geom(
            name="pb_stem",
            type=cyl,
            size=[STEM_RADIUS, CAP_GAP / 2 + 0.002],
            pos=[0, 0, CAP_GAP / 2 - 0.002],
            rgba=[0.6, 0.05, 0.05, 1],
            mass=0.005,
            contype=0,
            conaffinity=0,
        )
        cap.add_site(name="pb_cap_top", pos=[0, 0, CAP_GAP + 2 * CAP_HALF_H], size=[0.002, 0.002, 0.002])
        spec.add_exclude(bodyname1="pb_cap", bodyname2="pb_housing")
        spec.add_exclude(bodyname1="pb_cap", bodyname2="world")

    def bind(self, sim: MujocoUR5e) -> None:
        m = sim.model
        self._jid = m.joint("pb_cap").id
        self._qadr = int(m.jnt_qposadr[self._jid])
        self._dadr = int(m.jnt_dofadr[self._jid])
        self._housing_bid = m.body("pb_housing").id
        self._cap_bid = m.body("pb_cap").id
        self._cap_gid = m.geom("pb_cap").id
        self._top_sid = m.site("pb_cap_top").id
        self._tcp_sid = m.site("tcp").id
        self._housing_gids = frozenset(
            int(g) for g in range(m.ngeom) if int(m.geom_bodyid[g]) == self._housing_bid
        )
        self._tool_gids = frozenset(sim.tool_geom_ids())
        self._cforce = np.zeros(6)
        self._sim = sim
        self._invweight0 = float(m.dof_invweight0[self._dadr])
        self._restore_spring(m)

    def _restore_spring(self, m: mujoco.MjModel) -> None:
        mech = self.mechanism
        k = mech.spring_k
        m.jnt_range[self._jid] = (0.0, mech.travel)
        m.jnt_stiffness[self._jid] = k
        m.qpos_spring[self._qadr] = -PRELOAD_N / k
        m.dof_invweight0[self._dadr] = self._invweight0

    def set_mechanism(self, sim: MujocoUR5e, mechanism: ButtonMechanism) -> None:
        """Install ``mechanism`` (unlatched) in the compiled model; :meth:`reset` calls it every episode."""
        self.mechanism = mechanism
        self.latched = False
        self._restore_spring(sim.model)

    def _engage_latch(self, m: mujoco.MjModel) -> None:
        m.dof_invweight0[self._dadr] = self._invweight0 / self.mechanism.catch_stiffening
        m.jnt_range[self._jid, 0] = HOLD_DEPTH
        m.jnt_stiffness[self._jid] = LATCHED_K
        m.qpos_spring[self._qadr] = HOLD_DEPTH - LATCHED_PRELOAD_N / LATCHED_K

    # ------------------------------------------------------------------ episode
    def reset(self, sim: MujocoUR5e, rng: np.random.Generator) -> TaskReset:
        """Unlatch (range + spring), move the button by ±3 cm, pick the arm's start pose and gripper width;
        under ``physics_variation="hidden"`` then draw the mechanism (see the module docstring)."""
        m = sim.model
        self.mechanism = ButtonMechanism()
        self._restore_spring(m)
        self.latched = False
        self.button_xy = np.array(BUTTON_CENTER_XY) + rng.uniform(-BUTTON_XY_RANGE, BUTTON_XY_RANGE, 2)
        m.body_pos[self._housing_bid] = (*self.button_xy, self.housing_top_z)
        self._reset_metrics()
        ang = rng.uniform(0.0, 2 * np.pi)
        off = rng.uniform(0.03, 0.07) * np.array([np.cos(ang), np.sin(ang)])
        start_z = HOUSING_TOP_Z["base"] + CAP_TOP_ABOVE_HOUSING + PAD_TIP + rng.uniform(0.06, 0.10)
        pos = np.array([*(self.button_xy + off), start_z])
        q = sim.ik(pos, _tool_down_quat(rng.normal(0.0, 0.02, 3)))
        grip = float(rng.uniform(0.02, 0.08))
        if self.hidden:  # drawn after every visible quantity: the same seed gives the same visible scene
            depth = float(rng.uniform(*HIDDEN_LATCH_DEPTH))
            self.set_mechanism(
                sim,
                ButtonMechanism(
                    latch_depth=depth,
                    latch_force=float(rng.uniform(*HIDDEN_LATCH_FORCE)),
                    travel=depth + HIDDEN_OVERTRAVEL,
                    catch_stiffening=HIDDEN_CATCH_STIFFENING,
                ),
            )
        return TaskReset(arm_q=q, gripper_width=grip)

    def hidden_parameters(self) -> dict[str, float]:
        """This episode's mechanism: latch depth and hard stop (m), latch force (N), spring rate (N/m),
        end-stop stiffening once latched (factor)."""
        mech = self.mechanism
        return {
            "latch_depth": float(mech.latch_depth),
            "latch_force": float(mech.latch_force),
            "travel": float(mech.travel),
            "spring_k": float(mech.spring_k),
            "catch_stiffening": float(mech.catch_stiffening),
        }

    def _reset_metrics(self) -> None:
        self.press_depth_max = 0.0
        self.peak_button_force = 0.0
        self.latch_force = float("nan")
        self.latch_time = float("nan")
        self.housing_contact = False
        self._last_tcp_z = float("nan")

    def button_contact_force(self, sim: MujocoUR5e) -> float:
        """Ground-truth normal force of the tool on the cap (N, ≥ 0); also flags tool–housing contacts."""
        d = sim.data
        ncon = d.ncon
        if ncon == 0:
            return 0.0
        total = 0.0
        tool, cap = self._tool_gids, self._cap_gid
        con = d.contact
        for i in range(ncon):
            g1, g2 = int(con.geom1[i]), int(con.geom2[i])
            if g1 == cap or g2 == cap:
                if (g2 if g1 == cap else g1) in tool:
                    mujoco.mj_contactForce(sim.model, d, i, self._cforce)
                    total += self._cforce[0]
            elif (g1 in tool and g2 in self._housing_gids) or (g2 in tool and g1 in self._housing_gids):
                self.housing_contact = True
        return total

    def on_control_step(self, sim: MujocoUR5e, wrench: np.ndarray) -> None:
        depth = float(sim.data.qpos[self._qadr])
        if depth > self.press_depth_max:
            self.press_depth_max = depth
        f = self.button_contact_force(sim)
        if f > self.peak_button_force:
            self.peak_button_force = f
        if not self.latched and depth >= self.mechanism.latch_depth:
            self.latched = True
            self.latch_force = f
            self.latch_time = sim.time
            self._engage_latch(sim.model)
        self._last_tcp_z = float(sim.data.site_xpos[self._tcp_sid][2])

    # ------------------------------------------------------------------ outcome
    def cap_depth(self, sim: MujocoUR5e) -> float:
        """Current press depth of the cap (m, 0 = rest, ``TRAVEL`` = hard stop)."""
        return float(sim.data.qpos[self._qadr])

    def withdraw_height(self) -> float:
        """TCP height above the cap's rest top face at the last control tick (m; nan before any tick)."""
        return self._last_tcp_z - self.cap_top_rest_z

    def is_success(self) -> bool:
        return bool(self.latched and self.withdraw_height() >= WITHDRAW_CLEARANCE)

    def metrics(self) -> dict[str, float]:
        return {
            "latched": float(self.latched),
            "press_depth_max": float(self.press_depth_max),
            "peak_button_force": float(self.peak_button_force),
            "latch_force": float(self.latch_force),
            "latch_time": float(self.latch_time),
            "housing_contact": float(self.housing_contact),
            "withdraw_height": float(self.withdraw_height()),
        }

    def privileged_state(self) -> dict[str, Any]:
        """Ground truth for scripted experts: housing pose and the cap body's current pose (pos (3,) m,
        quat (4,) wxyz, base frame; the cap body frame is on the housing top at rest), the cap's rest top
        height, the *nominal* latch/hard-stop depths (m; the catalogue values, also under the hidden
        variation) and the pad-tip offset past the TCP (m). The latch flag and the episode's hidden
        mechanism are deliberately not included: experts must detect the click from the force."""
        d = self._sim.data
        hpos = np.array([*self.button_xy, self.housing_top_z])
        return {
            "housing_pos": hpos,
            "housing_quat": np.array([1.0, 0.0, 0.0, 0.0]),
            "cap_pos": d.xpos[self._cap_bid].copy(),
            "cap_quat": d.xquat[self._cap_bid].copy(),
            "cap_top_z": self.cap_top_rest_z,
            "cap_radius": CAP_RADIUS,
            "latch_depth": LATCH_DEPTH,
            "travel": TRAVEL,
            "pad_tip": PAD_TIP,
            "withdraw_clearance": WITHDRAW_CLEARANCE,
        }


def _tool_down_quat(rotvec: np.ndarray) -> np.ndarray:
    from lerobot_ccvla.control.rotations import action_rotvec_to_quat

    return action_rotvec_to_quat(np.asarray(rotvec, dtype=float))


register_task("pb_base", PushButtonTask, "base", aliases=("PB-base", "pb"))
register_task("pb_ood", PushButtonTask, "ood", aliases=("PB-OOD",))
