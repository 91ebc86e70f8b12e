"""Reporting helpers of CC-VLA's non-strict weight loading: what a load did, and quieting pi0's key fixer."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field


class _DropRecordsFromFunction(logging.Filter):
    """Drops the records at or below ``max_level`` logged from the function named ``func_name``."""

    def __init__(self, func_name: str, max_level: int = logging.WARNING) -> None:
        super().__init__()
        self.func_name = func_name
        self.max_level = max_level

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.funcName == self.func_name and record.levelno <= self.max_level)


@contextmanager
def quiet_root_records_from(func_name: str) -> Iterator[None]:
    """Silence the root-logger warnings of one library function for the duration of a call.

    pi0's key fixer logs through the root logger (``logging.warning(...)``). A filter on the root logger
    sees exactly those records (records propagated from named loggers bypass the root logger's filters),
    so this drops only that function's WARNING/INFO/DEBUG records and leaves ``logging.disable`` and
    every logger level as the user set them. If the root logger has no handler, a ``NullHandler`` stands
    in meanwhile, so that ``logging.warning`` does not run ``basicConfig`` on the user's behalf.
    """
    root = logging.getLogger()
    quiet = _DropRecordsFromFunction(func_name)
    placeholder = logging.NullHandler() if not root.handlers else None
    root.addFilter(quiet)
    if placeholder is not None:
        root.addHandler(placeholder)
    try:
        yield
    finally:
        root.removeFilter(quiet)
        if placeholder is not None:
            root.removeHandler(placeholder)


@dataclass
class LoadReport:
    """What a non-strict weight load did (``policy.load_report``)."""

    source: str
    loaded: int = 0
    fresh_new_modules: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[str] = field(default_factory=list)

    def summary(self) -> str:
        def show(keys: list[str]) -> str:
            return ", ".join(keys[:10]) + (f" … (+{len(keys) - 10})" if len(keys) > 10 else "")

        lines = [f"weights from {self.source}: {self.loaded} tensors loaded"]
        if self.fresh_new_modules:
            lines.append(
                f"  {len(self.fresh_new_modules)} new-module tensors fresh (force encoders, fusion, MoE)"
            )
        for label, keys in (("missing", self.missing), ("unexpected", self.unexpected)):
            if keys:
                lines.append(f"  {len(keys)} {label}: {show(keys)}")
        if self.mismatched:
            lines.append(f"  {len(self.mismatched)} shape-mismatched (kept fresh): {show(self.mismatched)}")
        return "\n".join(lines)
