"""Fault injection, part 3: recording faults through the real ``lerobot-record`` and a dataset without the
wrench names through the real ``lerobot-train``.

What lerobot 0.6.1 does, as these tests observe it (2 s episodes, 10 fps, 32² video cameras):

* **SIGINT** mid-episode: ``KeyboardInterrupt`` unwinds into lerobot-record's ``finally``: the dataset is
  finalized (parquet footers, ``meta/episodes/``), the unfinished episode and its staging PNGs are dropped,
  the process dies of SIGINT. Every finished episode loads and ``--resume=true`` continues at the next index.
* **SIGTERM / SIGHUP** would kill lerobot-record without any cleanup; while it runs, the sim robot turns
  them into lerobot-record's own quit flags (as the q key): finished episodes are saved, the unfinished one
  is discarded, the dataset is finalized and it exits 0 (tested with SIGTERM).
* **SIGKILL** mid-episode flushes nothing. lerobot 0.6.1 alone footers its parquet files and writes
  ``meta/episodes/`` (buffered, 10 episodes) only when recording ends, so the killed session's finished
  episodes would be lost. The sim robot makes every saved episode durable (``--robot.durable_episodes``, on
  by default: each episode in its own closed files): after a SIGKILL every finished episode loads, and
  ``--resume=true`` continues (the robot removes the killed episode's staging frames first). With
  ``--robot.durable_episodes=false`` a SIGKILL of a resumed session loses that session; a plain
  ``--resume=true`` would then write a dataset with episode indices 0, 1, 3 that never loads again, so the
  robot refuses it with the exact repair, which the test applies.
* An unwritable ``--dataset.root`` and too little free disk space fail in the robot's constructor, before
  lerobot-record creates the dataset or records anything.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from lerobot_ccvla import schema

BIN = Path(sys.executable).parent
REPO = "local/ccvla_faults_rec"
FPS, EPISODE_S, IMG = 10, 2, 32
TIMEOUT_S = 240
_LOAD_LOCK = threading.Lock()


def _env(tmp: Path) -> dict[str, str]:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf"), "MUJOCO_GL": "egl",
            "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}  # fmt: skip


def _record_cmd(root: Path | str, num_episodes: int, resume: bool = False, durable: bool = True) -> list[str]:
    return [str(BIN / "lerobot-record"), "--robot.type=ccvla_ur5e_sim", "--robot.task=wb_base",
            f"--robot.image_size={IMG}", f"--robot.fps={FPS}", "--teleop.type=ccvla_shared_teleop",
            "--teleop.backend=scripted", f"--dataset.repo_id={REPO}", f"--dataset.root={root}",
            "--dataset.single_task=wipe the whiteboard", f"--dataset.fps={FPS}",
            f"--dataset.num_episodes={num_episodes}", f"--dataset.episode_time_s={EPISODE_S}",
            "--dataset.reset_time_s=0", "--dataset.push_to_hub=false", "--dataset.no_stamp=true",
            "--display_data=false", "--play_sounds=false", f"--resume={str(resume).lower()}",
            f"--robot.durable_episodes={str(durable).lower()}"]  # fmt: skip


def _record(tmp: Path, root: Path | str, num_episodes: int, resume: bool = False, durable: bool = True):
    cmd = _record_cmd(root, num_episodes, resume, durable)
    proc = subprocess.run(cmd, env=_env(tmp), capture_output=True, text=True, timeout=TIMEOUT_S)
    return proc.returncode, proc.stdout + proc.stderr


def _total_episodes(root: Path) -> int:
    try:
        return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError):  # not written yet, or caught mid-write
        return -1


def _staged_frames(root: Path, episode: int) -> int:
    d = root / "images" / f"{schema.IMAGE_KEY_PREFIX}front" / f"episode-{episode:06d}"
    return len(list(d.glob("frame-*.png"))) if d.is_dir() else 0


def _plain_signals() -> None:
    """In the child before exec: no blocked signals and default SIGINT/SIGTERM handling. This thread's signal
    mask is inherited across exec, and in the full suite a library loaded by an earlier test can leave SIGINT
    blocked in the pytest process (lerobot-record then never saw the SIGINT and recorded to the end)."""
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


def _record_and_kill(
    tmp: Path,
    root: Path,
    sig: int,
    finished: int,
    resume: bool = False,
    snapshot: Path | None = None,
    durable: bool = True,
) -> dict:
    """Start lerobot-record (5 episodes), wait on disk until ``finished`` episodes are saved in total and the
    next one has staged >= 3 frames (it is mid-episode), send ``sig``; return rc, log and what was seen.

    ``snapshot``: copy ``root`` there just before the signal, with the process stopped (SIGSTOP) — the files a
    SIGKILL at that instant leaves (SIGKILL flushes nothing: what is on disk then is all there is)."""
    log_file = tmp / f"record_{sig}_{finished}_{durable}.log"
    with open(log_file, "w") as log:
        cmd = _record_cmd(root, 5, resume, durable)
        p = subprocess.Popen(
            cmd, env=_env(tmp), stdout=log, stderr=subprocess.STDOUT, preexec_fn=_plain_signals
        )
        try:
            deadline = time.monotonic() + TIMEOUT_S
            while not (_total_episodes(root) >= finished and _staged_frames(root, finished) >= 3):
                assert p.poll() is None, f"lerobot-record exited early:\n{log_file.read_text()[-3000:]}"
                assert time.monotonic() < deadline, "no finished episode on disk in time"
                time.sleep(0.05)
            # freeze it while the files are looked at and copied: the signal then lands mid-episode however
            # slow the copy is (on a loaded machine the recording otherwise ran to its end first)
            assert p.poll() is None, "the recording ended before the test could signal it mid-episode"
            p.send_signal(signal.SIGSTOP)
            seen = _total_episodes(root)
            if snapshot is not None:
                shutil.copytree(root, snapshot)
            p.send_signal(sig)
            p.send_signal(signal.SIGCONT)
            rc = p.wait(timeout=TIMEOUT_S)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
    return {"rc": rc, "log": log_file.read_text(), "episodes_at_kill": seen}


def _load(root: Path) -> dict:
    """Load with LeRobotDataset, read a few frames; a summary, or the exception it raised."""
    from lerobot.datasets import LeRobotDataset

    with _LOAD_LOCK:
        try:
            ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
        except Exception as e:  # noqa: BLE001 - the failure is the observation
            return {"error": e}
        cols = ds.hf_dataset.with_format("numpy")
        ep = np.asarray(cols["episode_index"])
        starts = [int(i) for i in ds.meta.episodes["dataset_from_index"]]
        frames = [ds[i] for i in (*starts, len(ds) - 1)]  # first frame of every episode and the last one
        return {
            "num_episodes": ds.num_episodes,
            "episode_index": ep,
            "meta_index": [int(i) for i in ds.meta.episodes["episode_index"]],
            "meta_length": [int(n) for n in ds.meta.episodes["length"]],
            "state": np.stack(cols[schema.STATE_KEY]),
            "frame_shapes": {
                tuple(f[f"{schema.IMAGE_KEY_PREFIX}{c}"].shape) for f in frames for c in schema.CAMERA_NAMES
            },
            "frame_episodes": [int(f["episode_index"]) for f in frames],
            "staging_pngs": len(list((root / "images").rglob("*.png"))) if (root / "images").exists() else 0,
        }


def _assert_loads(summary: dict, n: int) -> None:
    assert "error" not in summary, f"dataset does not load: {summary.get('error')!r}"
    ep = summary["episode_index"]
    assert summary["num_episodes"] == n and summary["meta_index"] == list(range(n))
    assert np.all(np.diff(ep) >= 0) and list(np.unique(ep)) == list(range(n))  # contiguous 0..n-1
    counts = np.bincount(ep, minlength=n)
    assert counts.tolist() == summary["meta_length"]
    # lerobot paces by wall clock: a loaded machine records fewer frames, never more than fps·T
    assert np.all(counts <= FPS * EPISODE_S) and np.all(counts >= 0.25 * FPS * EPISODE_S), counts
    assert summary["frame_shapes"] == {(3, IMG, IMG)}
    assert summary["frame_episodes"] == [*range(n), n - 1]
    assert summary["staging_pngs"] == 0
    assert np.all(np.isfinite(summary["state"]))


# ----------------------------------------------------------------------------------------------- scenarios
def _chain_interrupts(tmp: Path) -> dict:
    """SIGINT in episode 1 → resume, SIGTERM in episode 2 → resume, SIGKILL in episode 3 → resume; and from a
    copy of the dataset after SIGTERM, a non-durable resumed session SIGKILLed in episode 3 → the resume
    refusal's repair → resume. The dataset is loaded after every step."""
    root, out = tmp / "ds", {}
    out["sigint"] = _record_and_kill(tmp, root, signal.SIGINT, finished=1, snapshot=tmp / "at_kill")
    out["first_kill"] = _first_session_sigkill_state(tmp / "at_kill")
    out["after_sigint"] = _load(root)
    out["sigterm"] = _record_and_kill(tmp, root, signal.SIGTERM, finished=2, resume=True)
    out["after_sigterm"] = _load(root)
    shutil.copytree(root, tmp / "ds_plain")
    out["sigkill"] = _record_and_kill(tmp, root, signal.SIGKILL, finished=3, resume=True)
    out["after_sigkill"] = _load(root)
    out["staging_after_sigkill"] = (root / "images").exists() and any((root / "images").rglob("*.png"))
    out["resumed_after_sigkill"] = _record(tmp, root, 1, resume=True)
    out["after_resume"] = _load(root)

    from lerobot_ccvla_sim.record_context import unfinished_recording

    plain = tmp / "ds_plain"  # lerobot's own writer behaviour: --robot.durable_episodes=false
    out["plain_sigkill"] = _record_and_kill(
        tmp, plain, signal.SIGKILL, finished=3, resume=True, durable=False
    )
    out["plain_after_sigkill"] = _load(plain)
    # what the robot's constructor answers lerobot-record --resume=true now (preflight_recording; its CLI
    # wiring: the unwritable-root test, and the resume below passes through it)
    out["why"] = msg = unfinished_recording(plain, clear_staging=True)
    # apply the repair exactly as the refusal spells it out
    m = re.search(r'To keep them and resume: delete (.*?); in meta/info.json set "total_episodes": (\d+), '
                  r'"total_frames": (\d+), "splits": \{"train": "0:(\d+)"\}', msg)  # fmt: skip
    assert m, msg[-3000:]
    out["repair"] = m.groups()
    for rel in m.group(1).split(", "):
        path = plain / rel
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    info = json.loads((plain / "meta" / "info.json").read_text())
    n, frames, split = int(m.group(2)), int(m.group(3)), f"0:{m.group(4)}"
    info.update(total_episodes=n, total_frames=frames, splits={"train": split})
    (plain / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    out["resumed"] = _record(tmp, plain, 1, resume=True, durable=False)
    out["after_repair"] = _load(plain)
    return out


def _first_session_sigkill_state(root: Path) -> dict:
    """What the files of a first session killed mid-episode by SIGKILL (after one finished episode) give."""
    import pyarrow.parquet as pq

    from lerobot_ccvla_sim.record_context import unfinished_recording

    files = [p for p in root.rglob("*") if p.is_file() and p.suffix != ".png"]
    out = {"root": root, "files": sorted(str(p.relative_to(root)) for p in files)}
    try:
        pq.ParquetFile(root / "data" / "chunk-000" / "file-000.parquet")
        out["data_readable"] = True
    except Exception:  # noqa: BLE001
        out["data_readable"] = False
    out["load"] = _load(root)
    out["why"] = unfinished_recording(root, clear_staging=True)  # what a --resume=true is answered
    return out


def _side(tmp: Path) -> dict:
    """An unwritable root (lerobot-record) and lerobot-train on a dataset without the wrench names."""
    (tmp / "a_file").write_text("not a directory")
    bad = tmp / "a_file" / "ds"
    return {"under_file": (bad, *_record(tmp, bad, 2)), "train": _train_without_wrench_names(tmp)}


# -------------------------------------------------------------------------------- part 2: lerobot-train
def _write_dataset_without_wrench_names(root: Path) -> Path:
    """policy_data's dataset with the state's wrench and history renamed as another recorder names them
    (``ft.fx``, ``ft_history.0.fx``, ...)."""
    import policy_data

    design = policy_data.dataset_features

    def renamed(*args, **kwargs) -> dict:
        feats = design(*args, **kwargs)
        names = feats[schema.STATE_KEY]["names"]
        feats[schema.STATE_KEY]["names"] = [
            n.replace("wrench_history.", "ft_history.").replace("wrench.", "ft.") for n in names
        ]
        return feats

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(policy_data, "dataset_features", renamed)
        return policy_data.write_dataset(root, n_episodes=1, n_frames=8, image_size=16, use_videos=False)


def _train_without_wrench_names(tmp: Path):
    data = _write_dataset_without_wrench_names(tmp / "ds_no_wrench")
    cmd = [str(BIN / "lerobot-train"), "--policy.type=ccvla", "--policy.model_size=tiny",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=4",
           "--policy.n_action_steps=4",
           "--policy.image_resolution=[16,16]", "--dataset.repo_id=local/no_wrench", f"--dataset.root={data}",
           "--dataset.video_backend=pyav", "--steps=1", "--batch_size=2", "--num_workers=0", "--log_freq=1",
           "--save_checkpoint=false", "--wandb.enable=false", f"--output_dir={tmp / 'train'}"]  # fmt: skip
    proc = subprocess.run(cmd, env=_env(tmp), capture_output=True, text=True, timeout=TIMEOUT_S)
    return data, proc.returncode, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """All scenarios, started together in two threads (each a chain of subprocesses)."""
    jobs = {"chain": _chain_interrupts, "side": _side}
    with ThreadPoolExecutor(len(jobs)) as pool:
        futures = {k: pool.submit(fn, tmp_path_factory.mktemp(k)) for k, fn in jobs.items()}
        # import here while the first subprocesses start: the threads load datasets only after them
        from lerobot.datasets import LeRobotDataset  # noqa: F401

        import lerobot_ccvla_sim.robot  # noqa: F401

        yield futures


# ----------------------------------------------------------------------------------------------- the tests
def test_sigint_mid_episode_keeps_finished_episodes_and_resume_continues(runs):
    out = runs["chain"].result()
    sigint = out["sigint"]
    assert sigint["episodes_at_kill"] == 1 and sigint["rc"] == -signal.SIGINT  # killed in episode 1
    assert "KeyboardInterrupt" in sigint["log"]
    _assert_loads(out["after_sigint"], 1)  # the unfinished episode 1 is dropped, its staging PNGs removed
    # --resume continued with episode 1 (here stopped by SIGTERM in episode 2)
    assert out["sigterm"]["episodes_at_kill"] == 2
    _assert_loads(out["after_sigterm"], 2)
    after = out["after_sigterm"]
    np.testing.assert_array_equal(after["state"][after["episode_index"] == 0], out["after_sigint"]["state"])


def test_sigterm_stops_lerobot_record_through_its_quit_flags(runs):
    out = runs["chain"].result()["sigterm"]  # the dataset it leaves: the test above (2 episodes load)
    assert out["rc"] == 0, out["log"][-3000:]  # a clean stop: the dataset finalized, no traceback
    expected = (
        "SIGTERM: stopping lerobot-record (finished episodes are saved, the unfinished one is discarded)"
    )
    assert expected in out["log"] and "KeyboardInterrupt" not in out["log"], out["log"][-3000:]


def test_sigkill_mid_episode_keeps_every_finished_episode_and_resume_continues(runs):
    out = runs["chain"].result()
    assert out["sigkill"]["rc"] == -signal.SIGKILL and out["sigkill"]["episodes_at_kill"] == 3
    _assert_loads({**out["after_sigkill"], "staging_pngs": 0}, 3)  # the killed episode 3: staging only
    assert out["staging_after_sigkill"] and out["after_sigkill"]["staging_pngs"] > 0
    before, after = out["after_sigterm"], out["after_sigkill"]
    np.testing.assert_array_equal(after["state"][after["episode_index"] < 2], before["state"])
    rc, log = out["resumed_after_sigkill"]
    assert rc == 0, log[-3000:]
    assert "removing the staging frames of the episode a killed lerobot-record left unfinished" in log
    final = out["after_resume"]
    _assert_loads(final, 4)  # no staging frames left, episode 3 recorded afresh
    np.testing.assert_array_equal(final["state"][final["episode_index"] < 3], after["state"])


def test_sigkill_of_a_first_session_keeps_its_finished_episode(runs):
    """A copy of the files at the instant of the chain's SIGINT (episode 0 finished, episode 1 half
    recorded): what a SIGKILL then leaves."""
    out = runs["chain"].result()["first_kill"]
    assert out["data_readable"] and any(f.startswith("meta/episodes") for f in out["files"])
    _assert_loads({**out["load"], "staging_pngs": 0}, 1)
    assert out["why"] is None  # --resume=true: only the staging frames were left, and they are removed
    assert not (out["root"] / "images").exists()


def test_sigkill_of_a_non_durable_session_refuses_resume_and_the_documented_repair_works(runs):
    out = runs["chain"].result()
    assert out["plain_sigkill"]["rc"] == -signal.SIGKILL and out["plain_sigkill"]["episodes_at_kill"] == 3
    assert "error" in out["plain_after_sigkill"]  # lerobot's buffered writer: the session is lost
    why = out["why"]
    assert why.startswith("ccvla_ur5e_sim: cannot --resume the dataset at ")
    assert "meta/info.json counts 3 episodes, meta/episodes/ indexes 2" in why
    assert "Episodes 0..1 (finished sessions) are intact" in why
    deleted, total, _, _ = out["repair"]
    assert "data/chunk-000/file-002.parquet" in deleted and "images/" in deleted and total == "2"
    rc, log = out["resumed"]
    assert rc == 0, log[-3000:]
    after = out["after_repair"]
    _assert_loads(after, 3)
    before = out["after_sigterm"]
    np.testing.assert_array_equal(after["state"][after["episode_index"] < 2], before["state"])
    # the resumed episode 2 got scene 2 (the robot follows the dataset's episode index), not scene 0 again
    e0, e2 = after["state"][after["episode_index"] == 0, :2], after["state"][after["episode_index"] == 2, :2]
    m = min(len(e0), len(e2))
    assert np.abs(e0[:m] - e2[:m]).max() > 1e-3


def test_a_dataset_killed_without_durable_episodes_cannot_be_resumed(tmp_path):
    """The first-session case of lerobot's own writer: nothing recoverable, and the refusal says so."""
    from lerobot_ccvla_sim.record_context import unfinished_recording

    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 1, "features": {}}))
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000" / "file-000.parquet").write_bytes(b"PAR1 no footer")  # killed mid-file
    why = unfinished_recording(root, clear_staging=True)
    assert "meta/info.json counts 1 episodes, meta/episodes/ indexes 0" in why
    assert "unreadable: data/chunk-000/file-000.parquet" in why
    assert "Nothing in it is recoverable: move or delete" in why
    with pytest.raises(RuntimeError, match="Nothing in it is recoverable"):
        _preflight(root, resume=True)


def test_unwritable_root_fails_before_anything_is_recorded(runs):
    root, rc, log = runs["side"].result()["under_file"]  # a root under a regular file: fails even for root
    assert rc != 0
    assert f"--dataset.root={root} cannot be written" in log, log[-3000:]
    assert "Choose a writable --dataset.root" in log and "Recording episode" not in log
    assert not root.exists()


def _preflight(root: Path | str, resume: bool = False, num_episodes: int = 2) -> None:
    """The check the robot's constructor runs under lerobot-record (the CLI wiring: the test above)."""
    from types import SimpleNamespace

    from lerobot.configs.dataset import DatasetRecordConfig

    from lerobot_ccvla_sim.record_context import preflight_recording
    from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig

    ds = DatasetRecordConfig(repo_id=REPO, root=root, fps=FPS, episode_time_s=EPISODE_S,
                             num_episodes=num_episodes, push_to_hub=False)  # fmt: skip
    preflight_recording(SimpleNamespace(dataset=ds, resume=resume), CCVLAUR5eSimConfig(image_size=IMG))


def test_root_in_proc_and_too_little_disk_space_fail_the_preflight(tmp_path, monkeypatch):
    root = Path(f"/proc/ccvla_x_{os.getpid()}")
    expected = f"--dataset.root={root} cannot be written: creating a directory in /proc"
    with pytest.raises(OSError, match=re.escape(expected)):
        _preflight(root)
    _preflight(tmp_path / "ok")  # a writable root with room passes, and nothing is created
    assert list(tmp_path.iterdir()) == []
    real = shutil.disk_usage

    def one_mib_free(path):
        u = real(path)
        return type(u)(u.total, u.total - 2**20, 2**20)

    monkeypatch.setattr(shutil, "disk_usage", one_mib_free)
    msg = f"not enough free disk space for --dataset.root={tmp_path / 'ds'}: 1.0 MiB free on {tmp_path}"
    with pytest.raises(OSError, match=re.escape(msg)) as err:
        _preflight(tmp_path / "ds")
    assert "2 episodes of 2 s at 10 fps" in str(err.value) and "--dataset.num_episodes" in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_recording_estimate_scales_with_the_recording():
    from lerobot_ccvla_sim.record_context import DISK_MARGIN_BYTES, recording_bytes_estimate

    one = recording_bytes_estimate(96, 2, 73, 10, 60, 1, True) - DISK_MARGIN_BYTES
    fifty = recording_bytes_estimate(96, 2, 73, 10, 60, 50, True) - DISK_MARGIN_BYTES
    png = recording_bytes_estimate(96, 2, 73, 10, 60, 50, False) - DISK_MARGIN_BYTES
    raw_episode = 600 * 2 * 96 * 96 * 3
    assert raw_episode < one < 1.2 * raw_episode  # staging of one episode + its encoded video
    assert 5 * raw_episode < fifty < 7 * raw_episode and png > 50 * raw_episode


# ------------------------------------------------------------------------------------------------- part 2
EXPECTED = "lerobot_ccvla.schema.state_names(10)"


def test_lerobot_train_on_a_dataset_without_wrench_names_fails_when_the_policy_is_made(runs):
    _, rc, log = runs["side"].result()["train"]
    assert rc != 0
    msg = next((ln for ln in log.splitlines() if "ccvla cannot use this dataset" in ln), None)
    assert msg is not None, log[-4000:]
    assert "lacks 66 of the 73 names" in msg and EXPECTED in msg
    assert ", ".join(schema.PROPRIO_NAMES) in msg and "wrench_history.0.fx … wrench_history.9.tz" in msg
    assert "record the dataset with this plugin" in msg and "meta/info.json" in msg
    assert "missing: wrench.fx, wrench.fy" in msg and "the dataset has 73 names: tcp.x" in msg
    # raised by make_policy (set_dataset_feature_metadata), before the optimizer and any training step
    assert "in make_policy" in log and "set_dataset_feature_metadata" in log
    assert "Creating optimizer" not in log and not re.search(r"\bstep:\s*\d", log)


def test_policy_made_from_dataset_meta_without_wrench_names_fails_in_init(runs):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from policy_data import tiny_policy

    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    data, _, _ = runs["side"].result()["train"]
    cfg = tiny_policy(image_size=16, chunk=4)[0].config
    cfg.state_feature_names = None
    meta = LeRobotDatasetMetadata("local/no_wrench", root=data)
    with pytest.raises(ValueError, match="ccvla cannot use this dataset") as err:
        CCVLAPolicy(cfg, dataset_meta=meta)
    assert "wrench.fx" in str(err.value) and "rename its entries" in str(err.value)
    # only the current wrench missing (the history present): the same error, naming exactly those six
    names = [n for n in schema.state_names(10) if not n.startswith("wrench.")]
    with pytest.raises(ValueError, match=r"lacks 6 of the 73 names .*missing: wrench\.fx, wrench\.fy"):
        cfg.set_dataset_feature_metadata({schema.STATE_KEY: {"names": names}})
