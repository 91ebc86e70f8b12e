"""The ``ccvla-generate-demos`` command line: flags → :class:`~.generate_demos.GenerateConfig` → a summary.

What it records and how: :mod:`lerobot_ccvla_sim.generate_demos`.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from lerobot_ccvla_sim.generate_demos import (
    DEMO_SEEDS,
    EVAL_SEED_START,
    GenerateConfig,
    GenerationError,
    generate,
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="ccvla-generate-demos",
        description="Fast scripted demonstrations into the LeRobotDataset v3 that lerobot-record writes "
        "(no real-time pacing, one worker process per core).",
        epilog=f"Seeds: demos use --seed in [{DEMO_SEEDS.start}, {DEMO_SEEDS.stop}); keep lerobot-eval's "
        f"--seed >= {EVAL_SEED_START} (its default) so no evaluation scene was ever a demonstration.",
    )
    ap.add_argument(
        "--task", required=True, help="task condition: pb_base, pb_ood, pi_base, pi_pro, ow_base, ..."
    )
    ap.add_argument(
        "--num-episodes", type=int, required=True, help="episodes to record (added with --resume)"
    )
    ap.add_argument("--root", type=Path, required=True, help="dataset directory (lerobot's --dataset.root)")
    ap.add_argument("--repo-id", required=True, help="dataset label, e.g. local/ccvla_pb (--dataset.repo_id)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (1 per core)")
    ap.add_argument("--image-size", type=int, default=96, help="square camera image size in pixels")
    ap.add_argument("--fps", type=int, default=10, help="frames per second (robot, dataset)")
    ap.add_argument(
        "--seed",
        "--seed-start",
        dest="seed",
        type=int,
        default=0,
        help=f"robot base seed in [{DEMO_SEEDS.start}, {DEMO_SEEDS.stop}): episode k's scene is what "
        "--robot.seed=SEED gives lerobot-record's episode k",
    )
    ap.add_argument("--hold-s", type=float, default=0.5, help="seconds recorded after the operator is done")
    ap.add_argument(
        "--end-on-success",
        action="store_true",
        help="end each episode on the frame the task succeeds (where lerobot-eval's env terminates), so no "
        "frame shows a finished task that the policy could confuse with one not yet begun",
    )
    ap.add_argument(
        "--max-episode-s", type=float, default=None, help="episode cap in seconds (default: the env's length)"
    )
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="append episodes to the dataset at --root")
    mode.add_argument("--overwrite", action="store_true", help="replace the dataset at --root when done")
    ap.add_argument(
        "--no-streaming-encoding",
        dest="streaming_encoding",
        action="store_false",
        help="write PNG frames and encode each episode afterwards (lerobot-record's default path)",
    )
    ap.add_argument(
        "--no-video",
        dest="video",
        action="store_false",
        help="store camera frames as PNG images, not video (lerobot-record's --dataset.video=false): "
        "training decodes them much faster",
    )
    ap.add_argument(
        "--physics-variation",
        choices=("none", "hidden"),
        default="none",
        help="hidden per-episode physics (--robot.physics_variation; see the README)",
    )
    ap.add_argument("--history-len", type=int, default=None, help="wrench-history entries (robot default 10)")
    ap.add_argument(
        "--history-period-s", type=float, default=None, help="one wrench-history block mean (s; default 0.1)"
    )
    ap.add_argument(
        "--tcp-history",
        action="store_true",
        help="also record tcp_history.{k}.{x,y,z}, the TCP position at each history block's end "
        "(--robot.tcp_history=true)",
    )
    ap.add_argument(
        "--expert",
        default=None,
        metavar="MODULE:CLASS",
        help="the scripted operator's expert (lerobot-record's --teleop.expert), e.g. "
        "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert; default: the task family's",
    )
    ap.add_argument(
        "--wrench-label",
        choices=("measured", "commanded"),
        default="measured",
        help="the recorded wrench label (lerobot-record's --teleop.wrench_label): measured, the contact "
        "wrench after each tick (the paper's), or commanded, the scripted operator's demanded F_d",
    )
    ap.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    tk = ap.add_argument_group(
        "takeover recording (HG-DAgger-style)",
        "a trained policy drives each episode, unrecorded, until the scripted operator takes over; the rest "
        "is recorded as a demonstration (see lerobot_ccvla_sim/takeover.py)",
    )
    tk.add_argument("--takeover-policy", default=None, help="checkpoint …/checkpoints/last/pretrained_model")
    tk.add_argument(
        "--takeover-window-s",
        type=float,
        nargs=2,
        default=(0.5, 12.0),
        metavar=("LO", "HI"),
        help="takeover time drawn uniformly from [LO, HI] s per scene",
    )
    tk.add_argument(
        "--takeover-force-n", type=float, default=50.0, help="take over at once when |F| reaches this (N)"
    )
    tk.add_argument(
        "--takeover-noise-scale", type=float, default=None, help="the policy's --policy.inference_noise_scale"
    )
    tk.add_argument(
        "--takeover-chunk-smoothing", type=int, default=None, help="the policy's --policy.chunk_smoothing"
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    extra: dict[str, Any] = {} if args.history_len is None else {"history_len": args.history_len}
    if args.history_period_s is not None:
        extra["history_period_s"] = args.history_period_s
    if args.physics_variation != "none":
        extra["physics_variation"] = args.physics_variation
    if args.tcp_history:
        extra["tcp_history"] = True
    takeover = None
    if args.takeover_policy is not None:
        from lerobot_ccvla_sim.takeover import TakeoverConfig

        takeover = TakeoverConfig(
            policy_path=args.takeover_policy,
            window_s=tuple(args.takeover_window_s),
            force_n=args.takeover_force_n,
            inference_noise_scale=args.takeover_noise_scale,
            chunk_smoothing=args.takeover_chunk_smoothing,
        )
    cfg = GenerateConfig(
        task=args.task,
        num_episodes=args.num_episodes,
        root=args.root,
        repo_id=args.repo_id,
        workers=args.workers,
        image_size=args.image_size,
        fps=args.fps,
        seed=args.seed,
        hold_s=args.hold_s,
        end_on_success=args.end_on_success,
        max_episode_s=args.max_episode_s,
        resume=args.resume,
        overwrite=args.overwrite,
        streaming_encoding=args.streaming_encoding,
        video=args.video,
        progress=args.progress,
        extra=extra,
        takeover=takeover,
        expert=args.expert,
        wrench_label=args.wrench_label,
    )

    def _terminate(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)  # unwinds through generate(): workers stopped, temporary files removed

    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main_thread else None
    try:
        rep = generate(cfg)
    except GenerationError as e:
        print(f"ccvla-generate-demos: error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemExit):
        print(f"ccvla-generate-demos: interrupted; {cfg.root} is unchanged", file=sys.stderr)
        raise
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)
    n = len(rep.episodes)
    ok = sum(r.success for r in rep.episodes)
    done = sum(r.operator_done for r in rep.episodes)
    stops = sum(r.protective_stop for r in rep.episodes)
    frames = sum(r.frames for r in rep.episodes)
    first, last = rep.episodes[0].episode_index, rep.episodes[-1].episode_index
    print(
        f"{n} episodes (scenes {first}..{last}, seed {cfg.seed}) → {rep.root}: {frames} frames "
        f"({frames / cfg.fps:.1f} sim s), operator done {done}/{n}, success {ok}/{n}, "
        f"protective stops {stops}; "
        f"dataset now {rep.total_episodes} episodes / {rep.total_frames} frames"
    )
    if cfg.takeover is not None:
        from collections import Counter

        reasons = Counter(r.takeover_reason for r in rep.episodes)
        entries = Counter(r.takeover_entry for r in rep.episodes)
        ticks = [r.takeover_tick for r in rep.episodes if r.takeover_tick is not None]
        print(
            f"takeover after {sorted(ticks)[len(ticks) // 2] / cfg.fps:.1f} s (median) of policy control: "
            f"why {dict(reasons)}; expert entered at {dict(entries)}"
        )
    print(
        f"wall {rep.wall_s:.1f} s (recording {rep.record_s:.1f} s with {cfg.workers} workers, merge "
        f"{rep.merge_s:.1f} s): {frames / cfg.fps / max(rep.record_s, 1e-9):.1f} sim s per wall s"
    )
    return 0
