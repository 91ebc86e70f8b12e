"""``--robot.type=ccvla_ur5e``: the real UR5e over ur_rtde with VG-ACC at 500 Hz (no MuJoCo, no torch).

Importing this package registers the robot type; ur_rtde is imported only when a robot connects
(``pip install -e ".[ur]"``). lerobot finds the robot class here from the config's module path.
"""

from .config_ccvla_ur5e import CCVLAUR5eConfig
from .robot_ccvla_ur5e import CCVLAUR5e
from .ur_interface import StartRefused, URFault, URRTDEFactory

__all__ = ["CCVLAUR5e", "CCVLAUR5eConfig", "StartRefused", "URFault", "URRTDEFactory"]
