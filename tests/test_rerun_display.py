"""``--display_data=true`` really streams the robot's data to Rerun (the real ``lerobot-record``).

One short WB episode (5 fps, 6 s, 32² cameras) is recorded by the real ``lerobot-record`` entry point with
``ccvla_ur5e_sim`` + ``ccvla_shared_teleop`` (scripted) and ``--display_data=true``. Rerun's stream goes to
an ``.rrd`` file instead of a viewer through the SDK's own ``_RERUN_TEST_FORCE_SAVE=<path>`` switch: every
recording stream of the process then writes to that file, lerobot's ``init_rerun`` runs unmodified and its
``rr.spawn`` starts no viewer. The file is read back with ``rerun.experimental.RrdReader`` and checked:

* lerobot's own entities (``log_rerun_data``): ``observation.{front,wrist}`` images, the state and action
  scalars;
* the robot's extras: exactly the ``ccvla/...`` entities the robot's docstring lists (and those README.md
  and the teleop's docstring mention), one finite row per recorded tick; ``measured_f*`` is the wrench of
  the same tick's ``observation.wrench.f*`` and shows the ≈ 40 N wiping contact (reached ≈ 2.9 s into the
  episode); the stiffness stays in VG-ACC's ``[k_min, k_max]`` and is the shared teleop's ``K_adm``.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from collections import defaultdict
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest

from lerobot_ccvla import schema

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
REPO = "local/ccvla_rerun_test"
FPS, EPISODE_S, IMG = 5, 6, 32
TIMEOUT_S = 300
CONTACT_N = 20.0  # the scripted wipe presses with F_d,z = 40 N; its contact starts ≈ 2.9 s (sim) in


def _env(tmp: Path, rrd: Path) -> dict[str, str]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf"), "MUJOCO_GL": "egl",
           "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "_RERUN_TEST_FORCE_SAVE": str(rrd)}  # fmt: skip
    env.pop("RERUN", None)  # RERUN=off would disable every recording stream
    return env


def _record_cmd(root: Path) -> list[str]:
    return [str(BIN / "lerobot-record"), "--robot.type=ccvla_ur5e_sim", "--robot.task=wb_base",
            f"--robot.image_size={IMG}", f"--robot.fps={FPS}", "--teleop.type=ccvla_shared_teleop",
            "--teleop.backend=scripted", f"--dataset.repo_id={REPO}", f"--dataset.root={root}",
            "--dataset.single_task=wipe the whiteboard", f"--dataset.fps={FPS}",
            "--dataset.num_episodes=1", f"--dataset.episode_time_s={EPISODE_S}",
            "--dataset.reset_time_s=0", "--dataset.push_to_hub=false", "--dataset.no_stamp=true",
            "--display_data=true", "--play_sounds=false"]  # fmt: skip


def _read_rrd(path: Path) -> tuple[dict[str, np.ndarray], dict[str, list[np.ndarray]]]:
    """Scalars by entity path (one value per row, in log order) and the images by entity path."""
    from rerun.experimental import RrdReader  # rerun-sdk >= 0.32 (pyproject)

    scalars: dict[str, list[tuple[int, float]]] = defaultdict(list)
    images: dict[str, list[np.ndarray]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "Scalars:scalars" in names:
            ticks = batch.column("log_tick").to_pylist()
            for tick, row in zip(ticks, batch.column("Scalars:scalars").to_pylist(), strict=True):
                assert row is not None and len(row) == 1, (entity, row)  # one scalar per rr.log
                scalars[entity].append((tick, float(row[0])))
        if "Image:buffer" in names:
            for buf, fmt in zip(
                batch.column("Image:buffer").to_pylist(),
                batch.column("Image:format").to_pylist(),
                strict=True,
            ):
                fmt = fmt[0]
                img = np.asarray(buf[0], dtype=np.uint8)
                images[entity].append(img.reshape(fmt["height"], fmt["width"], -1))
    ordered = {e: np.array([v for _, v in sorted(rows)]) for e, rows in scalars.items()}
    return ordered, dict(images)


def _expand_braces(pattern: str) -> set[str]:
    """``a/{b,c}_f{x,y}`` → ``{a/b_fx, a/b_fy, a/c_fx, a/c_fy}``."""
    m = re.search(r"\{([^{}]*)\}", pattern)
    if m is None:
        return {pattern}
    return {
        name
        for alt in m.group(1).split(",")
        for name in _expand_braces(pattern[: m.start()] + alt + pattern[m.end() :])
    }


def _module_docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text())) or ""


def _documented_entities() -> set[str]:
    """The ``ccvla/...`` entity names robot.py's module docstring lists (brace patterns expanded)."""
    doc = _module_docstring(ROOT / "lerobot_ccvla_sim" / "robot.py")
    patterns = re.findall(r"``(ccvla/[^`]+)``", doc)
    assert patterns, "robot.py's docstring no longer names the ccvla/... Rerun entities"
    return set().union(*(_expand_braces(p) for p in patterns))


@pytest.fixture(scope="module")
def stream(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rerun")
    root, rrd = tmp / "ds", tmp / "display.rrd"
    env = _env(tmp, rrd)
    proc = subprocess.run(_record_cmd(root), env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert rrd.is_file() and rrd.stat().st_size > 0, (
        "lerobot-record --display_data=true wrote no Rerun stream"
    )
    frames = int(json.loads((root / "meta" / "info.json").read_text())["total_frames"])
    scalars, images = _read_rrd(rrd)
    return {"frames": frames, "scalars": scalars, "images": images}


def _ccvla(stream: dict) -> dict[str, np.ndarray]:
    return {e: v for e, v in stream["scalars"].items() if e.startswith("ccvla/")}


def test_episode_was_recorded(stream):
    # a loaded machine records fewer frames (lerobot paces by wall clock), never more than fps·T
    assert 0.5 * FPS * EPISODE_S <= stream["frames"] <= FPS * EPISODE_S, stream["frames"]


def test_lerobot_streams_camera_images_and_state_action_scalars(stream):
    from lerobot.utils.constants import ACTION, OBS_STR

    for cam in schema.CAMERA_NAMES:
        imgs = stream["images"].get(f"{OBS_STR}.{cam}")
        assert imgs, f"no {OBS_STR}.{cam} image in the stream; entities: {sorted(stream['images'])}"
        last = imgs[-1]
        assert last.shape == (IMG, IMG, 3)
        assert last.std() > 1.0, f"{cam}: a constant image, nothing rendered"
    n = stream["frames"]
    for name in ("tcp.z", "wrench.fz"):
        assert len(stream["scalars"][f"{OBS_STR}.{name}"]) == n
    for name in schema.ACTION_NAMES:
        assert len(stream["scalars"][f"{ACTION}.{name}"]) == n, name


def test_ccvla_entities_are_the_documented_ones(stream):
    logged = set(_ccvla(stream))
    documented = _documented_entities()
    assert logged == documented, (
        f"logged but undocumented: {sorted(logged - documented)}; "
        f"documented but not logged: {sorted(documented - logged)}"
    )
    # README.md names plot leaves (`measured_fz` …) next to "Rerun"; each must be a streamed ccvla entity
    readme = (ROOT / "README.md").read_text()
    paragraphs = [p for p in re.split(r"\n\s*\n", readme) if "Rerun" in p]
    leaves = {t for p in paragraphs for t in re.findall(r"`([a-z]+_f[xyz]|ccvla/[^`]+)`", p)}
    assert leaves, "README.md no longer names a ccvla force plot next to Rerun"
    for t in leaves:
        if t.startswith("ccvla/"):
            assert _expand_braces(t) <= logged or any(fnmatch(e, t) for e in logged), t
        else:
            assert any(e.rsplit("/", 1)[-1] == t for e in logged), f"README's `{t}` is not streamed"
    # the teleop's docstring points at the ``ccvla/force/*`` plots
    teleop_doc = _module_docstring(ROOT / "lerobot_ccvla_sim" / "teleop.py")
    for glob in re.findall(r"``(ccvla/[^`]+)``", teleop_doc):
        assert any(fnmatch(e, glob) for e in logged), glob


def test_ccvla_scalars_one_finite_row_per_tick(stream):
    n = stream["frames"]
    ccvla = _ccvla(stream)
    assert ccvla, "the robot streamed no ccvla/... entity"
    for e, v in ccvla.items():
        # one row per get_observation, except the very first (no controller output yet)
        assert n - 1 <= len(v) <= n, (e, len(v), n)
        assert np.all(np.isfinite(v)), e


def test_measured_force_is_the_observed_wrench_and_shows_the_contact(stream):
    from lerobot.utils.constants import OBS_STR

    for ax in "xyz":
        measured = stream["scalars"][f"ccvla/force/measured_f{ax}"]
        observed = stream["scalars"][f"{OBS_STR}.wrench.f{ax}"]
        # the same tick's filtered wrench (the robot logs it inside get_observation, lerobot right after)
        np.testing.assert_allclose(measured, observed[len(observed) - len(measured) :], atol=1e-9)
    fz = stream["scalars"]["ccvla/force/measured_fz"]
    assert fz.max() > CONTACT_N, f"no contact in measured_fz (max {fz.max():.1f} N): {np.round(fz, 1)}"
    assert np.abs(fz[:3]).max() < 5.0, "contact from the first ticks on: not the start pose above the board"
    # the operator's push (K_adm · leash) rises with the contact
    assert stream["scalars"]["ccvla/force/operator_fz"].max() > CONTACT_N


def test_stiffness_within_vgacc_bounds_and_is_the_shared_teleops_k_adm(stream):
    from lerobot_ccvla.control import VGACCConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleopConfig

    cfg = VGACCConfig()
    k_adm = CCVLASharedTeleopConfig().k_adm
    for ax in "xyz":
        k = stream["scalars"][f"ccvla/stiffness/k{ax}"]
        assert np.all((k >= cfg.k_min) & (k <= cfg.k_max)), (ax, k.min(), k.max())
        # no reset phase after the last episode: every tick ran the compensated admittance at K = K_adm
        np.testing.assert_allclose(k, k_adm)


def test_protective_stop_flag(stream):
    stop = stream["scalars"]["ccvla/protective_stop"]
    assert set(np.unique(stop)) <= {0.0, 1.0}
    assert not stop.any(), "the scripted ~40 N wipe stays below the 75 N protective stop"
