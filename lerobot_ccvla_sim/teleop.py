"""``--teleop.type=ccvla_shared_teleop``: force-compensated shared teleoperation (paper §III-B).

What it does
------------
The operator commands a pose x_h (device deflections integrated at ``linear_speed``/``angular_speed``, or a
scripted expert's plan). The robot does not servo to x_h rigidly: at 500 Hz it runs the admittance
``M ẍ + D ẋ + K_adm (x − x_h) = F_ext`` (VG-ACC with K = K_adm, x_d = x_h, no feed-forward; see
:mod:`lerobot_ccvla.control.shared_teleop`), whose static solution is the paper's compensated reference
``x = x_h + K_adm⁻¹ F_ext``. Against an environment of stiffness K_e the operator then feels
``K_enew = K_e (I + K_e K_adm⁻¹)⁻¹ < K_e`` (≈ K_adm for rigid contact): pushing 1 cm "into" a rigid board
gives ≈ K_adm · 1 cm (10 N at the default 1000 N/m) instead of a protective stop. The operator pose is leashed
to ``max_operator_force / K_adm`` around the measured pose, so holding a key down never exceeds ≈ 60 N.
``--teleop.compensation=false`` gives the uncompensated baseline (a position-controlled robot).

What is recorded (lerobot records the teleop's action): the paper's label — the robot's **actual TCP pose**
after the tick, the commanded gripper width (so a replayed grasp squeezes like the demo), and the
**measured contact wrench** (filtered, environment on tool, N / N·m) as ``wrench.*``. Replaying it through
VG-ACC (``lerobot-replay --robot.type=ccvla_ur5e_sim --robot.episode_index=k``) reproduces the path and the
forces, since the wrench label is the feed-forward the policy learns to predict.
``--teleop.wrench_label=commanded`` records the operator's demanded wrench instead (the scripted expert's F_d;
a device's virtual-spring push K_adm (x − x_h)), which leads the touch and drops at the release (README,
Results, stop 33).

The channel: lerobot-record never calls ``send_feedback`` for this robot, so the teleop finds the robot in the
same process (``--teleop.channel`` = ``--robot.channel``, default "default"); each tick it reads the robot's
measured wrench and episode phase after ``get_observation`` and executes the tick through the robot's shared
controller (:meth:`~lerobot_ccvla_sim.robot.CCVLAUR5eSim.execute_shared`).

How to teleoperate (for the README)
-----------------------------------
Headless / CI, the scripted expert is the operator::

    lerobot-record --robot.type=ccvla_ur5e_sim --robot.task=wb_base --teleop.type=ccvla_shared_teleop \\
        --teleop.backend=scripted --dataset.repo_id=local/ccvla_wb --dataset.root=data/ccvla_wb \\
        --dataset.single_task="wipe the whiteboard" --dataset.fps=10 --dataset.num_episodes=20 \\
        --dataset.episode_time_s=20 --dataset.reset_time_s=2 --dataset.push_to_hub=false --display_data=false

Keyboard (``pip install pynput``; needs a desktop session): add ``--teleop.backend=keyboard
--display_data=true`` and watch the wrist camera and the ``ccvla/force/*`` plots in Rerun. Hold ``w/s`` (±x
of the robot base frame), ``a/d`` (±y), ``t/g`` (up/down); ``u/o``, ``i/k``, ``j/l``
roll/pitch/yaw; ``c`` closes and ``v`` opens the gripper; hold ``shift`` for 25 % speed. To wipe with 40 N:
move above the marks, lower with ``g`` until contact shows in ``measured_fz``, keep ``g`` down until the
force reads ≈ 40 N (≈ 4 cm of "virtual penetration" at K_adm = 1000), then slide with ``w/s``; release
``g``/press ``t`` to lift. lerobot's own keys still work: → (or ``n``) ends the episode early, ← (``r``)
re-records it, Esc (``q``) stops (use ``--robot.episode_signal=auto``, the default, so the robot follows
them).

3D mouse (``pip install pyspacemouse``, plus ``libhidapi`` and hidraw read access on Linux):
``--teleop.backend=spacemouse``. Push/pull/twist the cap: translation moves the TCP at up to
``--teleop.linear_speed`` (default 5 cm/s), tilting it rotates at up to ``--teleop.angular_speed``; left
button closes, right button opens. Press the cap down gently to load the contact: the deflection sets the
speed of the virtual penetration, so a light push held for a second builds up the force smoothly.
Gamepad (``pip install pygame``): ``--teleop.backend=gamepad``: left stick x/y, right stick z and yaw,
LB/RB roll, A close, B open. Softer ``--teleop.k_adm`` (e.g. 500) makes contact more forgiving; stiffer
(2000) makes the force respond faster to the device.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from lerobot.teleoperators.config import TeleoperatorConfig
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_ccvla import schema
from lerobot_ccvla_sim.teleop_backends import BACKENDS, InputBackend, ScriptedBackend, make_backend

logger = logging.getLogger(__name__)


WRENCH_LABELS = ("measured", "commanded")  # --teleop.wrench_label choices


@TeleoperatorConfig.register_subclass("ccvla_shared_teleop")
@dataclass
class CCVLASharedTeleopConfig(TeleoperatorConfig):
    """Force-compensated shared teleoperation of the ``ccvla_ur5e_sim`` robot (same process)."""

    backend: str = "scripted"  # input: scripted (task expert, headless), keyboard, gamepad, spacemouse
    compensation: bool = True  # compensated virtual impedance on; false = uncompensated position teleop
    k_adm: float = 1000.0  # compensated virtual stiffness K_adm (N/m), translation
    k_adm_rot: float = 100.0  # rotational compliance of the shared controller (N·m/rad)
    max_operator_force: float = 60.0  # leash |x_h − x| ≤ this/K_adm per axis (N); < the 75 N stop
    linear_speed: float = 0.05  # TCP speed at full device deflection (m/s)
    angular_speed: float = 0.3  # angular speed at full device deflection (rad/s)
    gripper_speed: float = 0.05  # gripper opening speed (m/s) of the open/close keys or buttons
    wrench_lpf_hz: float | None = None  # extra admittance wrench low-pass (Hz); None = sensor's
    expert: str | None = None  # scripted backend: "module:Class" of the expert (None = the task's default)
    operator_lead: float = 1.5  # scripted operator: gain on the tool's lag behind its plan in contact (0 off)
    gamepad_index: int = 0  # gamepad backend: pygame joystick index
    deadzone: float = 0.1  # gamepad / 3D mouse dead zone (fraction of full deflection)
    channel: str = "default"  # in-process channel name; must equal --robot.channel
    # recorded wrench label: measured (the contact wrench after the tick, the paper's) or commanded (the
    # operator's demand: a scripted expert's F_d, a device's virtual-spring push K_adm (x - x_h))
    wrench_label: str = "measured"

    def __post_init__(self) -> None:
        bad = []
        if self.backend not in BACKENDS:
            bad.append(f"backend={self.backend!r} not in {BACKENDS}")
        positive = (
            "k_adm",
            "k_adm_rot",
            "max_operator_force",
            "linear_speed",
            "angular_speed",
            "gripper_speed",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                bad.append(f"{name}={v!r} must be > 0")
        if not (np.isfinite(self.operator_lead) and 0 <= self.operator_lead <= 3):
            bad.append(f"operator_lead={self.operator_lead!r} must be in [0, 3] (0 = off)")
        if self.wrench_lpf_hz is not None and not self.wrench_lpf_hz > 0:
            bad.append(f"wrench_lpf_hz={self.wrench_lpf_hz!r} must be > 0 or None")
        if self.wrench_label not in WRENCH_LABELS:
            bad.append(f"wrench_label={self.wrench_label!r} not in {WRENCH_LABELS}")
        if not 0 <= self.deadzone < 1:
            bad.append(f"deadzone={self.deadzone!r} must be in [0, 1)")
        if bad:
            raise ValueError("invalid CCVLASharedTeleopConfig: " + "; ".join(bad))


class CCVLASharedTeleop(Teleoperator):
    """The shared teleoperator; see the module docstring."""

    config_class = CCVLASharedTeleopConfig
    name = "ccvla_shared_teleop"

    def __init__(self, config: CCVLASharedTeleopConfig) -> None:
        super().__init__(config)
        from lerobot_ccvla.control.shared_teleop import OperatorPose

        self.config = config
        self.backend: InputBackend = make_backend(
            config.backend,
            k_adm=config.k_adm,
            compensated=config.compensation,
            expert=config.expert,
            lead_gain=config.operator_lead,
            gamepad_index=config.gamepad_index,
            deadzone=config.deadzone,
        )
        self.operator = OperatorPose(
            config.linear_speed, config.angular_speed, leash=config.max_operator_force / config.k_adm
        )
        self.gripper = schema.GRIPPER_MAX_WIDTH
        self.measured_wrench = np.zeros(6)  # the robot's filtered wrench read this tick (N, N·m)
        self._connected = False
        self._serial: int | None = None
        self._robot_id: int | None = None
        self._ctrl_cfg = None

    # ------------------------------------------------------------------ features
    @property
    def action_features(self) -> dict:
        return {n: float for n in schema.ACTION_NAMES}

    @property
    def feedback_features(self) -> dict:
        return {n: float for n in schema.WRENCH_NAMES}

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate."""

    def configure(self) -> None:
        """Nothing to configure."""

    def connect(self, calibrate: bool = True) -> None:
        """Open the input device (the robot may connect later: it is looked up on the first
        ``get_action``)."""
        if self._connected:
            raise RuntimeError(f"{self} is already connected")
        self.backend.connect()
        self._connected = True

    def disconnect(self) -> None:
        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        self.backend.disconnect()
        self._connected = False

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """Accept the robot's wrench as feedback (lerobot-record does not call this; the channel is used)."""
        if all(n in feedback for n in schema.WRENCH_NAMES):
            self.measured_wrench = np.array([float(feedback[n]) for n in schema.WRENCH_NAMES])

    # ------------------------------------------------------------------ the tick
    def _robot(self):
        from lerobot_ccvla_sim.robot import connected_robot

        robot = connected_robot(self.config.channel)
        if robot is None or not robot.is_connected:
            raise RuntimeError(
                f"ccvla_shared_teleop: no connected ccvla_ur5e_sim robot on channel {self.config.channel!r} "
                "in this process; use it with --robot.type=ccvla_ur5e_sim (same --robot.channel and "
                "--teleop.channel)"
            )
        if id(robot) != self._robot_id:
            from lerobot_ccvla.control.shared_teleop import shared_controller_config

            self._robot_id = id(robot)
            self._serial = None
            c = self.config
            self._ctrl_cfg = shared_controller_config(
                c.k_adm,
                base=robot.session.config.controller,
                compensated=c.compensation,
                k_adm_rot=c.k_adm_rot,
                wrench_lpf_hz=c.wrench_lpf_hz,
            )
        return robot

    def _begin_episode(self, robot) -> None:
        s = robot.session
        pos, quat = s.sim.tcp_pose()
        self.operator.reset(pos, quat)
        self.gripper = s.sim.gripper_width()
        self.backend.reset(s, s.operator_rng)  # the scene's independent operator stream
        self._serial = robot.episode_serial

    @property
    def operator_done(self) -> bool:
        """True once a scripted operator has finished its plan (device backends: never)."""
        return isinstance(self.backend, ScriptedBackend) and self.backend.done

    def get_action(self) -> dict[str, float]:
        """Read the operator, execute the tick through the compensated admittance, return the paper's label
        (actual TCP pose, gripper, measured contact wrench; with ``wrench_label="commanded"`` the operator's
        demanded wrench instead) keyed by ``schema.ACTION_NAMES``."""
        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        robot = self._robot()
        s = robot.session
        self.measured_wrench = s.current_wrench().copy()
        if robot.phase == "reset":
            self._serial = None  # the next episode restarts the operator at the fresh start pose
            pos, quat = s.sim.tcp_pose()
            self.operator.reset(pos, quat)
            label = robot.execute_shared(pos, quat, self.gripper, self._ctrl_cfg)
            return self._labelled(label, np.zeros(6))  # holding between episodes: no demand
        if robot.episode_serial != self._serial:
            self._begin_episode(robot)
        cmd = self.backend.read(s)
        dt = 1.0 / robot.config.fps
        if cmd.pos is not None:
            self.operator.set(cmd.pos, cmd.quat if cmd.quat is not None else self.operator.quat)
        elif cmd.twist is not None:
            self.operator.integrate(cmd.twist, dt)
        if cmd.gripper is not None:
            self.gripper = float(np.clip(cmd.gripper, 0.0, schema.GRIPPER_MAX_WIDTH))
        else:
            g = self.gripper + cmd.gripper_rate * self.config.gripper_speed * dt
            self.gripper = float(np.clip(g, 0.0, schema.GRIPPER_MAX_WIDTH))
        pos, quat = s.sim.tcp_pose()
        self.operator.leash_to(pos, quat)
        label = robot.execute_shared(self.operator.pos, self.operator.quat, self.gripper, self._ctrl_cfg)
        return self._labelled(label, robot.operator_wrench if cmd.wrench is None else cmd.wrench)

    def _labelled(self, label: dict[str, float], demand) -> dict[str, float]:
        """The label with ``demand`` (6,: the operator's demanded wrench) as its ``wrench.*`` when
        ``wrench_label="commanded"``; the measured contact wrench otherwise."""
        if self.config.wrench_label == "commanded":
            label.update(zip(schema.WRENCH_NAMES, (float(v) for v in demand), strict=True))
        return label
