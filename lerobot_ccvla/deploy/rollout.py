"""Run a trained CC-VLA on a robot with the slow–fast loop: ``ccvla-rollout``.

::

    ccvla-rollout --robot.type=ccvla_ur5e_sim --robot.task=pb_base \\
        --policy.path=<run>/checkpoints/last/pretrained_model \\
        --task="press the red emergency stop button until it clicks, then pull back" --episodes=10 \\
        --log_path=outputs/rollout/pb.jsonl [--extra_delay_s=0.3]

The control loop runs at ``fps`` on the wall clock (the sim robot then runs in real time, so the policy's
latency costs what it costs on hardware): each step it reads the observation, asks the policy for the next
chunk in the background when :class:`~lerobot_ccvla.deploy.ChunkScheduler` says so, and sends the
scheduler's action; VG-ACC executes it underneath (the sim robot for 1/fps s per step, the UR5e in its 500 Hz
thread). A slow, failing or dead policy starves the scheduler, which holds the pose with the feed-forward
ramped to zero. One JSON line per episode goes to ``log_path``: success and protective stop (robots with a
sim session), chunks, per-chunk latency, starved steps and policy errors.

On the sim robot an episode ends on success, on a protective stop or after ``episode_time_s``; between
episodes it loads scene ``episode``. On a real robot each episode runs for ``episode_time_s``.
"""

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig
from lerobot.robots import RobotConfig

from lerobot_ccvla import schema
from lerobot_ccvla.deploy.chunk_scheduler import ChunkScheduler, SchedulerConfig
from lerobot_ccvla.deploy.policy_worker import LocalPolicyWorker

logger = logging.getLogger(__name__)


@dataclass
class RolloutConfig:
    robot: RobotConfig  # the robot (--robot.type=ccvla_ur5e_sim or ccvla_ur5e, and its --robot.* flags)
    policy: PreTrainedConfig | None = None  # the trained policy: --policy.path=<checkpoint dir>
    task: str = ""  # the instruction the policy is conditioned on (a dataset task string)
    episodes: int = 1  # episodes to run
    episode_time_s: float = 20.0  # longest episode (s of wall time = of sim time)
    fps: int | None = None  # control steps per second (None: the robot's --robot.fps)
    extra_delay_s: float = 0.0  # latency added to every chunk (to measure what latency does)
    blend_steps: int = 3  # actions over which a new chunk is cross-faded in
    hold_ramp_s: float = 0.5  # starved: the feed-forward ramps to zero over this
    first_episode: int = 0  # sim robot: scene of the first episode (then +1 per episode)
    log_path: Path | None = None  # append one JSON line per episode here
    fail_after_steps: int | None = None  # testing: the policy raises from this step on (a crashed policy)

    def __post_init__(self) -> None:
        path = parser.get_path_arg("policy")
        if path:
            overrides = parser.get_cli_overrides("policy") or []
            self.policy = PreTrainedConfig.from_pretrained(path, cli_overrides=overrides)
            self.policy.pretrained_path = Path(path)
        if self.episodes < 1 or self.episode_time_s <= 0:
            raise ValueError(
                f"need episodes >= 1 and episode_time_s > 0, got {self.episodes}, {self.episode_time_s}"
            )

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


def _load_policy(cfg: RolloutConfig) -> tuple[Any, Any, Any]:
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    if cfg.policy is None or cfg.policy.pretrained_path is None:
        raise ValueError(
            "ccvla-rollout needs a trained policy: --policy.path=<run>/checkpoints/last/pretrained_model"
        )
    path = str(cfg.policy.pretrained_path)
    policy = get_policy_class(cfg.policy.type).from_pretrained(path, config=cfg.policy)  # safetensors only
    policy.eval()
    device = str(getattr(cfg.policy, "device", "cpu") or "cpu")
    pre, post = make_pre_post_processors(
        cfg.policy, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
    )
    return policy, pre, post


def _hold_action(obs: dict[str, Any]) -> np.ndarray:
    """Hold the measured pose and gripper, no feed-forward."""
    a = np.zeros(schema.ACTION_DIM)
    for i, n in enumerate((*schema.POSE_NAMES, schema.GRIPPER_NAME)):
        a[i] = float(obs[n])
    return a


def run_episode(robot: Any, worker: Any, features: dict, cfg: RolloutConfig, fps: int) -> dict:
    """One episode of the slow–fast loop; returns its summary."""
    from lerobot.utils.constants import OBS_STR
    from lerobot.utils.feature_utils import build_dataset_frame

    sched = ChunkScheduler(SchedulerConfig(fps=fps, blend_steps=cfg.blend_steps, hold_ramp_s=cfg.hold_ramp_s))
    session = getattr(robot, "session", None)
    period, n_steps, errors = 1.0 / fps, int(round(cfg.episode_time_s * fps)), []
    obs = robot.get_observation()
    sched.reset(_hold_action(obs))
    t_next = time.perf_counter()
    step = 0
    for step in range(n_steps):
        if step:
            obs = robot.get_observation()
        result = worker.poll()
        while result is not None:
            if result.error is not None:
                errors.append(result.error)
                sched.on_failure()
            else:
                sched.on_chunk(result.chunk, result.obs_step, step, result.latency_s)
            result = worker.poll()
        if sched.should_request(step) and worker.alive():
            sched.on_request(step)
            worker.submit(build_dataset_frame(features, obs, prefix=OBS_STR), step)
        action, _ = sched.action(step)
        robot.send_action(dict(zip(schema.ACTION_NAMES, action.tolist(), strict=True)))
        if session is not None and (session.succeeded or session.protective_stop):
            break
        t_next += period
        time.sleep(max(0.0, t_next - time.perf_counter()))  # the wall clock paces the loop (and the sim)
    lat = sched.stats.latencies_s
    out = {
        "steps": step + 1,
        "chunks": sched.stats.chunks,
        "latency_s_median": float(np.median(lat)) if lat else None,
        "latency_s_max": float(np.max(lat)) if lat else None,
        "starved_steps": sched.stats.starved_steps,
        "policy_errors": len(errors),
        "first_error": errors[0] if errors else None,
    }
    if session is not None:
        out.update(success=bool(session.succeeded), protective_stop=bool(session.protective_stop))
    return out


class _FailingAfter:
    """Testing aid (``fail_after_steps``): a policy whose requests from step ``n`` on raise."""

    def __init__(self, worker: LocalPolicyWorker, n: int) -> None:
        self.worker, self.n = worker, n
        self._infer = worker.infer
        worker.infer = self._maybe_fail  # type: ignore[method-assign]
        self._step = 0

    def _maybe_fail(self, frame: dict) -> np.ndarray:
        if self._step >= self.n:
            raise RuntimeError(f"policy crashed (--fail_after_steps={self.n})")
        return self._infer(frame)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.worker, name)

    def submit(self, frame: dict, obs_step: int) -> None:
        self._step = obs_step
        self.worker.submit(frame, obs_step)


@parser.wrap()
def rollout(cfg: RolloutConfig) -> list[dict]:
    """Run ``cfg.episodes`` episodes; returns (and logs) their summaries."""
    from lerobot.robots import make_robot_from_config
    from lerobot.utils.constants import OBS_STR
    from lerobot.utils.feature_utils import hw_to_dataset_features

    policy, pre, post = _load_policy(cfg)
    robot = make_robot_from_config(cfg.robot)
    fps = int(cfg.fps or getattr(cfg.robot, "fps", None) or schema.DEFAULT_FPS)
    features = hw_to_dataset_features(robot.observation_features, OBS_STR, use_video=False)
    worker: Any = LocalPolicyWorker(policy, pre, post, cfg.task, robot.name, cfg.extra_delay_s)
    if cfg.fail_after_steps is not None:
        worker = _FailingAfter(worker, cfg.fail_after_steps)
    summaries = []
    robot.connect()
    try:
        for ep in range(cfg.episodes):
            if hasattr(robot, "reset_scene"):
                robot.reset_scene(cfg.first_episode + ep)
            s = {"episode": cfg.first_episode + ep, **run_episode(robot, worker, features, cfg, fps)}
            summaries.append(s)
            logger.info("ccvla-rollout episode %s", s)
            print(json.dumps(s), flush=True)
            if cfg.log_path is not None:
                Path(cfg.log_path).parent.mkdir(parents=True, exist_ok=True)
                with open(cfg.log_path, "a", encoding="utf-8") as f:
                    f.write(json.dumps(s) + "\n")
    finally:
        worker.close()
        robot.disconnect()
    return summaries


def main() -> None:
    from lerobot.utils.import_utils import register_third_party_plugins

    logging.basicConfig(level=logging.INFO)
    register_third_party_plugins()
    rollout()


if __name__ == "__main__":
    main()
