"""``--robot.type=ccvla_ur5e``: configuration of the real UR5e backend (see :mod:`.robot_ccvla_ur5e`).

Frames: the *project* base frame (observations, actions, ``workspace``) is the UR base frame turned by
``base_yaw_deg`` about its z axis; the default −90° makes it the simulator's base frame (sim +x = UR +y), so
poses recorded on the real arm and in ``ccvla_ur5e_sim`` share one frame. ``tcp_offset``, ``payload_cog``
are in UR's own tool-flange frame, as PolyScope and ur_rtde take them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.cameras.configs import CameraConfig
from lerobot.robots.config import RobotConfig

from lerobot_ccvla import schema
from lerobot_ccvla.control.vgacc import CONTROLLER_MODES

SERVO_MODES = ("servoL", "servoJ")
MAX_FORCE_LIMIT_N = 75.0  # the project's protective stop: a config may lower it, never raise it
UR5E_MAX_PAYLOAD_KG = 5.0
LOOKAHEAD_RANGE_S = (0.03, 0.2)  # ur_rtde servoL/servoJ lookahead_time range
GAIN_RANGE = (100.0, 2000.0)  # ur_rtde servoL/servoJ gain range


@RobotConfig.register_subclass("ccvla_ur5e")
@dataclass
class CCVLAUR5eConfig(RobotConfig):
    """A real UR5e (e-Series, ur_rtde) running VG-ACC at ``frequency`` Hz; features as ``ccvla_ur5e_sim``."""

    ip: str  # robot address (required), e.g. 192.168.1.10; the PC must reach its ports 29999/30001-30004
    rtde_port: int = 30004  # RTDE port probed before connecting (ur_rtde itself always uses 30004)
    connect_timeout_s: float = 1.0  # the probe's TCP connect timeout (s)
    servo: str = "servoL"  # stream servoL (pose) or servoJ (joints by the robot's IK, a round trip a tick)
    lookahead_time: float = 0.1  # servoL/servoJ lookahead (s), UR range [0.03, 0.2]: higher = smoother, lags
    gain: float = 300.0  # servoL/servoJ proportional gain, UR range [100, 2000]: higher = stiffer tracking
    frequency: float = 500.0  # control-thread and RTDE rate (Hz): 500 on e-Series (125 on CB3)
    fps: int = schema.DEFAULT_FPS  # action rate (Hz) = --dataset.fps; a plain action is reached in 1/fps s
    history_len: int = schema.DEFAULT_HISTORY_LEN  # h: wrench-history entries in observation.state
    history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S  # one history block mean (s)
    tcp_history: bool = False  # also record tcp_history.{k}.{x,y,z}: the TCP position at each block's end (m)
    controller_mode: str = (
        "variable"  # VG-ACC mode of plain actions: variable, fixed_low, fixed_high, position
    )
    force_limit_n: float = MAX_FORCE_LIMIT_N  # protective stop on the filtered |F| (N), at most 75; start low
    payload_kg: float | None = None  # mass past the flange (kg): required, sent with setPayload at connect
    payload_cog: list[float] | None = None  # payload centre of gravity [x, y, z] (m, flange frame): required
    tcp_offset: list[float] | None = None  # flange → TCP [x, y, z, rx, ry, rz] (m, rad): required, setTcp
    base_yaw_deg: float = -90.0  # project base frame = UR base turned by this about z (−90: the sim's frame)
    workspace: list[float] | None = None  # box [xmin, ymin, zmin, xmax, ymax, zmax] (m, project base frame)
    watchdog_s: float = 0.5  # no action for this long (s, wall clock) → hold the measured pose, F_d = 0
    stale_s: float = 0.1  # RTDE state not updated for this long (s) → fault and servoStop
    rtde_watchdog_hz: float = 10.0  # ur_rtde's controller-side watchdog: stops the script below this rate
    servo_stop_decel: float = 10.0  # deceleration of servoStop on exit and on faults (m/s²)
    cameras: dict[str, CameraConfig] = field(default_factory=dict)  # lerobot cameras; name them front/wrist
    ft_reader: str | None = None  # external F/T "module:factory" (see ur_interface.FTReader); None = UR's
    gripper: str | None = None  # gripper "module:factory" (see ur_interface.Gripper); None = no gripper
    gripper_width_m: float = schema.GRIPPER_MAX_WIDTH  # reported width until an action sets one (no gripper)
    channel: str = "default"  # in-process channel shared with --teleop.type=ccvla_shared_teleop

    def __post_init__(self) -> None:
        super().__post_init__()
        bad: list[str] = []

        def finite(v) -> bool:
            return isinstance(v, int | float) and math.isfinite(v)

        if not isinstance(self.ip, str) or not self.ip.strip() or any(c in self.ip for c in " /:"):
            bad.append(f"ip={self.ip!r} must be the robot's address, e.g. 192.168.1.10 (no port, no scheme)")
        if not (isinstance(self.rtde_port, int) and 0 < self.rtde_port < 65536):
            bad.append(f"rtde_port={self.rtde_port!r} must be a TCP port")
        if not (finite(self.connect_timeout_s) and 0 < self.connect_timeout_s <= 30):
            bad.append(f"connect_timeout_s={self.connect_timeout_s!r} must be in (0, 30] s")
        if self.servo not in SERVO_MODES:
            bad.append(f"servo={self.servo!r} must be one of {SERVO_MODES}")
        lo, hi = LOOKAHEAD_RANGE_S
        if not (finite(self.lookahead_time) and lo <= self.lookahead_time <= hi):
            bad.append(f"lookahead_time={self.lookahead_time!r} must be in [{lo}, {hi}] s (UR's range)")
        lo, hi = GAIN_RANGE
        if not (finite(self.gain) and lo <= self.gain <= hi):
            bad.append(f"gain={self.gain!r} must be in [{lo:g}, {hi:g}] (UR's range)")
        if not (finite(self.frequency) and 0 < self.frequency <= schema.CONTROL_HZ):
            bad.append(f"frequency={self.frequency!r} must be in (0, {schema.CONTROL_HZ}] Hz")
        elif not (isinstance(self.fps, int) and 0 < self.fps <= self.frequency):
            bad.append(f"fps={self.fps!r} must be an int in (0, frequency={self.frequency:g}]")
        if not (isinstance(self.history_len, int) and self.history_len >= 1):
            bad.append(f"history_len={self.history_len!r} must be an int >= 1")
        if not (finite(self.history_period_s) and self.history_period_s > 0):
            bad.append(f"history_period_s={self.history_period_s!r} must be > 0 s")
        if self.controller_mode not in CONTROLLER_MODES:
            bad.append(f"controller_mode={self.controller_mode!r} must be one of {CONTROLLER_MODES}")
        if not (finite(self.force_limit_n) and 0 < self.force_limit_n <= MAX_FORCE_LIMIT_N):
            bad.append(
                f"force_limit_n={self.force_limit_n!r} must be in (0, {MAX_FORCE_LIMIT_N:g}] N (the project's"
                " stop; lower it for a first run)"
            )
        if self.payload_kg is not None and not (
            finite(self.payload_kg) and 0 <= self.payload_kg <= UR5E_MAX_PAYLOAD_KG
        ):
            bad.append(f"payload_kg={self.payload_kg!r} must be in [0, {UR5E_MAX_PAYLOAD_KG:g}] kg (UR5e)")
        if self.payload_cog is not None and not _vector_ok(self.payload_cog, 3, 0.5):
            bad.append(f"payload_cog={self.payload_cog!r} must be 3 finite values within ±0.5 m")
        if self.tcp_offset is not None and not (
            _vector_ok(self.tcp_offset, 6, 2 * math.pi) and _vector_ok(self.tcp_offset[:3], 3, 0.5)
        ):
            bad.append(
                f"tcp_offset={self.tcp_offset!r} must be [x, y, z, rx, ry, rz] with |x|,|y|,|z| <= 0.5 m"
            )
        if not (finite(self.base_yaw_deg) and -360 <= self.base_yaw_deg <= 360):
            bad.append(f"base_yaw_deg={self.base_yaw_deg!r} must be in [-360, 360] degrees")
        if self.workspace is not None and not (
            _vector_ok(self.workspace, 6, 2.0)
            and all(self.workspace[i] < self.workspace[i + 3] for i in range(3))
        ):
            bad.append(
                f"workspace={self.workspace!r} must be [xmin, ymin, zmin, xmax, ymax, zmax] with min < max"
            )
        for name, lo_v in (("watchdog_s", 0.0), ("stale_s", 0.0), ("servo_stop_decel", 0.0)):
            v = getattr(self, name)
            if not (finite(v) and v > lo_v):
                bad.append(f"{name}={v!r} must be > 0")
        if finite(self.watchdog_s) and finite(self.fps) and self.fps > 0 and self.watchdog_s < 1.0 / self.fps:
            bad.append(
                f"watchdog_s={self.watchdog_s} is shorter than one action period 1/fps = {1 / self.fps:g} s"
            )
        if not (finite(self.rtde_watchdog_hz) and self.rtde_watchdog_hz >= 0):
            bad.append(f"rtde_watchdog_hz={self.rtde_watchdog_hz!r} must be >= 0 (0 = off)")
        if not (finite(self.gripper_width_m) and 0 <= self.gripper_width_m <= schema.GRIPPER_MAX_WIDTH):
            bad.append(
                f"gripper_width_m={self.gripper_width_m!r} must be in [0, {schema.GRIPPER_MAX_WIDTH}] m"
            )
        for name in ("ft_reader", "gripper"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or v.count(":") != 1):
                bad.append(f"{name}={v!r} must be 'package.module:factory'")
        if bad:
            raise ValueError("invalid CCVLAUR5eConfig: " + "; ".join(bad))
        for name in ("payload_cog", "tcp_offset", "workspace"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, [float(x) for x in v])

    def missing_tool_config(self) -> list[str]:
        """The tool settings that connect() requires and are unset (payload, its CoG, the TCP offset)."""
        hints = {
            "payload_kg": "--robot.payload_kg=<kg past the flange>",
            "payload_cog": "--robot.payload_cog='[x, y, z]' (m, flange frame)",
            "tcp_offset": "--robot.tcp_offset='[x, y, z, rx, ry, rz]' (m, rad, flange frame)",
        }
        return [hint for name, hint in hints.items() if getattr(self, name) is None]


def _vector_ok(v, n: int, bound: float) -> bool:
    try:
        vals = [float(x) for x in v]
    except (TypeError, ValueError):
        return False
    return len(vals) == n and all(math.isfinite(x) and abs(x) <= bound for x in vals)
