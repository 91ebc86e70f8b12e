"""Fast scripted demonstrations: the dataset ``lerobot-record`` writes, without the wall clock.

::

    python -m lerobot_ccvla_sim.generate_demos --task pb_base --num-episodes 50 \\
        --root outputs/data/ccvla_pb --repo-id local/ccvla_pb [--workers 2] [--image-size 96] [--fps 10] \\
        [--seed 0] [--hold-s 0.5] [--max-episode-s 15] [--resume | --overwrite]

(also installed as ``ccvla-generate-demos``). What it runs is lerobot-record's per-tick work with the same
devices: the robot :class:`~lerobot_ccvla_sim.robot.CCVLAUR5eSim` (``--robot.type=ccvla_ur5e_sim``) and the
shared teleoperator :class:`~lerobot_ccvla_sim.teleop.CCVLASharedTeleop` with its scripted operator
(``--teleop.type=ccvla_shared_teleop --teleop.backend=scripted``): ``get_observation`` → lerobot's default
observation processor → ``teleop.get_action`` (executes the tick through the compensated admittance and
returns the paper's label) → ``send_action`` → ``LeRobotDataset.add_frame``. The features are built exactly as
lerobot-record builds them (``create_initial_features`` + ``aggregate_pipeline_dataset_features`` over the
default processors: ``observation.state`` (13 + 6h float32, named), ``action`` (13 float32, named),
``observation.images.{front,wrist}`` (H, W, 3) uint8 video), ``robot_type = "ccvla_ur5e_sim"``, and every
frame's task string is the task's ``info.description`` — the gym env's ``task_description``, so evaluation
prompts equal training prompts.

What differs from lerobot-record
--------------------------------
* **No pacing.** The sim robot advances exactly ``1/fps`` s of sim time per tick whatever the wall clock
  does, so the loop runs as fast as the CPU allows (lerobot-record sleeps to ``1/fps`` per tick and spends
  ``--dataset.reset_time_s`` between episodes).
* **Episode end.** An episode ends ``--hold-s`` (default 0.5 s) after the scripted operator reports done
  (:attr:`CCVLASharedTeleop.operator_done`, i.e. the expert's ``done``) or after a protective stop, and at
  the latest after ``--max-episode-s`` (default: the task's ``max_steps`` at 10 fps, the env's episode
  length). lerobot-record records a fixed ``episode_time_s``.
* **Scene start.** Episode k starts right after ``robot.reset_scene(k)``, with no reset-phase hold — as
  lerobot-record's first episode, every episode after ``--dataset.reset_time_s=0`` and every resumed episode
  start, and as ``lerobot-replay --robot.episode_index=k`` starts. With ``reset_time_s > 0`` lerobot-record
  holds the start pose for a wall-clock-dependent number of ticks before episodes 1, 2, …
* **Both cores.** ``--workers`` processes (forked) each record contiguous blocks of episodes into their own
  temporary LeRobotDataset; the blocks are merged in episode order with lerobot's
  :func:`lerobot.datasets.aggregate_datasets`. Videos use lerobot's default encoder (libsvtav1) with
  streaming encoding (``--no-streaming-encoding``: lerobot-record's PNG-then-encode path).

Seeds: demonstrations and evaluation never share a scene
-------------------------------------------------------
The robot draws episode k's scene (and seeds its scripted operator) with ``CCVLAUR5eSim.episode_rng(k)``,
a generator over the seed entropy ``(seed, k)`` where ``seed`` is ``--seed`` here and ``--robot.seed`` in
lerobot-record/lerobot-replay (default 0). ``lerobot-eval`` resets its env for episode i with
``env.reset(seed=eval.seed + i)`` (``--seed``, default 1000; ``eval_policy`` counts i over the batches), and
the env draws the scene from ``np_random(eval.seed + i)``: entropy ``(eval.seed + i,)``, which numpy's
``SeedSequence`` pads with zeros, so it equals the demo entropy ``(seed, 0)`` when ``seed = eval.seed + i``.
Hence the rule:

* **demonstration seeds** (``--seed`` here, ``--robot.seed`` for lerobot-record): ``[0, 1000)``
  (:data:`DEMO_SEEDS`), any number of episodes k;
* **evaluation seeds** (lerobot-eval ``--seed``): ``>= 1000`` (:data:`EVAL_SEED_START`, lerobot-eval's
  default), any ``--eval.n_episodes``.

A demo scene ``(s, k)`` with ``s < 1000`` and an eval scene ``(n,)`` with ``n >= 1000`` differ in their first
seed word, so no demonstration scene is ever an evaluation scene. The generator refuses a ``--seed`` outside
``[0, 1000)`` (:class:`SeedRangeError`); keep lerobot-eval's ``--seed`` at 1000 or above.

Safety: nothing is written at ``--root`` until the whole dataset is finished. The chunks and the merged
dataset are built in a sibling temporary directory ``.<root name>.generating-<pid>`` and moved into place
at the end; an existing root is replaced (``--overwrite``) or extended (``--resume``: new episodes get the
next scene indices, the old episodes are copied unchanged) only then. Without either flag an existing root
is an error. A crash leaves the finished dataset as it was (and at worst the temporary directory behind).
Worker output (encoder logs, warnings) goes to ``<tmp>/logs/``; the terminal shows one progress bar over
episodes and a summary. ``meta/ccvla_generation.json`` in the dataset records the settings and, per
episode, its scene index, length and whether the operator finished and the task succeeded.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import shutil
import signal
import sys
import time
import traceback
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import multiprocessing.context
    import multiprocessing.queues

    from lerobot_ccvla_sim.takeover import TakeoverConfig


os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_ccvla_sim.demo_recorder import (  # noqa: E402 - after the MUJOCO_GL default
    EpisodeRecorder,
    EpisodeResult,
    dataset_features,
    feature_signature,
    robot_config,
    task_description,
)

logger = logging.getLogger(__name__)

DEMO_SEEDS = range(0, 1000)  # robot base seeds (--seed / --robot.seed) reserved for demonstrations
EVAL_SEED_START = 1000  # lerobot-eval's default --seed; evaluation seeds are >= this (episode i: seed + i)
GENERATION_FILE = "meta/ccvla_generation.json"  # this generator's settings and per-episode summary


class GenerationError(ValueError):
    """Bad input to the generator; the message says what to change."""


class SeedRangeError(GenerationError):
    """A demonstration seed inside the evaluation seed range."""


@dataclass
class GenerateConfig:
    """Settings of one generation run (CLI flags in parentheses)."""

    task: str  # task condition, e.g. "pb_base" or "PB-base" (--task)
    num_episodes: int  # episodes to add (--num-episodes)
    root: Path  # dataset directory, the lerobot-record --dataset.root (--root)
    repo_id: str  # dataset label, the lerobot-record --dataset.repo_id (--repo-id)
    workers: int = 2  # worker processes, one per core (--workers)
    image_size: int = 96  # square camera images (pixels) (--image-size)
    fps: int = 10  # frames per second = robot fps = dataset fps (Hz) (--fps)
    seed: int = 0  # robot base seed: episode k's scene is episode_rng(k) of --robot.seed=seed (--seed)
    hold_s: float = 0.5  # recorded time after the operator is done (s) (--hold-s)
    # end each episode on the first frame at which the task succeeds, where lerobot-eval's env terminates
    # (--end-on-success); False: the operator finishes (withdraws, lifts) and --hold-s follows
    end_on_success: bool = False
    max_episode_s: float | None = None  # episode cap (s); None: the task's max_steps at 10 fps
    resume: bool = False  # append to an existing dataset at root (--resume)
    overwrite: bool = False  # replace an existing dataset at root once the new one is finished (--overwrite)
    streaming_encoding: bool = True  # encode video while recording (False: PNG frames, then encode)
    video: bool = True  # cameras as AV1 video (lerobot's default); False: PNG frames, lerobot-record's
    # --dataset.video=false (larger on disk, but lerobot-train decodes a PNG ~50x faster than a video seek)
    encoder_threads: int | None = 1  # encoder threads per camera (None: the codec's default)
    chunks_per_worker: int = 1  # episode blocks per worker (each block is one temp dataset to merge: ~0.5 s)
    # Worker start method: None = "fork" on Linux (workers inherit the imports: fast), else "spawn". Fork only
    # from a process that has not rendered with MuJoCo/EGL yet (the CLI never does); else "forkserver".
    start_method: str | None = None
    progress: bool = True  # tqdm progress bar over episodes
    extra: dict[str, Any] = field(default_factory=dict)  # extra CCVLAUR5eSimConfig fields (e.g. history_len)
    # a trained policy drives each episode until the scripted operator takes over (--takeover-policy ...;
    # :mod:`lerobot_ccvla_sim.takeover`); None: the operator records whole episodes
    takeover: TakeoverConfig | None = None
    # the scripted operator's expert, "module:Class" (--expert; lerobot-record's --teleop.expert); None: the
    # task family's default
    expert: str | None = None
    # the recorded wrench label (--wrench-label; lerobot-record's --teleop.wrench_label): "measured" (the
    # paper's contact wrench) or "commanded" (the scripted operator's demanded F_d)
    wrench_label: str = "measured"


@dataclass
class GenerationReport:
    """Summary of a run: wall times in seconds."""

    root: Path
    episodes: list[EpisodeResult]
    total_episodes: int  # in the dataset at root after the run (incl. resumed ones)
    total_frames: int
    wall_s: float  # the whole call
    record_s: float  # workers started → all episodes recorded
    merge_s: float  # aggregation + move into place


# ---------------------------------------------------------------------------------------------- validation
def check_demo_seed(seed: int) -> None:
    """Raise :class:`SeedRangeError` unless ``seed`` is a demonstration seed (see the module docstring)."""
    if not isinstance(seed, int) or isinstance(seed, bool) or seed not in DEMO_SEEDS:
        raise SeedRangeError(
            f"--seed {seed!r} is not a demonstration seed: demos use robot seeds in "
            f"[{DEMO_SEEDS.start}, {DEMO_SEEDS.stop}), evaluation uses lerobot-eval --seed >= "
            f"{EVAL_SEED_START} (episode i gets seed + i), and robot seed s, episode 0 draws the same scene "
            "as eval seed s. "
            f"Pick --seed in [{DEMO_SEEDS.start}, {DEMO_SEEDS.stop})."
        )


def default_max_episode_s(task: str) -> float:
    """The env's episode length for ``task`` in seconds: ``info.max_steps`` policy steps at 10 fps."""
    from lerobot_ccvla import schema
    from lerobot_ccvla_sim.tasks import make_task

    return make_task(task).info.max_steps / schema.DEFAULT_FPS


def check_expert(spec: str) -> str | None:
    """``None`` if ``spec`` ("module:Class") names a scripted expert class, else why not (for --expert)."""
    from lerobot_ccvla_sim.experts import expert_class

    try:
        expert_class(spec)
    except ValueError as e:
        return f"--expert {e}"
    return None


def validate(cfg: GenerateConfig) -> GenerateConfig:
    """Check ``cfg`` and return it with the task id canonical and ``max_episode_s`` filled in."""
    from lerobot_ccvla_sim.tasks import available_tasks, canonical_task_id

    try:
        cfg.task = canonical_task_id(cfg.task)
    except ValueError:
        raise GenerationError(
            f"unknown task {cfg.task!r}: pass --task with one of {', '.join(available_tasks())} "
            "(the paper's names such as PB-base work too)"
        ) from None
    check_demo_seed(cfg.seed)
    bad = []
    if not (isinstance(cfg.num_episodes, int) and cfg.num_episodes >= 1):
        bad.append(f"--num-episodes {cfg.num_episodes!r} must be an int >= 1")
    if not (isinstance(cfg.workers, int) and cfg.workers >= 1):
        bad.append(f"--workers {cfg.workers!r} must be an int >= 1 (one per CPU core: {os.cpu_count()})")
    if not (isinstance(cfg.fps, int) and 0 < cfg.fps <= 500):
        bad.append(f"--fps {cfg.fps!r} must be an int in (0, 500]")
    if not (isinstance(cfg.image_size, int) and cfg.image_size >= 16):
        bad.append(f"--image-size {cfg.image_size!r} must be an int >= 16")
    if not (cfg.hold_s >= 0 and math.isfinite(cfg.hold_s)):
        bad.append(f"--hold-s {cfg.hold_s!r} must be >= 0")
    if cfg.max_episode_s is None:
        cfg.max_episode_s = default_max_episode_s(cfg.task)
    if (
        not (cfg.max_episode_s > 0 and math.isfinite(cfg.max_episode_s))
        or round(cfg.max_episode_s * cfg.fps) < 1
    ):
        bad.append(f"--max-episode-s {cfg.max_episode_s!r} must be > 0 and last at least one frame at --fps")
    if cfg.takeover is not None:
        from lerobot_ccvla_sim.takeover import check_takeover_task

        bad += cfg.takeover.problems()
        reason = check_takeover_task(cfg.task)
        if reason:
            bad.append(reason)
    if cfg.expert is not None:
        reason = check_expert(cfg.expert)
        if reason:
            bad.append(reason)
    from lerobot_ccvla_sim.teleop import WRENCH_LABELS

    if cfg.wrench_label not in WRENCH_LABELS:
        bad.append(f"--wrench-label {cfg.wrench_label!r} not in {WRENCH_LABELS}")
    if cfg.resume and cfg.overwrite:
        bad.append("--resume and --overwrite exclude each other: append to the dataset or replace it")
    if not cfg.repo_id or cfg.repo_id.split("/")[-1].startswith("eval_"):
        bad.append(f"--repo-id {cfg.repo_id!r} must be non-empty and not start with 'eval_' (lerobot's rule)")
    if bad:
        raise GenerationError("; ".join(bad))
    return cfg


# -------------------------------------------------------------------------------------------- worker side
_WORKER: dict[str, Any] = {}


def _die_with_parent(parent_pid: int) -> None:
    """Linux: the kernel sends SIGTERM to this worker when the generator process dies (a killed run must not
    leave workers recording on)."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl
        os._exit(1)


def _worker_init(progress_queue: multiprocessing.queues.Queue, log_dir: str, parent_pid: int) -> None:
    """Per process: die with the parent, send C-level and Python output to a log file, keep the queue."""
    _die_with_parent(parent_pid)
    log = open(Path(log_dir) / f"worker-{os.getpid()}.log", "a", buffering=1)  # noqa: SIM115 - process life
    os.dup2(log.fileno(), 1)
    os.dup2(log.fileno(), 2)
    _WORKER["queue"] = progress_queue
    _WORKER["log"] = log
    try:
        import torch

        torch.set_num_threads(1)  # one core per worker
    except ImportError:  # pragma: no cover - lerobot needs torch
        pass


def _record_chunk(cfg: GenerateConfig, episodes: list[int], chunk_root: str) -> list[EpisodeResult]:
    """Worker task: record ``episodes`` (scene indices, ascending) into a new dataset at ``chunk_root``."""
    try:
        recorder = _WORKER.get("recorder")
        if recorder is None:
            recorder = _WORKER["recorder"] = EpisodeRecorder(cfg)
        dataset = recorder.create_dataset(Path(chunk_root))
        results = []
        try:
            for k in episodes:
                res = recorder.record(dataset, k)
                results.append(res)
                q = _WORKER.get("queue")
                if q is not None:
                    q.put(asdict(res))
        finally:
            dataset.finalize()
        return results
    except BaseException:
        traceback.print_exc()  # into the worker log; the exception itself goes back to the parent
        raise


# -------------------------------------------------------------------------------------------- main side
def plan_chunks(first: int, n: int, workers: int, chunks_per_worker: int = 2) -> list[list[int]]:
    """Split scene indices ``first .. first+n-1`` into contiguous ascending blocks, about
    ``workers · chunks_per_worker`` of them (never empty)."""
    count = max(1, min(n, workers * max(1, chunks_per_worker)))
    bounds = [first + round(i * n / count) for i in range(count + 1)]
    return [list(range(a, b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _existing_dataset(cfg: GenerateConfig, features: dict[str, dict]) -> tuple[int, int, list[dict]]:
    """For ``--resume``: check the dataset at root matches this run; return (episodes, frames, the
    per-episode summary of its generation file)."""
    from lerobot.datasets import LeRobotDatasetMetadata

    root = Path(cfg.root)
    if not (root / "meta" / "info.json").is_file():
        raise GenerationError(
            f"--resume: {root} has no meta/info.json, so it is not a finished LeRobotDataset; "
            "pick another --root or pass --overwrite to replace it"
        )
    meta = LeRobotDatasetMetadata(cfg.repo_id, root=root)
    problems = []
    if meta.fps != cfg.fps:
        problems.append(f"fps {meta.fps} (pass --fps {meta.fps})")
    if meta.robot_type != "ccvla_ur5e_sim":
        problems.append(f"robot_type {meta.robot_type!r}")
    if feature_signature(meta.features) != feature_signature(features):
        problems.append(
            "other features (image size / history length?): " + str(feature_signature(meta.features))
        )
    tasks = list(meta.tasks.index) if meta.tasks is not None else []
    want = task_description(cfg.task)
    if tasks and tasks != [want]:
        problems.append(f"task strings {tasks} instead of [{want!r}] (another --task?)")
    previous: list[dict] = []
    gen_file = root / GENERATION_FILE
    if gen_file.is_file():
        info = json.loads(gen_file.read_text())
        if info.get("seed") != cfg.seed:
            problems.append(f"seed {info.get('seed')} (pass --seed {info.get('seed')})")
        if info.get("expert") != cfg.expert:  # None = the task family's default expert
            was = info.get("expert")
            problems.append(
                f"expert {was or 'the default'} (" + (f"pass --expert {was})" if was else "drop --expert)")
            )
        if info.get("wrench_label", "measured") != cfg.wrench_label:
            problems.append(f"wrench label {info.get('wrench_label', 'measured')!r} (pass --wrench-label)")
        previous = list(info.get("episodes", []))
    else:
        logger.warning(
            "--resume: %s was not written by this generator (no %s); assuming its episodes k were scenes "
            "(seed=%d, k)",
            root,
            GENERATION_FILE,
            cfg.seed,
        )
    if problems:
        raise GenerationError(
            f"--resume: the dataset at {root} differs from this run: " + "; ".join(problems)
        )
    return int(meta.total_episodes), int(meta.total_frames), previous


def _merge(repo_id: str, sources: list[str], merged: str) -> None:
    """Worker task: aggregate the finished datasets ``sources`` (in order) into a new one at ``merged``."""
    from lerobot.datasets import aggregate_datasets

    try:
        aggregate_datasets(
            repo_ids=[repo_id] * len(sources),
            aggr_repo_id=repo_id,
            roots=[Path(r) for r in sources],
            aggr_root=Path(merged),
        )
    except BaseException:
        traceback.print_exc()
        raise


def _mp_context(start_method: str | None) -> multiprocessing.context.BaseContext:
    import multiprocessing as mp

    if start_method is None:
        start_method = "fork" if sys.platform.startswith("linux") else "spawn"
    return mp.get_context(start_method)


def _run_pool(
    cfg: GenerateConfig, chunks: list[list[int]], work: Path, merge_sources: list[Path]
) -> tuple[list[EpisodeResult], float, float]:
    """Record the chunks in ``cfg.workers`` processes (progress bar over episodes), then merge
    ``merge_sources`` + the chunks into ``work/dataset`` in one of them. Returns (results, record s, merge s).
    """
    from tqdm import tqdm

    ctx = _mp_context(cfg.start_method)
    progress_queue = ctx.Queue()
    chunk_roots = _chunk_roots(work, len(chunks))
    results: list[EpisodeResult] = []
    t0 = time.perf_counter()
    pool = ProcessPoolExecutor(
        max_workers=min(cfg.workers, len(chunks)),
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(progress_queue, str(work / "logs"), os.getpid()),
    )
    try:
        futures: list[Future] = [
            pool.submit(_record_chunk, cfg, c, str(r)) for c, r in zip(chunks, chunk_roots, strict=True)
        ]
        bar = tqdm(
            total=sum(len(c) for c in chunks),
            unit="ep",
            desc=f"{cfg.task} demos",
            disable=not cfg.progress,
            dynamic_ncols=True,
        )
        n_ok = 0

        def show(msg: dict) -> None:
            nonlocal n_ok
            n_ok += bool(msg["success"])
            bar.set_postfix(frames=msg["frames"], success=f"{n_ok}/{bar.n + 1}", refresh=False)
            bar.update(1)

        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_EXCEPTION)
                for f in done:
                    if f.exception() is not None:
                        raise f.exception()
                while not progress_queue.empty():
                    show(progress_queue.get())
            while bar.n < bar.total:  # the last messages may trail the results
                try:
                    show(progress_queue.get(timeout=1.0))
                except queue.Empty:
                    break
        finally:
            bar.close()
        for f in futures:
            results.extend(f.result())
        record_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        sources = [str(r) for r in (*merge_sources, *chunk_roots)]
        pool.submit(_merge, cfg.repo_id, sources, str(work / "dataset")).result()
        merge_s = time.perf_counter() - t1
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return sorted(results, key=lambda r: r.episode_index), record_s, merge_s


def _chunk_roots(work: Path, n: int) -> list[Path]:
    return [work / "chunks" / f"chunk-{i:04d}" for i in range(n)]


def _carry_meta_files(sources: list[Path], merged: Path) -> None:
    """Copy the extra ``meta/`` files of the first source that lerobot's aggregation drops (the robot's rate
    contract, :data:`lerobot_ccvla.schema.CONTRACT_FILE`)."""
    dst_meta = merged / "meta"
    for f in (sources[0] / "meta").iterdir():
        if f.is_file() and not (dst_meta / f.name).exists():
            shutil.copy2(f, dst_meta / f.name)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (a failed run has nothing left to wait for)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=10)


def _move_into_place(new: Path, root: Path, work: Path) -> None:
    """Replace ``root`` by ``new`` with two renames (same filesystem); the old root is deleted last."""
    if root.exists():
        backup = work / "previous"
        os.replace(root, backup)
        try:
            os.replace(new, root)
        except BaseException:
            os.replace(backup, root)
            raise
    else:
        os.replace(new, root)


def generate(cfg: GenerateConfig) -> GenerationReport:
    """Record ``cfg.num_episodes`` scripted episodes into the dataset at ``cfg.root``; see the module
    docstring. Raises :class:`GenerationError` for bad input before anything is recorded."""
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim

    t_start = time.perf_counter()
    cfg = validate(cfg)
    root = Path(cfg.root).expanduser().resolve()
    cfg.root = root
    features = dataset_features(CCVLAUR5eSim(robot_config(cfg, "features")))
    if root.exists() and not root.is_dir():
        raise GenerationError(f"--root {root} is a file; pass a directory")
    first, previous, previous_frames = 0, [], 0
    if root.is_dir() and any(root.iterdir()):
        if cfg.resume:
            first, previous_frames, previous = _existing_dataset(cfg, features)
        elif not cfg.overwrite:
            raise GenerationError(
                f"{root} already exists: pass --resume to append {cfg.num_episodes} episodes to it, "
                "--overwrite to replace it (after the new dataset is finished), or another --root"
            )

    root.parent.mkdir(parents=True, exist_ok=True)
    work = root.parent / f".{root.name}.generating-{os.getpid()}"
    if work.exists():
        shutil.rmtree(work)
    (work / "logs").mkdir(parents=True)
    try:
        chunks = plan_chunks(first, cfg.num_episodes, cfg.workers, cfg.chunks_per_worker)
        sources = [root] if first > 0 else []
        results, record_s, merge_s = _run_pool(cfg, chunks, work, sources)
        sources += _chunk_roots(work, len(chunks))
        t_finish = time.perf_counter()
        merged = work / "dataset"
        _carry_meta_files(sources, merged)
        info = json.loads((merged / "meta" / "info.json").read_text())
        expected = (first + cfg.num_episodes, previous_frames + sum(r.frames for r in results))
        if (info["total_episodes"], info["total_frames"]) != expected:
            raise RuntimeError(
                f"merged dataset has {info['total_episodes']} episodes / {info['total_frames']} frames, "
                f"expected {expected[0]} / {expected[1]}"
            )
        summary = {
            "generator": __name__,
            "task": cfg.task,
            "task_description": task_description(cfg.task),
            "seed": cfg.seed,
            "fps": cfg.fps,
            "image_size": cfg.image_size,
            "hold_s": cfg.hold_s,
            "end_on_success": cfg.end_on_success,
            "max_episode_s": cfg.max_episode_s,
            "extra": cfg.extra,
            "takeover": None if cfg.takeover is None else asdict(cfg.takeover),
            "expert": cfg.expert,
            "wrench_label": cfg.wrench_label,
            "episodes": previous + [asdict(r) for r in results],
        }
        (merged / GENERATION_FILE).write_text(json.dumps(summary, indent=1))
        _move_into_place(merged, root, work)
        merge_s += time.perf_counter() - t_finish
    except BaseException as e:
        logs = sorted((work / "logs").glob("*.log"))
        if logs and not isinstance(e, KeyboardInterrupt | SystemExit):
            keep = work.parent / f"{work.name}-logs"
            shutil.rmtree(keep, ignore_errors=True)
            shutil.copytree(work / "logs", keep)
            print(f"generate_demos failed; worker logs kept in {keep}", file=sys.stderr)
        shutil.rmtree(work, ignore_errors=True)
        raise
    shutil.rmtree(work, ignore_errors=True)
    return GenerationReport(
        root=root,
        episodes=results,
        total_episodes=int(info["total_episodes"]),
        total_frames=int(info["total_frames"]),
        wall_s=time.perf_counter() - t_start,
        record_s=record_s,
        merge_s=merge_s,
    )


# -------------------------------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    """``ccvla-generate-demos`` (the parser and the summary it prints: :mod:`.generate_demos_cli`)."""
    from lerobot_ccvla_sim.generate_demos_cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
