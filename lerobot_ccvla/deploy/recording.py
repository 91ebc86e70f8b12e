"""Record rollouts as a LeRobotDataset (``ccvla-rollout --dataset.repo_id=... --dataset.root=...``).

Each control step adds one frame: the observation the loop read and the action it sent (the scheduler's
action, blended or held), with the instruction as the task, so a rollout dataset has lerobot-record's
features, names and fps and replays, trains and visualises like any recording.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RolloutDatasetConfig", "RolloutRecorder", "dataset_features"]


def dataset_features(robot: Any, use_videos: bool = True) -> dict[str, dict]:
    """Dataset features of ``robot`` exactly as lerobot-record builds them (default processors; cameras as
    video, or as images with ``use_videos=False`` = ``--dataset.video=false``)."""
    from lerobot.datasets import aggregate_pipeline_dataset_features, create_initial_features
    from lerobot.processor import make_default_processors
    from lerobot.utils.feature_utils import combine_feature_dicts

    teleop_action_processor, _, robot_observation_processor = make_default_processors()
    return combine_feature_dicts(
        aggregate_pipeline_dataset_features(
            pipeline=teleop_action_processor,
            initial_features=create_initial_features(action=robot.action_features),
            use_videos=use_videos,
        ),
        aggregate_pipeline_dataset_features(
            pipeline=robot_observation_processor,
            initial_features=create_initial_features(observation=robot.observation_features),
            use_videos=use_videos,
        ),
    )


@dataclass
class RolloutDatasetConfig:
    repo_id: str = ""  # dataset id (<user>/<name>); empty: do not record the rollouts
    root: Path | None = None  # where to write it (must not exist; None: lerobot's cache for repo_id)
    video: bool = True  # cameras as videos (false: PNG images)
    push_to_hub: bool = False  # upload when the rollout ends (off unless asked)
    private: bool = False  # with push_to_hub: a private Hub repository

    def __post_init__(self) -> None:
        if self.root is not None and Path(self.root).exists():
            raise ValueError(
                f"--dataset.root={self.root} exists; rollouts go into a fresh dataset (pick a new root)"
            )
        if self.push_to_hub and not self.repo_id:
            raise ValueError("--dataset.push_to_hub=true needs --dataset.repo_id=<user>/<name>")


class RolloutRecorder:
    """Writes the frames of a rollout into a fresh LeRobotDataset; one :meth:`save_episode` per episode."""

    def __init__(self, cfg: RolloutDatasetConfig, robot: Any, fps: int, task: str) -> None:
        from lerobot.datasets import LeRobotDataset

        self.cfg, self.task = cfg, task
        self.dataset = LeRobotDataset.create(
            cfg.repo_id,
            fps,
            root=cfg.root,
            robot_type=robot.name,
            features=dataset_features(robot, use_videos=cfg.video),
            use_videos=cfg.video,
            video_backend="pyav",
        )
        if hasattr(robot, "write_rate_contract"):  # the rates the wrench history was built with
            robot.write_rate_contract(self.dataset)
        self.frames = 0

    def add(self, observation: dict[str, Any], action: dict[str, float]) -> None:
        """One step: the raw observation the loop read and the action it sent."""
        from lerobot.utils.constants import ACTION, OBS_STR
        from lerobot.utils.feature_utils import build_dataset_frame

        feats = self.dataset.features
        frame = {
            **build_dataset_frame(feats, observation, prefix=OBS_STR),
            **build_dataset_frame(feats, action, prefix=ACTION),
            "task": self.task,
        }
        self.dataset.add_frame(frame)
        self.frames += 1

    def save_episode(self) -> None:
        if self.frames:
            self.dataset.save_episode()
        self.frames = 0

    def close(self) -> None:
        """Finalise (an unsaved partial episode is dropped) and push if asked."""
        self.dataset.finalize()
        if self.cfg.push_to_hub:
            self.dataset.push_to_hub(private=self.cfg.private)
