"""CC-VLA for LeRobot: policy, processors, the VG-ACC controller and the data contract (no MuJoCo here)."""

from lerobot_ccvla import schema  # noqa: F401
