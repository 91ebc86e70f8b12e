"""The robot side of ``ccvla_ur5e`` that is not control: how the ur_rtde interfaces are made, the start-up
probe, UR's safety codes, the UR ↔ project frame conversion, loop-time statistics and the optional hooks.

ur_rtde is imported only by :class:`URRTDEFactory` when a robot connects, so this module (and the robot)
import without it; tests pass a stand-in factory with the same three methods instead.

UR's conventions (ur_rtde ``RTDEReceiveInterface``): ``getActualTCPPose()`` is ``[x, y, z, rx, ry, rz]``
(m; rotation vector, rad, absolute) of the active TCP in the UR base frame; ``getActualTCPForce()`` is the
external wrench acting *on* the TCP, ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, N·m), expressed in the base frame,
torque about the TCP point, payload-compensated. That is already the project's convention (environment on
tool, torque about the TCP): the only conversion is the fixed yaw between the UR base and the project base
frame (:class:`BaseFrame`). Pressing down onto a table makes the table push up: ``Fz > 0``.
"""

from __future__ import annotations

import importlib
import math
import socket
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from lerobot_ccvla.control.rotations import Q_TOOL_DOWN, _qexp, _qlog, _qmul, _qrot

# UR RTDE safety_mode codes (RTDE guide); 1 and 2 allow motion.
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
MOTION_SAFETY_MODES = (1, 2)
ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
    8: "UPDATING_FIRMWARE",
}
ROBOT_MODE_RUNNING = 7
_WHAT_TO_DO = {
    3: "find the cause (collision, force or joint limit), then unlock the protective stop on the pendant",
    5: "a safeguard input (light curtain, door, scanner) is open: close it, then resume on the pendant",
    6: "an emergency stop is pressed: release it and re-enable the robot on the pendant",
    7: "the robot's emergency stop is pressed: release it and re-enable the robot on the pendant",
    12: "a safeguard input (automatic mode) is open: close it, then resume on the pendant",
    13: "the three-position enabling device was released: press it to the middle position",
}


class StartRefused(RuntimeError):
    """``CCVLAUR5e.connect()`` refuses to start; the message says why and what to change."""


class URFault(RuntimeError):
    """The control thread stopped on a fault it cannot recover from (connection loss, RTDE error)."""


def safety_reason(mode: int, protective: bool = False, emergency: bool = False) -> str | None:
    """A clear reason for a UR safety state, or None when the robot may move (NORMAL, REDUCED)."""
    if mode in MOTION_SAFETY_MODES and not protective and not emergency:
        return None
    if mode in MOTION_SAFETY_MODES:  # the flags disagree with the mode: trust the flags
        mode = 7 if emergency else 3
    name = SAFETY_MODES.get(int(mode), f"unknown safety mode {mode}")
    kind = (
        "emergency stop"
        if mode in (6, 7)
        else "protective stop"
        if mode == 3
        else "safeguard stop"
        if mode in (5, 12)
        else "safety fault"
    )
    hint = _WHAT_TO_DO.get(int(mode), "check the teach pendant's safety log")
    return f"UR {kind} (safety mode {mode} {name}): {hint}; then reconnect"


def probe(host: str, port: int, timeout_s: float) -> str | None:
    """Try one TCP connection to ``host:port`` within ``timeout_s``; None when it opens, else the error."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except TimeoutError:
        return f"no answer within {timeout_s:g} s"
    except OSError as e:
        return e.strerror or str(e)


class URRTDEFactory:
    """Makes the ur_rtde interfaces (``pip install -e ".[ur]"``). A stand-in offers the same methods."""

    @staticmethod
    def _module(name: str):
        try:
            return importlib.import_module(name)
        except ImportError as e:
            raise StartRefused(
                f"ccvla_ur5e needs ur_rtde ({name} is not importable: {e}); install the extra with "
                '`pip install -e ".[ur]"` (ur_rtde 1.6.x)'
            ) from e

    def dashboard(self, ip: str) -> Any:
        """A connected ``dashboard_client.DashboardClient`` (port 29999)."""
        client = self._module("dashboard_client").DashboardClient(ip)
        client.connect()
        return client

    def receive(self, ip: str, frequency: float) -> Any:
        """An ``rtde_receive.RTDEReceiveInterface`` streaming at ``frequency`` Hz."""
        return self._module("rtde_receive").RTDEReceiveInterface(ip, frequency)

    def control(self, ip: str, frequency: float) -> Any:
        """An ``rtde_control.RTDEControlInterface`` at ``frequency`` Hz (uploads the control script)."""
        return self._module("rtde_control").RTDEControlInterface(ip, frequency)


class FTReader(Protocol):
    """An external F/T sensor (``--robot.ft_reader=module:factory``; the factory takes no arguments).

    ``read(tcp_pose_ur)`` returns the wrench in UR's ``getActualTCPForce`` convention: environment on the
    tool, UR base frame, torque about the TCP (N, N·m); ``tcp_pose_ur`` ([x, y, z, rx, ry, rz], UR base
    frame) lets a sensor-frame reader rotate and shift its reading. ``zero()`` tares it (called at connect
    with the arm still); ``close()`` releases it.
    """

    def read(self, tcp_pose_ur: Sequence[float]) -> Sequence[float]: ...
    def zero(self) -> None: ...
    def close(self) -> None: ...


class Gripper(Protocol):
    """A gripper (``--robot.gripper=module:factory``): ``move(width_m)`` starts a move (non-blocking),
    ``width()`` returns the measured opening between the pads (m), ``close()`` releases it."""

    def move(self, width_m: float) -> None: ...
    def width(self) -> float: ...
    def close(self) -> None: ...


def load_hook(spec: str, what: str) -> Any:
    """Build the object named ``"package.module:factory"`` (``factory()``, no arguments)."""
    module_name, _, attr = spec.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as e:
        raise StartRefused(f"ccvla_ur5e: cannot load the {what} {spec!r}: {e}") from e
    return factory()


class BaseFrame:
    """UR base frame ↔ project base frame: ``p_proj = Rz(yaw) p_ur``, ``R_proj = Rz(yaw) R_ur``.

    Poses on the project side are ``(pos (3 floats) m, quat (4 floats) wxyz)``; wrenches rotate the same way
    (force and torque, about the same TCP point). Plain floats: these run in the 500 Hz loop.
    """

    def __init__(self, yaw_deg: float) -> None:
        h = 0.5 * math.radians(yaw_deg)
        self.q = (math.cos(h), 0.0, 0.0, math.sin(h))
        self.q_inv = (self.q[0], 0.0, 0.0, -self.q[3])

    def pose_from_ur(self, pose: Sequence[float]) -> tuple[tuple, tuple]:
        """UR ``[x, y, z, rx, ry, rz]`` → project (pos, quat)."""
        x, y, z, rx, ry, rz = pose
        w, a, b, c = self.q
        return _qrot(w, a, b, c, x, y, z), _qmul(w, a, b, c, *_qexp(rx, ry, rz))

    def pose_to_ur(self, pos: Sequence[float], quat: Sequence[float]) -> list[float]:
        """Project (pos, quat) → UR ``[x, y, z, rx, ry, rz]`` (rotation vector with |r| ≤ π)."""
        w, a, b, c = self.q_inv
        return [*_qrot(w, a, b, c, *pos), *_qlog(*_qmul(w, a, b, c, *quat))]

    def wrench_from_ur(self, wrench: Sequence[float]) -> list[float]:
        """UR TCP wrench (base frame) → project base frame (same point, same sense)."""
        w, a, b, c = self.q
        return [*_qrot(w, a, b, c, *wrench[:3]), *_qrot(w, a, b, c, *wrench[3:6])]

    def wrench_to_ur(self, wrench: Sequence[float]) -> list[float]:
        """Project-frame wrench → UR base frame."""
        w, a, b, c = self.q_inv
        return [*_qrot(w, a, b, c, *wrench[:3]), *_qrot(w, a, b, c, *wrench[3:6])]


def action_pose(pos: Sequence[float], quat: Sequence[float]) -> list[float]:
    """Project (pos, quat) → the 6 ``tcp.*`` entries: position and rotvec relative to tool-down."""
    tw, tx, ty, tz = Q_TOOL_DOWN
    return [*pos, *_qlog(*_qmul(*quat, tw, -tx, -ty, -tz))]


class LoopStats:
    """Ring buffer of the control thread's periods (s) and compute times (s), plus overrun counts.

    An *overrun* is a tick that started later than one full period after its deadline, i.e. at least one
    deadline was skipped; ``missed`` counts the skipped deadlines."""

    def __init__(self, period_s: float, size: int = 10_000) -> None:
        self.period_s = float(period_s)
        self._periods = np.zeros(size)
        self._compute = np.zeros(size)
        self._n = 0
        self.overruns = 0
        self.missed = 0
        self.ticks = 0

    def add(self, period_s: float, compute_s: float) -> None:
        i = self._n % len(self._periods)
        self._periods[i] = period_s
        self._compute[i] = compute_s
        self._n += 1

    def summary(self) -> dict[str, float]:
        """p50/p99/max of the period and p99 of the compute time (ms) over the last ``size`` ticks."""
        n = min(self._n, len(self._periods))
        out = {"ticks": float(self.ticks), "overruns": float(self.overruns), "missed": float(self.missed)}
        if n == 0:
            return {**out, "period_p50_ms": math.nan, "period_p99_ms": math.nan, "period_max_ms": math.nan,
                    "compute_p99_ms": math.nan}  # fmt: skip
        p = self._periods[:n] * 1e3
        c = self._compute[:n] * 1e3
        return {
            **out,
            "period_p50_ms": float(np.percentile(p, 50)),
            "period_p99_ms": float(np.percentile(p, 99)),
            "period_max_ms": float(p.max()),
            "compute_p99_ms": float(np.percentile(c, 99)),
        }
