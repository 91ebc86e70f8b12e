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
