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
history as block means of the 500 Hz measured wrench over each history period, oldest first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from lerobot_ccvla import schema
from lerobot_ccvla.control import VGACC, VGACCConfig
from lerobot_ccvla.control.rotations import quat_to_action_rotvec
from lerobot_ccvla_sim.sim_core import SimConfig, UR5eSim
from lerobot_ccvla_sim.tasks.base import Task


@dataclass
class SessionConfig:
    """Rates and sizes of one session (defaults = the DESIGN.md data contract)."""

    fps: int = schema.DEFAULT_FPS  # policy / dataset rate (Hz); one action lasts 1/fps s
    history_len: int = schema.DEFAULT_HISTORY_LEN  # h: number of wrench-history entries in the state
    history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S  # length of one history block mean (s)
    render: bool = True  # render the cameras when an observation is requested
    log_profiles: bool = False  # keep 100 Hz force/stiffness profiles for plots and metrics
    sim: SimConfig = field(default_factory=SimConfig)  # the MuJoCo core
    controller: VGACCConfig = field(default_factory=VGACCConfig)  # VG-ACC

    def __post_init__(self) -> None:
        if self.fps <= 0 or self.fps > schema.CONTROL_HZ:
            raise ValueError(f"fps must be in (0, {schema.CONTROL_HZ}], got {self.fps}")
        if self.history_len < 1:
            raise ValueError(f"history_len must be >= 1, got {self.history_len}")
        if self.history_period_s <= 0:
            raise ValueError(f"history_period_s must be > 0, got {self.history_period_s}")


class SimSession:
    """Owns the sim, the controller and the task; see the module docstring."""

    def __init__(self, task: Task, config: SessionConfig | None = None) -> None:
        self.config = config or SessionConfig()
        self.task = task
        self.sim = UR5eSim(self.config.sim, scene_hook=task.build)
        task.bind(self.sim)
        self.controller = VGACC(self.config.controller)
        self.dt = self.sim.dt
        self._ticks_per_block = max(1, round(self.config.history_period_s / self.dt))
        self._ticks_per_s = round(1.0 / self.dt)
        self.state_names = schema.state_names(self.config.history_len)
        self._history = np.zeros((self.config.history_len, 6))
        self._block_sum = [0.0] * 6
        self._block_n = 0
        self._output = None
        self._stepped = False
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
        w = self.sim.wrench()
        self._history[:] = w
        self._block_sum = [0.0] * 6
        self._block_n = 0
        self._last_wrench = w.tolist()
        self._output = None
        self._stepped = False
        self._reset_stats()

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
        advance, servo, ft = ctrl.advance, sim.servo, sim._ft
        mj_step, model = mujoco.mj_step, sim.model
        hist_every = self._ticks_per_block
        log_every = max(1, round(0.01 / self.dt)) if self.config.log_profiles else 0
        dt = self.dt
        data = sim.data
        w = self._last_wrench
        grip_cmd = None
        bs0, bs1, bs2, bs3, bs4, bs5 = self._block_sum
        block_n = self._block_n
        peak, peak_f = self.peak_force, self.max_filtered_force
        for _ in range(n):
            pos, quat, vel, omega, grip = advance(data.time + dt, w)
            servo(pos, quat, (*vel, *omega))
            if grip != grip_cmd:
                sim.command_gripper(grip)
                grip_cmd = grip
            # the physics step; servo() rewrites the whole arm command before every step, so the one-step
            # velocity feed-forward needs no reset here (UR5eSim.step_once does that for other callers)
            mj_step(model, data)
            ft.update()
            w = ft.filtered
            task.on_control_step(sim, w)
            w0, w1, w2, w3, w4, w5 = w
            bs0, bs1, bs2, bs3, bs4, bs5 = bs0 + w0, bs1 + w1, bs2 + w2, bs3 + w3, bs4 + w4, bs5 + w5
            block_n += 1
            if block_n >= hist_every:
                self._history[:-1] = self._history[1:]
                self._history[-1] = (bs0 / block_n, bs1 / block_n, bs2 / block_n, bs3 / block_n,
                                     bs4 / block_n, bs5 / block_n)  # fmt: skip
                bs0 = bs1 = bs2 = bs3 = bs4 = bs5 = 0.0
                block_n = 0
            f2 = w0 * w0 + w1 * w1 + w2 * w2
            if f2 > peak * peak:
                peak = math.sqrt(f2)
            fw = ctrl.filtered_wrench
            f2 = fw[0] * fw[0] + fw[1] * fw[1] + fw[2] * fw[2]
            if f2 > peak_f * peak_f:
                peak_f = math.sqrt(f2)
            self._tick += 1
            if log_every and self._tick % log_every == 0:
                self._log(ctrl.output(), w)
        self._block_sum = [bs0, bs1, bs2, bs3, bs4, bs5]
        self._block_n = block_n
        self.peak_force, self.max_filtered_force = peak, peak_f
        self._last_wrench = w
        self._output = None
        self._stepped = True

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
        """(13 + 6h,) float32 ``observation.state`` in the order of :attr:`state_names`."""
        return np.concatenate(
            [
                self.tcp_pose_vector(),
                [self.sim.gripper_width()],
                self.current_wrench(),
                self._history.reshape(-1),
            ]
        ).astype(np.float32)

    def wrench_history(self) -> np.ndarray:
        """(h, 6) block-mean wrench history, oldest first."""
        return self._history.copy()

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
        self.steps = 0
        self._tick = 0
        self._action_tick = 0
        self.peak_force = 0.0
        self.max_filtered_force = 0.0
        self.profiles = {k: [] for k in ("t", "wrench", "wrench_d", "stiffness", "tcp", "ref", "target")}

    def _log(self, out, w: np.ndarray) -> None:
        p = self.profiles
        p["t"].append(self.sim.time)
        p["wrench"].append(np.array(w))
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
