"""π0.5 baseline at CC-VLA's backbone sizes (``--policy.type=ccvla_pi05``): lerobot's ``pi05``, sized.

Importing this package registers the ``ccvla_pi05`` config and the ``ccvla_prompt_state`` processor step; the
modeling module loads on first use of :class:`CCVLAPi05Policy`.
"""

from __future__ import annotations

import importlib
from typing import Any

from lerobot_ccvla.policies.ccvla_pi05.configuration_ccvla_pi05 import CCVLAPi05Config
from lerobot_ccvla.policies.ccvla_pi05.processor_ccvla_pi05 import make_ccvla_pi05_pre_post_processors

__all__ = ["CCVLAPi05Config", "CCVLAPi05Policy", "make_ccvla_pi05_pre_post_processors"]


def __getattr__(name: str) -> Any:
    if name == "CCVLAPi05Policy":
        module = importlib.import_module("lerobot_ccvla.policies.ccvla_pi05.modeling_ccvla_pi05")
        return module.CCVLAPi05Policy
    raise AttributeError(f"module 'lerobot_ccvla.policies.ccvla_pi05' has no attribute {name!r}")
