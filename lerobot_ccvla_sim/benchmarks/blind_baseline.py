"""Where force decides: the force-using scripted experts vs a blind baseline, nominal vs hidden physics.

    python -m lerobot_ccvla_sim.benchmarks.blind_baseline --episodes 50 [--tasks pb_base,pi_base]
        [--variations none,hidden] [--jsonl outputs/blind_baseline.jsonl]

For every task condition and physics variation (``none`` = today's conditions, ``hidden`` = per-episode
hidden physical parameters, see :mod:`lerobot_ccvla_sim.tasks.base`):

1. the force expert (VG-ACC ``variable`` mode) runs ``--episodes`` seeded episodes (seeds
   ``--seed .. --seed + episodes − 1``); its force-triggered decisions are recorded as demonstrations
   (:class:`~lerobot_ccvla_sim.experts.blind.DecisionRecorder`);
2. the blind baseline (:mod:`lerobot_ccvla_sim.experts.blind`: the noise-free expert replaying the average
   decision times / depths / positions of those demonstrations, VG-ACC ``position`` mode, no force reading)
   runs the *same* seeds, i.e. the same visible scenes and the same hidden parameters.

The blind's averages come from the very episodes it is evaluated on, which can only help it. The table gives
the success rate with its 95 % Wilson interval and the protective-stop rate per cell; the line under it the
blind's averages. OW's success is OW-2 (the full task). ``--jsonl`` appends one line per episode (condition,
variation, controller, seed, hidden parameters, metrics, decisions).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_ccvla_sim.experiments.results import wilson
from lerobot_ccvla_sim.experts import make_expert
from lerobot_ccvla_sim.experts.blind import (
    blind_session_config,
    make_blind_expert,
    run_demo,
)
from lerobot_ccvla_sim.metrics_log import summarize
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import PHYSICS_VARIATIONS, available_tasks, make_task


def _run(
    task_id: str,
    variation: str,
    seeds: range,
    blind_averages: dict[str, float] | None,
    log: list[dict],
) -> tuple[list[dict], list[dict]]:
    """Run the force expert (``blind_averages`` None) or the blind baseline on ``seeds``.

    Returns per-episode metrics and decisions."""
    cfg = SessionConfig(render=False) if blind_averages is None else blind_session_config()
    session = SimSession(make_task(task_id, variation), cfg)
    metrics, decisions = [], []
    who = "force expert" if blind_averages is None else "blind"
    try:
        for seed in tqdm(seeds, desc=f"{task_id} {variation} {who}", leave=False):
            if blind_averages is None:
                expert = make_expert(task_id)
            else:
                expert = make_blind_expert(task_id, blind_averages)
            m, d = run_demo(session, expert, np.random.default_rng(seed), record=blind_averages is None)
            metrics.append(m)
            decisions.append(d)
            log.append(
                {
                    "task": task_id,
                    "physics_variation": variation,
                    "expert": who,
                    "controller": cfg.controller.mode,
                    "seed": seed,
                    "hidden": session.task.hidden_parameters(),
                    "metrics": m,
                    "decisions": d,
                }
            )
    finally:
        session.close()
    return metrics, decisions


def _cell(rows: list[dict]) -> str:
    n = len(rows)
    k = int(sum(r["success"] for r in rows))
    lo, hi = wilson(k, n)
    stops = sum(r["protective_stop"] for r in rows) / max(n, 1)
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] | {100 * stops:.0f} %"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--tasks", default=",".join(available_tasks()))
    ap.add_argument("--variations", default=",".join(PHYSICS_VARIATIONS))
    ap.add_argument("--jsonl", default=None, help="append one JSON line per episode to this file")
    args = ap.parse_args(argv)
    seeds = range(args.seed, args.seed + args.episodes)
    rows, log = [], []
    t0 = time.perf_counter()
    for task_id in args.tasks.split(","):
        for variation in args.variations.split(","):
            expert_m, demos = _run(task_id, variation, seeds, None, log)
            avg = summarize(demos)
            blind_m, _ = _run(task_id, variation, seeds, avg, log)
            rows.append((task_id, variation, expert_m, blind_m, avg))
    if args.jsonl:
        path = Path(args.jsonl)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            for line in log:
                f.write(json.dumps(line) + "\n")
    print(
        f"\nForce expert (VG-ACC variable) vs blind baseline (average-decision replay, VG-ACC position), "
        f"{args.episodes} seeded episodes per cell (seeds {seeds.start}..{seeds.stop - 1}); "
        f"success [95 % Wilson] | protective stop; {time.perf_counter() - t0:.0f} s"
    )
    print("| condition | physics | force expert | stop | blind | stop |")
    print("|---|---|---|---|---|---|")
    for task_id, variation, expert_m, blind_m, _ in rows:
        print(f"| {task_id} | {variation} | {_cell(expert_m)} | {_cell(blind_m)} |")
    print("\nBlind baseline averages (from the force expert's episodes of the same cell; SI units, deg):")
    for task_id, variation, _, _, avg in rows:
        print(f"  {task_id} {variation}: " + ", ".join(f"{k}={v:.4g}" for k, v in avg.items()))


if __name__ == "__main__":
    main()
