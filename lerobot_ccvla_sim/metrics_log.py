"""Per-episode metrics that survive ``lerobot-eval`` (which keeps only rewards and success).

Every finished episode appends one JSON line ``{"task": ..., "episode": k, "pid": ..., <metrics>}`` to a JSONL
file. Where it goes, in order: the env's ``metrics_path`` (``--env.metrics_path=...``), else
``$CCVLA_METRICS_DIR/<task>.jsonl``, else ``./outputs/ccvla_metrics/<task>.jsonl``. Appending with one write
per line keeps the file valid when several vectorised workers share it. :func:`read_metrics` loads it back
and :func:`summarize` gives per-metric means.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path


def default_metrics_path(task_id: str) -> Path:
    root = os.environ.get("CCVLA_METRICS_DIR") or os.path.join("outputs", "ccvla_metrics")
    return Path(root) / f"{task_id}.jsonl"


class EpisodeMetricsLog:
    """Appends one JSON line per finished episode."""

    def __init__(self, path: str | os.PathLike | None, task_id: str) -> None:
        self.path = Path(path) if path else default_metrics_path(task_id)
        self.task_id = task_id
        self.count = 0

    def write(self, metrics: dict[str, float]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        row = {"task": self.task_id, "episode": self.count, "pid": os.getpid()}
        row.update({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()})
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        self.count += 1


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """All rows of a metrics JSONL file."""
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def summarize(rows: list[dict]) -> dict[str, float]:
    """Mean of every numeric metric over rows (None/NaN entries skipped)."""
    keys = sorted(
        {k for r in rows for k, v in r.items() if isinstance(v, (int, float)) and k not in ("episode", "pid")}
    )
    out = {}
    for k in keys:
        vals = [
            float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and not math.isnan(float(r[k]))
        ]
        out[k] = sum(vals) / len(vals) if vals else float("nan")
    return out
