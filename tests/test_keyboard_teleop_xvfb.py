"""Teleoperation by keyboard, as a person does it: the real ``lerobot-record`` with ``ccvla_ur5e_sim`` and
``ccvla_shared_teleop --teleop.backend=keyboard`` under a virtual X display (Xvfb), driven by synthetic key
presses (XTest ``fake_input`` through python-xlib, which pynput brings on Linux; no window manager: the
events reach pynput's global XRecord listener whatever has the focus).

The keys are held as a person holds them (press, wait, release; the X server's auto-repeat stays on) while
one WB-base episode is recorded, following the key map of :mod:`lerobot_ccvla_sim.teleop_backends`: ``w``
(+x) for 8 frames, then ``g`` (down) for 20 frames, pressing the eraser pad onto the whiteboard (5-8 cm below
the start pose), then nothing. The key phases are timed in recorded frames (the staged PNGs of the front
camera), because the teleop integrates one tick of ``linear_speed`` per frame whatever the wall clock does.
The dataset is then loaded with ``LeRobotDataset``: the TCP went ≈ 40 mm in +x without moving in y/z, then
down onto the board, and the recorded ``wrench.fz`` shows the contact (≈ 0 before, tens of N at the end)
without a protective stop.

The up key ``r`` is not pressed: lerobot 0.6.1's own listener reads ``r`` as re-record (and ``n`` as next,
``q`` as quit, besides the arrow keys and Esc), so ``r`` would end and discard the episode.

Needs ``Xvfb`` (apt: xvfb) and ``pynput`` (pip); a missing one fails the test with what to install.
"""

from __future__ import annotations

import importlib.util
import os
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_ccvla import schema

BIN = Path(sys.executable).parent
REPO = "local/ccvla_keyboard_test"
FPS, EPISODE_S, IMG = 10, 8, 32
TIMEOUT_S = 180
# (key or None, frames): the operator's plan. One frame at full speed = linear_speed / fps = 5 mm.
PLAN = [(None, 4), ("w", 8), (None, 4), ("g", 20), (None, 6)]


def _require_tools() -> None:
    missing = []
    if shutil.which("Xvfb") is None:
        missing.append("the X virtual framebuffer: apt-get install -y xvfb")
    if importlib.util.find_spec("pynput") is None or importlib.util.find_spec("Xlib") is None:
        missing.append('pynput (brings python-xlib): pip install "pynput>=1.7"')
    if missing:
        pytest.fail("the keyboard teleop test needs " + "; and ".join(missing), pytrace=False)


@pytest.fixture(scope="module")
def xdisplay():
    """A fresh Xvfb on a free display number (``-displayfd``: the server picks it and reports it once it
    accepts connections); stopped afterwards."""
    _require_tools()
    from Xlib import display as xdisplay_mod

    r, w = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(w), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(w,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    os.close(w)
    try:
        buf = b""
        deadline = time.monotonic() + 20
        while not buf.endswith(b"\n"):
            ready, _, _ = select.select([r], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(r, 64) if ready else b""
            if not chunk:
                err = proc.stderr.read().decode(errors="replace") if proc.poll() is not None else ""
                pytest.fail(f"Xvfb did not report a display within 20 s: {err[-2000:]}", pytrace=False)
            buf += chunk
        name = f":{int(buf)}"
        while True:  # it reports once listening; make sure a client really gets in
            try:
                xdisplay_mod.Display(name).close()
                break
            except Exception:  # noqa: BLE001 - not accepting yet
                assert time.monotonic() < deadline, f"Xvfb {name} does not accept connections"
                time.sleep(0.1)
        yield name
    finally:
        os.close(r)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Keyboard:
    """Synthetic key presses on an X display (XTest), as from a physical keyboard."""

    def __init__(self, name: str) -> None:
        from Xlib import XK, X
        from Xlib import display as xdisplay_mod
        from Xlib.ext import xtest

        self._X, self._xtest = X, xtest
        self.d = xdisplay_mod.Display(name)
        assert self.d.has_extension("XTEST"), "Xvfb without the XTEST extension"
        self._codes = {k: self.d.keysym_to_keycode(XK.string_to_keysym(k)) for k in "wasdg"}
        self.held: set[str] = set()

    def down(self, key: str) -> None:
        self._xtest.fake_input(self.d, self._X.KeyPress, self._codes[key])
        self.d.sync()
        self.held.add(key)

    def up(self, key: str) -> None:
        self._xtest.fake_input(self.d, self._X.KeyRelease, self._codes[key])
        self.d.sync()
        self.held.discard(key)

    def close(self) -> None:
        for key in list(self.held):
            self.up(key)
        self.d.close()


def _staged_frames(root: Path) -> int:
    d = root / "images" / f"{schema.IMAGE_KEY_PREFIX}front" / "episode-000000"
    return len(list(d.glob("frame-*.png"))) if d.is_dir() else 0


def _record_cmd(root: Path) -> list[str]:
    return [str(BIN / "lerobot-record"), "--robot.type=ccvla_ur5e_sim", "--robot.task=wb_base",
            f"--robot.image_size={IMG}", f"--robot.fps={FPS}", "--teleop.type=ccvla_shared_teleop",
            "--teleop.backend=keyboard", f"--dataset.repo_id={REPO}", f"--dataset.root={root}",
            "--dataset.single_task=wipe the whiteboard", f"--dataset.fps={FPS}",
            "--dataset.num_episodes=1", f"--dataset.episode_time_s={EPISODE_S}",
            "--dataset.reset_time_s=0", "--dataset.push_to_hub=false", "--dataset.no_stamp=true",
            "--display_data=false", "--play_sounds=false"]  # fmt: skip


@pytest.fixture(scope="module")
def keyboard_episode(xdisplay, tmp_path_factory):
    """Record one episode while the plan's keys are held; the dataset root, the log and the staged frame
    count at each key change (the frame the change took effect at, give or take the image writer's lag)."""
    tmp = tmp_path_factory.mktemp("keyboard")
    root, log_file = tmp / "ds", tmp / "record.log"
    env = {**os.environ, "DISPLAY": xdisplay, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf"),
           "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}  # fmt: skip
    env.pop("WAYLAND_DISPLAY", None)
    env.pop("XDG_SESSION_TYPE", None)
    kb = Keyboard(xdisplay)
    marks: list[int] = []
    with open(log_file, "w") as log:
        p = subprocess.Popen(_record_cmd(root), env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + TIMEOUT_S

            def wait_frames(n: int) -> None:
                while _staged_frames(root) < n:
                    assert p.poll() is None, (
                        f"lerobot-record ended before frame {n} of the key plan (it got "
                        f"{_staged_frames(root)}; too slow a machine?):\n{log_file.read_text()[-3000:]}"
                    )
                    assert time.monotonic() < deadline, "lerobot-record did not record in time"
                    time.sleep(0.01)

            at = 0
            for key, frames in PLAN:
                wait_frames(at)
                marks.append(_staged_frames(root))
                if key is not None:
                    kb.down(key)
                at += frames
                wait_frames(at)
                if key is not None:
                    kb.up(key)
            marks.append(_staged_frames(root))
            rc = p.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            kb.close()
            if p.poll() is None:
                p.kill()
                p.wait()
    log_text = log_file.read_text()
    assert rc == 0, log_text[-4000:]
    return root, log_text, marks


def _episode(root: Path) -> dict[str, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=root, video_backend="pyav")
    assert ds.num_episodes == 1
    state = np.stack(ds.hf_dataset.with_format("numpy")[schema.STATE_KEY])
    names = list(ds.features[schema.STATE_KEY]["names"])
    assert names == list(schema.state_names(schema.DEFAULT_HISTORY_LEN))
    return {n: state[:, names.index(n)] for n in ("tcp.x", "tcp.y", "tcp.z", "wrench.fz")}


def test_keys_move_the_arm_and_press_the_board(keyboard_episode):
    root, log, marks = keyboard_episode
    # lerobot-record's own listener ran on the same display (its keys were not pressed)
    assert "Keyboard listener started" in log, log[-3000:]
    assert "PROTECTIVE STOP" not in log and "Exiting loop" not in log, log[-3000:]
    s = _episode(root)
    x, y, z = (s[n] * 1e3 for n in ("tcp.x", "tcp.y", "tcp.z"))  # mm
    fz = s["wrench.fz"]
    n = len(x)
    # lerobot paces by wall clock: the plan must have fit into the episode, with a few frames to spare
    assert marks[-1] + 3 <= n <= FPS * EPISODE_S, (marks, n)
    w_on, f_on, f_off = marks[1], marks[3], marks[4]

    # at rest before any key: no motion, no contact (the eraser's weight is tared)
    assert np.ptp(x[:w_on]) < 1.0 and np.ptp(z[:w_on]) < 1.0, (x[:w_on], z[:w_on])
    assert np.abs(fz[:f_on]).max() < 1.0, fz[:f_on]  # and none while moving through free space

    # w held for 8 frames at full speed (5 mm a frame): the TCP follows to ≈ +40 mm in x (the compliant arm
    # lags the operator pose by a few frames), y and z stay
    assert np.all(np.diff(x) > -0.5), x  # +x only
    dx = x[-1] - x[0]
    assert 32.0 < dx < 48.0, (dx, x)
    assert np.ptp(y) < 2.0, y
    assert abs(z[f_on] - z[0]) < 2.0, z[: f_on + 1]

    # g held for 20 frames (10 cm of operator motion): down onto the board, 5-8 cm below the start pose;
    # the motion of that phase is (almost) pure -z
    assert np.all(np.diff(z[f_on:]) < 0.5), z[f_on:]  # down, then resting
    drop = z[f_on] - z[-1]
    assert 45.0 < drop < 85.0, (drop, z)
    win = slice(f_on, f_off + 3)
    assert np.abs(np.diff(x[win])).sum() < 0.2 * np.abs(np.diff(z[win])).sum(), (x[win], z[win])

    # the contact shows in the recorded wrench (environment on tool: the board pushes the pad up) and builds
    # while g is held; g released, the operator pose stays below the board, so the press holds, below the
    # 60 N operator leash
    touch = int(np.argmax(fz > 2.0))
    assert fz[touch] > 2.0 and f_on < touch <= f_off + 3, (touch, marks, fz)
    tail = fz[-5:]
    assert tail.min() > 5.0 and tail.max() < 65.0, tail
    assert np.ptp(z[-5:]) < 1.0, z[-5:]  # the arm rests on the board
