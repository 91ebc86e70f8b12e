"""CC-VLA for LeRobot: the policy, the VG-ACC controller and the data contract (no MuJoCo here).

* :mod:`lerobot_ccvla.schema` — the data contract (feature names, rates, frames), numpy only;
* :mod:`lerobot_ccvla.control` — VG-ACC and the shared-teleop math, numpy only (a robot-side process imports
  just this, without torch or lerobot);
* :mod:`lerobot_ccvla.policies.ccvla` — the policy (``--policy.type=ccvla``), laid out as lerobot's policies.

Importing this package is cheap: the policy names below load on first use. lerobot's plugin discovery imports
``lerobot_policy_ccvla``, which imports :mod:`lerobot_ccvla.policies.ccvla` and so registers the policy and
its processor steps before any saved ``policy_preprocessor.json`` loads.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "CCVLAConfig": "lerobot_ccvla.policies.ccvla.configuration_ccvla",
    "CCVLAPolicy": "lerobot_ccvla.policies.ccvla.modeling_ccvla",
    "make_ccvla_pre_post_processors": "lerobot_ccvla.policies.ccvla.processor_ccvla",
}
__all__ = ["CCVLAConfig", "CCVLAPolicy", "make_ccvla_pre_post_processors", "schema"]


def __getattr__(name: str) -> Any:
    if name == "schema":
        return importlib.import_module("lerobot_ccvla.schema")
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lerobot_ccvla' has no attribute {name!r}")
