"""Charging-plug insertion (PI): seat a three-pin plug held by the gripper in a socket on the table.

Scene (all SI units, base frame)
--------------------------------
* **Socket** (body ``pi_socket``): a horizontal face at ``FACE_Z`` = 8 cm on a pedestal, i.e. vertical
  insertion with the tool pointing down. The body frame sits at the face centre, z = face normal (up). Reset
  randomises its centre by ±3 cm in x and y around ``SOCKET_CENTER_XY`` and its yaw by ±10° (from the reset
  rng). The *insert* (the part that holds the holes) is a 5 × 4.4 cm face made of
  axis-aligned boxes around three square holes, 25 mm deep: the grid of hole edges is cut into cells, the
  cells outside the holes are kept and merged along rows (a dozen boxes). A frame of four boxes (the
  charging panel, flush with the face) surrounds the insert so stray pins still meet a surface.
* **Plug** (body ``pi_plug``): rigidly attached to ``tool_mount`` (the TCP frame), i.e. *welded* to the
  gripper: no joint, no slip, part of the F/T subtree (its 0.12 kg are tared away). A handle between the
  finger pads (the gripper closes to ``GRIP_WIDTH``), a head of 6 × 5 cm below the fingers, and three
  capsule pins (radii 2.4 / 2.4 / 2.0 mm) sticking ``PIN_LEN`` = 19 mm out of the head along the tool axis.
  The capsules' hemispherical tips are the chamfer. A friction grasp (slip) is not modelled.
* **Clearance** (documented, checked by a test on the compiled model): every hole is a square of half
  width ``r + CLEARANCE`` for its pin of radius ``r``, so the radial clearance along the face axes is
  ``CLEARANCE`` = 0.75 mm (more along the diagonals). 0.2 mm jams under search (notes §9), 1 mm is the
  brief's upper bound.

Contact model and the contact bound
-----------------------------------
Socket and pins are rigid: solref 0.005 1, μ = 0.3 (torsional/rolling 0.005 / 0.0001), condim 3, pins with
priority 1 so their parameters govern. Collision bits keep the contact count bounded:

* pins: contype 4, conaffinity 1 -> they meet the insert, the panel (conaffinity 4) and the table only;
* the socket's boxes: contype 0, conaffinity 4 -> only pins touch them (no gripper, arm or table pairs);
* the plug head carries four small "stop" spheres (contype 8, conaffinity 0) that meet one invisible stop
  box at the face (conaffinity 8): seated, the head rests on four point contacts instead of dozens of
  box-box contacts (the 114-contact pitfall of the notes). The handle and head are visual only.

Measured over 150 expert episodes: 2-12 contacts at any 500 Hz tick (mean of the per-episode maxima ≈ 5.5);
the documented bound is ``MAX_CONTACTS`` = 24 (a test asserts ``d.ncon`` stays within it during insertion).
The whole 500 Hz loop (VG-ACC + IK + physics) runs at RTF ≈ 3-4.5 on one shared CPU core.

Success rule (:meth:`InsertPlugTask.is_success`)
------------------------------------------------
For every pin i, with ``e_i`` its hole's entrance (centre of the hole on the face) and ``n`` the face
normal: the pin tip's depth ``(e_i − tip_i)·n ≥ SUCCESS_DEPTH`` (15 mm of the 19 mm pin) **and** its
lateral distance from the hole axis ``≤ CLEARANCE + 0.5 mm``. The session adds "no protective stop".

Hidden physics variation (``physics_variation="hidden"``)
---------------------------------------------------------
Every collision geom of the socket (insert boxes, panel, the stop plane) and the hole sites that define
success live in a child body ``pi_socket_phys`` of the visible socket; what the cameras render are visual
copies (contype 0) in ``pi_socket`` itself, and the collision copies are in the unrendered geom group 3. Under
``"none"`` the two coincide. Under ``"hidden"`` each reset draws, after every visible quantity, an offset of
the physical socket in the socket frame: length ~ U[3, 4.5] mm (``HIDDEN_OFFSET_RANGE``), direction ~ U[0, 2π)
(:meth:`InsertPlugTask.hidden_parameters`). The images (and :meth:`InsertPlugTask.privileged_state`, which
reports the *visible* socket) are unchanged, i.e. the camera-visible socket/markers are off the real holes
by more than the rounded pin tips can guide in: a position-controlled straight descent onto the visible
holes jams (protective stop), while the force expert's spiral search finds the real ones.

Variants (start poses; the plug always starts tool-down, yawed near the socket's yaw)
-----------------------------------------------------------------------------------
* ``"base"`` (PI-base): pin tips 8-11 cm above the face, the hole pattern 3.5-6 cm away laterally on the
  wrist camera's side (tool −x), so the socket's insert is **visible** in the wrist camera.
* ``"pro"`` (PI-pro, the paper's "proximal start"): pin tips 2-3.2 cm above the face and the pattern
  1.2-2.5 cm away laterally on the side away from the camera (tool +x): 2.3-4.2 cm from the holes, but the
  plug head hides the insert from the off-axis wrist camera (fovy 90, 7.5 cm off the tool axis), so the
  socket's holes are **not visible** at reset (checked with a segmentation render). The panel around the
  insert stays visible; "socket" pixels means the insert and its holes (:meth:`socket_geom_ids`).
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

FACE_Z = 0.08  # m, world height of the socket face
SOCKET_CENTER_XY = (0.50, 0.13)  # m, nominal face centre (randomised ±SOCKET_XY_RANGE)
SOCKET_XY_RANGE = 0.03  # m
SOCKET_YAW_RANGE = math.radians(10.0)  # rad
CLEARANCE = 0.00075  # m, radial clearance along the face axes (hole half width − pin radius)
HOLE_DEPTH = 0.025  # m
PIN_LEN = 0.019  # m, pin length out of the head (tip included)
# Pins in the TOOL frame (x, y, radius); tool-down maps tool (x, y) to world (x, −y) before the yaw.
PINS = ((0.007, -0.004, 0.0024), (-0.007, -0.004, 0.0024), (0.0, 0.007, 0.0020))
INSERT_HALF = (0.025, 0.022)  # m, half extent of the insert (hole-carrying face)
PANEL_HALF = (0.08, 0.07)  # m, half extent of the charging panel around it
HANDLE_HALF = (0.012, 0.015, 0.018)  # m, plug handle between the pads (tool x, y, z)
HEAD_HALF = (0.03, 0.025, 0.0055)  # m, plug head below the fingers
HEAD_BOTTOM = 0.028  # m, head's lower face along tool z from the TCP (pad tips reach 0.015)
TIP_OFFSET = HEAD_BOTTOM + PIN_LEN  # m, TCP -> pin tip along tool z
STOP_R = 0.002  # m, radius of the head's stop spheres
GRIP_WIDTH = 2 * HANDLE_HALF[1] + 0.002  # m
SUCCESS_DEPTH = 0.015  # m
LATERAL_TOL = CLEARANCE + 0.0005  # m
MAX_CONTACTS = 24  # documented bound on d.ncon during insertion (measured max 12 in 150 expert episodes)
RIGID_SOLREF = (0.005, 1.0)
STOP_SOLREF = (0.02, 1.0)  # the head's rim (a rubber seal): softer, so seating is not a 1 ms 100 N spike
FRICTION = (0.3, 0.005, 0.0001)
START = {  # per variant: pin-tip height above the face (m), lateral offset socket − TCP in the tool frame (m)
    "base": {"gap": (0.08, 0.11), "dx": (-0.06, -0.035), "dy": (-0.03, 0.03), "yaw": math.radians(10.0)},
    "pro": {"gap": (0.02, 0.032), "dx": (0.012, 0.025), "dy": (-0.01, 0.01), "yaw": math.radians(3.0)},
}
BIT_PIN, BIT_SOCKET, BIT_STOP = 4, 4, 8
GROUP_PHYSICAL = 3  # geom group of the socket's collision geoms: not rendered (the visual copies are)
HIDDEN_OFFSET_RANGE = (0.003, 0.0045)  # m, magnitude of the hidden physical-socket offset (random direction)


def hole_layout() -> list[tuple[float, float, float]]:
    """Holes in the SOCKET frame: (x, y, half width) (m) for each pin, in pin order."""
    return [(px, -py, r + CLEARANCE) for px, py, r in PINS]


def face_boxes(half: tuple[float, float], holes: list[tuple[float, float, float]]) -> list[tuple[float, ...]]:
    """Decompose the rectangle ``|x| ≤ half[0], |y| ≤ half[1]`` minus the square holes into boxes.

    Returns (cx, cy, hx, hy) per box (m): the hole-edge grid is cut into cells, cells outside every hole are
    kept and merged along each row.
    """
    xs = sorted({-half[0], half[0], *(x + s * h for x, _, h in holes for s in (-1, 1))})
    ys = sorted({-half[1], half[1], *(y + s * h for _, y, h in holes for s in (-1, 1))})

    def in_hole(x: float, y: float) -> bool:
        return any(abs(x - hx) < h and abs(y - hy) < h for hx, hy, h in holes)

    boxes = []
    for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
        run_start = None
        for i, (x0, x1) in enumerate(zip(xs[:-1], xs[1:], strict=True)):
            solid = not in_hole(0.5 * (x0 + x1), 0.5 * (y0 + y1))
            if solid and run_start is None:
                run_start = x0
            last = i == len(xs) - 2
            if run_start is not None and (not solid or last):
                end = x1 if solid else x0
                cx, hx = 0.5 * (run_start + end), 0.5 * (end - run_start)
                boxes.append((cx, 0.5 * (y0 + y1), hx, 0.5 * (y1 - y0)))
                run_start = None
    return boxes


class InsertPlugTask(Task):
    """PI-base / PI-pro. ``variant`` is ``"base"`` or ``"pro"``; see the module docstring."""

    def __init__(self, variant: str = "base", physics_variation: str = "none") -> None:
        if variant not in START:
            raise ValueError(f"PI variant must be one of {sorted(START)}, got {variant!r}")
        super().__init__(variant, physics_variation)
        self.info = TaskInfo(
            task_id=f"pi_{variant}",
            family="pi",
            variant=variant,
            description="insert the charging plug into the socket",
            max_steps=250,
            extra={"clearance": CLEARANCE, "success_depth": SUCCESS_DEPTH, "face_z": FACE_Z},
        )
        self.socket_xy = np.array(SOCKET_CENTER_XY, dtype=float)
        self.socket_yaw = 0.0
        self._reset_metrics()

    # ------------------------------------------------------------------ scene
    def build(self, spec: mujoco.MjSpec) -> None:
        g = mujoco.mjtGeom
        box, sphere, capsule = g.mjGEOM_BOX, g.mjGEOM_SPHERE, g.mjGEOM_CAPSULE
        world = spec.worldbody
        cx, cy = SOCKET_CENTER_XY
        ped_h = (FACE_Z - HOLE_DEPTH - 0.004) / 2
        ped = world.add_body(name="pi_pedestal", pos=[cx, cy, ped_h])
        ped.add_geom(
            name="pi_pedestal",
            type=box,
            size=[PANEL_HALF[0], PANEL_HALF[1], ped_h],
            rgba=[0.3, 0.32, 0.36, 1],
            contype=0,
            conaffinity=0,
        )
        # The visible socket (what the cameras see; its pose is what the privileged state reports) and,
        # inside it, the physical socket (every collision geom and the hole sites that define success),
        # offset from it by the hidden socket offset (zero under physics_variation="none").
        sock = world.add_body(name="pi_socket", pos=[cx, cy, FACE_Z])
        phys = sock.add_body(name="pi_socket_phys", pos=[0, 0, 0])
        self._socket_body_name = "pi_socket"
        solid = dict(
            contype=0,
            conaffinity=BIT_SOCKET,
            solref=list(RIGID_SOLREF),
            friction=list(FRICTION),
            condim=3,
            group=GROUP_PHYSICAL,
        )
        visual = dict(contype=0, conaffinity=0)
        holes = hole_layout()
        self._face_names = []
        self._visual_face_names = []
        for k, (bx, by, hx, hy) in enumerate(face_boxes(INSERT_HALF, holes)):
            box_kw = dict(type=box, pos=[bx, by, -HOLE_DEPTH / 2], size=[hx, hy, HOLE_DEPTH / 2])
            phys.add_geom(name=f"pi_face_{k}", rgba=[0.12, 0.12, 0.14, 1], **box_kw, **solid)
            sock.add_geom(name=f"pi_face_vis_{k}", rgba=[0.12, 0.12, 0.14, 1], **box_kw, **visual)
            self._face_names.append(f"pi_face_{k}")
            self._visual_face_names.append(f"pi_face_vis_{k}")
        for i, (hx, hy, h) in enumerate(holes):
            sock.add_geom(
                name=f"pi_hole_floor_{i}",
                type=box,
                pos=[hx, hy, -HOLE_DEPTH - 0.001],
                size=[h, h, 0.001],
                rgba=[0.02, 0.02, 0.02, 1],
                **visual,
            )
            phys.add_site(name=f"pi_hole_{i}_entrance", pos=[hx, hy, 0.0], size=[0.001] * 3, group=4)
            phys.add_site(name=f"pi_hole_{i}_rear", pos=[hx, hy, -HOLE_DEPTH], size=[0.001] * 3, group=4)
            sock.add_site(name=f"pi_hole_{i}_visible", pos=[hx, hy, 0.0], size=[0.001] * 3, group=4)
        # charging panel: a frame of four boxes around the insert, flush with the face
        px, py = PANEL_HALF
        ix, iy = INSERT_HALF
        frame = [
            (0.0, (py + iy) / 2, px, (py - iy) / 2),
            (0.0, -(py + iy) / 2, px, (py - iy) / 2),
            ((px + ix) / 2, 0.0, (px - ix) / 2, iy),
            (-(px + ix) / 2, 0.0, (px - ix) / 2, iy),
        ]
        for k, (bx, by, hx, hy) in enumerate(frame):
            box_kw = dict(type=box, pos=[bx, by, -0.002], size=[hx, hy, 0.002])
            phys.add_geom(name=f"pi_panel_{k}", rgba=[0.85, 0.86, 0.88, 1], **box_kw, **solid)
            sock.add_geom(name=f"pi_panel_vis_{k}", rgba=[0.85, 0.86, 0.88, 1], **box_kw, **visual)
        phys.add_geom(
            name="pi_stop_plane",
            type=box,
            pos=[0, 0, -0.0005],
            size=[px, py, 0.0005],
            rgba=[0, 0, 0, 0],
            group=3,
            contype=0,
            conaffinity=BIT_STOP,
            solref=list(RIGID_SOLREF),
            friction=list(FRICTION),
        )

        plug = spec.body("tool_mount").add_body(name="pi_plug", pos=[0, 0, 0])
        plug.add_geom(
            name="pi_plug_handle",
            type=box,
            size=list(HANDLE_HALF),
            rgba=[0.92, 0.55, 0.1, 1],
            pos=[0, 0, 0.017 - HANDLE_HALF[2]],
            mass=0.05,
            contype=0,
            conaffinity=0,
        )
        plug.add_geom(
            name="pi_plug_head",
            type=box,
            size=list(HEAD_HALF),
            rgba=[0.95, 0.6, 0.12, 1],
            pos=[0, 0, HEAD_BOTTOM - HEAD_HALF[2]],
            mass=0.05,
            contype=0,
            conaffinity=0,
        )
        for k, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
            x, y = sx * (HEAD_HALF[0] - 0.004), sy * (HEAD_HALF[1] - 0.004)
            plug.add_geom(
                name=f"pi_plug_stop_{k}",
                type=sphere,
                size=[STOP_R, 0, 0],
                group=3,
                mass=0.001,
                pos=[x, y, HEAD_BOTTOM - STOP_R],
                contype=BIT_STOP,
                conaffinity=0,
                solref=list(STOP_SOLREF),
                friction=list(FRICTION),
                priority=1,
            )
        for i, (x, y, r) in enumerate(PINS):
            plug.add_geom(
                name=f"pi_pin_{i}",
                type=capsule,
                size=[r, 0, 0],
                mass=0.005,
                fromto=[x, y, HEAD_BOTTOM - 0.003, x, y, TIP_OFFSET - r],
                rgba=[0.8, 0.7, 0.35, 1],
                contype=BIT_PIN,
                conaffinity=1,
                solref=list(RIGID_SOLREF),
                friction=list(FRICTION),
                condim=3,
                priority=1,
            )
            plug.add_site(name=f"pi_pin_{i}_tip", pos=[x, y, TIP_OFFSET], size=[0.001] * 3, group=4)

    def bind(self, sim: MujocoUR5e) -> None:
        m = sim.model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        sid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
        self._socket_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, self._socket_body_name)
        self._ped_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pi_pedestal")
        self._tip_sids = np.array([sid(f"pi_pin_{i}_tip") for i in range(len(PINS))])
        self._ent_sids = np.array([sid(f"pi_hole_{i}_entrance") for i in range(len(PINS))])
        self._vis_sids = np.array([sid(f"pi_hole_{i}_visible") for i in range(len(PINS))])
        self._phys_bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pi_socket_phys")
        self._pin_gids = np.array([gid(f"pi_pin_{i}") for i in range(len(PINS))])
        self._socket_gids = frozenset(
            [gid(n) for n in self._visual_face_names] + [gid(f"pi_hole_floor_{i}") for i in range(len(PINS))]
        )
        self.socket_offset = np.zeros(2)
        self._data = sim.data

    # ------------------------------------------------------------------ episode
    def reset(self, sim: MujocoUR5e, rng: np.random.Generator) -> TaskReset:
        self.socket_xy = np.array(SOCKET_CENTER_XY) + rng.uniform(-SOCKET_XY_RANGE, SOCKET_XY_RANGE, 2)
        self.socket_yaw = float(rng.uniform(-SOCKET_YAW_RANGE, SOCKET_YAW_RANGE))
        m = sim.model
        m.body_pos[self._socket_bid] = [*self.socket_xy, FACE_Z]
        m.body_quat[self._socket_bid] = [math.cos(self.socket_yaw / 2), 0, 0, math.sin(self.socket_yaw / 2)]
        m.body_pos[self._ped_bid][:2] = self.socket_xy
        m.body_quat[self._ped_bid] = m.body_quat[self._socket_bid]
        self._reset_metrics()
        s = START[self.variant]
        yaw = self.socket_yaw + float(rng.uniform(-s["yaw"], s["yaw"]))
        off_tool = np.array([rng.uniform(*s["dx"]), rng.uniform(*s["dy"])])  # socket − TCP, tool x/y axes
        c, sn = math.cos(yaw), math.sin(yaw)
        tool_x, tool_y = np.array([c, sn]), np.array([sn, -c])  # world xy of tool x / tool y at tool-down
        tcp_xy = self.socket_xy - off_tool[0] * tool_x - off_tool[1] * tool_y
        tcp_z = FACE_Z + TIP_OFFSET + rng.uniform(*s["gap"])
        q = sim.ik(np.array([tcp_xy[0], tcp_xy[1], tcp_z]), action_rotvec_to_quat(np.array([0.0, 0.0, yaw])))
        self.socket_offset = np.zeros(2)
        if self.hidden:  # drawn after every visible quantity: the same seed gives the same visible scene
            ang = float(rng.uniform(0.0, 2 * math.pi))
            r = float(rng.uniform(*HIDDEN_OFFSET_RANGE))
            self.socket_offset = r * np.array([math.cos(ang), math.sin(ang)])
        m.body_pos[self._phys_bid] = [*self.socket_offset, 0.0]
        return TaskReset(arm_q=q, gripper_width=GRIP_WIDTH)

    def hidden_parameters(self) -> dict[str, float]:
        """The physical socket's offset from the visible one, in the socket frame (m), and its length (m)."""
        return {
            "socket_offset_x": float(self.socket_offset[0]),
            "socket_offset_y": float(self.socket_offset[1]),
            "socket_offset": float(np.hypot(*self.socket_offset)),
        }

    def _reset_metrics(self) -> None:
        self._tick = 0
        self._max_ncon = 0
        self._max_depth = 0.0

    def on_control_step(self, sim: MujocoUR5e, wrench: np.ndarray) -> None:
        self._tick += 1
        n = sim.data.ncon
        if n > self._max_ncon:
            self._max_ncon = n
        if self._tick % 5 == 0:
            depth = float(self.pin_depths().min())
            if depth > self._max_depth:
                self._max_depth = depth

    # ------------------------------------------------------------------ geometry queries
    def pin_depths(self) -> np.ndarray:
        """(3,) depth of each pin tip below its hole's entrance along the face normal (m; < 0 = above)."""
        d = self._data
        return (d.site_xpos[self._ent_sids, 2] - d.site_xpos[self._tip_sids, 2]).copy()

    def pin_lateral_errors(self) -> np.ndarray:
        """(3,) horizontal distance of each pin tip from its hole's axis (m)."""
        d = self._data
        diff = d.site_xpos[self._tip_sids, :2] - d.site_xpos[self._ent_sids, :2]
        return np.hypot(diff[:, 0], diff[:, 1])

    def socket_geom_ids(self) -> frozenset[int]:
        """Geom ids of the socket the cameras see (the visual insert boxes and hole floors), e.g. for
        segmentation. The collision copies (group ``GROUP_PHYSICAL``) are never rendered."""
        return self._socket_gids

    # ------------------------------------------------------------------ outcome
    def is_success(self) -> bool:
        deep = np.all(self.pin_depths() >= SUCCESS_DEPTH)
        return bool(deep and np.all(self.pin_lateral_errors() <= LATERAL_TOL))

    def metrics(self) -> dict[str, float]:
        depths = self.pin_depths()
        return {
            "insertion_depth": float(max(0.0, depths.min())),
            "max_insertion_depth": float(max(self._max_depth, depths.min(), 0.0)),
            "inserted": float(self.is_success()),
            "max_lateral_error": float(self.pin_lateral_errors().max()),
            "max_contacts": float(self._max_ncon),
        }

    def privileged_state(self) -> dict[str, Any]:
        """Ground truth for scripted experts, as the cameras place it: the visible socket's face centre
        (3,) m, yaw (rad) and quaternion (base frame), its hole entrances (3, 3) m, the pin tips (3, 3) m and
        the plug/socket dimensions (m). Under the hidden variation the physical holes sit
        :meth:`hidden_parameters` away from ``hole_positions``; that offset is deliberately not included."""
        d = self._data
        yaw = self.socket_yaw
        return {
            "socket_pos": np.array([*self.socket_xy, FACE_Z]),
            "socket_yaw": yaw,
            "socket_quat": np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]),
            "face_normal": np.array([0.0, 0.0, 1.0]),
            "hole_positions": d.site_xpos[self._vis_sids].copy(),
            "pin_tips": d.site_xpos[self._tip_sids].copy(),
            "pin_radii": np.array([p[2] for p in PINS]),
            "clearance": CLEARANCE,
            "tip_offset": TIP_OFFSET,
            "success_depth": SUCCESS_DEPTH,
            "hole_depth": HOLE_DEPTH,
        }


register_task("pi_base", InsertPlugTask, "base", aliases=("PI-base", "pi"))
register_task("pi_pro", InsertPlugTask, "pro", aliases=("PI-pro",))
