"""Policy rollouts with a scripted takeover: demonstrations in the states a trained policy visits.

``ccvla-generate-demos --takeover-policy <checkpoint>`` records HG-DAgger-style data (Kelly et al., 2019):
each episode, the trained policy drives the simulated arm through VG-ACC exactly as under ``lerobot-eval``
(its chunks, ``n_action_steps`` per inference, its evaluation sampling flags), unrecorded, until the
scripted operator takes the device over, and from then on the episode is recorded like any demonstration
(shared teleop, the paper's labels, the same features). The policy's own mistakes (a retract after the first
touch, a press that stalls below the hidden latch force, pressing on after the click) thus become states
with expert labels, which the 50 demonstrations never show.

When the operator takes over (:func:`takeover_tick`, :meth:`PolicyDriver.run`):

* at a time drawn uniformly from ``window_s`` (per scene, from the generator's seed: reproducible), or
* at once when the measured contact force reaches ``force_n`` (default 50 N, below the 75 N protective
  stop: a watching operator intervenes before the robot stops itself).

If the policy still trips the protective stop, or succeeds before the takeover (``lerobot-eval`` would end
the episode there, so what follows is never a state a policy meets), the scene is rolled again with the
takeover 1 s earlier, and at the episode's start after that (a plain demonstration), so every scene yields
one episode.

The expert must be able to start from any state (:attr:`~lerobot_ccvla_sim.experts.base.Expert.takes_over`;
every task family's: :mod:`lerobot_ccvla_sim.experts.push_button`, :mod:`~lerobot_ccvla_sim.experts.wipe`,
:mod:`~lerobot_ccvla_sim.experts.insert_plug`, :mod:`~lerobot_ccvla_sim.experts.open_window`), else
:func:`check_takeover_task` refuses the task.

Measured here (README, Results): one round of 100 takeover episodes on top of 50 demonstrations made the
tiny CPU policy worse on PB (14 → 4 %) and WB (64 → 8 %): on PB its takeovers label one ambiguous hover state
both ways, on WB the wiping expert's entry settles 0.8 s before it strokes, and those stationary-press labels
taught the policy to stall. Consistent labels in the states a policy reaches are the point: check them first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from lerobot_ccvla import schema

if TYPE_CHECKING:
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim

__all__ = ["TakeoverConfig", "PolicyDriver", "check_takeover_task", "takeover_tick"]

RETRY_BEFORE_STOP_S = 1.0  # s: a rolled-again scene hands over this long before the previous stop
SEED_TAG = 0x7A4E  # third seed word of the takeover-time draw (independent of the scene's streams)


@dataclass
class TakeoverConfig:
    """The policy that drives each episode until the scripted operator takes over (CLI flags in brackets)."""

    policy_path: str  # checkpoint directory (…/checkpoints/last/pretrained_model) (--takeover-policy)
    window_s: tuple[float, float] = (0.5, 12.0)  # takeover time drawn uniformly from this range (s)
    force_n: float = 50.0  # take over at once when the measured |F| reaches this (N) (--takeover-force-n)
    inference_noise_scale: float | None = None  # --policy.inference_noise_scale of the rollout (None: saved)
    chunk_smoothing: int | None = None  # --policy.chunk_smoothing of the rollout (None: the saved value)
    device: str = "cpu"  # torch device of the policy

    def problems(self) -> list[str]:
        """What is wrong with these settings (empty: fine)."""
        from pathlib import Path

        bad = []
        if not (Path(self.policy_path) / "model.safetensors").is_file():
            bad.append(
                f"--takeover-policy {self.policy_path!r} has no model.safetensors "
                "(pass a checkpoint's …/checkpoints/last/pretrained_model directory)"
            )
        lo, hi = (float(v) for v in self.window_s)
        if not (0.0 <= lo <= hi and math.isfinite(hi)):
            bad.append(f"--takeover-window-s {self.window_s!r} must be two times 0 <= lo <= hi (s)")
        if not (self.force_n > 0 and math.isfinite(self.force_n)):
            bad.append(f"--takeover-force-n {self.force_n!r} must be > 0 (N)")
        if self.chunk_smoothing is not None and self.chunk_smoothing < 0:
            bad.append(f"--takeover-chunk-smoothing {self.chunk_smoothing!r} must be >= 0")
        if self.inference_noise_scale is not None and not self.inference_noise_scale >= 0:
            bad.append(f"--takeover-noise-scale {self.inference_noise_scale!r} must be >= 0")
        return bad


def check_takeover_task(task: str) -> str | None:
    """``None`` if the task's scripted expert can take over mid-episode, else the reason it cannot."""
    import importlib

    from lerobot_ccvla_sim import experts

    def able(family: str) -> bool:
        module, name = experts.EXPERT_CLASSES[family]
        return bool(getattr(getattr(importlib.import_module(module), name), "takes_over", False))

    family = task.split("_")[0]
    if able(family):
        return None
    supported = sorted(f for f in experts.EXPERT_CLASSES if able(f))
    return (
        f"the scripted expert of {task!r} plans from the episode's start and cannot take over from a "
        f"policy; takeover recording supports the task families {supported}"
    )


def takeover_tick(seed: int, index: int, window_s: tuple[float, float], fps: int) -> int:
    """The tick (policy step) at which the operator takes scene ``index`` over, drawn uniformly from
    ``window_s`` with a generator over ``(seed, index, SEED_TAG)``."""
    rng = np.random.default_rng([int(seed), int(index), SEED_TAG])
    return int(round(rng.uniform(float(window_s[0]), float(window_s[1])) * fps))


class PolicyDriver:
    """A checkpoint that drives a connected :class:`~lerobot_ccvla_sim.robot.CCVLAUR5eSim` until a takeover.

    Observations are lerobot-record's (``get_observation`` → the default observation processor → dataset
    frame); every ``n_action_steps`` ticks it infers a chunk (``(T, 13)`` base-frame SI actions) with the
    checkpoint's processors, and each tick sends the next action through VG-ACC (``send_action``).
    """

    def __init__(self, cfg: TakeoverConfig) -> None:
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.utils.import_utils import register_third_party_plugins

        from lerobot_ccvla.deploy.policy_runner import PolicyRunner

        register_third_party_plugins()
        config = PreTrainedConfig.from_pretrained(cfg.policy_path)
        config.pretrained_path = cfg.policy_path
        config.device = cfg.device
        for name in ("inference_noise_scale", "chunk_smoothing"):
            value = getattr(cfg, name)
            if value is not None:
                if not hasattr(config, name):
                    raise ValueError(f"the policy at {cfg.policy_path} ({config.type}) has no {name} setting")
                setattr(config, name, value)
        self.cfg = cfg
        self.runner = PolicyRunner.from_pretrained(config)
        self._torch = torch

    def run(
        self,
        robot: CCVLAUR5eSim,
        features: dict[str, dict],
        task: str,
        until_tick: int,
        obs_processor: Any,
        seed: tuple[int, ...] = (0,),
    ) -> tuple[int, str]:
        """Drive the robot from the episode's start for at most ``until_tick`` ticks; returns the tick at
        which the operator takes over and why: ``"time"``, ``"force"`` (|F| reached ``force_n``),
        ``"stopped"`` (the protective stop tripped first) or ``"succeeded"`` (the task succeeded first).
        ``seed`` seeds torch for the policy's sampling noise (the same scene, seed and checkpoint roll out the
        same way)."""
        from lerobot.utils.constants import OBS_STR
        from lerobot.utils.feature_utils import build_dataset_frame

        self.runner.policy.reset()
        self._torch.manual_seed(int(np.random.SeedSequence([*map(int, seed), SEED_TAG]).generate_state(1)[0]))
        n_exec = self.runner.n_action_steps
        chunk: np.ndarray | None = None
        k = 0
        wanted = self.runner.frame_spec()  # the checkpoint's input keys, fixed for the run
        for tick in range(until_tick):
            obs = robot.get_observation()
            if float(np.linalg.norm(robot.session.current_wrench()[:3])) >= self.cfg.force_n:
                return tick, "force"
            if chunk is None or k >= n_exec:
                frame = build_dataset_frame(features, obs_processor(obs), prefix=OBS_STR)
                frame = {key: v for key, v in frame.items() if key in wanted}
                chunk, k = self.runner.infer(frame, task), 0
            robot.send_action(dict(zip(schema.ACTION_NAMES, chunk[k].tolist(), strict=True)))
            k += 1
            if robot.protective_stop:
                return tick + 1, "stopped"
            if robot.session.succeeded:  # lerobot-eval's env would end the episode here
                return tick + 1, "succeeded"
        return until_tick, "time"
