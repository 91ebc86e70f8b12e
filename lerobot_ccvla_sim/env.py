"""Gymnasium env over :class:`~lerobot_ccvla_sim.session.SimSession`: what ``lerobot-eval`` runs.

Observations are exactly the dataset schema (DESIGN.md §4): ``pixels = {"front", "wrist"}`` (HWC uint8) and
``agent_pos`` = ``observation.state`` (13 + 6h float32, names in :attr:`CCVLASimEnv.state_names`). One
``step`` executes one 13-D action for ``1/fps`` s through VG-ACC at 500 Hz.

Episode end: ``terminated`` on success or on a protective stop; ``truncated`` by the TimeLimit wrapper
that ``gym.make`` adds (``max_episode_steps``). ``info`` carries ``is_success``, ``protective_stop``,
``fault`` (the episode's latest fault message, e.g. a rejected NaN action or an F/T sensor fault, or None;
see :mod:`lerobot_ccvla_sim.session`) and, at the end of an episode, ``episode_metrics`` (a dict of floats,
with ``faults.<class>`` counts when there were faults). Since ``lerobot-eval`` keeps only rewards and
success, the env also appends every finished episode's metrics as one JSON line to ``metrics_path``
(see :mod:`.metrics_log`), and, with ``trace_path``, its force profile as one line of
:func:`episode_trace` (the paper's Fig. 7 plots them).

Fault studies: ``reset(options={"ft_faults": [FTFault or dict, ...]})`` plans F/T faults for that episode
(:class:`lerobot_ccvla_sim.ft_sensor.FTFault`; times in s since the reset),
:meth:`CCVLASimEnv.inject_ft_fault` plans one now. Observations never carry NaN/Inf: the session
records the last good reading instead.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_ccvla import schema
from lerobot_ccvla.control.vgacc_config import vgacc_config_with
from lerobot_ccvla_sim.metrics_log import EpisodeMetricsLog, append_line
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.sim_core import SimConfig
from lerobot_ccvla_sim.tasks import canonical_task_id, make_task

ACTION_LOW = np.array(
    [-1.0, -1.0, -0.5, -np.pi, -np.pi, -np.pi, 0.0, -150, -150, -150, -15, -15, -15], np.float32
)
ACTION_HIGH = np.array(
    [1.0, 1.0, 1.5, np.pi, np.pi, np.pi, schema.GRIPPER_MAX_WIDTH, 150, 150, 150, 15, 15, 15], np.float32
)


def episode_trace(profiles: dict[str, list], protective_stop: bool) -> dict[str, Any]:
    """One episode's force profile from the session's 100 Hz ``profiles``: ``t`` (s since the reset), the
    measured z force low-passed by VG-ACC's filter (what the protective stop watches) ``fz`` and the demanded
    ``fz_d`` (N, base frame; + = the surface pushing up on the tool), rounded to 0.01 s / 0.1 N, the measured
    TCP position ``tcp`` (m, base frame, [x, y, z] per sample, rounded to 0.1 mm: where a search went), and
    whether the episode ended in a protective stop (at its last sample)."""
    t = np.asarray(profiles["t"], dtype=float)
    fz = np.asarray([w[2] for w in profiles["wrench_filtered"]], dtype=float)
    fz_d = np.asarray([w[2] for w in profiles["wrench_d"]], dtype=float)
    t0 = float(t[0]) if len(t) else 0.0
    return {
        "t": np.round(t - t0, 2).tolist(),
        "fz": np.round(fz, 1).tolist(),
        "fz_d": np.round(fz_d, 1).tolist(),
        "tcp": np.round(np.asarray(profiles["tcp"], dtype=float).reshape(-1, 3), 4).tolist(),
        "protective_stop": bool(protective_stop),
    }


class CCVLASimEnv(gym.Env):
    """One CC-VLA task condition (``task``: e.g. ``"wb_base"``, ``"PB-OOD"``); ``physics_variation``:
    ``"none"`` (today's conditions) or ``"hidden"`` (hidden per-episode physics, see
    :mod:`lerobot_ccvla_sim.tasks.base`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": schema.DEFAULT_FPS}

    def __init__(
        self,
        task: str = "wb_base",
        render_mode: str | None = "rgb_array",
        image_size: int = 96,
        fps: int = schema.DEFAULT_FPS,
        history_len: int = schema.DEFAULT_HISTORY_LEN,
        history_period_s: float = schema.DEFAULT_HISTORY_PERIOD_S,
        tcp_history: bool = False,
        controller_mode: str = "variable",
        ft_noise_std: float = 0.0,
        metrics_path: str | None = None,
        physics_variation: str = "none",
        trace_path: str | None = None,
        breakthrough_drop_n: float | None = None,
        seek_speed: float | None = None,
        vgacc: dict | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.task_id = canonical_task_id(task)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": fps}
        self._task = make_task(self.task_id, physics_variation)
        cfg = SessionConfig(
            fps=fps,
            history_len=history_len,
            history_period_s=history_period_s,
            tcp_history=tcp_history,
            sim=SimConfig(image_size=image_size, ft_noise_std=ft_noise_std),
            controller=vgacc_config_with(
                vgacc, mode=controller_mode, breakthrough_drop_n=breakthrough_drop_n, seek_speed=seek_speed
            ),
            log_profiles=trace_path is not None,
        )
        self._trace_path = trace_path
        self.session = SimSession(self._task, cfg)
        self.task_description = self._task.info.description
        # lerobot-eval reads `task_description` and `task` from every sub-env (call/get_attr); in an
        # AsyncVectorEnv worker a missing attribute shuts the worker down
        self.task = self.task_id
        self.state_names = list(self.session.state_names)
        n_state = len(self.state_names)
        img = spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({cam: img for cam in schema.CAMERA_NAMES}),
                "agent_pos": spaces.Box(-np.inf, np.inf, (n_state,), np.float32),
            }
        )
        self.action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self._metrics_log = EpisodeMetricsLog(metrics_path, self.task_id)
        self._last_obs: dict[str, Any] | None = None
        self._episode_done = False
        self._episode_seed: int | None = None  # the reset seed of the current episode (None: autoreset)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.session.steps and not self._episode_done:  # truncated by the TimeLimit wrapper: log it now
            self._finish_episode()
        self._episode_seed = seed
        self.session.reset(self.np_random)
        for fault in (options or {}).get("ft_faults", ()):
            self.session.sim._ft.add_fault(fault)
        self._episode_done = False
        self._last_obs = self.session.observation()
        info = {"is_success": False, "protective_stop": False, "task": self.task_description, "fault": None}
        return self._last_obs, info

    def inject_ft_fault(self, kind: str, start_s: float, duration_s: float, **params):
        """Plan an F/T fault in this episode (see :meth:`SimSession.inject_ft_fault`); returns the FTFault."""
        return self.session.inject_ft_fault(kind, start_s, duration_s, **params)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (schema.ACTION_DIM,):
            raise ValueError(f"action must have shape (13,) = {schema.ACTION_NAMES}; got {np.shape(action)}")
        self.session.apply_action(a)
        self._last_obs = self.session.observation()
        success = self.session.succeeded
        stop = self.session.protective_stop
        terminated = success or stop
        info: dict[str, Any] = {
            "is_success": success,
            "protective_stop": stop,
            "task": self.task_description,
            "fault": self.session.fault,
        }
        if terminated or self.session.steps >= self._task.info.max_steps:
            info["episode_metrics"] = self._finish_episode()
        return self._last_obs, float(success), terminated, False, info

    def _finish_episode(self) -> dict[str, float]:
        metrics = self.episode_metrics()
        if not self._episode_done:
            self._metrics_log.write(metrics, seed=self._episode_seed)
            if self._trace_path:
                Path(self._trace_path).parent.mkdir(parents=True, exist_ok=True)
                trace = episode_trace(self.session.profiles, self.session.protective_stop)
                append_line(
                    self._trace_path, json.dumps({"task": self.task_id, "seed": self._episode_seed, **trace})
                )
            self._episode_done = True
        return metrics

    def episode_metrics(self) -> dict[str, float]:
        """Metrics of the current episode so far (also written to ``metrics_path`` when it ends); under
        ``physics_variation="hidden"`` also the episode's hidden parameters as ``hidden.<name>`` (SI)."""
        metrics = self.session.metrics()
        if self._task.hidden:
            metrics.update({f"hidden.{k}": v for k, v in self._task.hidden_parameters().items()})
        return metrics

    def render(self):
        if self._last_obs is None or "pixels" not in self._last_obs:
            self.session.task.sync_visuals(self.session.sim)
            return self.session.sim.render()["front"]
        return self._last_obs["pixels"]["front"]

    def close(self) -> None:
        if self.session.steps and not self._episode_done:
            self._finish_episode()
        self.session.close()
