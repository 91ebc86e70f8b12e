"""CC-VLA for LeRobot: policy, processors, the VG-ACC controller and the data contract (no MuJoCo here).

Importing the package registers ``--policy.type=ccvla`` and the ``ccvla_*`` processor steps (they must be
registered before a saved ``policy_preprocessor.json`` loads).
"""

from lerobot_ccvla import schema  # noqa: F401
from lerobot_ccvla.configuration_ccvla import CCVLAConfig  # noqa: F401
from lerobot_ccvla.processor_ccvla import make_ccvla_pre_post_processors  # noqa: F401
