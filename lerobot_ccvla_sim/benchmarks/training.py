"""Training throughput: the real ``lerobot-train`` loop on a recorded dataset vs synthetic batches.

::

    python -m lerobot_ccvla_sim.benchmarks.training --root outputs/data/ccvla_pb --steps 200 \\
        --num-workers 0,1 --threads 1,2

Each configuration runs ``lerobot-train`` as its own process (tiny CC-VLA, stage I, batch 8, the dataset's two
96² video cameras decoded with pyav, no checkpoint) and reads lerobot's own log lines: ``updt_s`` (forward,
backward, optimiser) and ``data_s`` (the wait for the next batch), each averaged by lerobot over a
``--log-freq`` window. The first window (worker start-up, allocator warm-up) is dropped; the table gives the
median over the other windows of ``updt_s + data_s``, i.e. wall time per step, and its ratio to the synthetic
step of the same thread count: :mod:`lerobot_ccvla.policies.ccvla.benchmark`'s train step (the same tiny
policy, pre-processed random tensors, no data loading) timed in this process right before. Without ``--root``
a 10-episode PB dataset is generated into a temporary folder first.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

_LOG_LINE = re.compile(r"step:(\d+)\S* .*?updt_s:([0-9.]+) data_s:([0-9.]+)")


def parse_step_times(log: str) -> list[tuple[int, float, float]]:
    """``(step, updt_s, data_s)`` of every lerobot-train log line in ``log`` (tqdm's ``\\r`` tolerated)."""
    out = []
    for line in log.replace("\r", "\n").splitlines():
        m = _LOG_LINE.search(line)
        if m:
            out.append((int(m.group(1)), float(m.group(2)), float(m.group(3))))
    return out


def train_cmd(
    root: Path, out_dir: Path, steps: int, log_freq: int, num_workers: int, chunk: int
) -> list[str]:
    """The README's tiny stage-I ``lerobot-train`` command with the benchmark's knobs."""
    from lerobot_ccvla_sim.experiments.pipeline import console_script

    return [
        console_script("lerobot-train"),
        "--policy.type=ccvla",
        "--policy.model_size=tiny",
        "--policy.stage=1",
        "--policy.device=cpu",
        f"--policy.chunk_size={chunk}",
        f"--policy.n_action_steps={min(10, chunk)}",
        "--dataset.repo_id=local/ccvla_benchmark",
        f"--dataset.root={root}",
        "--dataset.video_backend=pyav",
        "--batch_size=8",
        f"--steps={steps}",
        f"--log_freq={log_freq}",
        "--save_checkpoint=false",
        f"--num_workers={num_workers}",
        f"--output_dir={out_dir}",
        "--wandb.enable=false",
    ]


def run_lerobot_train(
    root: Path, steps: int, log_freq: int, num_workers: int, threads: int, chunk: int
) -> tuple[float, float, float]:
    """Median (step, updt, data) seconds of one lerobot-train run, first log window dropped."""
    with tempfile.TemporaryDirectory(prefix="ccvla_train_bench_") as tmp:
        env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        proc = subprocess.run(
            train_cmd(root, Path(tmp) / "out", steps, log_freq, num_workers, chunk),
            env=env,
            capture_output=True,
            text=True,
        )
    if proc.returncode != 0:
        raise RuntimeError(f"lerobot-train failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
    rows = parse_step_times(proc.stdout + proc.stderr)[1:]
    if not rows:
        raise RuntimeError("no lerobot-train log line after the first window; raise --steps")
    return (
        statistics.median(u + d for _, u, d in rows),
        statistics.median(u for _, u, _ in rows),
        statistics.median(d for _, _, d in rows),
    )


def synthetic_step_s(threads: int, chunk: int, repeats: int) -> float:
    """Median seconds of the tiny stage-I train step on pre-processed random batches (B = 8)."""
    import torch

    from lerobot_ccvla.policies.ccvla.benchmark import _interleaved_medians_ms, _tiny_policy, _train_step_fn

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        step = _train_step_fn(_tiny_policy("ccvla", 1, chunk), batch_size=8)
        return _interleaved_medians_ms([step], repeats)[0] / 1e3
    finally:
        torch.set_num_threads(previous)


def _int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=None, help="dataset (default: generate 10 PB episodes)")
    ap.add_argument("--steps", type=int, default=200, help="lerobot-train steps per configuration")
    ap.add_argument("--log-freq", type=int, default=25, help="lerobot-train --log_freq (one window)")
    ap.add_argument("--num-workers", type=_int_list, default=[0, 1], help="comma list of --num_workers")
    ap.add_argument("--threads", type=_int_list, default=[1, 2], help="comma list of torch thread counts")
    ap.add_argument("--chunk", type=int, default=40, help="--policy.chunk_size")
    ap.add_argument("--repeats", type=int, default=30, help="synthetic steps timed")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="ccvla_train_bench_data_") as tmp:
        root = args.root
        if root is None:
            from lerobot_ccvla_sim.generate_demos import GenerateConfig, generate

            root = Path(tmp) / "pb10"
            generate(GenerateConfig("pb_base", 10, root, "local/ccvla_benchmark", progress=False))
        print(f"dataset {root}; tiny CC-VLA stage I, B = 8, chunk {args.chunk}, two 96² cameras (pyav)")
        cols = ("threads", "workers", "s/step", "updt_s", "data_s", "synthetic", "ratio")
        print(" ".join(f"{c:>{w}}" for c, w in zip(cols, (7, 7, 8, 8, 8, 10, 6), strict=True)))
        for threads in args.threads:
            synth = synthetic_step_s(threads, args.chunk, args.repeats)
            print(
                f"{threads:>7} {'-':>7} {synth:>8.3f} {'':>8} {'':>8} {synth:>10.3f} {1.0:>6.2f}", flush=True
            )
            for nw in args.num_workers:
                step, updt, data = run_lerobot_train(root, args.steps, args.log_freq, nw, threads, args.chunk)
                print(
                    f"{threads:>7} {nw:>7} {step:>8.3f} {updt:>8.3f} {data:>8.3f} {synth:>10.3f} "
                    f"{step / synth:>6.2f}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
