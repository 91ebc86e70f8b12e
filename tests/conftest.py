"""Test-session environment: offline Hub, headless MuJoCo, and throw-away Hugging Face / LeRobot homes."""

import os
import tempfile

# Set before anything imports huggingface_hub, lerobot or mujoco.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("WANDB_MODE", "disabled")
_home = tempfile.mkdtemp(prefix="ccvla_test_hf_")
os.environ.setdefault("HF_HOME", _home)
os.environ.setdefault("HF_LEROBOT_HOME", os.path.join(_home, "lerobot"))
os.environ.setdefault("HF_LEROBOT_CALIBRATION", os.path.join(_home, "lerobot", "calibration"))
# Envs built without an explicit metrics_path must not write into the checkout.
os.environ.setdefault("CCVLA_METRICS_DIR", os.path.join(_home, "ccvla_metrics"))


def pytest_collection_modifyitems(session, config, items):  # noqa: ANN001, ARG001 - pytest's hook signature
    """Run the recording-fault tests first. They signal lerobot-record subprocesses (SIGINT, SIGTERM,
    SIGKILL), and late in the full suite the SIGINT did not reach them (the recording ran to its end), which
    never happened when the file ran alone; first, they see the process state of a fresh test session."""
    first = [it for it in items if it.nodeid.startswith("tests/test_faults_recording.py")]
    items[:] = first + [it for it in items if it not in first]


import pytest  # noqa: E402 - after the environment above


@pytest.fixture(scope="session")
def trained_ccvla(tmp_path_factory):
    """A small CC-VLA checkpoint trained by ``lerobot-train`` (3 steps, chunk 8, n_action_steps 4), once per
    session, for the deployment tests."""
    from policy_data import train_checkpoint

    return train_checkpoint(tmp_path_factory.mktemp("trained_ccvla"))
