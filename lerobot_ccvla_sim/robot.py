"""``--robot.type=ccvla_ur5e_sim``: the simulated UR5e + F/T + VG-ACC as a lerobot ``Robot``.

The robot wraps the same :class:`~lerobot_ccvla_sim.session.SimSession` as the gym env: MuJoCo at 500 Hz, the
servoJ-style IK, the F/T pipeline and VG-ACC. Features follow :mod:`lerobot_ccvla.schema`:

* ``observation_features``: one ``float`` per name of ``schema.state_names(h)`` (TCP pose in the base frame
  with the orientation as a rotation vector relative to tool-down, gripper width, filtered wrench, the
  block-mean wrench history, oldest first), then ``"front"``/``"wrist"`` → ``(H, W, 3)``. lerobot packs
  the floats into ``observation.state`` (names kept in this order), the images into
  ``observation.images.{front,wrist}``.
* ``action_features``: one ``float`` per ``schema.ACTION_NAMES`` (target TCP pose, gripper width, desired
  contact wrench F_d, N / N·m, environment on tool: pressing down with 40 N is ``wrench.fz = +40``).

Time: every record-loop tick advances exactly ``1/fps`` s of sim time, whatever the wall clock does (a slow
loop records fewer frames, never a distorted time base). A plain :meth:`CCVLAUR5eSim.send_action`
(lerobot-replay, a policy) executes the action through VG-ACC for ``1/fps``. Under the shared teleoperator
(``--teleop.type=ccvla_shared_teleop``) the tick is executed inside the teleop's ``get_action`` through the
compensated admittance (:meth:`CCVLAUR5eSim.execute_shared`), because lerobot records the *teleop's* action
and the paper's label (the robot's actual pose and the contact wrench it produced) only exists after the
motion; the ``send_action`` of that same tick then commits without advancing again.

Episodes. lerobot-record gives a robot no episode signal, so the robot detects the phases itself
(``episode_signal``):

* ``"auto"`` (default): when the call comes from lerobot-record's ``record_loop``, its arguments tell the
  phase exactly — a loop with a dataset is an episode, one without is the reset phase — plus the dataset's
  episode index (so ``--resume`` and re-recorded episodes get the right scene). Outside lerobot-record
  (lerobot-replay, lerobot-teleoperate, Python) the scene is never reset automatically.
* ``"clock"``: mirror lerobot-record's wall clock with ``episode_time_s``/``reset_time_s`` (set them to the
  dataset's values). Limit: keyboard events (→ exit early, ← re-record) desynchronise it.
* ``"none"``: one scene from connect on (reset it from Python with :meth:`CCVLAUR5eSim.reset_scene`).

At the start of a reset phase the robot loads a fresh randomised scene (seeded by ``(seed, episode_index)``)
and *holds* the task's start pose for the rest of the phase, whatever the teleop sends, so every episode
starts at a settled start state; "auto" re-resets at the episode start only if the index differs (re-record,
resume). Limits of "auto": it inspects lerobot 0.6.1's ``record_loop`` frame (``dataset``, ``fps``,
``display_data``, ``start_episode_t``); if a future lerobot renames those, it finds no loop and behaves
like outside lerobot-record (one scene) — use ``"clock"`` then. Replaying episode k needs
``--robot.episode_index=k`` (same scene seed).

Protective stop (75 N filtered): logged once per episode with the controller's reason; the robot holds its
pose, observations stay valid, the stop clears at the next scene reset. Other faults (F/T sensor faults, a
NaN action, a target outside the workspace box; see :mod:`lerobot_ccvla_sim.session`) are logged once per
class and scene with their reason (:attr:`CCVLAUR5eSim.fault`); the observation never carries NaN/Inf.
Recording faults (lerobot-record only). Before lerobot-record creates or resumes the dataset, the robot's
constructor checks ``--dataset.root`` (:mod:`lerobot_ccvla_sim.record_context`): a root that cannot be
created or written, less free disk space than the requested episodes need, and ``--resume=true`` on a
dataset left unfinished by a killed lerobot-record (a resume would silently write a dataset that no longer
loads) each raise one error that names the path and the fix. During recording, every saved episode is
closed on disk (``durable_episodes``: lerobot 0.6.1 alone writes the episode index and the parquet footers
only when recording ends, so a SIGKILL would lose the whole session); after a SIGKILL mid-episode the
finished episodes load and ``--resume=true`` continues. SIGTERM and SIGHUP stop
lerobot-record through its own quit flags (finished episodes are saved, an unfinished one is discarded, the
dataset is finalized and it exits 0) instead of killing it without saving anything.
``--display_data=true`` also logs,
besides lerobot's own state/action scalars and images, ``ccvla/force/{measured,desired,operator}_f{x,y,z}``,
``ccvla/stiffness/k{x,y,z}`` and ``ccvla/protective_stop`` to Rerun (headless: ``rerun --serve-grpc`` and
``--display_ip=127.0.0.1 --display_port=9876``).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

from lerobot_ccvla import schema
from lerobot_ccvla.control.vgacc import CONTROLLER_MODES
from lerobot_ccvla_sim.record_context import (
    _record_call_locals,
    _record_loop_locals,
    make_episodes_durable,
    preflight_recording,
)

if TYPE_CHECKING:
    from lerobot_ccvla.control import VGACC, VGACCConfig
    from lerobot_ccvla_sim.session import SimSession

logger = logging.getLogger(__name__)

EPISODE_SIGNALS = ("auto", "clock", "none")
_ROBOTS: dict[str, CCVLAUR5eSim] = {}  # the in-process channel: connected robots by channel name


def connected_robot(channel: str = "default") -> CCVLAUR5eSim | None:
    """The connected ``ccvla_ur5e_sim`` robot of this process on ``channel`` (None when there is none)."""
    return _ROBOTS.get(channel)


@RobotConfig.register_subclass("ccvla_ur5e_sim")
@dataclass
class CCVLAUR5eSimConfig(RobotConfig):
    """Simulated UR5e (MuJoCo, 500 Hz, VG-ACC inside) for one CC-VLA task condition."""

    task: str = "wb_base"  # task condition: wb_base, wb_ood, pb_base, pb_ood, pi_base, pi_pro, ow_base
    fps: int = schema.DEFAULT_FPS  # action rate (Hz) = --dataset.fps; one tick = 1/fps s of sim time
    image_size: int = 96  # square camera images (pixels) of observation.images.{front,wrist}
    history_len: int = schema.DEFAULT_HISTORY_LEN  # h: wrench-history entries in observation.state
    history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S  # one history block mean (s)
    tcp_history: bool = False  # also record tcp_history.{k}.{x,y,z}: the TCP position at each block's end (m)
    controller_mode: str = (
        "variable"  # VG-ACC mode of plain actions: variable, fixed_low, fixed_high, position
    )
    ft_noise_std: float = 0.0  # Gaussian F/T force noise std (N)
    physics_variation: str = "none"  # hidden per-episode physics: "none" (today's) or "hidden" (see README)
    seed: int = 0  # base seed; episode k's scene is drawn from default_rng([seed, k])
    episode_index: int = 0  # scene index at connect (set it to the replayed episode for lerobot-replay)
    episode_signal: str = "auto"  # how episodes are detected: auto (lerobot-record's loop), clock, none
    episode_time_s: float = 60.0  # "clock" signal only: = --dataset.episode_time_s (wall s)
    reset_time_s: float = 60.0  # "clock" signal only: = --dataset.reset_time_s (wall s)
    hold_during_reset: bool = True  # hold the fresh scene's start pose during the reset phase
    channel: str = "default"  # in-process channel name shared with the ccvla_shared_teleop teleoperator
    display_extras: bool | None = None  # force/stiffness to Rerun (None: with --display_data)
    durable_episodes: bool = True  # lerobot-record: close each saved episode's files (a SIGKILL keeps them)

    def __post_init__(self) -> None:
        super().__post_init__()
        from lerobot_ccvla_sim.tasks import canonical_task_id

        self.task = canonical_task_id(self.task)
        bad = []
        if not (isinstance(self.fps, int) and 0 < self.fps <= schema.CONTROL_HZ):
            bad.append(f"fps={self.fps!r} must be an int in (0, {schema.CONTROL_HZ}]")
        if not (isinstance(self.image_size, int) and self.image_size >= 16):
            bad.append(f"image_size={self.image_size!r} must be an int >= 16")
        if self.history_len < 1 or self.history_period_s <= 0:
            bad.append(
                f"need history_len={self.history_len} >= 1 and history_period_s={self.history_period_s} > 0"
            )
        if self.controller_mode not in CONTROLLER_MODES:
            bad.append(f"controller_mode={self.controller_mode!r} not in {CONTROLLER_MODES}")
        if self.episode_signal not in EPISODE_SIGNALS:
            bad.append(f"episode_signal={self.episode_signal!r} not in {EPISODE_SIGNALS}")
        if self.episode_time_s <= 0 or self.reset_time_s < 0:
            bad.append(
                f"need episode_time_s={self.episode_time_s} > 0 and reset_time_s={self.reset_time_s} >= 0"
            )
        from lerobot_ccvla_sim.tasks.base import PHYSICS_VARIATIONS

        if self.physics_variation not in PHYSICS_VARIATIONS:
            bad.append(f"physics_variation={self.physics_variation!r} not in {PHYSICS_VARIATIONS}")
        if self.ft_noise_std < 0 or self.episode_index < 0:
            bad.append(f"need ft_noise_std={self.ft_noise_std} and episode_index={self.episode_index} >= 0")
        if bad:
            raise ValueError("invalid CCVLAUR5eSimConfig: " + "; ".join(bad))


@dataclass(frozen=True)
class SimCamera:
    """Descriptor of one rendered sim camera (lerobot-record sizes its image writers by
    ``len(robot.cameras)``)."""

    name: str
    height: int
    width: int
    fps: int


class CCVLAUR5eSim(Robot):
    """The lerobot ``Robot`` over :class:`SimSession`; see the module docstring."""

    config_class = CCVLAUR5eSimConfig
    name = "ccvla_ur5e_sim"

    def __init__(self, config: CCVLAUR5eSimConfig) -> None:
        super().__init__(config)
        self.config = config
        self.state_names = schema.state_names(config.history_len, config.tcp_history)
        s = config.image_size
        self.cameras = {cam: SimCamera(cam, s, s, config.fps) for cam in schema.CAMERA_NAMES}
        self.session: SimSession | None = None
        self.phase = "episode"  # "episode" | "reset" (lerobot-record's reset phase)
        self.episode_index = config.episode_index  # index of the episode being recorded
        self.scene_index = config.episode_index  # index whose seed drew the current scene
        self.episode_serial = 0  # +1 at every episode start; the teleop restarts its operator on a change
        self.tick = 0  # +1 at every get_observation
        self._executed_tick: int | None = None
        self._loop_id: float | None = None
        self._phase_t0: float | None = None
        self._fps_checked = False
        self._display = False
        self._stop_logged = False
        self._faults_logged: set[str] = set()
        self.operator_wrench = np.zeros(
            6
        )  # K_adm (x − x_h): contact force the operator's spring asks for (N)
        self._shared_cfg: VGACCConfig | None = None
        self._shared_ctrl: VGACC | None = None
        self._old_handlers: dict[int, Any] = {}
        self._terminating = False
        record = _record_call_locals()
        if record is not None:  # lerobot-record: before it creates or resumes the dataset
            preflight_recording(record["cfg"], config)

    # ------------------------------------------------------------------ features
    @property
    def observation_features(self) -> dict:
        img = (self.config.image_size, self.config.image_size, 3)
        return {**{n: float for n in self.state_names}, **{cam: img for cam in schema.CAMERA_NAMES}}

    @property
    def action_features(self) -> dict:
        return {n: float for n in schema.ACTION_NAMES}

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_connected(self) -> bool:
        return self.session is not None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        """Nothing to calibrate in sim (the F/T sensor is tared at every scene reset)."""

    def configure(self) -> None:
        """Nothing to configure at run time."""

    def connect(self, calibrate: bool = True) -> None:
        """Build the MuJoCo scene, VG-ACC and the task; load the scene of ``config.episode_index``."""
        if self.is_connected:
            raise RuntimeError(f"{self} is already connected")
        from lerobot_ccvla.control import VGACCConfig
        from lerobot_ccvla_sim.session import SessionConfig, SimSession
        from lerobot_ccvla_sim.sim_core import SimConfig
        from lerobot_ccvla_sim.tasks import make_task

        c = self.config
        scfg = SessionConfig(
            fps=c.fps,
            history_len=c.history_len,
            history_period_s=c.history_period_s,
            tcp_history=c.tcp_history,
            sim=SimConfig(image_size=c.image_size, ft_noise_std=c.ft_noise_std, seed=c.seed),
            controller=VGACCConfig(mode=c.controller_mode),
        )
        self.session = SimSession(make_task(c.task, c.physics_variation), scfg)
        self._vgacc = self.session.controller
        self.reset_scene(c.episode_index)
        self._start_episode(c.episode_index)
        if c.channel in _ROBOTS:
            logger.warning("ccvla_ur5e_sim: channel %r had a robot; the new one replaces it", c.channel)
        _ROBOTS[c.channel] = self
        if _record_call_locals() is not None and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGHUP):  # only where the process would die without cleanup
                if signal.getsignal(sig) is signal.SIG_DFL:
                    self._old_handlers[sig] = signal.signal(sig, self._stop_like_ctrl_c)

    def _stop_like_ctrl_c(self, signum: int, frame: Any) -> None:
        """SIGTERM/SIGHUP under lerobot-record: stop it through its own key flags (``events``), so that it
        saves the finished episodes and finalizes the dataset: mid-episode the unfinished episode is
        discarded (as on Ctrl-C), in the reset phase or while saving the last episode is kept. Later
        signals are ignored while it saves; with no record loop on the stack, KeyboardInterrupt."""
        name = signal.Signals(signum).name
        if self._terminating:
            logger.warning("ccvla_ur5e_sim: %s ignored: lerobot-record is saving (SIGKILL forces)", name)
            return
        self._terminating = True
        f, loop = frame, None
        while f is not None and loop is None:
            if f.f_code.co_name == "record_loop" and "events" in f.f_code.co_varnames:
                loop = f.f_locals
            f = f.f_back
        events = None if loop is None else loop.get("events")
        in_episode = loop is not None and loop.get("dataset") is not None
        logger.warning(
            "ccvla_ur5e_sim: %s: stopping lerobot-record (finished episodes are saved%s)",
            name,
            ", the unfinished one is discarded" if in_episode else "",
        )
        if not isinstance(events, dict):
            raise KeyboardInterrupt(name)
        events.update(stop_recording=True, exit_early=True, rerecord_episode=in_episode)

    def disconnect(self) -> None:
        if not self.is_connected:
            raise RuntimeError(f"{self} is not connected")
        if _ROBOTS.get(self.config.channel) is self:
            del _ROBOTS[self.config.channel]
        if threading.current_thread() is threading.main_thread():
            for sig, old in self._old_handlers.items():
                if signal.getsignal(sig) == self._stop_like_ctrl_c:
                    signal.signal(sig, old)
        self._old_handlers = {}
        self.session.close()
        self.session = None

    # ------------------------------------------------------------------ scenes and phases
    def episode_rng(self, index: int) -> np.random.Generator:
        """Episode ``index``'s generator; the session splits it into scene, operator and sensor streams."""
        return np.random.default_rng([self.config.seed, int(index)])

    def reset_scene(self, index: int, *, eval_seed: int | None = None) -> None:
        """Load a fresh randomised scene for episode ``index`` with the arm at the task's start pose.

        ``eval_seed``: load instead the scene the gym env loads on ``reset(seed=eval_seed)``, i.e. the one
        ``lerobot-eval --seed=S`` gives its episode ``eval_seed - S`` (to compare a rollout with an eval)."""
        s = self._require()
        s.controller = self._vgacc
        s.reset(self.episode_rng(index) if eval_seed is None else np.random.default_rng(int(eval_seed)))
        self.scene_index = int(index)
        self._hold = s.hold_action()
        self._stop_logged = False
        self._faults_logged: set[str] = set()

    def _start_episode(self, index: int) -> None:
        self.phase = "episode"
        self.episode_index = int(index)
        self.episode_serial += 1

    def _update_phase(self) -> None:
        c = self.config
        if c.episode_signal == "none":
            return
        now = time.perf_counter()
        loop = _record_loop_locals() if c.episode_signal == "auto" else None
        if loop is not None:
            self._check_loop(loop)
            loop_id = loop.get("start_episode_t")
            if loop_id == self._loop_id:
                return
            self._loop_id = loop_id
            dataset = loop.get("dataset")
            if dataset is not None:  # an episode starts
                index = int(dataset.num_episodes)
                if index != self.scene_index:
                    self.reset_scene(index)
                self._start_episode(index)
            elif self.phase == "episode":  # the reset phase starts
                self._enter_reset()
            return
        if c.episode_signal != "clock":
            return
        if self._phase_t0 is None:
            self._phase_t0 = now
        elif self.phase == "episode" and now - self._phase_t0 >= c.episode_time_s:
            self._phase_t0 = now
            self._enter_reset()
        elif self.phase == "reset" and now - self._phase_t0 >= c.reset_time_s:
            self._phase_t0 = now
            self._start_episode(self.episode_index + 1)

    def _enter_reset(self) -> None:
        self.phase = "reset"
        self.reset_scene(self.episode_index + 1)
        logger.info("ccvla_ur5e_sim: reset phase, fresh scene %d loaded", self.scene_index)

    def _check_loop(self, loop: dict[str, Any]) -> None:
        if self._fps_checked:
            return
        self._fps_checked = True
        fps = loop.get("fps")
        if fps is not None and int(fps) != self.config.fps:
            raise ValueError(
                f"ccvla_ur5e_sim: --robot.fps={self.config.fps} but lerobot-record runs --dataset.fps={fps}; "
                "set both to the same value (one tick advances 1/robot.fps of sim time)"
            )
        want = self.config.display_extras
        self._display = bool(loop.get("display_data")) if want is None else bool(want)
        dataset = loop.get("dataset")
        if dataset is not None:
            self.write_rate_contract(dataset)
            if self.config.durable_episodes:
                make_episodes_durable(dataset)

    def rate_contract(self) -> dict:
        """fps, history length and history period of this robot's observations (``schema.rate_contract``)."""
        c = self.config
        return schema.rate_contract(c.fps, c.history_len, c.history_period_s)

    def write_rate_contract(self, dataset: Any) -> None:
        """Store :meth:`rate_contract` with ``dataset`` (``<root>/meta/ccvla_rates.json``).

        Raises ``ValueError`` when a resumed dataset was recorded with other rates; an object without a
        ``root`` (not a LeRobotDataset) is left alone."""
        root = getattr(dataset, "root", None)
        if root is None:
            return
        mine = self.rate_contract()
        old = schema.read_rate_contract(root)
        if old and schema.contract_mismatch(old, mine):
            raise ValueError(
                f"ccvla_ur5e_sim: the dataset at {root} was recorded with {old}, this robot runs "
                f"{mine}; pass the same --robot.fps/--robot.history_len/--robot.history_period_s"
            )
        schema.write_rate_contract(root, mine)

    # ------------------------------------------------------------------ observation
    def get_observation(self) -> dict[str, Any]:
        """State floats by name + ``front``/``wrist`` uint8 (H, W, 3) images; updates the episode phase."""
        s = self._require()
        self.tick += 1
        self._update_phase()
        obs = s.observation()
        state = obs["agent_pos"]
        out: dict[str, Any] = {n: float(v) for n, v in zip(self.state_names, state, strict=True)}
        for cam in schema.CAMERA_NAMES:
            out[cam] = obs["pixels"][cam]
        self._surface_stop()
        self._surface_fault()
        if self._display:
            self._log_extras()
        return out

    @property
    def protective_stop(self) -> bool:
        return bool(self.session is not None and self.session.protective_stop)

    @property
    def fault(self) -> str | None:
        """The latest fault message of the current scene (None when there was none)."""
        return None if self.session is None else self.session.fault

    def _surface_fault(self) -> None:
        f = self.fault
        if f is None:
            return
        kind = f.split(":", 1)[0]
        if kind not in self._faults_logged and kind != "protective_stop":
            self._faults_logged.add(kind)
            logger.warning("ccvla_ur5e_sim: FAULT in episode %d at t=%.2f s: %s", self.episode_index,
                           self.session.sim.time, f)  # fmt: skip

    def _surface_stop(self) -> None:
        if self.protective_stop and not self._stop_logged:
            self._stop_logged = True
            reason = self.session.controller.fault or "protective stop"
            logger.warning(
                "ccvla_ur5e_sim: PROTECTIVE STOP in episode %d at t=%.2f s (%s); the robot holds its pose "
                "and ignores actions until the next scene reset",
                self.episode_index,
                self.session.sim.time,
                reason,
            )

    # ------------------------------------------------------------------ actions
    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """Execute a 13-D action (``schema.ACTION_NAMES``) through VG-ACC for exactly 1/fps s.

        Returns the action executed: the given one; the hold target during the reset phase; for a tick the
        shared teleop already executed (:meth:`execute_shared`), the given action without advancing again.
        """
        s = self._require()
        if self._executed_tick is not None and self._executed_tick == self.tick:
            self._executed_tick = None
            return dict(action)
        if self.phase == "reset" and self.config.hold_during_reset:
            self._use(self._vgacc)
            s.apply_action(self._hold)
            return dict(zip(schema.ACTION_NAMES, self._hold.tolist(), strict=True))
        missing = [n for n in schema.ACTION_NAMES if n not in action]
        if missing:
            raise ValueError(
                f"ccvla_ur5e_sim: action lacks {missing}; expected keys {list(schema.ACTION_NAMES)}"
            )
        a = np.array([float(action[n]) for n in schema.ACTION_NAMES])
        self._use(self._vgacc)
        s.apply_action(a)
        return {n: float(action[n]) for n in schema.ACTION_NAMES}

    def execute_shared(self, pos, quat, gripper: float, controller: VGACCConfig) -> dict[str, float]:
        """Shared-teleop tick: servo toward the operator pose x_h = (``pos`` (3,) m, ``quat`` (4,) wxyz, base
        frame) through the compensated admittance ``controller`` (see
        :mod:`lerobot_ccvla.control.shared_teleop`) for 1/fps s, and return the demonstration label: the
        actual TCP pose, the commanded gripper width (m) and the measured (filtered) contact wrench, keyed by
        ``schema.ACTION_NAMES``.

        The next :meth:`send_action` of the same tick commits without advancing. In the reset phase it holds.
        """
        from lerobot_ccvla.control import VGACC
        from lerobot_ccvla_sim.session import action_from_pose

        s = self._require()
        if self.phase == "reset" and self.config.hold_during_reset:
            self._use(self._vgacc)
            s.apply_action(self._hold)
        else:
            if self._shared_ctrl is None or controller != self._shared_cfg:
                self._shared_cfg, self._shared_ctrl = controller, VGACC(controller)
                if s.controller is self._shared_ctrl:  # pragma: no cover - a new object is never active
                    s.controller = self._vgacc
            self._use(self._shared_ctrl)
            s.apply_action(action_from_pose(pos, quat, gripper))
            k = s.last_output.stiffness[:3]
            self.operator_wrench = np.concatenate([k * (s.last_output.pos - np.asarray(pos)), np.zeros(3)])
        self._executed_tick = self.tick
        return self.demonstration_label(gripper)

    def demonstration_label(self, gripper: float | None = None) -> dict[str, float]:
        """The paper's label now: actual TCP pose (6), gripper width (commanded if given, else measured) and
        the measured filtered contact wrench (6), keyed by ``schema.ACTION_NAMES``."""
        s = self._require()
        g = s.sim.gripper_width() if gripper is None else float(gripper)
        vec = np.concatenate([s.tcp_pose_vector(), [g], s.current_wrench()])
        return dict(zip(schema.ACTION_NAMES, vec.tolist(), strict=True))

    def _use(self, ctrl: VGACC) -> None:
        """Make ``ctrl`` the session's active controller, starting it at the measured pose when switching."""
        s = self.session
        if s.controller is not ctrl:
            pos, quat = s.sim.tcp_pose()
            ctrl.reset(s.sim.time, pos, quat, s.sim.gripper_width())
            s.controller = ctrl

    # ------------------------------------------------------------------ display
    def _log_extras(self) -> None:
        out = self.session.last_output
        if out is None:
            return
        try:
            import rerun as rr
        except ImportError:  # lerobot's --display_data already requires rerun-sdk
            self._display = False
            return
        w = self.session.current_wrench()
        for i, ax in enumerate("xyz"):
            rr.log(f"ccvla/force/measured_f{ax}", rr.Scalars(float(w[i])))
            rr.log(f"ccvla/force/desired_f{ax}", rr.Scalars(float(out.wrench_d[i])))
            rr.log(f"ccvla/force/operator_f{ax}", rr.Scalars(float(self.operator_wrench[i])))
            rr.log(f"ccvla/stiffness/k{ax}", rr.Scalars(float(out.stiffness[i])))
        rr.log("ccvla/protective_stop", rr.Scalars(float(self.protective_stop)))

    def _require(self) -> SimSession:
        if self.session is None:
            raise RuntimeError(f"{self} is not connected; call connect() first")
        return self.session
