"""MuJoCo side of CC-VLA: the UR5e simulator, tasks, experts, gym env, robot and teleoperator."""

import os

# Headless rendering: must be set before the first ``import mujoco`` anywhere in the process.
os.environ.setdefault("MUJOCO_GL", "egl")
