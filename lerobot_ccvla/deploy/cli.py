"""What the deployment console scripts share: ``--policy.path`` loading and the entry-point setup."""

from collections.abc import Callable
from pathlib import Path
from typing import Any

from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig


def policy_config_from_cli() -> PreTrainedConfig | None:
    """The checkpoint config named by ``--policy.path`` with the other ``--policy.*`` flags applied (None
    without ``--policy.path``), as lerobot-eval loads it."""
    path = parser.get_path_arg("policy")
    if not path:
        return None
    config = PreTrainedConfig.from_pretrained(path, cli_overrides=parser.get_cli_overrides("policy") or [])
    config.pretrained_path = Path(path)
    return config


def run_cli(entry: Callable[[], Any]) -> None:
    """Run a ``parser.wrap``-ed entry point as lerobot's scripts do: logging, then plugin discovery."""
    from lerobot.utils.import_utils import register_third_party_plugins
    from lerobot.utils.utils import init_logging

    init_logging()  # lerobot's console format, INFO (basicConfig is a no-op once lerobot is imported)
    register_third_party_plugins()
    entry()
