"""Where an insertion search goes: the TCP's path on the socket face, in evaluations and demonstrations.

``python -m lerobot_ccvla_sim.experiments.search_paths --trace <trace.jsonl> [--metrics <metrics.jsonl>]
[--dataset <LeRobotDataset root>] [--plot search.png]`` prints one row per traced episode
(``--env.trace_path`` of a ``lerobot-eval`` run, 100 Hz TCP positions) and a summary of the dataset's
demonstrations (10 Hz states): when the tool reached the face, how long it searched there, how fast it moved
on it and how far it got from where it landed. ``--plot`` draws the paths on the face, relative to the
landing.

The search is the stretch from the *landing* (the first sample, after a descent of ≥ 2 cm from the start, from
which the TCP's height stays within 1 mm for 0.3 s) to the *insertion* (the TCP 3 mm below its landing
height) or the episode's end. Speed is the path length of the 10 Hz-resampled horizontal positions over the
search time; the excursion is the largest horizontal distance from the landing point. Positions in m, base
frame.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from statistics import median

import numpy as np

from lerobot_ccvla.schema import POSE_NAMES
from lerobot_ccvla_sim.metrics_log import read_metrics

DESCENT_M = 0.02  # the tool must have come down this far before a landing counts
SETTLE_M, SETTLE_S = 0.001, 0.3  # a landing: the height stays within SETTLE_M for SETTLE_S
INSERTED_M = 0.003  # the search ends when the TCP is this far below its landing height


@dataclass(frozen=True)
class Search:
    """One search on the face: ``landing_s`` (s since the episode start), ``duration_s``, ``speed_mm_s``,
    ``excursion_mm`` and the horizontal path ``xy_mm`` ``(N, 2)`` relative to the landing point."""

    landing_s: float
    duration_s: float
    speed_mm_s: float
    excursion_mm: float
    xy_mm: np.ndarray


def find_search(t: np.ndarray, xyz: np.ndarray) -> Search | None:
    """The search of one episode: ``t`` ``(N,)`` s, ``xyz`` ``(N, 3)`` m; ``None`` if it never landed."""
    t, xyz = np.asarray(t, dtype=float), np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(t) != len(xyz):
        raise ValueError(f"expected t (N,) and xyz (N, 3), got {t.shape} and {xyz.shape}")
    if len(t) < 2:
        return None
    z = xyz[:, 2]
    dt = float(np.median(np.diff(t)))
    window = max(1, int(round(SETTLE_S / dt)))
    landing = None
    for i in np.flatnonzero(z[0] - z >= DESCENT_M):
        seg = z[i : i + window + 1]
        if len(seg) > window and np.ptp(seg) <= SETTLE_M:
            landing = int(i)
            break
    if landing is None:
        return None
    below = np.flatnonzero(z[landing:] < z[landing] - INSERTED_M)
    end = landing + int(below[0]) if len(below) else len(z) - 1
    xy = (xyz[landing : end + 1, :2] - xyz[landing, :2]) * 1000.0
    step = max(1, int(round(0.1 / dt)))
    coarse = xy[::step]
    path = float(np.linalg.norm(np.diff(coarse, axis=0), axis=1).sum()) if len(coarse) > 1 else 0.0
    duration = float(t[end] - t[landing])
    return Search(
        landing_s=float(t[landing] - t[0]),
        duration_s=duration,
        speed_mm_s=path / duration if duration > 0 else 0.0,
        excursion_mm=float(np.linalg.norm(xy, axis=1).max()),
        xy_mm=xy,
    )


def read_tcp_traces(path: str | Path) -> list[dict]:
    """The episodes of an ``--env.trace_path`` file; each needs ``t`` and ``tcp`` (traces written since the
    TCP was added to them)."""
    rows = read_metrics(path)  # any JSONL: one episode per line
    for k, r in enumerate(rows):
        if "tcp" not in r:
            raise ValueError(
                f"{path}: episode {k} has no 'tcp' samples; the trace predates them: evaluate again with "
                "--env.trace_path"
            )
    return rows


def demonstration_searches(root: str | Path) -> list[Search]:
    """The searches of a LeRobotDataset's episodes, from its ``observation.state`` (``tcp.x/y/z`` by name)."""
    import pandas as pd

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text(encoding="utf-8"))
    names = info["features"]["observation.state"]["names"]
    missing = [n for n in POSE_NAMES[:3] if n not in names]
    if missing:
        raise ValueError(f"{root}: observation.state has no {missing}; record with this plugin")
    cols = [names.index(n) for n in POSE_NAMES[:3]]
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise ValueError(f"{root}: no data/*/*.parquet files")
    frames = pd.concat(
        [pd.read_parquet(f, columns=["episode_index", "timestamp", "observation.state"]) for f in files]
    )
    out = []
    for _, ep in frames.groupby("episode_index", sort=True):
        state = np.stack(ep["observation.state"].to_numpy())
        found = find_search(ep["timestamp"].to_numpy(), state[:, cols])
        if found is not None:
            out.append(found)
    return out


def _summary(label: str, searches: list[Search]) -> str:
    if not searches:
        return f"{label}: no search found"

    def spread(xs: list[float]) -> str:
        return f"{median(xs):.1f} [{np.percentile(xs, 10):.1f}–{np.percentile(xs, 90):.1f}]"

    return (
        f"{label}, {len(searches)} searches, median [10th–90th percentile]: "
        f"duration {spread([s.duration_s for s in searches])} s, "
        f"speed {spread([s.speed_mm_s for s in searches])} mm/s, "
        f"excursion {spread([s.excursion_mm for s in searches])} mm"
    )


def plot(path: str | Path, episodes: list[tuple[str, Search]], demos: list[Search]) -> None:
    """The paths on the face relative to the landing point: demonstrations grey, evaluations coloured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for k, s in enumerate(demos[:20]):
        ax.plot(s.xy_mm[:, 0], s.xy_mm[:, 1], color="0.7", lw=0.6, label="demonstrations" if k == 0 else None)
    for label, s in episodes:
        ax.plot(s.xy_mm[:, 0], s.xy_mm[:, 1], lw=0.8, label=label)
    ax.set_xlabel("x from the landing point (mm)")
    ax.set_ylabel("y from the landing point (mm)")
    ax.set_aspect("equal")
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trace", type=Path, help="an --env.trace_path JSONL of lerobot-eval")
    ap.add_argument("--metrics", type=Path, help="the same run's --env.metrics_path JSONL (success per row)")
    ap.add_argument("--dataset", type=Path, help="a LeRobotDataset root of demonstrations")
    ap.add_argument("--plot", type=Path, help="write the paths on the face to this PNG")
    args = ap.parse_args(argv)
    if args.trace is None and args.dataset is None:
        ap.error("give --trace and/or --dataset")
    episodes: list[tuple[str, Search]] = []
    if args.trace is not None:
        traces = read_tcp_traces(args.trace)
        metrics = None
        if args.metrics is not None:
            metrics = read_metrics(args.metrics)
            if len(metrics) != len(traces):
                ap.error(
                    f"{args.metrics} has {len(metrics)} rows and {args.trace} {len(traces)}; the rows are "
                    "matched in order: give the metrics of the same run at --eval.batch_size=1"
                )
        print("| episode | seed | success | landing (s) | search (s) | speed (mm/s) | excursion (mm) |")
        print("|---|---|---|---|---|---|---|")
        for k, r in enumerate(traces):
            found = find_search(r["t"], r["tcp"])
            ok = "" if metrics is None else str(int(metrics[k].get("success", 0)))
            if found is None:
                print(f"| {k} | {r.get('seed')} | {ok} | never landed | | | |")
                continue
            print(
                f"| {k} | {r.get('seed')} | {ok} | {found.landing_s:.1f} | {found.duration_s:.1f} | "
                f"{found.speed_mm_s:.1f} | {found.excursion_mm:.1f} |"
            )
            episodes.append((f"seed {r.get('seed')}" + (f", success {ok}" if ok else ""), found))
        print(_summary("evaluated episodes", [s for _, s in episodes]))
    demos = demonstration_searches(args.dataset) if args.dataset is not None else []
    if args.dataset is not None:
        print(_summary("demonstrations", demos))
    if args.plot is not None:
        plot(args.plot, episodes, demos)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
