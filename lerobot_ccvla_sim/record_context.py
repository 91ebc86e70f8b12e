"""lerobot-record's call context, seen from the sim robot, and its pre-flight checks.

* :func:`_record_loop_locals` / :func:`_record_call_locals`: the locals of lerobot-record's ``record_loop`` /
  ``record(cfg)`` when they are on the call stack (the robot reads the episode clock and the dataset config
  there; lerobot passes neither to a robot);
* :func:`make_episodes_durable`: every saved episode closed on disk, so a SIGKILL (out of memory, power
  loss) loses only the episode being recorded;
* :func:`preflight_recording`: before lerobot creates or resumes the dataset, refuse a ``--dataset.root`` that
  cannot be written, less free disk than :func:`recording_bytes_estimate` of the requested episodes, and
  ``--resume=true`` on a dataset a killed lerobot-record left unfinished (:func:`unfinished_recording` says
  how to repair it); the staging frames of the one episode a SIGKILL interrupted in a durable dataset are
  removed, so ``--resume=true`` continues.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lerobot_ccvla import schema

if TYPE_CHECKING:
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig


def _record_loop_locals(max_depth: int = 6) -> dict[str, Any] | None:
    """The locals of lerobot-record's ``record_loop`` if it is on the call stack (see the module
    docstring)."""
    f = sys._getframe(2)
    for _ in range(max_depth):
        if f is None:
            return None
        code = f.f_code
        names = code.co_varnames
        if code.co_name == "record_loop" and "control_time_s" in names and "dataset" in names:
            return f.f_locals
        f = f.f_back
    return None


def _record_call_locals(max_depth: int = 8) -> dict[str, Any] | None:
    """The locals of lerobot-record's ``record(cfg)`` if it is on the call stack (its ``cfg`` has
    ``dataset`` and ``resume``), else None."""
    f = sys._getframe(2)
    for _ in range(max_depth):
        if f is None:
            return None
        code = f.f_code
        if code.co_name == "record" and "cfg" in code.co_varnames and "dataset" in code.co_varnames:
            cfg = f.f_locals.get("cfg")
            if hasattr(cfg, "dataset") and hasattr(cfg, "resume"):
                return f.f_locals
        f = f.f_back
    return None


logger = logging.getLogger(__name__)


DURABLE_FILE_SIZE_MB = 1e-6  # any file is "full": the next episode starts new files (lerobot needs > 0)


def make_episodes_durable(dataset: Any) -> bool:
    """Make lerobot 0.6.1's writer close every episode's files once it is saved (idempotent).

    lerobot appends episodes to open parquet files (data and ``meta/episodes/``, the index buffered for 10
    episodes) and footers them only when recording ends: a SIGKILL loses every episode of the session. Here
    each saved episode gets its own data, video and ``meta/episodes/`` files (the size limits lerobot rolls
    files over at are set to :data:`DURABLE_FILE_SIZE_MB` while recording, and restored in ``meta/info.json``
    when the dataset is finalized), its index is written at once, and both parquet
    writers are closed after ``save_episode``, so a killed session keeps every finished episode. The cost is
    a few small files per episode. Returns False (with a warning, nothing changed) where the writer is not
    the one this was written for, or where videos are encoded in batches of several episodes.
    """
    if getattr(dataset, "_ccvla_durable", False):
        return True
    meta, writer = getattr(dataset, "meta", None), getattr(dataset, "writer", None)
    info = getattr(meta, "info", None)
    needed = (
        hasattr(meta, "_metadata_buffer_size") and hasattr(meta, "_close_writer")
        and hasattr(writer, "close_writer") and hasattr(info, "data_files_size_in_mb")
        and hasattr(info, "video_files_size_in_mb")
    )  # fmt: skip
    if not needed:
        logger.warning(
            "ccvla_ur5e_sim: unknown LeRobotDataset writer: episodes stay buffered (SIGKILL loses them)"
        )
        return False
    if getattr(dataset, "batch_encoding_size", 1) != 1:
        logger.warning(
            "ccvla_ur5e_sim: --dataset.video_encoding_batch_size > 1 encodes videos every few episodes: "
            "a SIGKILL loses the episodes not yet encoded"
        )
        return False
    meta._metadata_buffer_size = 1
    sizes = (info.data_files_size_in_mb, info.video_files_size_in_mb)
    info.data_files_size_in_mb = DURABLE_FILE_SIZE_MB
    info.video_files_size_in_mb = DURABLE_FILE_SIZE_MB
    save, finalize = dataset.save_episode, dataset.finalize

    @functools.wraps(save)
    def save_and_close(*args: Any, **kwargs: Any) -> Any:
        out = save(*args, **kwargs)
        writer.close_writer()  # the episode's data parquet gets its footer
        meta._close_writer()  # its meta/episodes row is written and footered
        return out

    @functools.wraps(finalize)
    def finalize_and_restore(*args: Any, **kwargs: Any) -> Any:
        out = finalize(*args, **kwargs)
        # a cleanly finished dataset keeps lerobot's own file-size limits (a later append rolls over as usual)
        from lerobot.datasets.io_utils import write_info

        info.data_files_size_in_mb, info.video_files_size_in_mb = sizes
        write_info(info, meta.root)
        return out

    dataset.save_episode = save_and_close
    dataset.finalize = finalize_and_restore
    dataset._ccvla_durable = True
    return True


VIDEO_BYTES_FRACTION = 0.1  # AV1 (crf 30) of sim frames: ~0.1 of the raw bytes at 32² (measured)
DISK_MARGIN_BYTES = 16 * 2**20  # metadata, stats, encoder temporaries


def recording_bytes_estimate(
    image_size: int,
    n_cameras: int,
    state_dim: int,
    fps: float,
    episode_time_s: float,
    num_episodes: int,
    video: bool,
) -> int:
    """Disk bytes a lerobot-record run needs (an upper-side estimate): the PNG staging of the episode
    being recorded (raw size), plus per episode the parquet rows and the encoded video (or the PNGs)."""
    frames = math.ceil(fps * episode_time_s)
    image = n_cameras * image_size * image_size * 3
    row = 4 * (state_dim + schema.ACTION_DIM) + 64
    per_episode = frames * (row + image * (VIDEO_BYTES_FRACTION if video else 1.0))
    return int(frames * image + num_episodes * per_episode + DISK_MARGIN_BYTES)


def _episode_files(root: Path, info: dict, row: dict, videos: list[str]) -> list[Path]:
    chunk, file = row["data/chunk_index"], row["data/file_index"]
    files = [root / info["data_path"].format(chunk_index=chunk, file_index=file)]
    for k in videos:
        chunk, file = row[f"videos/{k}/chunk_index"], row[f"videos/{k}/file_index"]
        files.append(root / info["video_path"].format(video_key=k, chunk_index=chunk, file_index=file))
    return files


def unfinished_recording(root: str | Path, clear_staging: bool = False) -> str | None:
    """Why the dataset at ``root`` cannot be resumed because a lerobot-record writing it was killed
    without its cleanup (SIGKILL, out of memory, power loss), with the exact fix; None if it looks
    finished (or is absent).

    Signs: ``meta/info.json`` counts more episodes than ``meta/episodes/`` indexes, an unreadable
    parquet file (no footer), or staging frames under ``images/`` (lerobot would encode them into the
    next episode's video). ``clear_staging``: where the staging frames are the only sign (a durable dataset,
    :func:`make_episodes_durable`, killed mid-episode), remove them and answer None."""
    import pyarrow.parquet as pq

    root = Path(root)
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        return None
    info = json.loads(info_file.read_text())
    videos = [k for k, ft in info.get("features", {}).items() if ft.get("dtype") == "video"]
    cols = ["episode_index", "length", "data/chunk_index", "data/file_index"]
    cols += [f"videos/{k}/{c}" for k in videos for c in ("chunk_index", "file_index")]
    indices, frames, keep, unreadable = [], 0, set(), []
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        try:
            rows = pq.read_table(f, columns=cols).to_pylist()
        except Exception:  # noqa: BLE001 - any unreadable file is the sign
            unreadable.append(f)
            continue
        keep.add(f)
        try:
            for r in rows:
                indices.append(int(r["episode_index"]))
                frames += int(r["length"])
                keep.update(_episode_files(root, info, r, videos))
        except (KeyError, TypeError, ValueError):  # not lerobot 0.6.1's layout: lerobot judges it
            return None
    for f in sorted((root / "data").glob("chunk-*/*.parquet")):
        try:
            pq.ParquetFile(f)
        except Exception:  # noqa: BLE001
            unreadable.append(f)
    staging = (root / "images").is_dir() and any((root / "images").rglob("frame-*"))
    counted, indexed = int(info.get("total_episodes", 0)), len(indices)
    if counted == indexed and not unreadable and staging and clear_staging:
        # a durable dataset (every finished episode closed on disk) killed mid-episode: only the staging
        # frames of the unfinished episode are left, which lerobot would encode into the next episode
        logger.warning(
            "ccvla_ur5e_sim: %s: removing the staging frames of the episode a killed lerobot-record left "
            "unfinished (its %d finished episodes are intact)", root, indexed,
        )  # fmt: skip
        shutil.rmtree(root / "images")
        staging = False
    if counted == indexed and not unreadable and not staging:
        return None
    bad = ", ".join(str(p.relative_to(root)) for p in unreadable)
    head = (
        f"ccvla_ur5e_sim: cannot --resume the dataset at {root}: a lerobot-record writing it was killed "
        f"without its cleanup (SIGKILL, out of memory, power loss): meta/info.json counts {counted} "
        f"episodes, meta/episodes/ indexes {indexed}"
        + (f", unreadable: {bad}" if bad else "")
        + (", staging frames left in images/" if staging else "")
        + ". lerobot 0.6.1 writes the episode index and closes the data files only when recording ends, "
        "so the episodes of the killed session are lost, and resuming as is would write a dataset that no "
        "longer loads. "
    )
    if indexed == 0:
        return head + f"Nothing in it is recoverable: move or delete {root}, then record without --resume."
    if sorted(indices) != list(range(indexed)):
        return head + (
            f"Its episode indices {sorted(indices)} are not 0..{indexed - 1} (it was resumed after an "
            "earlier kill), which editing meta/info.json cannot repair: record into a new --dataset.root."
        )
    stray = {p for d in ("data", "videos") for p in (root / d).rglob("file-*") if p not in keep}
    gone = [str(p.relative_to(root)) for p in sorted(stray | set(unreadable))]
    gone += ["images/"] if (root / "images").exists() else []
    return head + (
        f"Episodes 0..{indexed - 1} (finished sessions) are intact. To keep them and resume: delete "
        f'{", ".join(gone) or "nothing"}; in meta/info.json set "total_episodes": {indexed}, '
        f'"total_frames": {frames}, "splits": {{"train": "0:{indexed}"}}; then run lerobot-record '
        "--resume=true again. meta/stats.json still counts the lost episodes; to recompute it in place: "
        f"lerobot-edit-dataset --repo_id=<repo_id> --root={root} --new_root={root} "
        "--operation.type=recompute_stats --operation.overwrite=true (state and action; add "
        "--operation.skip_image_video=false for the cameras)"
    )


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def preflight_recording(record_cfg: Any, robot_cfg: CCVLAUR5eSimConfig) -> None:
    """lerobot-record's checks before it creates or resumes the dataset (see the module docstring);
    raises ``RuntimeError`` (unfinished dataset) or ``OSError`` (root not writable, too little disk)."""
    ds = record_cfg.dataset
    if ds.root is not None:
        root = Path(ds.root).expanduser()
    else:
        from lerobot.utils.constants import HF_LEROBOT_HOME

        root = HF_LEROBOT_HOME / ds.repo_id
    if record_cfg.resume:
        problem = unfinished_recording(root, clear_staging=True)
        if problem:
            raise RuntimeError(problem)
    base = _nearest_existing(root.absolute())
    try:
        if not base.is_dir():
            raise NotADirectoryError(f"{base} is not a directory")
        os.rmdir(tempfile.mkdtemp(prefix=".ccvla_write_probe_", dir=base))
    except OSError as e:
        raise OSError(
            f"ccvla_ur5e_sim: --dataset.root={root} cannot be written: creating a directory in {base} "
            f"failed ({e}). Choose a writable --dataset.root (nothing was recorded)."
        ) from e
    free = shutil.disk_usage(base).free
    state_dim = len(schema.state_names(robot_cfg.history_len))
    n_cams, size = len(schema.CAMERA_NAMES), robot_cfg.image_size
    need = recording_bytes_estimate(
        size, n_cams, state_dim, ds.fps, ds.episode_time_s, ds.num_episodes, ds.video
    )
    if free < need:
        mib = 2**20
        raise OSError(
            f"ccvla_ur5e_sim: not enough free disk space for --dataset.root={root}: {free / mib:.1f} MiB "
            f"free on {base}, but {ds.num_episodes} episodes of {ds.episode_time_s} s at {ds.fps} fps with "
            f"{n_cams} cameras of {size}x{size} (video={ds.video}) need about {need / mib:.1f} MiB. Free "
            "disk space, choose another --dataset.root, or record fewer or shorter episodes "
            "(--dataset.num_episodes, --dataset.episode_time_s); nothing was recorded."
        )
