"""Recording speed of ``ccvla_ur5e_sim`` + ``ccvla_shared_teleop``: sim seconds per wall second.

Runs the same per-tick work as lerobot-record's loop (``get_observation`` → teleop ``get_action`` →
``send_action`` → ``LeRobotDataset.add_frame``), unpaced, for whole scripted episodes, and prints a table::

    python -m lerobot_ccvla_sim.benchmarks.recording --task wb_base --image-size 96 --episodes 2

Columns: ``loop`` = robot + shared teleop with both cameras rendered; ``+dataset`` = the same plus
``add_frame`` and ``save_episode`` (video encoding) into a temporary LeRobotDataset. lerobot-record itself
paces the loop to
``fps`` in wall time, so through the CLI the speed is capped at 1.0 (real time); the numbers say how much
headroom there is (> 1: every frame is recorded; < 1: lerobot warns and records fewer frames).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def run(
    task: str, image_size: int, episodes: int, max_ticks: int, with_dataset: bool
) -> tuple[float, float, int]:
    """Returns (sim seconds, wall seconds, frames) for ``episodes`` scripted episodes."""
    from lerobot_ccvla import schema
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("HF_HOME", str(Path(tmp) / "hf"))
        robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task=task, image_size=image_size, episode_signal="none"))
        teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig(backend="scripted"))
        teleop.connect()
        robot.connect()
        ds = None
        if with_dataset:
            from lerobot.datasets import LeRobotDataset
            from lerobot.utils.feature_utils import hw_to_dataset_features

            feats = {
                **hw_to_dataset_features(robot.action_features, "action", True),
                **hw_to_dataset_features(robot.observation_features, "observation", True),
            }
            ds = LeRobotDataset.create(
                "local/bench",
                robot.config.fps,
                root=Path(tmp) / "ds",
                robot_type=robot.name,
                features=feats,
                use_videos=True,
            )
        sim_s, frames = 0.0, 0
        t0 = time.perf_counter()
        for ep in range(episodes):
            if ep:
                robot.reset_scene(ep)
                robot._start_episode(ep)
            t_sim0 = robot.session.sim.time
            for _ in range(max_ticks):
                obs = robot.get_observation()
                act = teleop.get_action()
                robot.send_action(act)
                frames += 1
                if ds is not None:
                    frame = {
                        "observation.state": np.array([obs[n] for n in robot.state_names], np.float32),
                        "action": np.array([act[n] for n in schema.ACTION_NAMES], np.float32),
                        "task": "bench",
                    }
                    for cam in schema.CAMERA_NAMES:
                        frame[f"observation.images.{cam}"] = obs[cam]
                    ds.add_frame(frame)
                if teleop.operator_done:
                    break
            sim_s += robot.session.sim.time - t_sim0
            if ds is not None:
                ds.save_episode()
        wall = time.perf_counter() - t0
        if ds is not None:
            ds.finalize()
        robot.disconnect()
        teleop.disconnect()
    return sim_s, wall, frames


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="wb_base")
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--max-ticks", type=int, default=200, help="ticks per episode at most (10 fps: 20 s)")
    args = ap.parse_args(argv)
    print(f"{args.task}: two {args.image_size}x{args.image_size} cameras, fps 10, {args.episodes} episodes")
    print(f"{'variant':<10} {'frames':>7} {'sim s':>8} {'wall s':>8} {'sim s / wall s':>15}")
    for name, with_ds in (("loop", False), ("+dataset", True)):
        sim_s, wall, frames = run(args.task, args.image_size, args.episodes, args.max_ticks, with_ds)
        print(f"{name:<10} {frames:>7d} {sim_s:>8.1f} {wall:>8.1f} {sim_s / wall:>15.2f}")


if __name__ == "__main__":
    main()
