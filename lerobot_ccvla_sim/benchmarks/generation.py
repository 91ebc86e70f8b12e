"""Demonstration throughput: ``lerobot-record`` (real-time paced) vs ``generate_demos`` on the same episodes.

::

    python -m lerobot_ccvla_sim.benchmarks.generation --task pb_base --episodes 3 --image-size 96 \\
        --episode-time-s 9 --reset-time-s 0 --workers 2

Both run as their own processes, with the same robot (``ccvla_ur5e_sim``, ``--robot.seed=0``), the scripted
shared teleop, fps and cameras, into temporary datasets:

* ``lerobot-record``: the README command (``--teleop.backend=scripted --play_sounds=false``) with
  ``--dataset.episode_time_s`` / ``--dataset.reset_time_s`` as given (a scripted operator cannot end an
  episode early, so ``episode_time_s`` must cover the longest demonstration);
* ``generate_demos``: ``--max-episode-s`` = the same ``episode_time_s``, episodes end ``--hold-s`` after the
  operator is done, ``--workers`` processes.

Each process is timed twice: *startup* = Python imports (the entry point's module and the plugin
``lerobot_policy_ccvla``, which lerobot-record imports anyway), *run* = the entry point's ``main()``
(devices, recording, encoding, merging, finalising); *run cpu s* = the CPU time of ``main()`` and its worker
processes. The table prints them and the speed-ups (lerobot-record's time / the generator's); the line
below it gives the load average and the speed-up the generator's CPU time allows on ``--workers`` free
cores (lerobot-record's run time is mostly sleep, so load barely changes it; other processes on the same
cores slow the generator). With ``--reset-time-s 0`` (default) every lerobot-record episode starts right
after its scene reset, as every generated one does, so both datasets hold the same trajectories; the last
line checks that on the common frames of each episode.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

# Runs one entry point in a fresh interpreter and prints its import and main() wall times (s) as JSON.
_TIMED = """
import json, resource, sys, time
def cpu():
    return sum(getattr(resource.getrusage(w), f) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
               for f in ("ru_utime", "ru_stime"))
t0 = time.perf_counter()
import importlib
import lerobot_policy_ccvla  # the plugin (lerobot-record's main() imports it too): counted as startup
module, func = sys.argv[1].split(":")
entry = getattr(importlib.import_module(module), func)
t1, c1 = time.perf_counter(), cpu()
sys.argv = [module] + sys.argv[2:]
rc = entry()
t2, c2 = time.perf_counter(), cpu()
out = {"startup_s": t1 - t0, "run_s": t2 - t1, "run_cpu_s": c2 - c1, "rc": rc or 0}
print("CCVLA_TIMING " + json.dumps(out), flush=True)
"""


def _timed(entry: str, args: list[str], env: dict[str, str], log: Path) -> dict[str, float]:
    """Run ``entry`` ("module:function") with CLI ``args``; returns its timings, stdout+stderr in ``log``."""
    proc = subprocess.run(
        [sys.executable, "-c", _TIMED, entry, *args], env=env, capture_output=True, text=True, check=False
    )
    log.write_text(proc.stdout + "\n--- stderr ---\n" + proc.stderr)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("CCVLA_TIMING ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{entry} failed (exit {proc.returncode}); see {log}:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1].split(" ", 1)[1])


def record_args(
    task: str, root: Path, episodes: int, image_size: int, fps: int, episode_s: float, reset_s: float
) -> list[str]:
    """lerobot-record's CLI arguments: the README command for ``task`` with the scripted operator."""
    from lerobot_ccvla_sim.generate_demos import task_description

    return [
        "--robot.type=ccvla_ur5e_sim",
        f"--robot.task={task}",
        f"--robot.image_size={image_size}",
        f"--robot.fps={fps}",
        "--robot.seed=0",
        "--teleop.type=ccvla_shared_teleop",
        "--teleop.backend=scripted",
        "--dataset.repo_id=local/bench_record",
        f"--dataset.root={root}",
        f"--dataset.single_task={task_description(task)}",
        f"--dataset.fps={fps}",
        f"--dataset.num_episodes={episodes}",
        f"--dataset.episode_time_s={episode_s}",
        f"--dataset.reset_time_s={reset_s}",
        "--dataset.push_to_hub=false",
        "--dataset.no_stamp=true",
        "--display_data=false",
        "--play_sounds=false",
    ]


def generate_args(
    task: str, root: Path, episodes: int, image_size: int, fps: int, episode_s: float, workers: int
) -> list[str]:
    """generate_demos' CLI arguments for the same episodes."""
    return [
        f"--task={task}",
        f"--num-episodes={episodes}",
        f"--root={root}",
        "--repo-id=local/bench_generate",
        f"--image-size={image_size}",
        f"--fps={fps}",
        "--seed=0",
        f"--max-episode-s={episode_s}",
        f"--workers={workers}",
        "--no-progress",
    ]


def _episodes(root: Path, repo_id: str) -> list[np.ndarray]:
    """``observation.state`` (T_k, D) float32 of each episode k of the dataset at ``root``."""
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    cols = ds.hf_dataset.with_format("numpy")
    state, ep = np.stack(cols["observation.state"]), np.asarray(cols["episode_index"])
    return [state[ep == k] for k in range(ds.num_episodes)]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="pb_base")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--fps", type=int, default=10)
    ap.add_argument("--episode-time-s", type=float, default=9.0, help="lerobot-record episode length (s)")
    ap.add_argument("--reset-time-s", type=float, default=0.0, help="lerobot-record reset phase (s)")
    ap.add_argument("--workers", type=int, default=2, help="generator worker processes")
    args = ap.parse_args(argv)

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="ccvla_bench_gen_") as tmp:
        tmp_path = Path(tmp)
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf"), "MUJOCO_GL": "egl"}
        rec_root, gen_root = tmp_path / "record", tmp_path / "generate"
        shape = (args.episodes, args.image_size, args.fps, args.episode_time_s)
        rec = _timed(
            "lerobot.scripts.lerobot_record:main",
            record_args(args.task, rec_root, *shape, args.reset_time_s),
            env,
            tmp_path / "record.log",
        )
        gen = _timed(
            "lerobot_ccvla_sim.generate_demos:main",
            generate_args(args.task, gen_root, *shape, args.workers),
            env,
            tmp_path / "generate.log",
        )
        rec_eps = _episodes(rec_root, "local/bench_record")
        gen_eps = _episodes(gen_root, "local/bench_generate")

    print(
        f"{args.task}: {args.episodes} episodes, two {args.image_size}x{args.image_size} cameras, "
        f"fps {args.fps}; "
        f"lerobot-record episode_time_s={args.episode_time_s:g} reset_time_s={args.reset_time_s:g}; "
        f"generator: {args.workers} workers, cap {args.episode_time_s:g} s, hold 0.5 s"
    )
    head = (
        f"{'method':<22} {'frames':>7} {'startup s':>10} {'run s':>8} {'run cpu s':>10} {'total s':>8} "
        f"{'x run':>7} {'x total':>8}"
    )
    print(head)
    print("-" * len(head))
    rows = (("lerobot-record", rec, rec_eps), (f"generate_demos ({args.workers}w)", gen, gen_eps))
    base_run, base_total = rec["run_s"], rec["startup_s"] + rec["run_s"]
    for name, t, eps in rows:
        total = t["startup_s"] + t["run_s"]
        frames = sum(len(e) for e in eps)
        print(
            f"{name:<22} {frames:>7d} {t['startup_s']:>10.1f} {t['run_s']:>8.1f} {t['run_cpu_s']:>10.1f} "
            f"{total:>8.1f} "
            f"{base_run / t['run_s']:>7.1f} {base_total / total:>8.1f}"
        )
    est = base_run / (gen["run_cpu_s"] / args.workers)
    print(
        f"load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores; "
        f"generator alone on {args.workers} free cores (its run cpu s / {args.workers}): x run ≈ {est:.1f}"
    )
    diffs = []
    for a, b in zip(rec_eps, gen_eps, strict=True):
        n = min(len(a), len(b))
        diffs.append((n, float(np.abs(a[:n] - b[:n]).max()) if n else float("nan")))
    print(
        "same episodes: max |Δ observation.state| over the common frames of each episode: "
        + ", ".join(f"ep{k} {d:.2g} ({n} frames)" for k, (n, d) in enumerate(diffs))
    )


if __name__ == "__main__":
    main()
