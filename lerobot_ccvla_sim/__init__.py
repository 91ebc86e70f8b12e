"""MuJoCo side of CC-VLA: the UR5e simulator, tasks, experts, gym env, robot and teleoperator.

Importing this package registers the lerobot types ``--env.type=ccvla_sim``, ``--robot.type=ccvla_ur5e_sim``
and ``--teleop.type=ccvla_shared_teleop``, and one gymnasium id per task condition,
``lerobot_ccvla_sim/<task>`` (e.g. ``lerobot_ccvla_sim/wb_base``).
"""

import os

# Headless rendering: must be set before the first ``import mujoco`` anywhere in the process.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from lerobot_ccvla_sim.env_config import GYM_NAMESPACE, CCVLASimEnvConfig  # noqa: E402, F401
from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig  # noqa: E402, F401
from lerobot_ccvla_sim.tasks import available_tasks, make_task  # noqa: E402
from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig  # noqa: E402, F401


def _register_gym_ids() -> None:
    for task_id in available_tasks():
        gym_id = f"{GYM_NAMESPACE}/{task_id}"
        if gym_id not in gym.registry:
            gym.register(
                id=gym_id,
                entry_point="lerobot_ccvla_sim.env:CCVLASimEnv",
                max_episode_steps=make_task(task_id).info.max_steps,
                kwargs={"task": task_id},
            )


_register_gym_ids()
