"""A stand-in for a UR5e controller behind ur_rtde, backed by the MuJoCo sim: tests of ``ccvla_ur5e``
without a robot.

:class:`StandInUR` is the "controller box": it owns a :class:`~lerobot_ccvla_sim.session.SimSession` of one
task (its scene, the F/T pipeline, the servo IK) and steps the physics in its own thread at ``frequency``
Hz of wall clock, servoing to the last ``servoL``/``servoJ`` target. It listens on a loopback TCP port
(:attr:`StandInUR.port`) so the robot's start-up probe finds it, and it is the robot's RTDE factory: its
``dashboard(ip)``, ``receive(ip, frequency)`` and ``control(ip, frequency)`` return client objects with
the subset of ur_rtde's ``DashboardClient``, ``RTDEReceiveInterface`` and ``RTDEControlInterface`` methods
the backend uses, with UR's units and frames:

* poses ``[x, y, z, rx, ry, rz]`` of the TCP in the **UR base frame** (m; absolute rotation vector, rad).
  The sim's base frame is UR's turned by −90° about z (same joint angles: sim +x = UR +y, verified with the
  UR5e DH parameters at the home pose), so the stand-in rotates by +90° (its own matrices, independent of
  the backend's conversion); the TCP is the sim's ``tcp`` site (a UR whose ``setTcp`` matches the sim tool);
* ``getActualTCPForce()``: external wrench on the TCP (environment on tool), UR base frame, N and N·m about
  the TCP, payload-compensated; it carries a constant sensor offset until ``zeroFtSensor()`` is called;
* ``getTimestamp()``: controller time (s), one physics step per tick.

Not modelled: servoL's lookahead filter and gain (the sim servo tracks each target directly), the payload's
effect on the reading, speed scaling, the real controller's timing.

Fault injection: :meth:`StandInUR.trigger_protective_stop`, :meth:`~StandInUR.trigger_emergency_stop`,
:meth:`~StandInUR.trigger_safeguard_stop` (the arm brakes, servo commands are refused), ``remote_control``
and ``robot_mode`` attributes, :meth:`~StandInUR.stall` (physics and RTDE data freeze; optionally every call
blocks), :meth:`~StandInUR.fail_next` (a method raises once) and :meth:`~StandInUR.push` (an external force
on the tool). :attr:`StandInUR.calls` counts every client call by name.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import mujoco
import numpy as np

from lerobot_ccvla_sim.ik import ArmKinematics
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import make_task

_R_UR_FROM_SIM = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # Rz(+90°)
_Q_UR_FROM_SIM = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
SENSOR_OFFSET = (3.0, -2.0, 5.0, 0.1, -0.05, 0.02)  # untared F/T offset (N, N·m) until zeroFtSensor()
LOOKAHEAD_RANGE = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)
_ZERO6 = (0.0,) * 6
NORMAL, PROTECTIVE_STOP, SAFEGUARD_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 5, 7


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _quat_from_rotvec(r: Sequence[float]) -> np.ndarray:
    q = np.empty(4)
    r = np.asarray(r, dtype=float)
    angle = float(np.linalg.norm(r))
    mujoco.mju_axisAngle2Quat(q, r / angle if angle > 0 else np.array([1.0, 0.0, 0.0]), angle)
    return q


def _rotvec_from_quat(q: np.ndarray) -> np.ndarray:
    r = np.empty(3)
    mujoco.mju_quat2Vel(r, q if q[0] >= 0 else -q, 1.0)
    return r


class StandInUR:
    """The simulated controller box; see the module docstring. ``task``: a task id of
    :mod:`lerobot_ccvla_sim.tasks` (default ``wb_base``, the whiteboard); ``seed``: its scene."""

    def __init__(self, task: str = "wb_base", seed: int = 0, frequency: float = 500.0) -> None:
        self.session = SimSession(make_task(task), SessionConfig(render=False))
        self.session.reset(np.random.default_rng(seed))
        self.sim = self.session.sim
        self.task = self.session.task
        self.dt = 1.0 / float(frequency)
        self._ik = ArmKinematics(self.sim.model, "tcp")
        self.lock = threading.RLock()
        self.calls: Counter[str] = Counter()
        self.remote_control = True
        self.robot_mode = 7  # RUNNING
        self.safety_mode = NORMAL
        self.script_running = False
        self.payload: tuple[float, list[float]] | None = None
        self.tcp_offset: list[float] | None = None
        self._offset = list(SENSOR_OFFSET)
        self._target: tuple | None = None  # ("pose", pos, quat, twist, fresh) | ("joints", q), sim frame
        self._hold_pending = False
        self._last_servo = 0.0
        self._watchdog_period: float | None = None
        self._last_kick = 0.0
        self._stall_until = 0.0
        self._block_calls = False
        self._fail: dict[str, BaseException] = {}
        self._push = np.zeros(6)
        self._time = 0.0
        self._publish()
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._halt = threading.Event()
        self._threads = [
            threading.Thread(target=self._serve, name="standin-accept", daemon=True),
            threading.Thread(target=self._physics, name="standin-physics", daemon=True),
        ]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ the factory (ur_rtde's constructors)
    def dashboard(self, ip: str) -> StandInDashboard:
        self._check_ip(ip)
        return StandInDashboard(self)

    def receive(self, ip: str, frequency: float) -> StandInReceive:
        self._check_ip(ip)
        return StandInReceive(self)

    def control(self, ip: str, frequency: float) -> StandInControl:
        self._check_ip(ip)
        if not self.remote_control:  # ur_rtde checks this too unless FLAG_DISABLE_REMOTE_CONTROL_CHECK
            raise RuntimeError("ur_rtde: Please enable remote control on the robot!")
        self.script_running = True
        self._target = None
        return StandInControl(self)

    @staticmethod
    def _check_ip(ip: str) -> None:
        if ip != "127.0.0.1":
            raise ValueError(f"the stand-in only answers on 127.0.0.1, got {ip!r}")

    # ------------------------------------------------------------------ fault injection and helpers
    def reset(self, seed: int = 0) -> None:
        """A fresh scene (``seed``) with the arm at the task's start, every fault and counter cleared, the
        untared sensor offset back: as after a reboot of the controller."""
        with self.lock:
            self.session.reset(np.random.default_rng(seed))
            self.calls.clear()
            self.remote_control, self.robot_mode, self.safety_mode = True, 7, NORMAL
            self.script_running = False
            self.payload = self.tcp_offset = None
            self._offset = list(SENSOR_OFFSET)
            self._target = None
            self._hold_pending = False
            self._watchdog_period = None
            self._stall_until, self._block_calls = 0.0, False
            self._fail.clear()
            self._push = np.zeros(6)
            self.sim.data.xfrc_applied[:] = 0.0
            self._publish()

    def trigger_protective_stop(self) -> None:
        self._safety_stop(PROTECTIVE_STOP)

    def trigger_emergency_stop(self) -> None:
        self._safety_stop(ROBOT_EMERGENCY_STOP)

    def trigger_safeguard_stop(self) -> None:
        self._safety_stop(SAFEGUARD_STOP)

    def _safety_stop(self, mode: int) -> None:
        with self.lock:
            self.safety_mode = mode
            self.script_running = False
            self._target = None
            self._hold_pending = True

    def stall(self, seconds: float, block_calls: bool = False) -> None:
        """Freeze the physics and the RTDE data for ``seconds``; with ``block_calls`` every client call also
        blocks until the stall ends (a saturated link)."""
        self._stall_until = time.monotonic() + seconds
        self._block_calls = block_calls

    def fail_next(self, method: str, exc: BaseException) -> None:
        """The next client call of ``method`` raises ``exc``."""
        self._fail[method] = exc

    def push(self, force_ur: Sequence[float], at_ur: Sequence[float] | None = None) -> None:
        """Apply a constant external force (N, UR base frame) on the tool at the point ``at_ur`` (m, UR base
        frame; default the TCP); ``push([0, 0, 0])`` removes it."""
        with self.lock:
            f = _R_UR_FROM_SIM.T @ np.asarray(force_ur, dtype=float)
            body = self.sim.model.body("palm").id
            com = self.sim.data.xipos[body]
            p = self.sim.tcp_pose()[0] if at_ur is None else _R_UR_FROM_SIM.T @ np.asarray(at_ur, dtype=float)
            self._push = np.concatenate([f, np.cross(p - com, f)])
            self.sim.data.xfrc_applied[body] = self._push

    @contextmanager
    def locked(self) -> Iterator[SimSession]:
        """Hold the physics (for reading the sim's privileged state consistently)."""
        with self.lock:
            yield self.session

    @property
    def sim_time(self) -> float:
        return self._time

    def wait_sim_time(self, seconds: float, wall_timeout: float | None = None) -> None:
        """Sleep until the physics advanced ``seconds`` of controller time (or the wall timeout passed)."""
        end = self._time + seconds
        limit = time.monotonic() + (wall_timeout if wall_timeout is not None else 10 * seconds + 5)
        while self._time < end and time.monotonic() < limit:
            time.sleep(0.005)

    def close(self) -> None:
        self._halt.set()
        self._server.close()
        for t in self._threads:
            t.join(2.0)
        self.session.close()

    def __enter__(self) -> StandInUR:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ client-call plumbing
    def _call(self, name: str) -> None:
        self.calls[name] += 1
        while self._block_calls and time.monotonic() < self._stall_until:
            time.sleep(0.001)
        exc = self._fail.pop(name, None)
        if exc is not None:
            raise exc

    def _serve(self) -> None:
        self._server.settimeout(0.1)
        while not self._halt.is_set():
            try:
                conn, _ = self._server.accept()
                conn.close()
            except (TimeoutError, OSError):
                continue

    # ------------------------------------------------------------------ physics
    def _physics(self) -> None:
        deadline = time.monotonic() + self.dt
        while not self._halt.is_set():
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            if now >= self._stall_until:
                with self.lock:
                    self._step(now)
            deadline += self.dt
            if now - deadline > 5 * self.dt:  # starved: slip instead of a burst of catch-up steps
                deadline = now + self.dt

    def _step(self, now: float) -> None:
        sim = self.sim
        if (
            self._watchdog_period is not None
            and self.script_running
            and now - self._last_kick > self._watchdog_period
        ):
            self.script_running = False  # ur_rtde's watchdog: the control script shuts down
            self._target = None
            self._hold_pending = True
        if self._hold_pending:
            sim.hold()
            self._hold_pending = False
        tgt = self._target
        if tgt is not None and tgt[0] == "pose":
            sim.servo(tgt[1], tgt[2], tgt[3] if tgt[4] else _ZERO6)
            if tgt[4]:  # the velocity feed-forward belongs to the first step after a new target only
                self._target = (*tgt[:4], False)
        elif tgt is not None:
            sim.command_joints(tgt[1])
        sim.step_once()
        self.task.on_control_step(sim, sim._ft.filtered)
        self._time += self.dt
        self._publish()

    def _publish(self) -> None:
        pos, quat = self.sim.tcp_pose()
        p = _R_UR_FROM_SIM @ pos
        r = _rotvec_from_quat(_quat_mul(_Q_UR_FROM_SIM, quat))
        w = self.sim.wrench()
        f = _R_UR_FROM_SIM @ w[:3]
        t = _R_UR_FROM_SIM @ w[3:]
        force = [float(v) + o for v, o in zip((*f, *t), self._offset, strict=True)]
        self.state = (self._time, [*p.tolist(), *r.tolist()], force, self.sim.arm_q().tolist())

    # ------------------------------------------------------------------ commands (called by the clients)
    def _ur_to_sim(self, pose: Sequence[float]) -> tuple[tuple, tuple]:
        pose = [float(v) for v in pose]
        if len(pose) != 6 or not all(map(math.isfinite, pose)):
            raise ValueError(f"a UR pose is [x, y, z, rx, ry, rz]; got {pose}")
        p = _R_UR_FROM_SIM.T @ np.array(pose[:3])
        q = _quat_mul(_Q_UR_FROM_SIM * np.array([1.0, -1.0, -1.0, -1.0]), _quat_from_rotvec(pose[3:]))
        return tuple(p.tolist()), tuple((q / np.linalg.norm(q)).tolist())

    def _servo(self, kind: str, value: Sequence[float], t: float, lookahead: float, gain: float) -> bool:
        if not (
            LOOKAHEAD_RANGE[0] <= lookahead <= LOOKAHEAD_RANGE[1] and GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]
        ):
            raise ValueError(f"servo lookahead_time {lookahead} / gain {gain} outside UR's ranges")
        if not t > 0:
            raise ValueError(f"servo time must be > 0, got {t}")
        with self.lock:
            if not self.script_running or self.safety_mode != NORMAL:
                return False
            if kind == "pose":
                pos, quat = self._ur_to_sim(value)
                prev = self._target
                now = time.monotonic()
                twist = _ZERO6
                if prev is not None and prev[0] == "pose":
                    span = max(now - self._last_servo, self.dt)
                    twist = (*((a - b) / span for a, b in zip(pos, prev[1], strict=True)), 0.0, 0.0, 0.0)
                self._last_servo = now
                self._target = ("pose", pos, quat, twist, True)
            else:
                self._target = ("joints", np.asarray(value, dtype=float))
            return True

    def _servo_stop(self) -> bool:
        with self.lock:
            self._target = None
            self._hold_pending = True
            return self.script_running

    def _ik_solve(self, pose: Sequence[float], qnear: Sequence[float]) -> list[float]:
        pos, quat = self._ur_to_sim(pose)
        q0 = np.asarray(qnear if qnear else self.state[3], dtype=float)
        try:
            return self._ik.solve(np.array(pos), np.array(quat), q0, iterations=20, tol=1e-7).tolist()
        except ValueError:
            return []


class _Client:
    def __init__(self, box: StandInUR) -> None:
        self._box = box
        self._connected = True

    def _use(self, name: str) -> StandInUR:
        self._box._call(name)
        if not self._connected:
            raise RuntimeError(f"{type(self).__name__}.{name}: not connected (call reconnect())")
        return self._box

    def isConnected(self) -> bool:
        return self._connected

    def disconnect(self) -> None:
        self._box._call("disconnect")
        self._connected = False


class StandInDashboard(_Client):
    """``dashboard_client.DashboardClient`` (already connected)."""

    def connect(self, timeout_ms: int = 2000) -> None:
        self._connected = True

    def isInRemoteControl(self) -> bool:
        return self._use("isInRemoteControl").remote_control

    def safetystatus(self) -> str:
        return f"Safetystatus: {self._use('safetystatus').safety_mode}"


class StandInReceive(_Client):
    """``rtde_receive.RTDEReceiveInterface``."""

    def getTimestamp(self) -> float:
        return self._use("getTimestamp").state[0]

    def getActualTCPPose(self) -> list[float]:
        return list(self._use("getActualTCPPose").state[1])

    def getActualTCPForce(self) -> list[float]:
        return list(self._use("getActualTCPForce").state[2])

    def getActualQ(self) -> list[float]:
        return list(self._use("getActualQ").state[3])

    def getSafetyMode(self) -> int:
        return self._use("getSafetyMode").safety_mode

    def getRobotMode(self) -> int:
        return self._use("getRobotMode").robot_mode

    def isProtectiveStopped(self) -> bool:
        return self._use("isProtectiveStopped").safety_mode == PROTECTIVE_STOP

    def isEmergencyStopped(self) -> bool:
        return self._use("isEmergencyStopped").safety_mode in (6, ROBOT_EMERGENCY_STOP)


class StandInControl(_Client):
    """``rtde_control.RTDEControlInterface``."""

    def servoL(
        self,
        pose: Sequence[float],
        speed: float,
        acceleration: float,
        time: float,
        lookahead_time: float,
        gain: float,
    ) -> bool:
        return self._use("servoL")._servo("pose", pose, time, lookahead_time, gain)

    def servoJ(
        self,
        q: Sequence[float],
        speed: float,
        acceleration: float,
        time: float,
        lookahead_time: float,
        gain: float,
    ) -> bool:
        return self._use("servoJ")._servo("joints", q, time, lookahead_time, gain)

    def servoStop(self, a: float = 10.0) -> bool:
        return self._use("servoStop")._servo_stop()

    def stopScript(self) -> None:
        box = self._use("stopScript")
        with box.lock:
            box.script_running = False
            box._target = None
            box._hold_pending = True

    def isProgramRunning(self) -> bool:
        return self._use("isProgramRunning").script_running

    def getInverseKinematics(
        self,
        x: Sequence[float],
        qnear: Sequence[float] = (),
        max_position_error: float = 1e-10,
        max_orientation_error: float = 1e-10,
    ) -> list[float]:
        """Joint angles (rad) for the UR pose ``x`` nearest ``qnear``; ``[]`` when there is no solution."""
        return self._use("getInverseKinematics")._ik_solve(x, qnear)

    def setTcp(self, tcp_offset: Sequence[float]) -> bool:
        self._use("setTcp").tcp_offset = [float(v) for v in tcp_offset]
        return True

    def getTCPOffset(self) -> list[float]:
        return list(self._use("getTCPOffset").tcp_offset or [0.0] * 6)

    def setPayload(self, mass: float, cog: Sequence[float]) -> bool:
        self._use("setPayload").payload = (float(mass), [float(v) for v in cog])
        return True

    def zeroFtSensor(self) -> bool:
        box = self._use("zeroFtSensor")
        with box.lock:
            box._offset = [0.0] * 6
            box.sim.tare()
            box._publish()
        return True

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        box = self._use("setWatchdog")
        box._watchdog_period = 1.0 / float(min_frequency)
        box._last_kick = time.monotonic()
        return True

    def kickWatchdog(self) -> bool:
        self._use("kickWatchdog")._last_kick = time.monotonic()
        return True

    def triggerProtectiveStop(self) -> bool:
        self._use("triggerProtectiveStop").trigger_protective_stop()
        return True
