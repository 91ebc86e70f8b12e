"""CC-VLA (``--policy.type=ccvla``): π0 + force-history encoder + real-time force mapper + sparse-MoE fusion.

Importing this package registers the ``ccvla`` policy config and the ``ccvla_*`` processor steps; the modeling
module (torch model code) loads on first use of :class:`CCVLAPolicy`.

* :mod:`.configuration_ccvla` — :class:`CCVLAConfig` (draccus, ``--policy.*`` flags), variants and stages;
* :mod:`.modeling_ccvla` — :class:`CCVLAPolicy`, a subclass of lerobot's π0;
* :mod:`.processor_ccvla` — ``make_ccvla_pre_post_processors`` and the state-splitting step;
* :mod:`.presets` — backbone sizes (paper, small, tiny);
* :mod:`.force_encoder` — force-history encoder and real-time force mapper;
* :mod:`.moe` — sparse MoE, its residual linear and the batched inference path;
* :mod:`.benchmark` — parameter, latency and train-step benchmark (``python -m ...policies.ccvla.benchmark``).
"""

from __future__ import annotations

import importlib
from typing import Any

from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
from lerobot_ccvla.policies.ccvla.processor_ccvla import make_ccvla_pre_post_processors

__all__ = ["CCVLAConfig", "CCVLAPolicy", "make_ccvla_pre_post_processors"]


def __getattr__(name: str) -> Any:
    if name == "CCVLAPolicy":
        return importlib.import_module("lerobot_ccvla.policies.ccvla.modeling_ccvla").CCVLAPolicy
    raise AttributeError(f"module 'lerobot_ccvla.policies.ccvla' has no attribute {name!r}")
