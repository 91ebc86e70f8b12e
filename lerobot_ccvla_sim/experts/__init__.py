"""Scripted experts for every task family; :func:`make_expert` picks the one for a task id."""

from __future__ import annotations

import importlib

from lerobot_ccvla_sim.experts.base import Expert, WaypointExpert, run_episode  # noqa: F401

EXPERT_CLASSES: dict[str, tuple[str, str]] = {
    "wb": ("lerobot_ccvla_sim.experts.wipe", "WipeExpert"),
    "pb": ("lerobot_ccvla_sim.experts.push_button", "PushButtonExpert"),
    "pi": ("lerobot_ccvla_sim.experts.insert_plug", "InsertPlugExpert"),
    "ow": ("lerobot_ccvla_sim.experts.open_window", "OpenWindowExpert"),
}


def expert_class(spec: str) -> type[Expert]:
    """The expert class that ``spec`` = ``"module:Class"`` names (``--expert``, ``--teleop.expert``).

    Raises ValueError saying what is wrong: not of that form, not importable, or not an :class:`Expert`."""
    module, sep, name = spec.partition(":")
    if not (module and sep and name):
        raise ValueError(
            f"{spec!r} must be 'module:Class', e.g. "
            "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert"
        )
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{spec!r} cannot be imported ({e})") from None
    if not (isinstance(cls, type) and issubclass(cls, Expert)):
        raise ValueError(f"{spec!r} is not a lerobot_ccvla_sim.experts.base.Expert subclass")
    return cls


def make_expert(task_id: str, **kwargs) -> Expert:
    """The scripted expert of a task condition (``"wb_base"``, ``"PI-pro"`` ...), built with ``kwargs``."""
    from lerobot_ccvla_sim.tasks import canonical_task_id

    family = canonical_task_id(task_id).split("_")[0]
    module, name = EXPERT_CLASSES[family]
    return getattr(importlib.import_module(module), name)(**kwargs)
