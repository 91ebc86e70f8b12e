"""``--robot.type=ccvla_ur5e``: a real UR5e (e-Series) over ur_rtde, running VG-ACC at 500 Hz.

Features are those of ``ccvla_ur5e_sim`` (:mod:`lerobot_ccvla.schema`), so datasets, policies and the shared
teleop work on both: one ``float`` per ``schema.state_names(h)`` — TCP pose (project base frame, rotation
vector relative to tool-down), gripper width, the filtered wrench, the block-mean wrench history — then one
``(H, W, 3)`` image per configured lerobot camera (name them ``front`` and ``wrist`` like the sim);
``action_features`` = ``schema.ACTION_NAMES`` (target pose, gripper width, feed-forward wrench F_d).

Wrench convention. ur_rtde's ``getActualTCPForce()`` is the external wrench on the TCP in the UR base
frame, torque about the TCP (see :mod:`.ur_interface`): the environment acting on the tool, which is the
project's sense. Only the base-frame yaw (``base_yaw_deg``) is applied, so pressing down onto a table with
40 N reads ``wrench.fz = +40``. It is tared at connect (``zeroFtSensor``, arm still) after ``setPayload``.
An external F/T sensor plugs in with ``--robot.ft_reader`` (same convention).

Time. A :class:`~.control_loop.ControlLoop` thread streams VG-ACC's reference at ``frequency`` Hz on the
monotonic clock; :meth:`CCVLAUR5e.send_action` only posts the action (reached 1/fps s later), and lerobot's
loop paces the ticks by wall clock. Under ``--teleop.type=ccvla_shared_teleop`` the teleop runs each tick
through :meth:`CCVLAUR5e.execute_shared`, which streams the operator pose through the compensated admittance
and returns the paper's label (actual pose, measured wrench) just before the tick ends — as in the sim, the
label of tick k is the state the next observation sees; ``send_action`` of that tick then only commits.

Safety: VG-ACC's protective stop at ``force_limit_n`` (≤ 75 N, filtered |F|) and its speed, acceleration
and feed-forward ramp limits, the optional ``workspace`` box, on top of the robot's own limits; UR protective
/ emergency / safeguard stops and a stalled RTDE link latch a robot fault with a clear reason
(:attr:`CCVLAUR5e.stop_reason`); a watchdog holds the measured pose (F_d = 0) when no action arrived for
``watchdog_s``; ``servoStop``, ``stopScript`` and the disconnects run on ``disconnect()``, which lerobot calls
on exit, Ctrl-C and exceptions (an ``atexit`` hook covers plain scripts). The control thread asks for a
1 ms GIL switch interval while connected (restored on disconnect) so other Python threads cannot hold it off
for the default 5 ms.

``connect()`` refuses to start (:class:`~.ur_interface.StartRefused`) when nothing answers at the address
(a TCP probe of the RTDE port first, so ur_rtde is not even imported), when the payload or TCP settings are
missing, when the robot is in Local control, not powered with brakes released, or already stopped.
"""

from __future__ import annotations

import atexit
import logging
import sys
import time
import weakref
from types import SimpleNamespace
from typing import Any

import numpy as np
from lerobot.cameras import make_cameras_from_configs
from lerobot.robots.robot import Robot

from lerobot_ccvla import schema
from lerobot_ccvla.control import VGACC, VGACCConfig

from .config_ccvla_ur5e import CCVLAUR5eConfig
from .control_loop import ControlLoop
from .ur_interface import (
    ROBOT_MODE_RUNNING,
    ROBOT_MODES,
    BaseFrame,
    StartRefused,
    URFault,
    URRTDEFactory,
    action_pose,
    load_hook,
    probe,
    safety_reason,
)

logger = logging.getLogger(__name__)

GIL_SWITCH_INTERVAL_S = 0.001
LABEL_MARGIN_S = 0.003  # execute_shared returns this long before the tick's end (lerobot's loop overhead)
TARE_SETTLE_S = 0.1  # pause after setPayload before zeroFtSensor (arm still)


def _record_loop_locals(max_depth: int = 8) -> dict[str, Any] | None:
    """The locals of lerobot-record's ``record_loop`` when it is on the call stack (lerobot 0.6.1)."""
    f = sys._getframe(2)
    for _ in range(max_depth):
        if f is None:
            return None
        code = f.f_code
        if code.co_name == "record_loop" and "dataset" in code.co_varnames and "fps" in code.co_varnames:
            return f.f_locals
        f = f.f_back
    return None


class _TeleopView:
    """What ``ccvla_shared_teleop`` reads from a robot's ``session`` (the sim's SimSession), over the real
    arm: ``sim.tcp_pose()``, ``sim.gripper_width()``, ``current_wrench()``, ``config.controller`` and
    ``operator_rng``. ``task`` does not exist on a real arm (the scripted backend needs the simulator)."""

    def __init__(self, robot: CCVLAUR5e) -> None:
        self._robot = robot
        self.sim = self
        self.config = SimpleNamespace(controller=robot.controller_config)
        self.operator_rng = np.random.default_rng(0)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self._robot._snapshot()
        return np.array(s["pos"]), np.array(s["quat"])

    def gripper_width(self) -> float:
        return self._robot.gripper_width()

    def current_wrench(self) -> np.ndarray:
        return np.array(self._robot._snapshot()["wrench"])

    @property
    def task(self) -> None:
        raise RuntimeError(
            "ccvla_shared_teleop --teleop.backend=scripted needs the simulator; on the real arm use "
            "--teleop.backend=spacemouse, keyboard or gamepad"
        )


class CCVLAUR5e(Robot):
    """The lerobot ``Robot`` over ur_rtde; see the module docstring.

    ``rtde``: the factory of the RTDE interfaces (methods ``dashboard(ip)``, ``receive(ip, frequency)``,
    ``control(ip, frequency)``); default :class:`~.ur_interface.URRTDEFactory` (ur_rtde). Tests pass the
    MuJoCo stand-in (``lerobot_ccvla_sim.rtde_standin``).
    """

    config_class = CCVLAUR5eConfig
    name = "ccvla_ur5e"

    def __init__(self, config: CCVLAUR5eConfig, rtde: Any = None) -> None:
        super().__init__(config)
        self.config = config
        self.rtde = URRTDEFactory() if rtde is None else rtde
        self.state_names = schema.state_names(config.history_len, config.tcp_history)
        self.cameras = make_cameras_from_configs(config.cameras)
        self.frame = BaseFrame(config.base_yaw_deg)
        self.controller_config = VGACCConfig(
            mode=config.controller_mode, dt=1.0 / config.frequency, stop_force=config.force_limit_n
        )
        self.loop: ControlLoop | None = None
        self.control: Any = None
        self.receive: Any = None
        self.dashboard: Any = None
        self.ft_reader: Any = None
        self.gripper: Any = None
        self.session: _TeleopView | None = None
        self.phase = "episode"  # a real arm has no scene reset: lerobot's reset phase is the operator's
        self.episode_serial = 1
        self.tick = 0
        self.operator_wrench = np.zeros(6)  # K_adm (x_ref − x_h) of the shared teleop (N)
        self._connected = False
        self._executed_tick: int | None = None
        self._obs_time = time.monotonic()
        self._shared_cfg: VGACCConfig | None = None
        self._shared_ctrl: VGACC | None = None
        self._logged: set[str] = set()
        self._loop_checked = False
        self._registered = False
        self._switch_interval: float | None = None
        self._atexit = None

    # ------------------------------------------------------------------ features
    @property
    def observation_features(self) -> dict:
        cams = {n: (c.height, c.width, 3) for n, c in self.config.cameras.items()}
        return {**{n: float for n in self.state_names}, **cams}

    @property
    def action_features(self) -> dict:
        return {n: float for n in schema.ACTION_NAMES}

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate: the F/T reading is tared at every connect."""

    def configure(self) -> None:
        """Payload, TCP and tare are applied by :meth:`connect`."""

    def connect(self, calibrate: bool = True) -> None:
        """Probe the address, check the tool config and the robot's state, set TCP and payload, tare, start
        the control thread, then the cameras. Raises :class:`StartRefused` with the reason."""
        if self._connected:
            raise RuntimeError(f"{self} is already connected")
        c = self.config
        err = probe(c.ip, c.rtde_port, c.connect_timeout_s)
        if err is not None:
            raise StartRefused(
                f"ccvla_ur5e refuses to start: nothing answers at {c.ip}:{c.rtde_port} (RTDE): {err}. Check "
                "that the robot is powered on and booted, the Ethernet cable, that this PC is on the robot's "
                "subnet (PolyScope: Settings > System > Network) and --robot.ip"
            )
        missing = c.missing_tool_config()
        if missing:
            raise StartRefused(
                f"ccvla_ur5e refuses to start: the tool is not configured; set {', '.join(missing)}. They "
                "must describe the mounted tool (as in PolyScope's installation): a wrong payload biases the "
                "wrench, hence the force control and the stop"
            )
        self.loop = None
        try:
            self._open(c)
        except BaseException:
            self._close_all()
            raise
        self._connected = True
        self.session = _TeleopView(self)
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, GIL_SWITCH_INTERVAL_S))
        self._register_channel()
        ref = weakref.ref(self)

        def _at_exit() -> None:
            robot = ref()
            if robot is not None and robot.is_connected:
                robot.disconnect()

        self._atexit = _at_exit
        atexit.register(_at_exit)
        logger.info("ccvla_ur5e: connected to %s, VG-ACC at %g Hz (%s)", c.ip, c.frequency, c.servo)

    def _open(self, c: CCVLAUR5eConfig) -> None:
        self.dashboard = self.rtde.dashboard(c.ip)
        if not self.dashboard.isInRemoteControl():
            raise StartRefused(
                f"ccvla_ur5e refuses to start: the robot at {c.ip} is in Local control. On the teach pendant "
                "enable Settings > System > Remote Control, then switch the header's Local/Remote to Remote"
            )
        self.receive = self.rtde.receive(c.ip, c.frequency)
        mode = self.receive.getRobotMode()
        if mode != ROBOT_MODE_RUNNING:
            raise StartRefused(
                f"ccvla_ur5e refuses to start: robot mode {mode} {ROBOT_MODES.get(mode, '?')}; power the arm "
                "on and release the brakes (pendant: bottom-left button, ON then START)"
            )
        why = safety_reason(
            self.receive.getSafetyMode(),
            self.receive.isProtectiveStopped(),
            self.receive.isEmergencyStopped(),
        )
        if why is not None:
            raise StartRefused(f"ccvla_ur5e refuses to start: {why}")
        try:
            self.control = self.rtde.control(c.ip, c.frequency)
        except RuntimeError as e:
            raise StartRefused(f"ccvla_ur5e refuses to start: ur_rtde's control interface failed: {e}") from e
        if (
            self.control.setTcp(c.tcp_offset) is False
            or self.control.setPayload(c.payload_kg, c.payload_cog) is False
        ):
            raise StartRefused("ccvla_ur5e refuses to start: the robot rejected setTcp/setPayload")
        if c.ft_reader is not None:
            self.ft_reader = load_hook(c.ft_reader, "F/T reader")
        if c.gripper is not None:
            self.gripper = load_hook(c.gripper, "gripper")
        time.sleep(TARE_SETTLE_S)
        if self.ft_reader is not None:
            self.ft_reader.zero()
        elif self.control.zeroFtSensor() is False:
            raise StartRefused("ccvla_ur5e refuses to start: zeroFtSensor failed (is the arm moving?)")
        if c.rtde_watchdog_hz > 0:
            self.control.setWatchdog(c.rtde_watchdog_hz)
        self.loop = ControlLoop(
            control=self.control,
            receive=self.receive,
            frame=self.frame,
            controller_config=self.controller_config,
            frequency=c.frequency,
            fps=c.fps,
            history_len=c.history_len,
            history_period_s=c.history_period_s,
            tcp_history=c.tcp_history,
            servo=c.servo,
            lookahead_time=c.lookahead_time,
            gain=c.gain,
            watchdog_s=c.watchdog_s,
            stale_s=c.stale_s,
            workspace=c.workspace,
            kick_watchdog=c.rtde_watchdog_hz > 0,
            servo_stop_decel=c.servo_stop_decel,
            ft_reader=self.ft_reader,
            gripper_width=self.gripper.width() if self.gripper is not None else c.gripper_width_m,
        )
        self.loop.start()
        for cam in self.cameras.values():
            cam.connect()

    def disconnect(self) -> None:
        """Stop and join the control thread, ``servoStop``, ``stopScript``, close every interface."""
        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        self._connected = False
        try:
            self._close_all()
        finally:
            if self._atexit is not None:
                atexit.unregister(self._atexit)
                self._atexit = None
            if self._switch_interval is not None:
                sys.setswitchinterval(self._switch_interval)
                self._switch_interval = None
            self._unregister_channel()

    def _close_all(self) -> None:
        loop = self.loop
        if loop is not None:
            if not loop.stop():
                logger.error("ccvla_ur5e: the control thread did not end within 2 s")
            st = loop.stats.summary()
            logger.info(
                "ccvla_ur5e: control loop %d ticks, period p50 %.3f / p99 %.3f / max %.3f ms, %d overruns",
                st["ticks"], st["period_p50_ms"], st["period_p99_ms"], st["period_max_ms"], st["overruns"],
            )  # fmt: skip
        steps = []
        if self.control is not None:
            decel = self.config.servo_stop_decel
            steps += [
                ("servoStop", lambda: self.control.servoStop(decel)),
                ("stopScript", self.control.stopScript),
                ("control.disconnect", self.control.disconnect),
            ]
        if self.receive is not None:
            steps.append(("receive.disconnect", self.receive.disconnect))
        if self.dashboard is not None:
            steps.append(("dashboard.disconnect", self.dashboard.disconnect))
        for name, cam in self.cameras.items():
            if getattr(cam, "is_connected", False):
                steps.append((f"camera {name}", cam.disconnect))
        for hook in (self.ft_reader, self.gripper):
            if hook is not None and hasattr(hook, "close"):
                steps.append((f"{type(hook).__name__}.close", hook.close))
        for what, fn in steps:
            try:
                fn()
            except Exception as e:  # every step must run; the robot may already be gone
                logger.warning("ccvla_ur5e: %s failed during shutdown: %r", what, e)
        self.control = self.receive = self.dashboard = self.ft_reader = self.gripper = None

    # ------------------------------------------------------------------ the shared-teleop channel
    def _register_channel(self) -> None:
        # ccvla_shared_teleop finds its robot in lerobot_ccvla_sim.robot's registry; importing that module
        # here would pull MuJoCo in, so register only once something (the teleop) has imported it.
        mod = sys.modules.get("lerobot_ccvla_sim.robot")
        if mod is not None and not self._registered:
            mod._ROBOTS[self.config.channel] = self
            self._registered = True

    def _unregister_channel(self) -> None:
        mod = sys.modules.get("lerobot_ccvla_sim.robot")
        if self._registered and mod is not None and mod._ROBOTS.get(self.config.channel) is self:
            del mod._ROBOTS[self.config.channel]
        self._registered = False

    # ------------------------------------------------------------------ state
    def _require(self) -> ControlLoop:
        if not self._connected or self.loop is None:
            raise RuntimeError(f"{self} is not connected; call connect() first")
        if self.loop.error is not None:
            raise URFault(f"ccvla_ur5e: the control thread stopped: {self.loop.error!r}") from self.loop.error
        return self.loop

    def _snapshot(self) -> dict[str, Any]:
        return self._require().snapshot

    @property
    def protective_stop(self) -> bool:
        """VG-ACC's latched protective stop (filtered |F| > ``force_limit_n``)."""
        return bool(self.loop is not None and self.loop.snapshot.get("protective_stop"))

    @property
    def fault(self) -> str | None:
        """The latched robot-side fault (UR safety stop, stalled RTDE, rejected commands), or None."""
        return None if self.loop is None else self.loop.fault

    @property
    def stop_reason(self) -> str | None:
        """Why the robot does not follow actions: the robot fault, else VG-ACC's stop reason, else None."""
        if self.loop is None:
            return None
        return self.loop.fault or (self.loop.snapshot.get("stop_reason") if self.protective_stop else None)

    def loop_stats(self) -> dict[str, float]:
        """Control-thread timing: ticks, overruns, missed deadlines, period p50/p99/max, compute p99 (ms)."""
        return self._require().stats.summary()

    def clear_protective_stop(self) -> None:
        """Clear VG-ACC's latched stop (the robot restarts at the measured pose). Robot faults need a
        reconnect after they are cleared on the pendant."""
        self._require().clear_stop()
        self._logged.discard("stop")

    def gripper_width(self) -> float:
        """Measured gripper opening (m) with a gripper hook, else the last commanded width."""
        if self.gripper is not None:
            return float(self.gripper.width())
        return float(self._require().gripper_cmd)

    def rate_contract(self) -> dict:
        """fps, history length and history period of this robot's observations (``schema.rate_contract``)."""
        c = self.config
        return schema.rate_contract(c.fps, c.history_len, c.history_period_s)

    def write_rate_contract(self, dataset: Any) -> None:
        """Store :meth:`rate_contract` with ``dataset``; ``ValueError`` when a resumed dataset has others."""
        root = getattr(dataset, "root", None)
        if root is None:
            return
        mine = self.rate_contract()
        old = schema.read_rate_contract(root)
        if old and schema.contract_mismatch(old, mine):
            raise ValueError(
                f"ccvla_ur5e: the dataset at {root} was recorded with {old}, this robot runs {mine}; pass "
                "the same --robot.fps/--robot.history_len/--robot.history_period_s"
            )
        schema.write_rate_contract(root, mine)

    def _check_record_loop(self) -> None:
        loop = _record_loop_locals()
        if loop is None or self._loop_checked:
            return
        self._loop_checked = True
        fps = loop.get("fps")
        if fps is not None and int(fps) != self.config.fps:
            raise ValueError(
                f"ccvla_ur5e: --robot.fps={self.config.fps} but lerobot-record runs --dataset.fps={fps}; set "
                "both to the same value (an action is reached 1/robot.fps after it is sent)"
            )
        if loop.get("dataset") is not None:
            self.write_rate_contract(loop["dataset"])

    # ------------------------------------------------------------------ observation
    def get_observation(self) -> dict[str, Any]:
        """State floats by name (project frame) + one uint8 (H, W, 3) image per camera."""
        s = self._snapshot()
        self.tick += 1
        self._obs_time = time.monotonic()
        self._check_record_loop()
        if not self._registered:
            self._register_channel()
        vec = [
            *action_pose(s["pos"], s["quat"]),
            self.gripper_width(),
            *s["wrench"],
            *s["history"].reshape(-1),
            *(s["tcp_history"].reshape(-1) if self.config.tcp_history else ()),
        ]
        out: dict[str, Any] = dict(zip(self.state_names, map(float, vec), strict=True))
        for name, cam in self.cameras.items():
            out[name] = cam.read_latest()
        self._surface_stop()
        return out

    def _surface_stop(self) -> None:
        if self.protective_stop and "stop" not in self._logged:
            self._logged.add("stop")
            logger.warning(
                "ccvla_ur5e: PROTECTIVE STOP (%s); the arm backed off and holds, actions are ignored until "
                "clear_protective_stop() or a reconnect",
                self.loop.snapshot.get("stop_reason"),
            )

    # ------------------------------------------------------------------ actions
    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """Post a 13-D action (``schema.ACTION_NAMES``, project frame) to VG-ACC: reached 1/fps s later.

        Returns the action; for a tick the shared teleop already executed, commits it without re-sending.
        While a stop is latched the action is ignored (VG-ACC holds) and still returned."""
        loop = self._require()
        if self._executed_tick is not None and self._executed_tick == self.tick:
            self._executed_tick = None
            return dict(action)
        missing = [n for n in schema.ACTION_NAMES if n not in action]
        if missing:
            raise ValueError(f"ccvla_ur5e: action lacks {missing}; expected keys {list(schema.ACTION_NAMES)}")
        a = np.array([float(action[n]) for n in schema.ACTION_NAMES])
        if self.stop_reason is not None and "ignored" not in self._logged:
            self._logged.add("ignored")
            logger.warning("ccvla_ur5e: actions are ignored while stopped: %s", self.stop_reason)
        loop.post_action(a)
        self._move_gripper(a[schema.GRIPPER_INDEX])
        return {n: float(action[n]) for n in schema.ACTION_NAMES}

    def _move_gripper(self, width: float) -> None:
        if self.gripper is not None:
            self.gripper.move(float(np.clip(width, 0.0, schema.GRIPPER_MAX_WIDTH)))

    def execute_shared(self, pos, quat, gripper: float, controller: VGACCConfig) -> dict[str, float]:
        """Shared-teleop tick: stream the operator pose x_h (``pos`` (3,) m, ``quat`` (4,) wxyz, project base
        frame) through the compensated admittance ``controller`` and return, just before the tick ends, the
        demonstration label (actual pose, commanded gripper width, measured filtered wrench)."""
        from lerobot_ccvla.control.rotations import quat_to_action_rotvec

        loop = self._require()
        if self._shared_ctrl is None or controller != self._shared_cfg:
            self._shared_cfg, self._shared_ctrl = controller, VGACC(controller)
        a = np.concatenate(
            [np.asarray(pos, dtype=float), quat_to_action_rotvec(quat), [gripper], np.zeros(6)]
        )
        loop.post_shared(a, self._shared_ctrl)
        self._move_gripper(gripper)
        wait = self._obs_time + 1.0 / self.config.fps - LABEL_MARGIN_S - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        self.operator_wrench = np.zeros(6)
        if loop.active is self._shared_ctrl:  # not while a stop latched on another controller holds
            k = self._shared_ctrl.stiffness[:3]
            ref = np.asarray(loop.snapshot["ref"], dtype=float)
            self.operator_wrench[:3] = k * (ref - np.asarray(pos, dtype=float))
        self._executed_tick = self.tick
        return self.demonstration_label(gripper)

    def demonstration_label(self, gripper: float | None = None) -> dict[str, float]:
        """The paper's label now: actual TCP pose (6), gripper width (commanded if given, else measured) and
        the measured filtered wrench (6), keyed by ``schema.ACTION_NAMES``."""
        s = self._snapshot()
        g = self.gripper_width() if gripper is None else float(gripper)
        vec = [*action_pose(s["pos"], s["quat"]), g, *s["wrench"]]
        return dict(zip(schema.ACTION_NAMES, map(float, vec), strict=True))
