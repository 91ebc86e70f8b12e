"""One simulated UR5e + one VG-ACC controller + one task: the 500 Hz loop every front end shares.

The gym env (``lerobot-eval``), the lerobot ``Robot`` (``lerobot-record``), the scripted experts and the
benchmarks all drive the arm through :class:`SimSession`, so demonstrations, evaluations and measurements obey
the same compliance law. Each :meth:`SimSession.apply_action` executes one 13-D action for exactly
``1/fps`` seconds of sim time: the trajectory layer interpolates from the current reference to the action,
the admittance turns the measured wrench into a compliant reference, the servo IK tracks it.

Time base: action k ends at exactly ``round((k+1)·500/fps)`` ticks after reset, so any integer fps keeps the
sim clock within one 2 ms tick of the dataset's timestamps ``k/fps`` with no drift (30 fps alternates
17/17/16-tick actions instead of 17 every time, which drifted by 2 %).

Randomness: :meth:`SimSession.reset` spawns three independent child streams from the episode's generator
(``Generator.spawn``, i.e. ``SeedSequence.spawn``): ``scene`` (the task's randomised layout), ``operator``
(for scripted experts and the scripted teleop, :attr:`SimSession.operator_rng`) and ``sensor`` (the F/T
noise, reseeded at every reset). The same seed reproduces all three; none is a function of another.

Observation vector (``agent_pos`` / ``observation.state``, see :mod:`lerobot_ccvla.schema`): TCP pose
(base frame, rotvec relative to tool-down), gripper width, the controller's filtered wrench, and the wrench
history as block means of the 500 Hz measured wrench over each history period, oldest first; with
``SessionConfig.tcp_history`` also the measured TCP position at the end of each of those blocks, oldest first
(the motion that goes with the force history: where a search has been, how far a press has travelled).

Faults. The controller is the safety layer (see ``lerobot_ccvla.control.vgacc``, "Faults"): it gets every F/T
reading as delivered, with its age, and holds its reference on a bad one. What the session *records* — the
wrench history, the task's force metrics and the peak force — never takes a non-finite or implausible reading
(beyond the controller's plausibility limit): such a sample is replaced by the last good one and counted
(``fault_counts["sanitised_samples"]``). :attr:`SimSession.fault` is the latest fault message of the episode,
:attr:`SimSession.fault_counts` the count per class; :meth:`SimSession.metrics` adds the non-zero counts as
``faults.<class>``. The session gives the controller the sim's workspace box (``SessionConfig.workspace``)
and a chunk timeout (``SessionConfig.chunk_timeout_s``) unless its config sets its own; every
:meth:`SimSession.apply_action` brings a new chunk, so the timeout only acts when the sim runs on
(:meth:`SimSession.run_for`) with no new action. F/T faults are injected with
:meth:`SimSession.inject_ft_fault` (this episode) or ``SessionConfig.ft_faults`` (every episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from lerobot_ccvla import schema
from lerobot_ccvla.control import VGACC, VGACCConfig
from lerobot_ccvla.control.rotations import quat_to_action_rotvec
from lerobot_ccvla_sim.ft_sensor import FTFault
from lerobot_ccvla_sim.sim_core import MujocoUR5e, SimConfig
from lerobot_ccvla_sim.tasks.base import Task


@dataclass
class SessionConfig:
    """Rates and sizes of one session (defaults = the DESIGN.md data contract)."""

    fps: int = schema.DEFAULT_FPS  # policy / dataset rate (Hz); one action lasts 1/fps s
    history_len: int = schema.DEFAULT_HISTORY_LEN  # h: number of wrench-history entries in the state
    history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S  # length of one history block mean (s)
    tcp_history: bool = False  # also put the TCP position at the end of each history block in the state
    render: bool = True  # render the cameras when an observation is requested
    log_profiles: bool = False  # keep 100 Hz force/stiffness profiles for plots and metrics
    sim: SimConfig = field(default_factory=SimConfig)  # the MuJoCo core
    controller: VGACCConfig = field(default_factory=VGACCConfig)  # VG-ACC
    # box (m, base frame) the controller clamps chunk targets into, unless controller.workspace is set:
    # "auto" = sim_workspace(sim.table_top_z); None = no box
    workspace: str | tuple | None = "auto"
    # s after the last chunk ended before the controller withdraws F_d, unless controller.chunk_timeout_s is
    # set; never reached while actions keep coming (each apply_action is a new chunk); None = never
    chunk_timeout_s: float | None = 0.5
    ft_faults: tuple = ()  # FTFault (or dicts of its fields) injected at every reset (fault studies)

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.fps > schema.CONTROL_HZ:
            raise ValueError(f"fps must be in (0, {schema.CONTROL_HZ}], got {self.fps}")
        if self.history_len < 1:
            raise ValueError(f"history_len must be >= 1, got {self.history_len}")
        if self.history_period_s <= 0:
            raise ValueError(f"history_period_s must be > 0, got {self.history_period_s}")
        if isinstance(self.workspace, str) and self.workspace != "auto":
            raise ValueError(f"workspace must be 'auto', None or (min xyz, max xyz), got {self.workspace!r}")
        if self.chunk_timeout_s is not None and not self.chunk_timeout_s > 0:
            raise ValueError(f"chunk_timeout_s must be > 0 s or None, got {self.chunk_timeout_s!r}")
        self.ft_faults = tuple(f if isinstance(f, FTFault) else FTFault(**f) for f in self.ft_faults)

    def controller_config(self) -> VGACCConfig:
        """``controller`` with the session's workspace box and chunk timeout filled in where it sets none."""
        ws = sim_workspace(self.sim.table_top_z) if self.workspace == "auto" else self.workspace
        changes = {}
        if self.controller.workspace is None and ws is not None:
            changes["workspace"] = ws
        if self.controller.chunk_timeout_s is None and self.chunk_timeout_s is not None:
            changes["chunk_timeout_s"] = self.chunk_timeout_s
        return replace(self.controller, **changes) if changes else self.controller


def sim_workspace(table_top_z: float = 0.0) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The sim's workspace box (min xyz, max xyz), m, base frame: the tool-down reach of the arm along the
    axes through the workspace centre (0.5, 0.13, 0.1) (x −0.68…0.88, y −0.74…0.74, z ≤ 0.58 m, measured with
    the sim's IK), limited to the half-space in front of the base where the tasks and cameras are and to 10 cm
    below the table top (a target pressed a few cm into a surface stays inside). The far corners of the box
    are beyond the reach; there the IK does its best, as before. Every task's start, object and target lies
    well inside (x 0.4–0.7, y −0.1–0.25, z −0.06–0.45)."""
    return ((0.15, -0.45, float(table_top_z) - 0.10), (0.85, 0.70, 0.55))


class SimSession:
    """Owns the sim, the controller and the task; see the module docstring."""

    def __init__(self, task: Task, config: SessionConfig | None = None) -> None:
        self.config = config or SessionConfig()
        self.task = task
        self.sim = MujocoUR5e(self.config.sim, scene_hook=task.build)
        task.bind(self.sim)
        self.controller = VGACC(self.config.controller_config())
        self.dt = self.sim.dt
        self._ticks_per_block = max(1, round(self.config.history_period_s / self.dt))
        self._ticks_per_s = round(1.0 / self.dt)
        self.state_names = schema.state_names(self.config.history_len, self.config.tcp_history)
        self._history = np.zeros((self.config.history_len, 6))
        self._tcp_history = np.zeros((self.config.history_len, 3))
        self._block_sum = [0.0] * 6
        self._block_n = 0
        self._output = None
        self._stepped = False
        self._last_age = 0.0
        self.operator_rng: np.random.Generator = np.random.default_rng(0)
        self.profiles: dict[str, list] = {}
        self._reset_stats()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, rng: np.random.Generator) -> None:
        """New randomised scene from ``rng``; arm at the task's start; controller and history cleared.

        ``rng`` is split into independent scene / operator / sensor streams (module docstring); the operator
        stream is :attr:`operator_rng`."""
        scene_rng, self.operator_rng, sensor_rng = spawn_streams(rng, 3)
        start = self.task.reset(self.sim, scene_rng)
        self.sim.reset(
            q_arm=start.arm_q,
            gripper_width=start.gripper_width,
            seed=int(sensor_rng.integers(0, 2**63 - 1)),
        )
        pos, quat = self.sim.tcp_pose()
        self.controller.reset(self.sim.time, pos, quat, self.sim.gripper_width())
        ft = self.sim._ft
        ft.clear_faults()
        for f in self.config.ft_faults:
            ft.add_fault(f)
        w = self.sim.wrench()
        self._history[:] = w
        self._tcp_history[:] = pos
        self._block_sum = [0.0] * 6
        self._block_n = 0
        self._last_wrench = w.tolist()
        self._sane_wrench = w.tolist()
        self._last_age = 0.0
        self._output = None
        self._stepped = False
        self._reset_stats()

    def inject_ft_fault(self, kind: str, start_s: float, duration_s: float, **params) -> FTFault:
        """Plan an F/T fault for this episode (``lerobot_ccvla_sim.ft_sensor.FTFault``: ``kind`` "nan",
        "inf", "spike", "freeze" or "noise" over ``[start_s, start_s + duration_s)`` s of sim time); a reset
        clears it."""
        return self.sim._ft.inject_fault(kind, start_s, duration_s, **params)

    def close(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------ stepping
    def apply_action(self, action: np.ndarray) -> None:
        """Execute one 13-D action (schema.ACTION_NAMES) for exactly ``1/fps`` s of sim time."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (schema.ACTION_DIM,):
            raise ValueError(
                f"action must have {schema.ACTION_DIM} entries {schema.ACTION_NAMES}; "
                f"got shape {np.shape(action)}"
            )
        period = 1.0 / self.config.fps
        end_tick = round((self.steps + 1) * self._ticks_per_s / self.config.fps)  # exact time base
        self.controller.fault_counts = self.fault_counts  # the episode's counts, whichever controller runs
        self.controller.set_chunk(a[None, :], self.sim.time, period)
        self._run_ticks(max(1, end_tick - self._action_tick))
        self._action_tick = end_tick
        self.steps += 1

    def run_for(self, duration: float) -> None:
        """Run the 500 Hz loop for ``duration`` seconds of sim time (whole ticks, by time, not by count)."""
        self._run_ticks(max(1, round(duration / self.dt)))

    def _run_ticks(self, n: int) -> None:
        """``n`` ticks of controller → servo IK → physics → F/T → task. Plain floats on purpose: this loop
        is the cost of every demonstration and evaluation (see ``benchmarks.wb_controller``)."""
        sim, ctrl, task = self.sim, self.controller, self.task
        ctrl.fault_counts = self.fault_counts
        advance, servo, ft = ctrl.advance, sim.servo, sim._ft
        mj_step, model = mujoco.mj_step, sim.model
        hist_every = self._ticks_per_block
        tcp_hist = self._tcp_history if self.config.tcp_history else None
        site_xpos, tcp_site = sim.data.site_xpos, sim._tcp
        log_every = max(1, round(0.01 / self.dt)) if self.config.log_profiles else 0
        dt = self.dt
        data = sim.data
        w = self._last_wrench
        age = self._last_age
        sane = self._sane_wrench  # the last reading fit to record (finite, plausible)
        flim, tlim = ctrl.config.sensor_fault_limits
        flim2, tlim2 = flim * flim, tlim * tlim
        n_bad = 0
        grip_cmd = None
        bs0, bs1, bs2, bs3, bs4, bs5 = self._block_sum
        block_n = self._block_n
        peak, peak_f = self.peak_force, self.max_filtered_force
        for _ in range(n):
            pos, quat, vel, omega, grip = advance(data.time + dt, w, age)
            servo(pos, quat, (*vel, *omega))
            if grip != grip_cmd:
                sim.command_gripper(grip)
                grip_cmd = grip
            # the physics step; servo() rewrites the whole arm command before every step, so the one-step
            # velocity feed-forward needs no reset here (MujocoUR5e.step_once does that for other callers)
            mj_step(model, data)
            ft.update()
            w = ft.filtered
            age = ft.age
            w0, w1, w2, w3, w4, w5 = w
            f2 = w0 * w0 + w1 * w1 + w2 * w2
            if f2 <= flim2 and w3 * w3 + w4 * w4 + w5 * w5 <= tlim2:  # NaN fails the comparisons
                sane = w
            else:  # record the last good reading instead (the controller reports the fault)
                n_bad += 1
                w0, w1, w2, w3, w4, w5 = sane
                f2 = w0 * w0 + w1 * w1 + w2 * w2
            task.on_control_step(sim, sane)
            bs0, bs1, bs2, bs3, bs4, bs5 = bs0 + w0, bs1 + w1, bs2 + w2, bs3 + w3, bs4 + w4, bs5 + w5
            block_n += 1
            if block_n >= hist_every:
                self._history[:-1] = self._history[1:]
                self._history[-1] = (bs0 / block_n, bs1 / block_n, bs2 / block_n, bs3 / block_n,
                                     bs4 / block_n, bs5 / block_n)  # fmt: skip
                bs0 = bs1 = bs2 = bs3 = bs4 = bs5 = 0.0
                block_n = 0
                if tcp_hist is not None:
                    tcp_hist[:-1] = tcp_hist[1:]
                    tcp_hist[-1] = site_xpos[tcp_site]
            if f2 > peak * peak:
                peak = math.sqrt(f2)
            fw = ctrl.filtered_wrench
            f2 = fw[0] * fw[0] + fw[1] * fw[1] + fw[2] * fw[2]
            if f2 > peak_f * peak_f:
                peak_f = math.sqrt(f2)
            self._tick += 1
            if log_every and self._tick % log_every == 0:
                self._log(ctrl.output(), sane)
        self._block_sum = [bs0, bs1, bs2, bs3, bs4, bs5]
        self._block_n = block_n
        self.peak_force, self.max_filtered_force = peak, peak_f
        self._last_wrench = w
        self._last_age = age
        self._sane_wrench = sane
        self._output = None
        self._stepped = True
        if n_bad:
            c = self.fault_counts
            c["sanitised_samples"] = c.get("sanitised_samples", 0) + n_bad
        if ctrl.fault is not None:
            self._note_fault()

    def _note_fault(self) -> None:
        f = self.controller.fault
        if f is not None:
            self.fault = f

    @property
    def fault_counts(self) -> dict[str, int]:
        """Faults of this episode by class (controller classes, plus ``sanitised_samples``: F/T readings the
        record took the last good value for), counted per control tick or per rejected/clamped chunk."""
        return self._fault_counts

    @property
    def last_output(self):
        """The controller's :class:`~lerobot_ccvla.control.ControlOutput` of the last tick (None before)."""
        if not self._stepped:
            return None
        if self._output is None:
            self._output = self.controller.output()
        return self._output

    # ------------------------------------------------------------------ observations
    def tcp_pose_vector(self) -> np.ndarray:
        """(6,) TCP pose: base-frame position (m) and rotvec relative to tool-down (rad)."""
        pos, quat = self.sim.tcp_pose()
        return np.concatenate([pos, quat_to_action_rotvec(quat)])

    def current_wrench(self) -> np.ndarray:
        """(6,) filtered measured wrench (schema convention)."""
        if not self._stepped:
            return np.asarray(self._last_wrench, dtype=float)
        return np.array(self.controller.filtered_wrench)

    def state_vector(self) -> np.ndarray:
        """(13 + 6h [+ 3h],) float32 ``observation.state`` in the order of :attr:`state_names`."""
        parts = [self.tcp_pose_vector(), [self.sim.gripper_width()], self.current_wrench()]
        parts.append(self._history.reshape(-1))
        if self.config.tcp_history:
            parts.append(self._tcp_history.reshape(-1))
        return np.concatenate(parts).astype(np.float32)

    def wrench_history(self) -> np.ndarray:
        """(h, 6) block-mean wrench history, oldest first."""
        return self._history.copy()

    def tcp_history(self) -> np.ndarray:
        """(h, 3) measured TCP position (m, base frame) at the end of each history block, oldest first
        (updated only with ``SessionConfig.tcp_history``; without it every
        entry stays at the reset position)."""
        return self._tcp_history.copy()

    def observation(self) -> dict:
        """``{"pixels": {"front", "wrist"}, "agent_pos"}`` as the gym env and the robot emit them."""
        obs = {"agent_pos": self.state_vector()}
        if self.config.render:
            self.task.sync_visuals(self.sim)
            obs["pixels"] = self.sim.render()
        return obs

    def hold_action(self) -> np.ndarray:
        """The 13-D action that holds the current measured pose with no feed-forward wrench."""
        return np.concatenate([self.tcp_pose_vector(), [self.sim.gripper_width()], np.zeros(6)])

    @property
    def protective_stop(self) -> bool:
        return bool(self.controller.protective_stop)

    # ------------------------------------------------------------------ metrics
    def _reset_stats(self) -> None:
        self.fault: str | None = None  # the latest fault message of this episode (controller's), or None
        self._fault_counts: dict[str, int] = {}
        self.controller.fault_counts = self._fault_counts
        self.steps = 0
        self._tick = 0
        self._action_tick = 0
        self.peak_force = 0.0
        self.max_filtered_force = 0.0
        self.profiles = {
            k: [] for k in ("t", "wrench", "wrench_filtered", "wrench_d", "stiffness", "tcp", "ref", "target")
        }

    def _log(self, out, w: np.ndarray) -> None:
        p = self.profiles
        p["t"].append(self.sim.time)
        p["wrench"].append(np.array(w))
        p["wrench_filtered"].append(np.array(self.controller.filtered_wrench))
        p["wrench_d"].append(np.array(out.wrench_d))
        p["stiffness"].append(np.array(out.stiffness))
        p["tcp"].append(self.sim.tcp_pose()[0])
        p["ref"].append(np.array(out.pos))
        p["target"].append(np.array(out.target_pos))

    @property
    def succeeded(self) -> bool:
        """The episode's success: the task's rule holds and no protective stop tripped."""
        return bool(self.task.is_success()) and not self.protective_stop

    def metrics(self) -> dict[str, float]:
        """Per-episode metrics: generic ones plus the task's own."""
        m = {
            "success": float(self.succeeded),
            "protective_stop": float(self.protective_stop),
            "peak_force": float(self.peak_force),
            "max_filtered_force": float(self.max_filtered_force),
            "episode_steps": float(self.steps),
        }
        m.update({f"faults.{k}": float(v) for k, v in sorted(self.fault_counts.items()) if v})
        m.update(self.task.metrics())
        return m


def spawn_streams(rng: np.random.Generator, n: int) -> list[np.random.Generator]:
    """``n`` independent child generators of ``rng`` (``Generator.spawn``; generators without a seed sequence
    fall back to children seeded from ``rng``'s own draws)."""
    try:
        return rng.spawn(n)
    except (TypeError, ValueError, AttributeError):
        return [np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, size=n)]


def action_from_pose(
    pos: np.ndarray, quat: np.ndarray, gripper: float, wrench: np.ndarray | None = None
) -> np.ndarray:
    """Pack a base-frame pose (pos, wxyz quat), gripper width and desired wrench into a 13-D action."""
    w = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float)
    return np.concatenate([np.asarray(pos, dtype=float), quat_to_action_rotvec(quat), [gripper], w])
