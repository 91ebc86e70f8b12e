"""Discovery shim: installed as the top-level module ``lerobot_policy_ccvla``.

lerobot's ``register_third_party_plugins()`` imports every installed distribution whose name starts with
``lerobot_policy_`` (and the other device prefixes). This module only imports the policy package, the real
robot package and the sim package, which register the ``ccvla`` policy, its processor steps, the real
``ccvla_ur5e`` robot, the ``ccvla_sim`` env, the ``ccvla_ur5e_sim`` robot and the ``ccvla_shared_teleop``
teleoperator. It must never register anything itself: it lives under two module names.
"""

import lerobot_ccvla.policies.ccvla  # noqa: F401
import lerobot_ccvla.policies.ccvla_pi05  # noqa: F401
import lerobot_ccvla.robots.ur5e  # noqa: F401
import lerobot_ccvla_sim  # noqa: F401
