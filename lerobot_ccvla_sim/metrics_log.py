"""Per-episode metrics that survive ``lerobot-eval`` (which keeps only rewards and success).

Every finished episode appends one JSON line ``{"task": ..., "episode": k, "pid": ..., "seed": s, <metrics>}``
to a JSONL file (``episode`` counts per env instance, ``pid`` names the process, ``seed`` is the episode's
reset seed, ``None`` after an autoreset; ``lerobot-eval`` seeds its episode i with ``--seed`` + i). Where it
goes, in order: the env's ``metrics_path`` (``--env.metrics_path=...``), else
``$CCVLA_METRICS_DIR/<task>.jsonl``, else ``./outputs/ccvla_metrics/<task>.jsonl``. Each line goes out in one
``write(2)`` on an ``O_APPEND`` descriptor, so the processes of an ``AsyncVectorEnv`` (or parallel evals)
sharing the file never interleave or overwrite each other's lines. :func:`read_metrics` loads it back and
:func:`summarize` gives per-metric means.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

_ROW_IDS = ("episode", "pid", "seed")  # identify a row; not metrics


def default_metrics_path(task_id: str) -> Path:
    root = os.environ.get("CCVLA_METRICS_DIR") or os.path.join("outputs", "ccvla_metrics")
    return Path(root) / f"{task_id}.jsonl"


class EpisodeMetricsLog:
    """Appends one JSON line per finished episode."""

    def __init__(self, path: str | os.PathLike | None, task_id: str) -> None:
        self.path = Path(path) if path else default_metrics_path(task_id)
        self.task_id = task_id
        self.count = 0

    def write(self, metrics: dict[str, float], seed: int | None = None) -> None:
        """Append one episode's row (NaN metrics become ``null``); ``seed``: the episode's reset seed."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        row = {"task": self.task_id, "episode": self.count, "pid": os.getpid(), "seed": seed}
        row.update({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()})
        append_line(self.path, json.dumps(row))
        self.count += 1


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append ``line`` + newline with one ``write(2)`` on an ``O_APPEND`` descriptor (no userspace buffering).

    With ``O_APPEND``, moving to the end of the file and writing are one atomic step, so no process
    overwrites another's line, and on a local file system one ``write`` is not split by other writers
    (network file systems may not honour ``O_APPEND``: give each evaluation its own ``metrics_path``). A
    short write, which only a full disk or a signal causes on a regular file, is completed by more appends.
    """
    data = memoryview((line + "\n").encode("utf-8"))
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        while data:
            data = data[os.write(fd, data) :]
    finally:
        os.close(fd)


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """All rows of a metrics JSONL file."""
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def summarize(rows: list[dict]) -> dict[str, float]:
    """Mean of every numeric metric over rows (None/NaN entries skipped)."""
    keys = sorted(
        {k for r in rows for k, v in r.items() if isinstance(v, (int, float)) and k not in _ROW_IDS}
    )
    out = {}
    for k in keys:
        vals = [
            float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and not math.isnan(float(r[k]))
        ]
        out[k] = sum(vals) / len(vals) if vals else float("nan")
    return out
