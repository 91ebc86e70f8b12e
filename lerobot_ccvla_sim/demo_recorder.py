"""One connected sim robot + scripted shared teleop that records whole episodes exactly as ``lerobot-record``
does (same default processors, features, frames and task string), without its wall-clock pacing.

Used by :mod:`lerobot_ccvla_sim.generate_demos`, which runs one :class:`EpisodeRecorder` per worker process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from lerobot_ccvla.deploy.recording import dataset_features

__all__ = [
    "EpisodeRecorder",
    "EpisodeResult",
    "dataset_features",
    "feature_signature",
    "robot_config",
    "task_description",
]

if TYPE_CHECKING:
    from lerobot.datasets import LeRobotDataset

    from lerobot_ccvla_sim.generate_demos import GenerateConfig
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig


@dataclass
class EpisodeResult:
    """What one recorded episode was: ``frames`` at ``fps``; ``operator_done``/``success``/``protective_stop``
    at its end."""

    episode_index: int  # index in the final dataset = the robot's scene index
    frames: int
    done_frame: int | None  # first frame after which the operator was done / the robot stopped (None: never)
    operator_done: bool
    success: bool
    protective_stop: bool
    takeover_tick: int | None = None  # ticks a takeover policy drove before the recording (None: no policy)
    takeover_reason: str = (
        ""  # why the operator took over: "time" or "force", maybe after a re-roll (takeover.py)
    )
    takeover_entry: str = ""  # the expert's first phase after the takeover (e.g. "press", "release")


def task_description(task: str) -> str:
    """The task string of every frame: the task's ``info.description`` (= the env's ``task_description``)."""
    from lerobot_ccvla_sim.tasks import make_task

    return make_task(task).info.description


def robot_config(cfg: GenerateConfig, channel: str) -> CCVLAUR5eSimConfig:
    """The :class:`CCVLAUR5eSimConfig` lerobot-record would build from ``--robot.task/fps/image_size/seed``,
    with the episode signal off (this loop starts every episode itself)."""
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig

    return CCVLAUR5eSimConfig(
        task=cfg.task,
        fps=cfg.fps,
        image_size=cfg.image_size,
        seed=cfg.seed,
        episode_signal="none",
        channel=channel,
        **cfg.extra,
    )


def feature_signature(features: dict[str, dict]) -> dict[str, tuple]:
    """``{key: (dtype, shape, names)}`` of the user features (lerobot's index/timestamp columns and video
    encoder info left out): what two datasets must share to be the same kind of data."""
    from lerobot.utils.constants import DEFAULT_FEATURES

    return {
        k: (v["dtype"], tuple(v["shape"]), list(v["names"]) if v.get("names") is not None else None)
        for k, v in features.items()
        if k not in DEFAULT_FEATURES
    }


class EpisodeRecorder:
    """One connected robot + shared teleop (scripted operator) that records whole episodes into a dataset.

    Episode ``k`` = scene ``robot.episode_rng(k)``; frames are lerobot-record's frames (see the module
    docstring); the episode ends ``hold_s`` after the operator is done or the robot stops, or at
    ``max_episode_s``.
    """

    def __init__(self, cfg: GenerateConfig, channel: str | None = None) -> None:
        from lerobot.processor import make_default_processors

        from lerobot_ccvla_sim.robot import CCVLAUR5eSim
        from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

        self.cfg = cfg
        channel = channel or f"ccvla_generate_demos_{os.getpid()}_{id(self)}"
        self.robot = CCVLAUR5eSim(robot_config(cfg, channel))
        self.teleop = CCVLASharedTeleop(
            CCVLASharedTeleopConfig(
                backend="scripted", channel=channel, expert=cfg.expert, wrench_label=cfg.wrench_label
            )
        )
        self.features = dataset_features(self.robot, use_videos=cfg.video)
        self.task = task_description(cfg.task)
        self._teleop_action_processor, self._robot_action_processor, self._robot_observation_processor = (
            make_default_processors()
        )
        self.hold_ticks = round(cfg.hold_s * cfg.fps)
        self.max_ticks = max(1, round(cfg.max_episode_s * cfg.fps))
        self.driver = None
        if cfg.takeover is not None:  # a trained policy drives each episode until the operator takes over
            from lerobot_ccvla_sim.takeover import PolicyDriver

            self.driver = PolicyDriver(cfg.takeover)
        self.teleop.connect()  # lerobot-record's order: teleop, then robot
        self.robot.connect()

    def close(self) -> None:
        """Disconnect the robot and the teleop."""
        if self.robot.is_connected:
            self.robot.disconnect()
        if self.teleop.is_connected:
            self.teleop.disconnect()

    def create_dataset(self, root: Path) -> LeRobotDataset:
        """A fresh write-mode LeRobotDataset at ``root`` (must not exist) with this robot's features."""
        from lerobot.datasets import LeRobotDataset

        dataset = LeRobotDataset.create(
            self.cfg.repo_id,
            self.cfg.fps,
            root=root,
            robot_type=self.robot.name,
            features=self.features,
            use_videos=self.cfg.video,
            streaming_encoding=self.cfg.streaming_encoding and self.cfg.video,
            # room for a whole episode: the unpaced loop may run ahead of the encoder threads, and a full
            # queue would make lerobot drop frames (it only warns)
            encoder_queue_maxsize=self.max_ticks + 1,
            encoder_threads=self.cfg.encoder_threads,
            video_backend="pyav",  # only for reading back; skips the torchcodec probe (no system FFmpeg here)
        )
        self.robot.write_rate_contract(dataset)  # what the robot adds on lerobot-record's first tick
        return dataset

    def record(self, dataset: LeRobotDataset, index: int) -> EpisodeResult:
        """Record episode ``index`` (scene ``index``) into ``dataset`` and save it as one episode."""
        from lerobot.utils.constants import ACTION, OBS_STR
        from lerobot.utils.feature_utils import build_dataset_frame

        robot, teleop = self.robot, self.teleop
        if robot.scene_index != index:  # the scene of connect() is scene config.episode_index = 0
            robot.reset_scene(index)
        robot._start_episode(index)  # the teleop restarts its scripted operator on the new episode serial
        takeover = self._drive_until_takeover(dataset, index) if self.driver is not None else None
        done_tick: int | None = None
        ticks = 0
        for tick in range(self.max_ticks):
            obs = robot.get_observation()
            obs_processed = self._robot_observation_processor(obs)
            observation_frame = build_dataset_frame(dataset.features, obs_processed, prefix=OBS_STR)
            act = teleop.get_action()
            act_processed = self._teleop_action_processor((act, obs))
            robot.send_action(self._robot_action_processor((act_processed, obs)))
            action_frame = build_dataset_frame(dataset.features, act_processed, prefix=ACTION)
            dataset.add_frame({**observation_frame, **action_frame, "task": self.task})
            ticks = tick + 1
            if done_tick is None and (teleop.operator_done or robot.protective_stop):
                done_tick = tick
            if self.cfg.end_on_success and robot.session.succeeded:  # where lerobot-eval's env terminates
                done_tick = tick if done_tick is None else done_tick
                break
            if done_tick is not None and tick - done_tick >= self.hold_ticks:
                break
        dataset.save_episode(parallel_encoding=False)
        dropped = getattr(getattr(dataset.writer, "_streaming_encoder", None), "_dropped_frames", None) or {}
        if any(dropped.values()):  # cannot happen with the queue above; never write a broken episode
            raise RuntimeError(f"the video encoder dropped frames in episode {index}: {dropped}")
        session = robot.session
        return EpisodeResult(
            episode_index=int(index),
            frames=ticks,
            done_frame=done_tick,
            operator_done=bool(teleop.operator_done),
            success=session.succeeded,
            protective_stop=bool(session.protective_stop),
            takeover_tick=None if takeover is None else takeover[0],
            takeover_reason="" if takeover is None else takeover[1],
            takeover_entry=str(getattr(getattr(teleop.backend, "expert", None), "entry", "")),
        )

    def _drive_until_takeover(self, dataset: LeRobotDataset, index: int) -> tuple[int, str]:
        """Let the takeover policy drive scene ``index`` (unrecorded) until the operator takes over; a scene
        the policy stops or succeeds in first is rolled again with an earlier takeover (see
        :mod:`lerobot_ccvla_sim.takeover`)."""
        from lerobot_ccvla_sim.takeover import RETRY_BEFORE_STOP_S, takeover_tick

        cfg = self.cfg
        until = takeover_tick(cfg.seed, index, cfg.takeover.window_s, cfg.fps)
        first = ""
        for attempt in range(3):
            if attempt:
                self.robot.reset_scene(index)
                self.robot._start_episode(index)
            tick, reason = self.driver.run(
                self.robot,
                dataset.features,
                self.task,
                until,
                self._robot_observation_processor,
                seed=(cfg.seed, index, attempt),
            )
            if reason not in ("stopped", "succeeded"):
                return tick, reason if attempt == 0 else f"{reason} (rolled again after {first})"
            first = first if attempt else reason
            # roll again, handing over before the policy's stop or success (after which an evaluation ends);
            # the third roll hands over at once: a plain demonstration
            until = max(0, tick - round(RETRY_BEFORE_STOP_S * cfg.fps)) if attempt == 0 else 0
        raise AssertionError("unreachable: a roll with until=0 never stops")
