"""The MuJoCo UR5e simulation core: model loading, servoJ-style joint servo fed by IK, gripper, F/T, cameras.

Frames and units follow ``lerobot_ccvla.schema``: SI units, base frame = MuJoCo world frame (robot base at
the origin, z up), poses of the ``tcp`` site as (pos (3,) m, quat (4,) wxyz), wrench = what the environment
exerts on the tool, base frame, torque about the TCP, tared, weight removed.

Arm actuation follows UR's ``servoj`` at 500 Hz: every physics step ``command_pose`` runs 1–2 warm-started
DLS IK iterations on a private ``MjData`` (kinematic, from the previous joint command), clamps the joint
speed, and writes the joint position targets with a velocity feed-forward ``(kv + b)·q̇_cmd`` folded into the
servo's set-point (so it stays inside the actuator's torque limits); it cancels the servo's and the joint's
viscous lag. ``data.qfrc_applied`` is left to the tasks. Every joint and actuator is addressed by name, so
task joints added by a ``scene_hook`` never shift the arm's indices.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lerobot_ccvla import schema
from lerobot_ccvla.control.rotations import _qlog
from lerobot_ccvla_sim.ft_sensor import FTSensor
from lerobot_ccvla_sim.ik import ARM_JOINTS, ArmKinematics, _index, as_vec
from lerobot_ccvla_sim.rendering import CameraRenderer

SCENE_XML = Path(__file__).parent / "assets" / "ur5e_scene.xml"
HOME_Q = np.array([-math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
TABLE_TOP_Z = 0.0  # m, default world z of the table surface (SimConfig.table_top_z)
_TABLE_HALF_THICKNESS = 0.025
FLANGE_TO_TCP = 0.19  # m, TCP offset from the flange along tool z (pad centre between the fingers)
PAD_TIP_BEYOND_TCP = 0.015  # m, how far the finger pads reach past the TCP along tool z
WORKSPACE_CENTER = np.array([0.5, 0.13, 0.1])  # m, where the front camera looks; tasks live around here
HOME_TCP_POS = np.array([0.4919, 0.1333, 0.4879 - FLANGE_TO_TCP])  # m, TCP at HOME_Q (tool down)
FINGER_JOINTS = ("finger_left", "finger_right")
GRIPPER_ACTUATOR = "gripper"
_BIG_JOINTS = ARM_JOINTS[:3]


@dataclass
class SimConfig:
    """Physics (dt 2 ms, implicitfast, elliptic cone, Newton) is set by the XML."""

    image_size: int = 96  # square camera images, pixels (H = W)
    cameras: tuple[str, ...] = schema.CAMERA_NAMES  # cameras returned by render(), in this order
    offscreen_size: int = 0  # offscreen buffer edge in pixels (0 = image_size); raise it for bigger renders
    ft_noise_std: float = 0.0  # N, Gaussian noise std on each force axis of the raw F/T reading
    ft_torque_noise_std: float | None = None  # N·m, noise std per torque axis (None = ft_noise_std × 0.01 m)
    ft_lpf_hz: float = 200.0  # Hz, first-order low-pass cut-off of the F/T reading (0 = off)
    kp_shoulder_elbow: float = 20000.0  # N·m/rad, servo stiffness of joints 1–3 (home TCP: ≈4e4 N/m)
    kp_wrist: float = 5000.0  # N·m/rad, servo stiffness of joints 4–6
    servo_dampratio: float = 1.0  # servo damping as a ratio of critical (kv resolved at compile time)
    velocity_ff: bool = True  # add (kv + joint damping)·q̇_cmd so the servo tracks without viscous lag
    joint_speed_limit: float = math.pi  # rad/s, clamp on the commanded joint speed (UR5e: 180°/s)
    ik_iterations: int = 1  # DLS iterations per command_pose (warm-started; 2 tracks the same, costs more)
    ik_damping: float = 1e-3  # DLS damping added to the diagonal of J Jᵀ
    ik_full_every: int = 4  # servo(): a full DLS step (FK + Jacobian) every N ticks, resolved rate between
    table_top_z: float = TABLE_TOP_Z  # m, height of the table surface (OOD variants lower it, e.g. −0.06)
    settle_steps: int = 100  # physics steps run by reset() before taring (0.2 s)
    seed: int = 0  # seed of the F/T noise generator

    def __post_init__(self) -> None:
        if not isinstance(self.image_size, int) or not 8 <= self.image_size <= 4096:
            raise ValueError(f"image_size must be an int in [8, 4096] pixels, got {self.image_size!r}")
        self.cameras = tuple(self.cameras)
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras must be a non-empty tuple of distinct names, got {self.cameras!r}")
        if not isinstance(self.offscreen_size, int) or self.offscreen_size < 0:
            raise ValueError(
                f"offscreen_size must be an int >= 0 (0 = image_size), got {self.offscreen_size!r}"
            )
        if not self.ft_noise_std >= 0:
            raise ValueError(f"ft_noise_std must be >= 0 N, got {self.ft_noise_std!r}")
        if self.ft_torque_noise_std is not None and not self.ft_torque_noise_std >= 0:
            raise ValueError(
                f"ft_torque_noise_std must be >= 0 N·m or None, got {self.ft_torque_noise_std!r}"
            )
        if not 0 <= self.ft_lpf_hz <= 250:
            raise ValueError(
                f"ft_lpf_hz must be in [0, 250] Hz (0 = off; 250 = Nyquist at 500 Hz), got {self.ft_lpf_hz}"
            )
        for name in ("kp_shoulder_elbow", "kp_wrist", "servo_dampratio", "joint_speed_limit", "ik_damping"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not isinstance(self.ik_iterations, int) or not 1 <= self.ik_iterations <= 10:
            raise ValueError(
                f"ik_iterations must be an int in [1, 10] (1–2 is servoJ-like), got {self.ik_iterations!r}"
            )
        if not -0.5 <= self.table_top_z <= 0.25:
            raise ValueError(
                f"table_top_z must be in [-0.5, 0.25] m (home TCP is at z 0.298), got {self.table_top_z}"
            )
        if not isinstance(self.ik_full_every, int) or not 1 <= self.ik_full_every <= 10:
            raise ValueError(
                f"ik_full_every must be an int in [1, 10] (1 = a full DLS step every tick), "
                f"got {self.ik_full_every!r}"
            )
        if not isinstance(self.settle_steps, int) or self.settle_steps < 0:
            raise ValueError(f"settle_steps must be an int >= 0, got {self.settle_steps!r}")
        if not isinstance(self.seed, int):
            raise ValueError(f"seed must be an int, got {self.seed!r}")


def _subtree_bodies(model: mujoco.MjModel, root: int) -> list[int]:
    out = []
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.append(b)
    return out


class MujocoUR5e:
    """UR5e + wrist F/T + parallel gripper + cameras in MuJoCo, stepped at dt = 2 ms.

    Args:
        config: settings (defaults: 96² images, no F/T noise, 200 Hz F/T low-pass).
        scene_hook: called with the ``mujoco.MjSpec`` before compiling; a task adds its bodies, geoms, joints,
            sites and equalities there, and attaches rigid tools to ``spec.body("tool_mount")`` (its frame is
            the TCP frame) so they become part of the F/T subtree.
    """

    HOME_Q = HOME_Q

    def __init__(
        self, config: SimConfig | None = None, scene_hook: Callable[[mujoco.MjSpec], None] | None = None
    ) -> None:
        self.config = cfg = config if config is not None else SimConfig()
        spec = mujoco.MjSpec.from_file(str(SCENE_XML))
        for name in ARM_JOINTS:
            kp = cfg.kp_shoulder_elbow if name in _BIG_JOINTS else cfg.kp_wrist
            act = spec.actuator(name)
            act.gainprm[0] = kp
            act.biasprm[1] = -kp
            act.biasprm[2] = cfg.servo_dampratio  # positive = damping ratio, resolved to −kv by the compiler
        spec.geom("table").pos[2] = cfg.table_top_z - _TABLE_HALF_THICKNESS
        off = max(cfg.offscreen_size, cfg.image_size)
        spec.visual.global_.offwidth = off
        spec.visual.global_.offheight = off
        if scene_hook is not None:
            scene_hook(spec)
        self.spec = spec
        self.model = m = spec.compile()
        self.data = d = mujoco.MjData(m)
        missing = [c for c in cfg.cameras if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) < 0]
        if missing:
            have = [m.camera(i).name for i in range(m.ncam)]
            raise ValueError(
                f"cameras {missing} are not in the scene; available: {have}; "
                f"set SimConfig.cameras or add them in the scene_hook"
            )
        self.dt = float(m.opt.timestep)

        jids = [m.joint(n).id for n in ARM_JOINTS]
        self._arm_qadr = _index([int(m.jnt_qposadr[j]) for j in jids])
        self._arm_dof = _index([int(m.jnt_dofadr[j]) for j in jids])
        self._arm_act = _index([m.actuator(n).id for n in ARM_JOINTS])
        self._finger_qadr = [int(m.jnt_qposadr[m.joint(n).id]) for n in FINGER_JOINTS]
        self._grip_act = m.actuator(GRIPPER_ACTUATOR).id
        self._tcp = m.site("tcp").id
        self.q_lo = m.jnt_range[jids, 0].copy()
        self.q_hi = m.jnt_range[jids, 1].copy()
        kv = -m.actuator_biasprm[self._arm_act, 2]
        kp = m.actuator_gainprm[self._arm_act, 0]
        ff_gain = (kv + m.dof_damping[self._arm_dof]) / kp if cfg.velocity_ff else np.zeros(6)  # s
        self._ff_gain_list = ff_gain.tolist()
        self._q_lo_list = self.q_lo.tolist()
        self._q_hi_list = self.q_hi.tolist()
        self._vmax = cfg.joint_speed_limit
        self._dq_max = cfg.joint_speed_limit * self.dt

        self.kin = ArmKinematics(m, "tcp")
        ft_body = m.body("ft_body").id
        self._tool_bodies = _subtree_bodies(m, ft_body)
        self._tool_geoms = frozenset(
            int(g) for g in range(m.ngeom) if int(m.geom_bodyid[g]) in self._tool_bodies
        )
        tnoise = cfg.ft_noise_std * 0.01 if cfg.ft_torque_noise_std is None else cfg.ft_torque_noise_std
        self._ft = FTSensor(m, d, cfg.ft_noise_std, tnoise, cfg.ft_lpf_hz, cfg.seed)

        self._q_cmd = HOME_Q.copy()
        self._q_cmd_list = HOME_Q.tolist()
        self._servo_pos, self._servo_quat, self._servo_twist = np.empty(3), np.empty(4), np.empty(6)
        self._servo_prev: tuple | None = None  # the last servo() target (full DLS step when None)
        self._servo_tick = 0
        self._ff_active = False
        self._quat = np.empty(4)
        self._vel6 = np.empty(6)
        self._cf6 = np.empty(6)
        self._renderer: CameraRenderer | None = None
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        """Simulation time in s (0 right after reset)."""
        return float(self.data.time)

    @property
    def table_top_z(self) -> float:
        """World z of the table surface, m."""
        return self.config.table_top_z

    @property
    def q_cmd(self) -> np.ndarray:
        """(6,) current joint position command, rad."""
        return self._q_cmd.copy()

    @property
    def tool_mass(self) -> float:
        """Mass of the F/T subtree (sensor housing, gripper, attached tools), kg."""
        return self._ft.mass

    def arm_q(self) -> np.ndarray:
        """(6,) measured arm joint angles, rad."""
        return self.data.qpos[self._arm_qadr].copy()

    def arm_qd(self) -> np.ndarray:
        """(6,) measured arm joint velocities, rad/s."""
        return self.data.qvel[self._arm_dof].copy()

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured TCP pose: (pos (3,) m, quat (4,) wxyz), base frame.

        Like the wrench, it belongs to the state at the start of the last physics step (``mj_step`` computes
        positions and sensors, then integrates), i.e. it lags the integrated ``qpos`` by one dt (2 ms)."""
        d = self.data
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self._tcp])
        return d.site_xpos[self._tcp].copy(), self._quat.copy()

    def tcp_twist(self) -> np.ndarray:
        """(6,) measured TCP twist: linear (m/s) then angular (rad/s) velocity of the tcp site, base frame."""
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tcp, self._vel6, 0)
        return np.concatenate((self._vel6[3:], self._vel6[:3]))

    def gripper_width(self) -> float:
        """Measured opening between the finger pads, m (0 … 0.084)."""
        q = self.data.qpos
        return float(q[self._finger_qadr[0]] + q[self._finger_qadr[1]])

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose (pos (3,) m, quat (4,) wxyz) at arm angles ``q`` (6,) rad; does not touch ``data``."""
        return self.kin.fk(q)

    def ik(
        self,
        pos: np.ndarray,
        quat: np.ndarray,
        q_init: np.ndarray | None = None,
        iterations: int = 50,
        tol: float = 1e-6,
    ) -> np.ndarray:
        """Joint angles (6,) rad putting the TCP at (pos (3,) m, quat (4,) wxyz), from ``q_init`` (or HOME_Q).

        Raises:
            ValueError: if the pose is not reached within ``tol`` after ``iterations`` DLS steps.
        """
        return self.kin.solve(pos, quat, HOME_Q if q_init is None else q_init, iterations=iterations, tol=tol)

    # ------------------------------------------------------------------ reset / commands / stepping
    def reset(
        self,
        q_arm: np.ndarray | None = None,
        gripper_width: float = 0.08,
        tare: bool = True,
        *,
        seed: int | None = None,
        before_settle: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
    ) -> None:
        """Reset all of ``data`` (``mj_resetData``), put the arm at ``q_arm`` (default HOME_Q) with the servos
        holding it, set the gripper, settle ``config.settle_steps`` steps, then tare the F/T sensor.

        ``before_settle(model, data)`` runs after the arm is placed and before settling, so a task can set
        its objects there; objects can also be set after reset(). ``seed`` restarts the F/T noise. Sim time
        is 0 when this returns.
        """
        q = HOME_Q.copy() if q_arm is None else as_vec(q_arm, 6, "q_arm")
        if np.any(q < self.q_lo) or np.any(q > self.q_hi):
            raise ValueError(
                f"q_arm {q.tolist()} is outside the joint limits [{self.q_lo.tolist()}, {self.q_hi.tolist()}]"
            )
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_qadr] = q
        d.ctrl[self._arm_act] = q
        half = self._gripper_ctrl(gripper_width)
        for adr in self._finger_qadr:
            d.qpos[adr] = half
        self._q_cmd = q.copy()
        self._q_cmd_list = q.tolist()
        self._ff_active = False
        self._servo_prev = None
        if seed is not None:
            self._ft.seed(seed)
        if before_settle is not None:
            before_settle(m, d)
        mujoco.mj_forward(m, d)
        for _ in range(self.config.settle_steps):
            mujoco.mj_step(m, d)
        d.time = 0.0
        if tare:
            self._ft.tare()
        else:
            self._ft.reset_filter()

    def _gripper_ctrl(self, width: float) -> float:
        w = float(width)
        if not math.isfinite(w):
            raise ValueError(f"gripper width must be finite (m), got {width!r}")
        half = min(max(w, 0.0), schema.GRIPPER_MAX_WIDTH) * 0.5
        self.data.ctrl[self._grip_act] = half
        return half

    def command_gripper(self, width: float) -> None:
        """Set the gripper target opening, m (clipped to 0 … 0.084); the finger servo is limited to 40 N."""
        self._gripper_ctrl(width)

    def command_joints(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Joint-space servo command: targets ``q`` (6,) rad (speed-clamped), optional feed-forward velocity
        ``qd`` (6,) rad/s. Use it for large reorientations; the IK warm start follows it."""
        q = as_vec(q, 6, "q")
        self._servo_prev = None
        self._write_cmd(q, None if qd is None else as_vec(qd, 6, "qd"))

    def hold(self, q: np.ndarray | None = None) -> None:
        """Freeze the servo at ``q`` (6,) rad, default the measured joint angles (e.g. on a protective stop):
        no speed clamp, no feed-forward; the IK warm start restarts from there."""
        q = self.arm_q() if q is None else as_vec(q, 6, "q")
        q = np.clip(q, self.q_lo, self.q_hi)
        self._q_cmd = q
        self._q_cmd_list = q.tolist()
        self.data.ctrl[self._arm_act] = q
        self._ff_active = False
        self._servo_prev = None

    def command_pose(self, pos: np.ndarray, quat: np.ndarray, twist: np.ndarray | None = None) -> None:
        """servoJ path: TCP target (pos (3,) m, quat (4,) wxyz), optional feed-forward twist (6,) m/s, rad/s.

        Runs ``config.ik_iterations`` DLS steps warm-started from the previous joint command, clamps the joint
        speed to ``config.joint_speed_limit``, and writes the position targets with the velocity feed-forward
        folded in (from ``twist`` if given, else from the change of the command; see ``_write_cmd``).
        Meant to be called before every physics step; the feed-forward acts on the next step only.
        """
        pos = np.asarray(pos, dtype=float)
        quat = np.asarray(quat, dtype=float)
        if pos.shape != (3,) or quat.shape != (4,):
            raise ValueError(
                f"command_pose needs pos (3,) and quat (4,) wxyz; got {pos.shape} and {quat.shape}"
            )
        if twist is not None:
            twist = np.ascontiguousarray(twist, dtype=float)
            if twist.shape != (6,):
                raise ValueError(f"twist must be (6,) = (vx, vy, vz, wx, wy, wz); got {twist.shape}")
        qn = math.sqrt(float(quat @ quat))
        if not (math.isfinite(float(pos.sum()) + qn) and qn > 1e-9) or (
            twist is not None and not math.isfinite(float(twist.sum()))
        ):
            raise ValueError(
                f"command_pose got a non-finite or zero-norm target: pos={pos}, quat={quat}, twist={twist}"
            )
        quat = quat / qn
        kin = self.kin
        q = self._q_cmd
        qd = None
        n_it = self.config.ik_iterations
        for i in range(n_it):
            q, qd = kin.dls_step(q, pos, quat, self.config.ik_damping, twist if i == n_it - 1 else None)
        self._servo_prev = None
        self._write_cmd(q, qd)

    def servo(self, pos, quat, twist) -> None:
        """The 500 Hz servoJ path for a trusted caller (VG-ACC's reference): ``pos`` 3 floats (m), ``quat``
        4 floats (unit, wxyz), ``twist`` 6 floats (m/s, rad/s). Only a cheap non-finite guard.

        Every ``config.ik_full_every`` ticks (and after any other command) it runs :meth:`command_pose`'s
        full DLS step (FK error + fresh Jacobian); in between it is resolved-rate control on the same damped
        inverse: ``q ← q + J⁺ Δx`` with Δx the reference's own increment since the last tick (position and
        the quaternion log of the rotation). The Jacobian is at most N−1 ticks old (joints move ≲ 0.1 mrad per
        tick while wiping), the periodic full step removes any drift, and the joint-speed clamp and velocity
        feed-forward are the same."""
        if not math.isfinite(sum(pos) + sum(quat) + sum(twist)):
            raise ValueError(f"servo got a non-finite target: pos={pos}, quat={quat}, twist={twist}")
        kin = self.kin
        q = self._q_cmd
        prev = self._servo_prev
        t_arr = self._servo_twist
        t_arr[:] = twist
        if prev is None or self._servo_tick >= self.config.ik_full_every:
            self._servo_tick = 0  # the phase restarts at every full step: reproducible after any reset
            p_arr = self._servo_pos
            q_arr = self._servo_quat
            p_arr[:] = pos
            q_arr[:] = quat
            n_it = self.config.ik_iterations
            qd = None
            lam = self.config.ik_damping
            for i in range(n_it):
                q, qd = kin.dls_step(q, p_arr, q_arr, lam, t_arr if i == n_it - 1 else None)
        else:
            (px, py, pz), (aw, ax, ay, az) = prev
            bw, bx, by, bz = quat
            # rotation increment log(q ⊗ q_prev⁻¹), base frame
            rx, ry, rz = _qlog(
                bw * aw + bx * ax + by * ay + bz * az,
                -bw * ax + bx * aw - by * az + bz * ay,
                -bw * ay + bx * az + by * aw - bz * ax,
                -bw * az - bx * ay + by * ax + bz * aw,
            )
            q, qd = kin.resolved_rate_step(q, (pos[0] - px, pos[1] - py, pos[2] - pz, rx, ry, rz), t_arr)
        self._servo_prev = (pos, quat)
        self._servo_tick += 1
        self._write_cmd(q, qd)

    def _write_cmd(self, q: np.ndarray, qd: np.ndarray | None) -> None:
        # Plain floats, unrolled over the six joints: numpy calls on 6-vectors (or zips and generator
        # expressions) would cost more than the physics step.
        p0, p1, p2, p3, p4, p5 = self._q_cmd_list
        n0, n1, n2, n3, n4, n5 = q.tolist()
        d0, d1, d2, d3, d4, d5 = n0 - p0, n1 - p1, n2 - p2, n3 - p3, n4 - p4, n5 - p5
        big = max(d0, -d0, d1, -d1, d2, -d2, d3, -d3, d4, -d4, d5, -d5)
        dq_max = self._dq_max
        scale = dq_max / big if big > dq_max else 1.0
        qn = [
            p0 + scale * d0,
            p1 + scale * d1,
            p2 + scale * d2,
            p3 + scale * d3,
            p4 + scale * d4,
            p5 + scale * d5,
        ]
        lo, hi = self._q_lo_list, self._q_hi_list
        if not (
            lo[0] <= qn[0] <= hi[0] and lo[1] <= qn[1] <= hi[1] and lo[2] <= qn[2] <= hi[2]
            and lo[3] <= qn[3] <= hi[3] and lo[4] <= qn[4] <= hi[4] and lo[5] <= qn[5] <= hi[5]
        ):  # fmt: skip
            qn = [min(max(v, a), b) for v, a, b in zip(qn, lo, hi, strict=True)]  # at a joint limit (rare)
        if qd is None:
            inv_dt = 1.0 / self.dt
            v0, v1, v2 = (qn[0] - p0) * inv_dt, (qn[1] - p1) * inv_dt, (qn[2] - p2) * inv_dt
            v3, v4, v5 = (qn[3] - p3) * inv_dt, (qn[4] - p4) * inv_dt, (qn[5] - p5) * inv_dt
        else:
            v0, v1, v2, v3, v4, v5 = qd.tolist()
            fast = max(v0, -v0, v1, -v1, v2, -v2, v3, -v3, v4, -v4, v5, -v5) * scale
            sv = scale * (self._vmax / fast if fast > self._vmax else 1.0)
            v0, v1, v2, v3, v4, v5 = sv * v0, sv * v1, sv * v2, sv * v3, sv * v4, sv * v5
        self._q_cmd_list = qn
        self._q_cmd[:] = qn  # always an internal array (reset/hold copy theirs); q_cmd returns a copy
        # Velocity feed-forward inside the servo: ctrl = q_cmd + (kv + b)/kp · q̇_cmd makes the actuator output
        # kp(q_cmd − q) + (kv + b) q̇_cmd − kv q̇, still clamped to its torque range (UR's joint limits).
        g0, g1, g2, g3, g4, g5 = self._ff_gain_list
        self.data.ctrl[self._arm_act] = (
            qn[0] + g0 * v0,
            qn[1] + g1 * v1,
            qn[2] + g2 * v2,
            qn[3] + g3 * v3,
            qn[4] + g4 * v4,
            qn[5] + g5 * v5,
        )
        self._ff_active = True

    def step_once(self) -> None:
        """One physics step of ``dt``; the F/T pipeline (noise, low-pass) updates with it."""
        mujoco.mj_step(self.model, self.data)
        self._ft.update()
        if self._ff_active:  # the feed-forward belongs to the step right after the command
            self.data.ctrl[self._arm_act] = self._q_cmd
            self._ff_active = False

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of ``dt`` (:meth:`step_once` each)."""
        if not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"step(n) needs an int n >= 0, got {n!r}")
        for _ in range(n):
            self.step_once()

    # ------------------------------------------------------------------ force / torque
    def wrench(self) -> np.ndarray:
        """(6,) measured wrench (fx, fy, fz, tx, ty, tz) N / N·m: environment on the tool, base frame, torque
        about the TCP, tared at reset, tool weight removed, with the configured noise and low-pass filter."""
        return np.array(self._ft.filtered)

    def wrench_raw(self) -> np.ndarray:
        """(6,) like :meth:`wrench` but before the low-pass filter (noise included): for raw impact peaks."""
        return np.array(self._ft.raw)

    def tare(self) -> None:
        """Zero the F/T sensor now (URScript ``zero_ftsensor()``)."""
        self._ft.tare()

    def tool_geom_ids(self) -> set[int]:
        """Ids of the geoms in the F/T sensor subtree (housing, palm, fingers, attached tools)."""
        return set(self._tool_geoms)

    def contact_wrench_gt(self, geom_ids: set[int] | None = None) -> np.ndarray:
        """(6,) ground-truth contact wrench that everything else exerts on ``geom_ids`` (default: the tool
        subtree), from ``mj_contactForce``: base frame, N / N·m, torque about the TCP. No weight, inertia,
        noise or filter."""
        ids = self._tool_geoms if geom_ids is None else frozenset(int(g) for g in geom_ids)
        m, d = self.model, self.data
        total = np.zeros(6)
        ncon = d.ncon
        if ncon == 0:
            return total
        p_tcp = d.site_xpos[self._tcp]
        con = d.contact
        g1 = con.geom1[:ncon]
        g2 = con.geom2[:ncon]
        for i in range(ncon):
            in1 = int(g1[i]) in ids
            if in1 == (int(g2[i]) in ids):
                continue
            mujoco.mj_contactForce(m, d, i, self._cf6)
            frame = con.frame[i].reshape(3, 3)  # rows: normal (geom1 → geom2), tangent 1, tangent 2
            f = frame.T @ self._cf6[:3]  # force on geom2 (geom1 receives −f)
            t = frame.T @ self._cf6[3:]
            if in1:
                f, t = -f, -t
            total[:3] += f
            total[3:] += t + np.cross(con.pos[i] - p_tcp, f)
        return total

    # ------------------------------------------------------------------ rendering
    def render(self) -> dict[str, np.ndarray]:
        """{camera: (image_size, image_size, 3) uint8} for ``config.cameras``; one renderer, made lazily."""
        return self.render_cameras(self.config.cameras, self.config.image_size, self.config.image_size)

    def render_cameras(self, cameras: tuple[str, ...], height: int, width: int) -> dict[str, np.ndarray]:
        """{camera: (height, width, 3) uint8} for any cameras of the scene (e.g. a bigger video frame)."""
        if self._renderer is None:
            self._renderer = CameraRenderer(self.model)
        return self._renderer.render(self.data, tuple(cameras), int(height), int(width))

    def close(self) -> None:
        """Free the renderer's GL context(s). The sim stays usable; render() makes a new renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> MujocoUR5e:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
