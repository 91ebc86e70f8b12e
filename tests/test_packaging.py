"""The plugin is found by lerobot with no ``discover_packages_path`` flags, and ships what it needs."""

import importlib.metadata
import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


def test_distribution_name_is_a_lerobot_plugin_prefix_and_importable():
    dist = importlib.metadata.distribution("lerobot_policy_ccvla")
    name = dist.metadata["Name"]
    assert name.startswith("lerobot_policy_"), name
    proc = _run(f"import {name}; import lerobot_ccvla, lerobot_ccvla_sim; print('ok')")
    assert proc.returncode == 0, proc.stderr


def test_types_resolve_in_lerobot_parsers_without_flags():
    """A fresh interpreter that only calls lerobot's own plugin discovery sees all four CLI types."""
    code = """
import sys
from lerobot.utils.import_utils import register_third_party_plugins
assert "lerobot_ccvla" not in sys.modules
register_third_party_plugins()
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig
for base, name in [(PreTrainedConfig, "ccvla"), (EnvConfig, "ccvla_sim"), (RobotConfig, "ccvla_ur5e_sim"),
                   (TeleoperatorConfig, "ccvla_shared_teleop")]:
    cls = base.get_choice_class(name)
    print(name, cls.__module__, cls.__name__)
"""
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    for name in ("ccvla ", "ccvla_sim ", "ccvla_ur5e_sim ", "ccvla_shared_teleop "):
        assert name in out, out


def test_cli_parses_plugin_types_without_discover_flags():
    """The real CLI entry point accepts --policy.type=ccvla and --env.type=ccvla_sim (help exits 0)."""
    exe = Path(sys.executable).with_name("lerobot-eval")
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(
        [str(exe), "--env.type=ccvla_sim", "--policy.type=ccvla", "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "invalid choice" not in proc.stderr
    assert "--env.task" in proc.stdout


def test_every_package_folder_is_listed_for_regular_installs():
    """setuptools silently drops an unlisted subpackage from a wheel (editable installs hide it)."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    found = set()
    for top in ("lerobot_ccvla", "lerobot_ccvla_sim"):
        for init in (ROOT / top).rglob("__init__.py"):
            found.add(".".join(init.parent.relative_to(ROOT).parts))
    missing = found - listed
    assert not missing, f"add to [tool.setuptools].packages: {sorted(missing)}"
    assert cfg["tool"]["setuptools"]["package-dir"]["lerobot_policy_ccvla"] == "lerobot_ccvla/_discovery"
