"""The 500 Hz control thread of ``ccvla_ur5e``: read the robot, run VG-ACC, stream the reference.

One tick (``frequency`` Hz, absolute deadlines on ``time.monotonic``, so the rate never drifts):

1. read the RTDE state: timestamp, TCP pose, TCP wrench (or the external F/T reader), safety mode;
2. convert to the project frame (:class:`~.ur_interface.BaseFrame`);
3. take the action the main thread posted, if any (``set_chunk``: reached ``1/fps`` s later), or the
   watchdog's hold;
4. ``VGACC.advance`` → compliant reference; clamp it to the workspace box; stream it with ``servoL`` (pose)
   or ``servoJ`` (joints from the robot's ``getInverseKinematics``, one controller round trip per tick);
5. accumulate the 500 Hz wrench into the history block means (and, with ``tcp_history``, keep the measured
   TCP position at each block's end); publish a snapshot for the main thread.

The controller time is ``k / frequency`` with ``k`` the deadline index: after an overrun (a tick started a
full period late, its deadlines skipped) the trajectory jumps to the wall-clock time while the admittance
integrates one step; :class:`~.ur_interface.LoopStats` counts both.

Faults. VG-ACC's protective stop (``force_limit_n`` on the filtered |F|) is handled by VG-ACC itself: back
off along the contact normal, hold, ignore actions, latched until :meth:`ControlLoop.clear_stop`. A robot-
side fault — UR protective / emergency / safeguard stop, RTDE state older than ``stale_s``, servo commands
rejected for ``stale_s`` or no IK solution — latches :attr:`ControlLoop.fault`: streaming stops, one
``servoStop`` is sent, the state keeps being read (observations stay valid), reconnecting clears it. An
exception in the tick (e.g. the connection dropped) ends the thread after a best-effort ``servoStop``;
:attr:`ControlLoop.error` holds it and the robot raises it on its next call.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np

from lerobot_ccvla.control import VGACC, VGACCConfig

from .ur_interface import MOTION_SAFETY_MODES, BaseFrame, LoopStats, action_pose, safety_reason

logger = logging.getLogger(__name__)


class ControlLoop:
    """The control thread; see the module docstring. All poses in the project base frame."""

    def __init__(
        self,
        *,
        control: Any,
        receive: Any,
        frame: BaseFrame,
        controller_config: VGACCConfig,
        frequency: float,
        fps: int,
        history_len: int,
        history_period_s: float,
        tcp_history: bool = False,
        servo: str = "servoL",
        lookahead_time: float = 0.1,
        gain: float = 300.0,
        watchdog_s: float = 0.5,
        stale_s: float = 0.1,
        workspace: list[float] | None = None,
        kick_watchdog: bool = True,
        servo_stop_decel: float = 10.0,
        ft_reader: Any = None,
        gripper_width: float = 0.0,
    ) -> None:
        self.control, self.receive, self.frame, self.ft = control, receive, frame, ft_reader
        self.period = 1.0 / float(frequency)
        self.fps = int(fps)
        self.main = VGACC(controller_config)
        self.active = self.main
        self.servo_j = servo == "servoJ"
        self.lookahead, self.gain = float(lookahead_time), float(gain)
        self.watchdog_s, self.stale_s = float(watchdog_s), float(stale_s)
        self.box = None if workspace is None else (tuple(workspace[:3]), tuple(workspace[3:]))
        self.kick = kick_watchdog
        self.servo_stop_decel = float(servo_stop_decel)
        self.stats = LoopStats(self.period)
        self.fault: str | None = None  # latched robot-side fault (reason)
        self.error: BaseException | None = None  # the exception that ended the thread
        self.watchdog_trips = 0
        self.holding = False  # the watchdog is holding the pose
        self.stop_requested = False
        self.gripper_cmd = float(gripper_width)
        self._hist_every = max(1, round(history_period_s / self.period))
        self._history = np.zeros((history_len, 6))
        self._tcp_history = np.zeros((history_len, 3)) if tcp_history else None
        self._lock = threading.Lock()
        self._pending: list[tuple] = []  # posted by the main thread, taken in order by the next tick
        self._last_action: float | None = None  # monotonic time of the last posted action
        self._halt = threading.Event()
        self._ticked = threading.Event()
        self._thread: threading.Thread | None = None
        self.snapshot: dict[str, Any] = {}

    # ------------------------------------------------------------------ main-thread API
    def start(self, timeout_s: float = 2.0) -> None:
        """Reset VG-ACC at the measured pose and start the thread; waits for its first tick."""
        pose = self.receive.getActualTCPPose()
        pos, quat = self.frame.pose_from_ur(pose)
        w = self.frame.wrench_from_ur(self._wrench(pose))
        self._t = 0.0
        self._ref = pos
        self.main.reset(0.0, pos, quat, self.gripper_cmd)
        self._history[:] = w
        if self._tcp_history is not None:
            self._tcp_history[:] = pos
        self._block = [0.0] * 6
        self._block_n = 0
        self._last_ts = self.receive.getTimestamp()
        self._fresh = time.monotonic()
        self._rejected = 0
        self._q_near = list(self.receive.getActualQ()) if self.servo_j else None
        self._publish(pos, quat, w)
        self._thread = threading.Thread(target=self._run, name="ccvla_ur5e-500Hz", daemon=True)
        self._thread.start()
        if not self._ticked.wait(timeout_s) and self.error is None:
            raise TimeoutError(f"the control thread did not tick within {timeout_s} s")
        if self.error is not None:
            raise self.error

    def post_action(self, action: np.ndarray) -> None:
        """Execute a 13-D action (project frame) through the main VG-ACC: reached 1/fps s from now."""
        with self._lock:
            self._pending.append(("main", np.asarray(action, dtype=float), None))
            self._last_action = time.monotonic()

    def post_shared(self, action: np.ndarray, controller: VGACC) -> None:
        """Servo toward the operator pose in ``action`` through ``controller`` (the shared teleop's)."""
        with self._lock:
            self._pending.append(("shared", np.asarray(action, dtype=float), controller))
            self._last_action = time.monotonic()

    def clear_stop(self) -> None:
        """Clear VG-ACC's latched protective stop: the active controller restarts at the measured pose."""
        with self._lock:
            self._pending.append(("clear", None, None))

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 2.0) -> bool:
        """Stop the thread and join it; True when it has ended."""
        self._halt.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        return not self.alive

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        period = self.period
        t0 = time.monotonic()
        k = 0
        deadline = t0 + period
        last = None
        try:
            while not self._halt.is_set():
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                start = time.monotonic()
                k += 1
                late = start - deadline
                if late >= period:  # a whole period late: skip the missed deadlines
                    skipped = int(late / period)
                    k += skipped
                    deadline += skipped * period
                    self.stats.overruns += 1
                    self.stats.missed += skipped
                self._tick(k * period, start)
                self.stats.ticks += 1
                if last is not None:
                    self.stats.add(start - last, time.monotonic() - start)
                last = start
                self._ticked.set()
                deadline += period
        except BaseException as e:  # reported to the main thread, never swallowed
            self.error = e
            logger.error("ccvla_ur5e: the control thread stopped: %r", e)
            self._servo_stop()
            self._ticked.set()

    def _wrench(self, pose_ur) -> list[float]:
        if self.ft is not None:
            return [float(v) for v in self.ft.read(pose_ur)]
        return self.receive.getActualTCPForce()

    def _tick(self, t: float, now: float) -> None:
        r = self.receive
        ts = r.getTimestamp()
        pose_ur = r.getActualTCPPose()
        w_ur = self._wrench(pose_ur)
        mode = r.getSafetyMode()
        pos, quat = self.frame.pose_from_ur(pose_ur)
        w = self.frame.wrench_from_ur(w_ur)
        if ts != self._last_ts:
            self._last_ts, self._fresh = ts, now
        elif self.fault is None and now - self._fresh > self.stale_s:
            self._set_fault(
                f"the robot's RTDE state stopped updating for {now - self._fresh:.3f} s (> stale_s = "
                f"{self.stale_s:g} s): network stall or controller overload"
            )
        if self.fault is None and mode not in MOTION_SAFETY_MODES:
            self._set_fault(safety_reason(mode, r.isProtectiveStopped(), r.isEmergencyStopped()))
        with self._lock:
            pending, self._pending = self._pending, []
            last_action = self._last_action
        ctrl = self.active
        for item in pending:
            ctrl = self._take(item, pos, quat)
        quiet = last_action is not None and now - last_action > self.watchdog_s
        if quiet and not pending and not self.holding:
            self.holding = True
            self.watchdog_trips += 1
            hold = [*action_pose(pos, quat), self.gripper_cmd, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ctrl.set_chunk([hold], self._t, 1.0 / self.fps)
            logger.warning(
                "ccvla_ur5e: WATCHDOG: no action for %.2f s (watchdog_s = %g s); holding the measured pose "
                "with no feed-forward force until the next action",
                now - last_action,
                self.watchdog_s,
            )
        if self.fault is None:
            p, q, _, _, _ = ctrl.advance(t, w)
            self._t = t
            self._ref = p
            if self.box is not None:
                lo, hi = self.box
                p = tuple(min(max(v, a), b) for v, a, b in zip(p, lo, hi, strict=True))
            self._command(p, q)
        else:
            ctrl.wrench_filter.step(w)  # the observation's filtered wrench stays live while stopped
        if self.kick:
            self.control.kickWatchdog()
        b = self._block
        for i in range(6):
            b[i] += w[i]
        self._block_n += 1
        if self._block_n >= self._hist_every:
            self._history[:-1] = self._history[1:]
            self._history[-1] = [v / self._block_n for v in b]
            if self._tcp_history is not None:
                self._tcp_history[:-1] = self._tcp_history[1:]
                self._tcp_history[-1] = pos
            self._block = [0.0] * 6
            self._block_n = 0
        self._publish(pos, quat, w)

    def _take(self, pending: tuple, pos, quat) -> VGACC:
        kind, action, shared = pending
        if kind == "clear":
            self.active.reset(self._t, pos, quat, self.gripper_cmd)
            return self.active
        ctrl = self.main if kind == "main" else shared
        if ctrl is not self.active:
            if self.active.protective_stop:  # a latched stop survives a change of controller
                return self.active
            ctrl.reset(self._t, pos, quat, self.gripper_cmd)
            self.active = ctrl
        self.holding = False
        self.gripper_cmd = float(action[6])
        if self.box is not None:
            action = action.copy()
            action[:3] = np.clip(action[:3], self.box[0], self.box[1])
        ctrl.set_chunk(action[None, :], self._t, 1.0 / self.fps)
        return ctrl

    def _command(self, p, q) -> None:
        pose = self.frame.pose_to_ur(p, q)
        c = self.control
        if self.servo_j:
            joints = c.getInverseKinematics(pose, self._q_near)
            if not joints or not all(map(math.isfinite, joints)):
                self._set_fault(f"the robot's IK found no solution for the reference {pose} (out of reach?)")
                return
            self._q_near = list(joints)
            ok = c.servoJ(self._q_near, 0.0, 0.0, self.period, self.lookahead, self.gain)
        else:
            ok = c.servoL(pose, 0.0, 0.0, self.period, self.lookahead, self.gain)
        if ok is False:
            self._rejected += 1
            if self._rejected * self.period > self.stale_s:
                self._set_fault(
                    f"the robot rejected {self._rejected} servo commands in a row (is the control script "
                    "running? check the pendant's log)"
                )
        else:
            self._rejected = 0

    def _set_fault(self, reason: str) -> None:
        self.fault = reason
        logger.warning("ccvla_ur5e: ROBOT STOP: %s; streaming stopped, servoStop sent", reason)
        self._servo_stop()

    def _servo_stop(self) -> None:
        try:
            self.control.servoStop(self.servo_stop_decel)
            self.stop_requested = True
        except Exception as e:  # the robot may already be gone; keep shutting down
            logger.warning("ccvla_ur5e: servoStop failed: %r", e)

    def _publish(self, pos, quat, w) -> None:
        c = self.active
        self.snapshot = {
            "t": self._t,
            "ref": self._ref,
            "pos": pos,
            "quat": quat,
            "wrench_raw": w,
            "wrench": list(c.filtered_wrench),
            "history": self._history.copy() if self._block_n == 0 else self.snapshot.get("history"),
            "tcp_history": None
            if self._tcp_history is None
            else (self._tcp_history.copy() if self._block_n == 0 else self.snapshot.get("tcp_history")),
            "protective_stop": c.protective_stop,
            "stop_reason": c.stop.reason,
            "fault": self.fault,
        }
