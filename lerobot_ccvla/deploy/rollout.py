"""Run a trained CC-VLA on a robot with the slow–fast loop: ``ccvla-rollout``.

::

    ccvla-rollout --robot.type=ccvla_ur5e_sim --robot.task=pb_base \\
        --policy.path=<run>/checkpoints/last/pretrained_model \\
        --task="press the red emergency stop button until it clicks, then pull back" --episodes=10 \\
        --log_path=outputs/rollout/pb.jsonl [--extra_delay_s=0.3] [--seed=1000] \\
        [--dataset.repo_id=local/pb_rollouts --dataset.root=outputs/rollout/pb_data]

    # the policy on another process or machine (see ccvla-policy-server):
    ccvla-rollout --robot.type=ccvla_ur5e_sim --robot.task=pb_base --policy_server=ws://gpu-box:8765 ...

The control loop runs at ``fps`` on the wall clock (the sim robot then runs in real time, so the policy's
latency costs what it costs on hardware): each step it reads the observation, asks the policy for the next
chunk in the background when :class:`~lerobot_ccvla.deploy.ChunkScheduler` says so, and sends the
scheduler's action; VG-ACC executes it underneath (the sim robot for 1/fps s per step, the UR5e in its 500 Hz
thread). A slow, failing or dead policy (or policy server) starves the scheduler, which holds the pose with
the feed-forward ramped to zero. One JSON line per episode goes to ``log_path``: chunks, per-chunk latency,
starved steps and policy errors, and on the sim robot success, protective stop and the task's metrics (WB:
``force_tracking_error``).

On the sim robot an episode ends on success, on a protective stop or after ``episode_time_s`` (default: the
task's episode length, as in ``lerobot-eval``); episode ``k`` loads scene ``first_episode + k``, or with
``--seed=S`` the scene ``lerobot-eval --seed=S`` gives its episode ``k``. On a real robot each episode runs
for ``episode_time_s``.
"""

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig
from lerobot.robots import RobotConfig

from lerobot_ccvla import schema
from lerobot_ccvla.deploy.chunk_scheduler import ChunkScheduler, SchedulerConfig
from lerobot_ccvla.deploy.cli import policy_config_from_cli, run_cli
from lerobot_ccvla.deploy.policy_runner import PolicyRunner
from lerobot_ccvla.deploy.policy_worker import LocalPolicyWorker, RemotePolicyWorker
from lerobot_ccvla.deploy.recording import RolloutDatasetConfig, RolloutRecorder

REAL_ROBOT_EPISODE_S = 20.0  # episode length on a robot without a task time limit


@dataclass
class RolloutConfig:
    robot: RobotConfig  # the robot (--robot.type=ccvla_ur5e_sim or ccvla_ur5e, and its --robot.* flags)
    policy: PreTrainedConfig | None = None  # the trained policy, run here: --policy.path=<checkpoint dir>
    policy_server: str = ""  # or a ccvla-policy-server to ask: ws://host:port (then no --policy.path)
    task: str = ""  # the instruction the policy is conditioned on (a dataset task string)
    episodes: int = 1  # episodes to run
    episode_time_s: float | None = None  # longest episode, wall s = sim s (None: the task's / 20 s)
    fps: int | None = None  # control steps per second (None: the robot's --robot.fps)
    replan_steps: int | None = None  # replan this many actions after an observation (None: n_action_steps)
    extra_delay_s: float = 0.0  # latency added to every chunk (to measure what latency does)
    blend_steps: int = 3  # actions over which a new chunk is cross-faded in
    hold_ramp_s: float = 0.5  # starved: the feed-forward ramps to zero over this
    first_episode: int = 0  # sim robot: scene of the first episode (then +1 per episode)
    seed: int | None = None  # sim robot: episode k loads lerobot-eval --seed=<seed>'s episode k instead
    dataset: RolloutDatasetConfig = field(default_factory=RolloutDatasetConfig)  # record (--dataset.repo_id)
    log_path: Path | None = None  # append one JSON line per episode here
    fail_after_steps: int | None = None  # testing: the policy raises from this step on (a crashed policy)

    def __post_init__(self) -> None:
        self.policy = policy_config_from_cli() or self.policy
        if (self.policy is None) == (not self.policy_server):
            raise ValueError(
                "give exactly one of --policy.path=<checkpoint> (run the policy here) and "
                f"--policy_server=ws://host:port (ask a ccvla-policy-server); got policy="
                f"{getattr(self.policy, 'pretrained_path', None)}, policy_server={self.policy_server!r}"
            )
        if self.policy_server and not self.policy_server.startswith(("ws://", "wss://")):
            raise ValueError(f"--policy_server must be a ws:// or wss:// URL, got {self.policy_server!r}")
        if self.episodes < 1 or (self.episode_time_s is not None and self.episode_time_s <= 0):
            raise ValueError(
                f"need episodes >= 1 and episode_time_s > 0, got {self.episodes}, {self.episode_time_s}"
            )
        if self.fail_after_steps is not None and self.policy_server:
            raise ValueError("--fail_after_steps tests a local policy; kill the server to test a remote one")

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


def _hold_action(obs: dict[str, Any]) -> np.ndarray:
    """Hold the measured pose and gripper, no feed-forward."""
    a = np.zeros(schema.ACTION_DIM)
    for i, n in enumerate((*schema.POSE_NAMES, schema.GRIPPER_NAME)):
        a[i] = float(obs[n])
    return a


def _sim_session(robot: Any) -> Any:
    """The robot's sim session (success, task length and metrics), or None (the UR5e's ``session`` is a
    teleop view, not a sim)."""
    session = getattr(robot, "session", None)
    ok = all(hasattr(session, n) for n in ("succeeded", "protective_stop", "metrics", "task"))
    return session if ok else None


def episode_steps(robot: Any, cfg: RolloutConfig, fps: int) -> int:
    """Steps in one episode: ``episode_time_s``, else the sim task's length (lerobot-eval's), else 20 s."""
    if cfg.episode_time_s is not None:
        return max(1, int(round(cfg.episode_time_s * fps)))
    session = _sim_session(robot)
    if session is not None:
        return int(session.task.info.max_steps)
    return int(round(REAL_ROBOT_EPISODE_S * fps))


def run_episode(
    robot: Any,
    worker: Any,
    features: dict,
    cfg: RolloutConfig,
    fps: int,
    recorder: RolloutRecorder | None = None,
) -> dict:
    """One episode of the slow–fast loop; returns its summary."""
    from lerobot.utils.constants import OBS_STR
    from lerobot.utils.feature_utils import build_dataset_frame

    replan = cfg.replan_steps or getattr(worker, "n_action_steps", None)
    sched = ChunkScheduler(
        SchedulerConfig(
            fps=fps, blend_steps=cfg.blend_steps, hold_ramp_s=cfg.hold_ramp_s, replan_steps=replan
        )
    )
    session = _sim_session(robot)
    period, n_steps, errors = 1.0 / fps, episode_steps(robot, cfg, fps), []
    worker.new_episode()  # a chunk still in flight from the last episode is for another scene
    obs = robot.get_observation()
    sched.reset(_hold_action(obs))
    t_next = time.perf_counter()
    step = overruns = 0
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
        sent = dict(zip(schema.ACTION_NAMES, action.tolist(), strict=True))
        robot.send_action(sent)
        if recorder is not None:
            recorder.add(obs, sent)
        if session is not None and (session.succeeded or session.protective_stop):
            break
        if session is None and getattr(robot, "fault", None):  # the UR5e's protective stop, a lost link
            break
        t_next += period
        lag = t_next - time.perf_counter()
        if lag < 0:
            overruns += 1  # this step took longer than 1/fps: the loop is not keeping real time
            t_next = time.perf_counter()
        time.sleep(max(0.0, lag))  # the wall clock paces the loop (and the sim)
    lat = sched.stats.latencies_s
    out = {
        "steps": step + 1,
        "chunks": sched.stats.chunks,
        "latency_s_median": float(np.median(lat)) if lat else None,
        "latency_s_max": float(np.max(lat)) if lat else None,
        "starved_steps": sched.stats.starved_steps,
        "overrun_steps": overruns,
        "policy_errors": len(errors),
        "first_error": errors[0] if errors else None,
        "fault": getattr(robot, "fault", None),
    }
    if session is not None:  # NaN (a metric that does not apply, e.g. no latch) is written as null
        out.update({k: (float(v) if np.isfinite(v) else None) for k, v in session.metrics().items()})
        out.update(success=bool(session.succeeded), protective_stop=bool(session.protective_stop))
    elif hasattr(robot, "protective_stop"):
        out["protective_stop"] = bool(robot.protective_stop)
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


def make_worker(cfg: RolloutConfig, robot_type: str) -> Any:
    """The local or remote policy worker ``cfg`` asks for."""
    if cfg.policy_server:
        return RemotePolicyWorker(cfg.policy_server, cfg.task, robot_type, cfg.extra_delay_s)
    worker: Any = LocalPolicyWorker(
        PolicyRunner.from_pretrained(cfg.policy, robot_type), cfg.task, cfg.extra_delay_s
    )
    if cfg.fail_after_steps is not None:
        worker = _FailingAfter(worker, cfg.fail_after_steps)
    return worker


@parser.wrap()
def rollout(cfg: RolloutConfig) -> list[dict]:
    """Run ``cfg.episodes`` episodes; returns (and logs) their summaries."""
    from lerobot.robots import make_robot_from_config
    from lerobot.utils.constants import OBS_STR
    from lerobot.utils.feature_utils import hw_to_dataset_features

    robot = make_robot_from_config(cfg.robot)
    fps = int(cfg.fps or getattr(cfg.robot, "fps", None) or schema.DEFAULT_FPS)
    features = hw_to_dataset_features(robot.observation_features, OBS_STR, use_video=False)
    worker = make_worker(cfg, robot.name)
    summaries: list[dict] = []
    recorder = None
    robot.connect()
    try:
        if cfg.dataset.repo_id:
            recorder = RolloutRecorder(cfg.dataset, robot, fps, cfg.task)
        for ep in range(cfg.episodes):
            index = cfg.first_episode + ep
            if hasattr(robot, "reset_scene"):
                seed = None if cfg.seed is None else cfg.seed + ep
                robot.reset_scene(index, eval_seed=seed)
            s = {"episode": index, "seed": seed if cfg.seed is not None else None}
            s.update(run_episode(robot, worker, features, cfg, fps, recorder))
            if recorder is not None:
                recorder.save_episode()
            summaries.append(s)
            print(json.dumps(s), flush=True)
            if cfg.log_path is not None:
                Path(cfg.log_path).parent.mkdir(parents=True, exist_ok=True)
                with open(cfg.log_path, "a", encoding="utf-8") as f:
                    f.write(json.dumps(s) + "\n")
    finally:
        worker.close()
        if recorder is not None:
            recorder.close()
        robot.disconnect()
    return summaries


def main() -> None:
    run_cli(rollout)


if __name__ == "__main__":
    main()
