"""``ccvla_ur5e`` from the outside: lean imports in a fresh interpreter, the type through draccus and a real
``lerobot-record`` run that refuses to start because nothing answers on loopback (127.0.0.1 only)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def _fresh(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_control_package_imports_without_the_ml_stack():
    code = (
        "import sys, lerobot_ccvla.control\n"
        "print(sorted(m for m in ('torch', 'lerobot', 'transformers', 'mujoco') if m in sys.modules))\n"
        "print('numpy' in sys.modules)"
    )
    loaded, numpy_loaded = _fresh(code).splitlines()
    assert loaded == "[]", f"import lerobot_ccvla.control pulled in {loaded}"
    assert numpy_loaded == "True"


def test_real_robot_package_needs_neither_mujoco_nor_ur_rtde_to_import():
    code = (
        "import sys, lerobot_ccvla.robots.ur5e\n"
        "bad = ('mujoco', 'lerobot_ccvla_sim', 'rtde_control', 'rtde_receive', 'dashboard_client')\n"
        "print(sorted(m for m in bad if m in sys.modules))"
    )
    assert _fresh(code) == "[]"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rtde_default_port_closed() -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", 30004)) != 0


def test_record_config_resolves_the_type():
    import draccus
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.scripts.lerobot_record import RecordConfig

    import lerobot_ccvla_sim  # noqa: F401 - registers the teleop type
    from lerobot_ccvla.robots.ur5e import CCVLAUR5e, CCVLAUR5eConfig

    cfg = draccus.parse(
        RecordConfig,
        args=[
            "--robot.type=ccvla_ur5e",
            "--robot.ip=127.0.0.1",
            "--robot.tcp_offset=[0, 0, 0.19, 0, 0, -1.5708]",
            "--teleop.type=ccvla_shared_teleop",
            "--teleop.backend=spacemouse",
            "--dataset.repo_id=local/ur5e",
            "--dataset.single_task=wipe",
        ],
    )
    assert isinstance(cfg.robot, CCVLAUR5eConfig) and cfg.robot.type == "ccvla_ur5e"
    assert cfg.robot.ip == "127.0.0.1" and cfg.robot.tcp_offset[2] == 0.19 and cfg.robot.servo == "servoL"
    robot = make_robot_from_config(cfg.robot)
    assert isinstance(robot, CCVLAUR5e) and not robot.is_connected
    with pytest.raises(draccus.utils.DecodingError, match="ip"):
        draccus.parse(RecordConfig, args=["--robot.type=ccvla_ur5e", "--teleop.type=ccvla_shared_teleop"])


@pytest.mark.timeout(300)
def test_lerobot_record_refuses_clearly_when_nothing_answers(tmp_path):
    args = ["--robot.ip=127.0.0.1"]
    port = 30004
    if not _rtde_default_port_closed():  # something listens on loopback 30004: use a closed port instead
        port = _closed_port()
        args.append(f"--robot.rtde_port={port}")
    cmd = [
        str(BIN / "lerobot-record"),
        "--robot.type=ccvla_ur5e",
        *args,
        "--teleop.type=ccvla_shared_teleop",
        "--teleop.backend=scripted",  # connects without a device; the robot is refused before any tick
        "--dataset.repo_id=local/ccvla_ur5e_refused",
        f"--dataset.root={tmp_path / 'ds'}",
        "--dataset.single_task=wipe the whiteboard",
        "--dataset.push_to_hub=false",
        "--dataset.no_stamp=true",
        "--display_data=false",
        "--play_sounds=false",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf"), "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode != 0
    assert f"StartRefused: ccvla_ur5e refuses to start: nothing answers at 127.0.0.1:{port}" in proc.stderr, (
        proc.stderr[-3000:]
    )
    assert "invalid choice" not in proc.stderr  # the type resolved without --robot.discover_packages_path
