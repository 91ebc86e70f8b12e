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


def make_expert(task_id: str, **kwargs) -> Expert:
    """The scripted expert of a task condition (``"wb_base"``, ``"PI-pro"`` ...), built with ``kwargs``."""
    from lerobot_ccvla_sim.tasks import canonical_task_id

    family = canonical_task_id(task_id).split("_")[0]
    module, name = EXPERT_CLASSES[family]
    return getattr(importlib.import_module(module), name)(**kwargs)
