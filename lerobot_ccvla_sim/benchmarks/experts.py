"""Scripted-expert success rates, mean per-episode metrics and the sim real-time factor per task condition.

    python -m lerobot_ccvla_sim.benchmarks.experts [--episodes 50] [--tasks pb_base,wb_base]
        [--physics-variation none|hidden] [--expert module:Class]

Each condition runs ``--episodes`` seeded episodes (seeds 0..n-1) of its scripted expert through VG-ACC in the
default ("variable") controller mode, without rendering. OW reports its two phases (OW-1 pull, OW-2 push)
as separate rows. The real-time factor is simulated seconds per wall second on one core.
``--physics-variation hidden`` draws the hidden per-episode physics (:mod:`lerobot_ccvla_sim.tasks.base`);
the force experts against a blind baseline are compared by :mod:`.blind_baseline`. ``--expert`` runs another
expert class (e.g. ``lerobot_ccvla_sim.experts.insert_plug:HoppingInsertPlugExpert``) on every listed task.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from lerobot_ccvla_sim.experts import Expert, expert_class, make_expert, run_episode
from lerobot_ccvla_sim.metrics_log import summarize
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import PHYSICS_VARIATIONS, available_tasks, make_task

SHOWN = (
    "peak_force",
    "max_filtered_force",
    "force_tracking_error",
    "wiped_fraction",
    "insertion_depth",
    "window_angle",
    "latched",
    "episode_steps",
)


def expert_factory(spec: str | None) -> Callable[[str], Expert]:
    """``task_id → expert``: the task family's default (``spec`` None) or the ``"module:Class"`` named
    (ValueError if it names none)."""
    if spec is None:
        return make_expert
    cls = expert_class(spec)
    return lambda task_id: cls()


def evaluate(
    task_id: str, episodes: int, physics_variation: str = "none", expert: str | None = None
) -> tuple[list[dict], float]:
    new_expert = expert_factory(expert)
    session = SimSession(make_task(task_id, physics_variation), SessionConfig(render=False))
    rows, sim_s, wall = [], 0.0, 0.0
    try:
        for seed in tqdm(range(episodes), desc=task_id, leave=False):
            t0 = time.perf_counter()
            m = run_episode(session, new_expert(task_id), np.random.default_rng(seed))
            wall += time.perf_counter() - t0
            sim_s += m["episode_steps"] / session.config.fps
            rows.append(m)
    finally:
        session.close()
    return rows, sim_s / wall


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--tasks", default=",".join(available_tasks()))
    ap.add_argument("--physics-variation", default="none", choices=PHYSICS_VARIATIONS)
    ap.add_argument("--expert", default=None, metavar="MODULE:CLASS", help="default: the task's")
    args = ap.parse_args(argv)
    try:
        expert_factory(args.expert)
    except ValueError as e:
        ap.error(str(e))
    table = []
    for task_id in args.tasks.split(","):
        rows, rtf = evaluate(task_id, args.episodes, args.physics_variation, args.expert)
        means = summarize(rows)
        stops = means["protective_stop"]
        if task_id.startswith("ow"):
            for phase in ("ow1_success", "ow2_success"):
                ok = [r[phase] * (1.0 - r["protective_stop"]) for r in rows]
                table.append((f"{task_id} (OW-{phase[2]})", float(np.mean(ok)), stops, rows, rtf))
        else:
            table.append((task_id, means["success"], stops, rows, rtf))
    print(
        f"\nScripted experts, {args.episodes} seeded episodes per condition, VG-ACC variable mode, "
        f"physics variation {args.physics_variation!r}" + (f", expert {args.expert}" if args.expert else "")
    )
    print("| condition | success | protective stop | " + " | ".join(SHOWN) + " | RTF |")
    print("|---|---|---|" + "---|" * len(SHOWN) + "---|")
    for name, succ, stops, rows, rtf in table:
        means = summarize(rows)
        cells = " | ".join(f"{means[k]:.3g}" if k in means else "–" for k in SHOWN)
        print(f"| {name} | {100 * succ:.0f} % | {100 * stops:.0f} % | {cells} | {rtf:.1f} |")


if __name__ == "__main__":
    main()
