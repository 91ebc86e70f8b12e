"""What policy latency does to a task: ``ccvla-rollout`` on the sim robot at added inference delays.

The rollout runs the slow–fast loop in real time (VG-ACC at 500 Hz under a wall-clock-paced control loop, the
policy in a background thread), so a delay costs what it would cost on hardware. Each delay is one resumable
step (``pipeline``); the same seeds as ``lerobot-eval --seed`` give the same scenes, so the 0 ms row can be
compared with an eval of the same checkpoint (``--eval-metrics``)::

    python -m lerobot_ccvla_sim.experiments.latency --work-dir outputs/latency/pb \\
        --policy-path outputs/force_matters/train/pb/ccvla_stage2/checkpoints/last/pretrained_model \\
        --task pb_base --physics-variation hidden --episodes 30 --seed 1000 \\
        --eval-metrics outputs/force_matters/eval/ccvla/pb_base/metrics.jsonl

Prints (and writes ``<work-dir>/latency.md``) one row per delay: success with its 95 % Wilson interval,
protective stops, WB force-tracking error, median chunk latency, starved control steps per episode.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from lerobot_ccvla_sim.demo_recorder import task_description
from lerobot_ccvla_sim.experiments.pipeline import Step, console_script, describe, run_steps
from lerobot_ccvla_sim.experiments.results import evaluated_rows, wilson
from lerobot_ccvla_sim.metrics_log import read_metrics

EPISODE_S = {"pb": 9.0, "pi": 15.0, "ow": 20.0, "wb": 14.0}  # planned wall s per rollout episode (real time)


def rollout_step(args: argparse.Namespace, delay_s: float) -> Step:
    out = Path(args.work_dir) / f"delay_{round(1000 * delay_s)}ms"
    cmd = [
        console_script("ccvla-rollout"),
        "--robot.type=ccvla_ur5e_sim",
        f"--robot.task={args.task}",
        f"--robot.physics_variation={args.physics_variation}",
        f"--robot.history_len={args.history_len}",
        f"--robot.history_period_s={args.history_period_s}",
        *(["--robot.tcp_history=true"] if args.tcp_history else []),
        f"--policy.path={args.policy_path}",
        "--policy.device=cpu",
        f"--task={task_description(args.task)}",
        f"--episodes={args.episodes}",
        f"--seed={args.seed}",
        f"--extra_delay_s={delay_s}",
        f"--log_path={out / 'rollout.jsonl'}",
    ]
    est = args.episodes * EPISODE_S.get(args.task[:2], 15.0) + 20.0
    return Step(f"delay_{round(1000 * delay_s)}ms", cmd, out, est, env={"OMP_NUM_THREADS": "1"})


def _row(label: str, rows: list[dict]) -> str:
    n = len(rows)
    k = sum(bool(r.get("success")) for r in rows)
    lo, hi = wilson(k, n)
    stops = sum(bool(r.get("protective_stop")) for r in rows)
    ferr = [float(r["force_tracking_error"]) for r in rows if r.get("force_tracking_error") is not None]
    ferr = [x for x in ferr if math.isfinite(x)]
    lat = [float(r["latency_s_median"]) for r in rows if r.get("latency_s_median") is not None]
    starved = [float(r["starved_steps"]) for r in rows if "starved_steps" in r]
    f = f"{sum(ferr) / len(ferr):.1f} %" if ferr else "—"  # the metric is a percentage already
    lat_s = f"{1000 * sorted(lat)[len(lat) // 2]:.0f} ms" if lat else "—"
    st = f"{sum(starved) / len(starved):.1f}" if starved else "—"
    return (
        f"| {label} | {100 * k / n:.0f} [{100 * lo:.0f}–{100 * hi:.0f}] | {100 * stops / n:.0f} % | {f} "
        f"| {lat_s} | {st} | {n} |"
    )


def table(args: argparse.Namespace, delays: list[float]) -> str:
    lines = [
        f"{args.task}, physics {args.physics_variation}, seeds {args.seed}–{args.seed + args.episodes - 1}",
        "",
        "| run | success % [95 % CI] | stops | WB force error | chunk latency (median) "
        "| starved steps / episode | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    seeds = set(range(args.seed, args.seed + args.episodes))
    if args.eval_metrics:
        ev = evaluated_rows(read_metrics(Path(args.eval_metrics)))
        same = [r for r in ev if r.get("seed") in seeds]
        lines.append(_row("lerobot-eval (step-locked), same seeds", same))
        if len(ev) != len(same):
            lines.append(_row(f"lerobot-eval, all {len(ev)} seeds", ev))
    for d in delays:
        path = Path(args.work_dir) / f"delay_{round(1000 * d)}ms" / "rollout.jsonl"
        if path.exists():
            rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
            lines.append(_row(f"ccvla-rollout, +{round(1000 * d)} ms", rows))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work-dir", required=True, type=Path)
    ap.add_argument("--policy-path", required=True, help="a lerobot-train pretrained_model directory")
    ap.add_argument("--task", required=True, help="sim task condition, e.g. pb_base, wb_base")
    ap.add_argument("--physics-variation", default="hidden", choices=("none", "hidden"))
    ap.add_argument("--history-len", type=int, default=10, help="as the policy was trained")
    ap.add_argument("--history-period-s", type=float, default=0.1, help="as the policy was trained")
    ap.add_argument("--tcp-history", action="store_true", help="the policy was trained on the TCP history")
    ap.add_argument("--delays", default="0,0.1,0.3,0.6", help="added inference delays (s), comma-separated")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1000, help="lerobot-eval --seed of the same scenes (>= 1000)")
    ap.add_argument("--eval-metrics", default="", help="lerobot-eval metrics.jsonl of the same checkpoint")
    ap.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.seed < 1000:
        raise SystemExit(f"--seed={args.seed}: seeds below 1000 are demonstration scenes; use >= 1000")
    delays = [float(x) for x in args.delays.split(",") if x.strip()]
    steps = [rollout_step(args, d) for d in delays]
    if args.dry_run:
        print(describe(steps))
        return 0
    run_steps(steps, Path(args.work_dir) / "logs", progress=not args.no_progress)
    text = table(args, delays)
    (Path(args.work_dir) / "latency.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
