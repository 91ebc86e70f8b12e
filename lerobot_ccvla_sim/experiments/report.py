"""The report of a :mod:`.reproduce` run: ``results.json``, ``results.md``, ``fig6.png``, ``fig7.png``.

Reads every evaluated cell under ``<work>/eval/<cell>/<condition>/`` (:func:`.results.discover`, which checks
the metrics against lerobot-eval's own success) and the WB force profiles the env wrote next to them
(``trace.jsonl``, ``--env.trace_path``). Tables, as in the paper:

* Fig. 6: success % [95 % Wilson interval] per method and condition, and the mean over the six conditions;
* Table I: the WB force-tracking error per method, WB-base and WB-OOD;
* Table II: the trained CC-VLA's chunks on WB-base with no VG-ACC, fixed K_low, fixed K_high and variable K;
* the ablations: multi-stage vs single-stage (PB-base, PI-base), with vs without the history encoder (PI-pro).

Fig. 7's analogue: z-force profiles of the first five WB trials per method (the lowest evaluation seeds), the
40 N reference and each protective stop marked.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from lerobot_ccvla_sim.experiments.results import PAPER_CONDITIONS, CellResult, discover
from lerobot_ccvla_sim.metrics_log import read_metrics

WB_REFERENCE_N = 40.0  # the demonstrated normal force of WB (DESIGN §4)
STOP_FORCE_N = 75.0  # VG-ACC's protective stop (filtered |F|)
CONDITION_LABELS = {
    "pb_base": "PB-base",
    "pb_ood": "PB-OOD",
    "pi_base": "PI-base",
    "pi_pro": "PI-pro",
    "ow_base": "OW",
    "wb_base": "WB-base",
    "wb_ood": "WB-OOD",
}
ABLATION_LABELS = {"ccvla_single_stage": "CC-VLA, single stage", "ccvla_no_history": "CC-VLA, no history"}
TABLE2_MODES = (
    ("position", "wo VG-ACC"),
    ("fixed_low", "K_low"),
    ("fixed_high", "K_high"),
    ("variable", "K_vari"),
)


def method_label(key: str) -> str:
    """The printed name of a cell label (a method id, an ablation id or ``ccvla@<controller mode>``)."""
    from lerobot_ccvla_sim.experiments.reproduce import METHODS

    if key in METHODS:
        return METHODS[key].label
    if key in ABLATION_LABELS:
        return ABLATION_LABELS[key]
    if key.startswith("ccvla@"):
        return f"CC-VLA, {dict(TABLE2_MODES).get(key[6:], key[6:])}"
    return key


def _pct(x: float) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.0f}"


def _cell_text(c: CellResult | None) -> str:
    if c is None:
        return ""
    lo, hi = c.interval
    return f"{_pct(c.success)} [{_pct(lo)}–{_pct(hi)}], stop {_pct(c.stop_rate)}"


def _force_text(c: CellResult | None) -> str:
    if c is None:
        return ""
    # the env's error is undefined (nan) in an episode whose pad never settled on the board
    err = "never in contact" if math.isnan(c.force_error_pct) else f"{c.force_error_pct:.1f} %"
    return f"{err} (success {_pct(c.success)}, stop {_pct(c.stop_rate)})"


def six_mean(by: dict, method: str) -> tuple[float, int]:
    """Mean success over the paper's six conditions that ``method`` has, and how many it has."""
    vals = [by[(method, k)].success for k in PAPER_CONDITIONS if (method, k) in by]
    return (sum(vals) / len(vals) if vals else float("nan")), len(vals)


def fig6_table(by: dict, methods: list[str]) -> str:
    conds = [k for k in PAPER_CONDITIONS if any((m, k) in by for m in methods)]
    lines = [
        "| method | " + " | ".join(CONDITION_LABELS[k] for k in conds) + " | average |",
        "|" + "---|" * (len(conds) + 2),
    ]
    for m in methods:
        if not any((m, k) in by for k in conds):
            continue
        mean, n = six_mean(by, m)
        avg = f"**{_pct(mean)}**" + ("" if n == 6 else f" ({n}/6)")
        lines.append(
            f"| {method_label(m)} | " + " | ".join(_cell_text(by.get((m, k))) for k in conds) + f" | {avg} |"
        )
    return "\n".join(lines)


def table1(by: dict, methods: list[str]) -> str:
    rows = [m for m in methods if (m, "wb_base") in by or (m, "wb_ood") in by]
    if not rows:
        return ""
    lines = ["| method | WB-base | WB-OOD |", "|---|---|---|"]
    for m in rows:
        base, ood = _force_text(by.get((m, "wb_base"))), _force_text(by.get((m, "wb_ood")))
        lines.append(f"| {method_label(m)} | {base} | {ood} |")
    return "\n".join(lines)


def table2_cells(by: dict) -> dict[str, CellResult]:
    """Table II's cells by controller mode: ``ccvla@<mode>``, the variable mode falling back to ``ccvla``."""
    out = {}
    for mode, _ in TABLE2_MODES:
        c = by.get((f"ccvla@{mode}", "wb_base")) or (
            by.get(("ccvla", "wb_base")) if mode == "variable" else None
        )
        if c is not None:
            out[mode] = c
    return out


def table2(by: dict) -> str:
    cells = table2_cells(by)
    if len(cells) < 2:
        return ""
    modes = [(m, lbl) for m, lbl in TABLE2_MODES if m in cells]
    lines = ["| WB-base | " + " | ".join(lbl for _, lbl in modes) + " |", "|" + "---|" * (len(modes) + 1)]
    lines.append("| force error | " + " | ".join(_force_text(cells[m]) for m, _ in modes) + " |")
    return "\n".join(lines)


def ablation_table(by: dict) -> str:
    pairs = [("ccvla_single_stage", ("pb_base", "pi_base")), ("ccvla_no_history", ("pi_pro",))]
    lines = []
    for abl, conds in pairs:
        for k in conds:
            if (abl, k) in by:
                lines.append(
                    f"| {CONDITION_LABELS[k]} | {method_label(abl)} | {_cell_text(by[(abl, k)])} | "
                    f"{_cell_text(by.get(('ccvla', k)))} |"
                )
    if not lines:
        return ""
    return "\n".join(["| condition | ablation | ablated | CC-VLA |", "|---|---|---|---|", *lines])


def read_traces(work: Path, condition: str) -> dict[str, list[dict]]:
    """``{cell label: the first five episodes' profiles (lowest seeds)}`` of ``condition``."""
    out = {}
    for path in sorted(Path(work).glob(f"eval/*/{condition}/trace.jsonl")):
        rows = [r for r in read_metrics(path) if r.get("seed") is not None]
        first = {}
        for r in sorted(rows, key=lambda r: r["seed"]):
            first.setdefault(r["seed"], r)
        out[path.parent.parent.name] = list(first.values())[:5]
    return out


def plot_fig6(by: dict, methods: list[str], path: Path) -> bool:
    """Grouped bars: success per condition (and the average) per method, 95 % intervals as whiskers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [m for m in methods if any((m, k) in by for k in PAPER_CONDITIONS)]
    conds = [k for k in PAPER_CONDITIONS if any((m, k) in by for m in rows)]
    if not rows or not conds:
        return False
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * (len(conds) + 1)), 3.6))
    width = 0.8 / len(rows)
    for i, m in enumerate(rows):
        xs, ys, lo, hi = [], [], [], []
        for j, k in enumerate(conds):
            c = by.get((m, k))
            if c is None:
                continue
            a, b = c.interval
            xs.append(j + i * width)
            ys.append(100 * c.success)
            lo.append(100 * (c.success - a))
            hi.append(100 * (b - c.success))
        mean, _ = six_mean(by, m)
        xs.append(len(conds) + i * width)
        ys.append(100 * mean)
        lo.append(0)
        hi.append(0)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=method_label(m))
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(conds) + 1)])
    ax.set_xticklabels([CONDITION_LABELS[k] for k in conds] + ["average"])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Fig. 6 analogue: success per condition, 95 % intervals")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_fig7(work: Path, methods: list[str], path: Path) -> bool:
    """z-force profiles of the first five WB trials per method (rows: WB-base, WB-OOD where evaluated)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = [k for k in ("wb_base", "wb_ood") if read_traces(work, k)]
    if not conds:
        return False
    traces = {k: read_traces(work, k) for k in conds}
    cols = [m for m in methods if any(m in traces[k] for k in conds)]
    if not cols:
        return False
    fig, axes = plt.subplots(
        len(conds), len(cols), figsize=(3.2 * len(cols), 2.6 * len(conds)), squeeze=False
    )
    for i, k in enumerate(conds):
        for j, m in enumerate(cols):
            ax = axes[i][j]
            for r in traces[k].get(m, []):
                (line,) = ax.plot(r["t"], r["fz"], lw=0.7)
                if (
                    r.get("protective_stop") and r["t"]
                ):  # the stop watches |F| (all axes): mark it on its limit
                    ax.plot(r["t"][-1], STOP_FORCE_N, "x", color=line.get_color(), ms=8, mew=2)
            ax.axhline(WB_REFERENCE_N, color="k", ls="--", lw=0.8)
            ax.axhline(STOP_FORCE_N, color="r", ls=":", lw=0.8)
            ax.set_title(f"{method_label(m)}, {CONDITION_LABELS[k]}", fontsize=8)
            ax.set_xlabel("t (s)", fontsize=7)
            ax.set_ylabel("F_z (N)", fontsize=7)
            ax.tick_params(labelsize=7)
    fig.suptitle(
        "Fig. 7 analogue: filtered z force, first five WB trials (-- 40 N reference, : 75 N |F| limit, "
        "x protective stop)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def write_report(work: Path, plan: dict[str, Any], cost: dict[str, float]) -> dict[str, Any]:
    """Write ``results.json``, ``results.md`` and the figures under ``work``; return the markdown and the
    figure paths."""
    from lerobot_ccvla_sim.experiments.reproduce import EXTRA_METHODS, FIG6_METHODS

    work = Path(work)
    cells = discover(work) if (work / "eval").exists() else []
    by = {(c.method, c.condition): c for c in cells}
    known = [*FIG6_METHODS, *EXTRA_METHODS]
    methods = [m for m in known if any(c.method == m for c in cells)]
    sections = [
        ("Fig. 6 analogue: success % [95 % interval], protective-stop %", fig6_table(by, methods)),
        ("Table I analogue: WB force-tracking error", table1(by, methods)),
        ("Table II analogue: CC-VLA's chunks under each controller", table2(by)),
        ("Ablations", ablation_table(by)),
    ]
    md = [f"# Reproduction ({len(cells)} cells)", ""]
    keys = ("steps_wall_s", "steps_cpu_s", "planned_wall_s", "wall_s")
    minutes = {k: cost.get(k, 0.0) / 60 for k in keys}
    md.append(
        "The plan's steps took {steps_wall_s:.1f} min of wall time, {steps_cpu_s:.1f} min of CPU time "
        "(planned {planned_wall_s:.1f} min; this call {wall_s:.1f} min); ".format(**minutes)
        + f"{plan.get('episodes')} episodes per cell from seed {plan.get('seed')}."
    )
    for title, body in sections:
        if body:
            md += ["", f"## {title}", "", body]
    markdown = "\n".join(md) + "\n"
    figures = []
    if plot_fig6(by, methods, work / "fig6.png"):
        figures.append(str(work / "fig6.png"))
    if plot_fig7(work, methods, work / "fig7.png"):
        figures.append(str(work / "fig7.png"))
    data = {
        "plan": plan,
        "cost": cost,
        "cells": [
            {
                "method": c.method,
                "condition": c.condition,
                "episodes": c.episodes,
                "successes": c.successes,
                "success": c.success,
                "interval95": list(c.interval),
                "stop_rate": c.stop_rate,
                "force_error_pct": None if math.isnan(c.force_error_pct) else c.force_error_pct,
            }
            for c in cells
        ],
        "fig6_average": {m: six_mean(by, m)[0] for m in methods},
        "figures": figures,
    }
    work.mkdir(parents=True, exist_ok=True)
    (work / "results.json").write_text(json.dumps(_finite(data), indent=1, allow_nan=False))
    (work / "results.md").write_text(markdown)
    return {"markdown": markdown, "figures": figures, "data": data}


def _finite(x: Any) -> Any:
    """``x`` with every NaN/Inf float replaced by None (strict JSON), paths as strings."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x
