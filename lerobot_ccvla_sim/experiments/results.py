"""Result tables from ``lerobot-eval`` runs: success with a 95 % interval, protective stops, WB force error.

Each evaluated cell (a method on a task condition) is one ``lerobot-eval`` output directory plus the metrics
JSONL its env wrote (``--env.metrics_path``, see :mod:`lerobot_ccvla_sim.metrics_log`). Success comes from the
metrics rows (task success and no protective stop, one row per episode) and is checked against the
``pc_success`` of lerobot's ``eval_info.json`` when it is there, so a table never mixes up runs.

::

    python -m lerobot_ccvla_sim.experiments.results outputs/exp8   # every <cell>/eval_info.json below it
    python -m lerobot_ccvla_sim.experiments.results outputs/a outputs/b --method ccvla-noise0.5 \
        --method ccvla-noise1-smooth7 --merge-sampling               # one row per method across work dirs
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

from lerobot_ccvla_sim.metrics_log import read_metrics

PAPER_CONDITIONS = ("pb_base", "pb_ood", "pi_base", "pi_pro", "ow_base", "wb_base")  # Fig. 6's six
ALL_CONDITIONS = (*PAPER_CONDITIONS, "wb_ood")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion, as fractions; (nan, nan) for n = 0."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class CellResult:
    """One method on one condition."""

    method: str
    condition: str
    episodes: int
    successes: int
    stops: int
    force_error_pct: float  # mean per-episode WB force-tracking error (%), nan where not a WB task

    @property
    def success(self) -> float:
        return self.successes / self.episodes if self.episodes else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return wilson(self.successes, self.episodes)

    @property
    def stop_rate(self) -> float:
        return self.stops / self.episodes if self.episodes else float("nan")


def evaluated_rows(rows: list[dict]) -> list[dict]:
    """The rows of the episodes lerobot-eval counted: one per reset seed, first come.

    A vector env keeps stepping finished sub-envs until the whole batch is done; those autoreset
    episodes (``seed`` None) are not lerobot's episodes and are dropped, as are repeats of a seed.
    """
    out, seen = [], set()
    for r in rows:
        seed = r.get("seed")
        if seed is None or seed in seen:
            continue
        seen.add(seed)
        out.append(r)
    return out


def cell_from_rows(method: str, condition: str, rows: list[dict]) -> CellResult:
    """Aggregate the metrics rows of one cell (see :func:`evaluated_rows`)."""
    rows = evaluated_rows(rows)
    # the env's force_tracking_error is already a percentage (WipeBoard.force_tracking_error)
    errors = [float(r["force_tracking_error"]) for r in rows if r.get("force_tracking_error") is not None]
    errors = [e for e in errors if math.isfinite(e)]
    return CellResult(
        method=method,
        condition=condition,
        episodes=len(rows),
        successes=sum(int(bool(r.get("success"))) for r in rows),
        stops=sum(int(bool(r.get("protective_stop"))) for r in rows),
        force_error_pct=sum(errors) / len(errors) if errors else float("nan"),
    )


def load_cell(method: str, condition: str, eval_dir: Path, metrics_path: Path) -> CellResult:
    """Read one evaluated cell; raise ``ValueError`` when the metrics and lerobot's own success disagree."""
    cell = cell_from_rows(method, condition, read_metrics(metrics_path))
    info_path = Path(eval_dir) / "eval_info.json"
    if info_path.exists():
        overall = json.loads(info_path.read_text()).get("overall", {})
        n, pc = overall.get("n_episodes"), overall.get("pc_success")
        if n is not None and int(n) != cell.episodes:
            raise ValueError(f"{metrics_path}: {cell.episodes} metrics rows but lerobot-eval ran {n}")
        if pc is not None and abs(float(pc) - 100 * cell.success) > 1e-6:
            raise ValueError(
                f"{metrics_path}: success {100 * cell.success:.1f} % from the metrics but lerobot-eval's "
                f"pc_success is {pc} (a metrics file shared by two runs?)"
            )
    return cell


def _pct(x: float) -> str:
    return "—" if math.isnan(x) else f"{100 * x:.0f}"


def format_table(cells: list[CellResult], conditions: tuple[str, ...] = ALL_CONDITIONS) -> str:
    """Markdown: one row per method; per condition success % [95 % CI] (stop %); the six's mean."""
    methods = list(dict.fromkeys(c.method for c in cells))
    by = {(c.method, c.condition): c for c in cells}
    present = [k for k in conditions if any((m, k) in by for m in methods)]
    head = "| method | " + " | ".join(present) + " | mean of the paper's six |"
    lines = [head, "|" + "---|" * (len(present) + 2)]
    for m in methods:
        row = []
        for k in present:
            c = by.get((m, k))
            if c is None:
                row.append("")
                continue
            lo, hi = c.interval
            text = f"{_pct(c.success)} [{_pct(lo)}–{_pct(hi)}] (stop {_pct(c.stop_rate)})"
            if not math.isnan(c.force_error_pct):
                text += f", F err {c.force_error_pct:.1f} %"
            row.append(text + f", n={c.episodes}")
        six = [by[(m, k)].success for k in PAPER_CONDITIONS if (m, k) in by]
        mean = f"{100 * sum(six) / len(six):.1f} ({len(six)}/6)" if six else "—"
        lines.append(f"| {m} | " + " | ".join(row) + f" | {mean} |")
    return "\n".join(lines)


def discover(root: Path) -> list[CellResult]:
    """Every cell under ``root`` as ``<root>/eval/<method>/<condition>/{eval_info.json,metrics.jsonl}``."""
    cells = []
    for metrics in sorted(Path(root).glob("eval/*/*/metrics.jsonl")):
        cells.append(load_cell(metrics.parent.parent.name, metrics.parent.name, metrics.parent, metrics))
    return cells


def base_method(label: str) -> str:
    """``ccvla-noise0.5-smooth7`` → ``ccvla``: the method of a cell label without its sampling suffix
    (``-noise<std>``, ``-smooth<window>``, ``-replan<n>``, ``-blend<m>``, ``-drop<N>``, ``-bt<N>``,
    ``-seek<v>``)."""
    return re.split(r"-(?:noise|smooth|replan|blend|drop|bt|seek)\d", label, maxsplit=1)[0]


def select(cells: list[CellResult], labels: list[str] | None, merge_sampling: bool) -> list[CellResult]:
    """Keep the cells whose label is in ``labels`` (None: all); with ``merge_sampling`` name each by its base
    method, so the sampling chosen per family becomes one row per method. Raises ``ValueError`` when two kept
    cells would share a (method, condition) slot."""
    kept = [c for c in cells if labels is None or c.method in labels]
    if merge_sampling:
        kept = [replace(c, method=base_method(c.method)) for c in kept]
    clash = sorted(k for k, n in Counter((c.method, c.condition) for c in kept).items() if n > 1)
    if clash:
        raise ValueError(f"several cells for {clash}: pick one label per method and condition with --method")
    return kept


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", type=Path, nargs="+", help="experiment folders with eval/<method>/<condition>/")
    ap.add_argument(
        "--method",
        action="append",
        default=None,
        help="keep only this cell label (e.g. ccvla-noise0.5); repeat for several (default: every cell)",
    )
    ap.add_argument(
        "--merge-sampling",
        action="store_true",
        help="one row per method: ccvla-noise0.5 and ccvla-noise1-smooth7 both count as ccvla",
    )
    args = ap.parse_args(argv)
    cells = [c for root in args.roots for c in discover(root)]
    try:
        cells = select(cells, args.method, args.merge_sampling)
    except ValueError as e:
        print(e)
        return 2
    if not cells:
        print(f"no eval/<method>/<condition>/metrics.jsonl under {', '.join(map(str, args.roots))}")
        return 1
    print(format_table(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
