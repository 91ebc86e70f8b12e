"""Test helpers for the CC-VLA policy: small LeRobotDatasets with the DESIGN.md §4 schema, and a
synthetic "force history decides the action" task for the learning test.

Schema: ``observation.images.{front,wrist}`` (HWC uint8), ``observation.state`` (float32, named by
:func:`lerobot_ccvla.schema.state_names`), ``action`` (float32, 13, :data:`schema.ACTION_NAMES`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lerobot_ccvla import schema

TASK = "press the button"


def dataset_features(
    image_size: int = 32, history_len: int = 10, use_videos: bool = True, tcp_history: bool = False
) -> dict[str, Any]:
    """LeRobotDataset features of the DESIGN schema (``tcp_history``: with the TCP-position history)."""
    img = {
        "dtype": "video" if use_videos else "image",
        "shape": (image_size, image_size, 3),
        "names": ["height", "width", "channels"],
    }
    names = list(schema.state_names(history_len, tcp_history))
    return {
        **{f"{schema.IMAGE_KEY_PREFIX}{cam}": dict(img) for cam in schema.CAMERA_NAMES},
        schema.STATE_KEY: {"dtype": "float32", "shape": (len(names),), "names": names},
        schema.ACTION_KEY: {
            "dtype": "float32",
            "shape": (schema.ACTION_DIM,),
            "names": list(schema.ACTION_NAMES),
        },
    }


def _episode(rng: np.random.Generator, n_frames: int, history_len: int, image_size: int) -> list[dict]:
    """One synthetic pressing episode: the tool moves down, contact force ramps up, then holds."""
    t = np.arange(n_frames + 1) / schema.DEFAULT_FPS
    z = 0.30 - 0.01 * t + 0.002 * rng.standard_normal()
    fz = np.clip(25.0 * (t - t[n_frames // 2]), 0.0, None) + rng.normal(0, 0.3, t.shape)
    wrench = np.zeros((n_frames + 1, 6))
    wrench[:, 2] = fz
    wrench[:, 3:] = rng.normal(0, 0.01, (n_frames + 1, 3))
    frames = []
    for i in range(n_frames):
        pose = np.array([0.4, 0.0, z[i], 0.0, 0.0, 0.0])
        grip = np.array([0.04])
        hist = np.stack([wrench[max(0, i - history_len + 1 + k)] for k in range(history_len)])
        state = np.concatenate([pose, grip, wrench[i], hist.reshape(-1)]).astype(np.float32)
        action = np.concatenate([[0.4, 0.0, z[i + 1], 0.0, 0.0, 0.0], grip, wrench[i + 1]]).astype(np.float32)
        shade = int(np.clip(80 + 400 * (0.30 - z[i]), 0, 255))
        front = np.full((image_size, image_size, 3), shade, dtype=np.uint8)
        wrist = rng.integers(0, 255, (image_size, image_size, 3), dtype=np.uint8)
        frames.append(
            {
                "observation.images.front": front,
                "observation.images.wrist": wrist,
                schema.STATE_KEY: state,
                schema.ACTION_KEY: action,
                "task": TASK,
            }
        )
    return frames


def write_dataset(
    root: Path,
    *,
    n_episodes: int = 2,
    n_frames: int = 20,
    image_size: int = 32,
    history_len: int = 10,
    use_videos: bool = True,
    seed: int = 0,
    repo_id: str = "local/ccvla_test",
) -> Path:
    """Write a finalized LeRobotDataset (fps 10, the DESIGN schema) under ``root``; returns ``root``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=schema.DEFAULT_FPS,
        features=dataset_features(image_size, history_len, use_videos),
        root=root,
        robot_type="ccvla_ur5e_sim",
        use_videos=use_videos,
    )
    for _ in range(n_episodes):
        for frame in _episode(rng, n_frames, history_len, image_size):
            ds.add_frame(frame)
        ds.save_episode(parallel_encoding=False)  # no process pool forked from a torch-threaded process
    ds.finalize()
    return Path(root)


def stats_from_arrays(**arrays: np.ndarray) -> dict[str, dict[str, torch.Tensor]]:
    """Per-element mean/std/min/max of ``(N, D)`` arrays, in the dataset-stats layout."""
    out = {}
    for key, arr in arrays.items():
        arr = np.asarray(arr, dtype=np.float64).reshape(-1, arr.shape[-1])
        out[key] = {
            name: torch.tensor(fn(arr, axis=0), dtype=torch.float32)
            for name, fn in (("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max))
        }
    return out


def history_task(
    n: int,
    history_len: int = 10,
    chunk: int = 4,
    image_size: int = 32,
    seed: int = 0,
    tcp_history: bool = False,
) -> dict:
    """Synthetic task where only the *history* decides the action.

    Each sample's force history either rises (0 → 20 N) or falls (40 → 20 N) in ``fz``; images,
    pose, gripper and the *current* wrench (20 N) are identical for both classes. The action chunk's
    gripper is 0.08 m (rose) or 0.0 m (fell) and its wrench fz is +30 N or −10 N; pose is constant.
    Returns raw (un-normalised) arrays: ``state (n, 13+6h)``, ``action (n, chunk, 13)``, ``label (n,)``,
    ``front``/``wrist`` ``(n, 3, S, S)`` float in [0, 1]. ``tcp_history`` appends ``3h`` TCP positions (the
    current one, each earlier entry a few mm away), so ``state`` is ``(n, 13+9h)``.
    """
    rng = np.random.default_rng(seed)
    label = rng.integers(0, 2, n)
    ramp = np.linspace(0.0, 1.0, history_len)
    hist = np.zeros((n, history_len, 6))
    hist[:, :, 2] = np.where(label[:, None] == 1, 20.0 * ramp, 40.0 - 20.0 * ramp)
    hist += rng.normal(0, 0.2, hist.shape)
    proprio = np.zeros((n, 13))
    proprio[:, :6] = [0.4, 0.0, 0.2, 0.0, 0.0, 0.0]
    proprio[:, 6] = 0.04
    proprio[:, 9] = 20.0
    state = np.concatenate([proprio, hist.reshape(n, -1)], axis=1)
    if tcp_history:
        path = proprio[:, None, :3] + rng.normal(0, 0.003, (n, history_len, 3))
        path[:, -1] = proprio[:, :3]
        state = np.concatenate([state, path.reshape(n, -1)], axis=1)
    action = np.zeros((n, chunk, 13))
    action[..., :6] = proprio[:, None, :6]
    action[..., 6] = np.where(label == 1, 0.08, 0.0)[:, None]
    action[..., 9] = np.where(label == 1, 30.0, -10.0)[:, None]
    img = np.full((n, 3, image_size, image_size), 0.5)
    return {
        "state": state.astype(np.float32),
        "action": action.astype(np.float32),
        "label": label,
        "front": img.astype(np.float32),
        "wrist": img.astype(np.float32),
    }


def tiny_policy(
    history_len: int = 10,
    image_size: int = 16,
    chunk: int = 4,
    stats: dict | None = None,
    seed: int = 0,
    tcp_names: bool | None = None,
    **overrides: Any,
) -> tuple[Any, Any, Any]:
    """A tiny CC-VLA ``(policy, preprocessor, postprocessor)`` with the DESIGN features (no dataset on disk).

    ``stats`` defaults to the statistics of :func:`history_task` samples. ``tcp_names``: whether the state
    carries the TCP history (None: as ``--policy.tcp_history``, an override, says).
    """
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig
    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy
    from lerobot_ccvla.policies.ccvla.processor_ccvla import make_ccvla_pre_post_processors

    kw = {
        "model_size": "tiny",
        "device": "cpu",
        "chunk_size": chunk,
        "n_action_steps": chunk,
        "history_len": history_len,
        "image_resolution": (image_size, image_size),
        "tokenizer_max_length": 16,
    }
    kw.update(overrides)
    tcp = bool(kw.get("tcp_history", False)) if tcp_names is None else tcp_names
    cfg = CCVLAConfig(**kw)
    cfg.input_features = {
        f"{schema.IMAGE_KEY_PREFIX}{cam}": PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size))
        for cam in schema.CAMERA_NAMES
    }
    n_state = len(schema.state_names(history_len, tcp))
    cfg.input_features[schema.STATE_KEY] = PolicyFeature(FeatureType.STATE, (n_state,))
    cfg.output_features = {schema.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (schema.ACTION_DIM,))}
    cfg.set_dataset_feature_metadata(dataset_features(image_size, history_len, tcp_history=tcp))
    if stats is None:
        d = history_task(64, history_len, chunk, image_size, seed=123, tcp_history=tcp)
        stats = stats_from_arrays(
            **{schema.STATE_KEY: d["state"], schema.ACTION_KEY: d["action"].reshape(-1, 13)}
        )
    pre, post = make_ccvla_pre_post_processors(cfg, stats)
    torch.manual_seed(seed)
    return CCVLAPolicy(cfg), pre, post


def raw_batch(d: dict, idx: Any) -> dict[str, Any]:
    """An un-processed training batch from :func:`history_task` arrays (rows ``idx``)."""
    idx = np.asarray(idx)
    n, chunk = len(idx), d["action"].shape[1]
    return {
        schema.STATE_KEY: torch.tensor(d["state"][idx]),
        "observation.images.front": torch.tensor(d["front"][idx]),
        "observation.images.wrist": torch.tensor(d["wrist"][idx]),
        schema.ACTION_KEY: torch.tensor(d["action"][idx]),
        "action_is_pad": torch.zeros(n, chunk, dtype=torch.bool),
        "task": [TASK] * n,
    }


def checkpoint_processors(pretrained: Path | str, config: Any) -> tuple[Any, Any]:
    """The (pre, post) processors saved with a checkpoint, on the CPU, without lerobot's rename map."""
    from lerobot.policies.factory import make_pre_post_processors

    return make_pre_post_processors(
        config,
        pretrained_path=pretrained,
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
        },
    )


def train_checkpoint(out: Path, *, steps: int = 3, chunk: int = 8, n_action_steps: int = 4) -> Path:
    """A small CC-VLA trained by ``lerobot-train`` (stage II, tiny, ``steps`` updates) on a dataset written
    here (2 episodes, 32² cameras, history 10: the sim robot's defaults); returns its checkpoint dir."""
    import subprocess
    import sys

    data = write_dataset(out / "data", n_episodes=2, n_frames=16, image_size=32)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "2"}
    cmd = [str(Path(sys.executable).parent / "lerobot-train"), "--policy.type=ccvla",
           "--policy.model_size=tiny", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--policy.stage=2",
           f"--policy.chunk_size={chunk}", f"--policy.n_action_steps={n_action_steps}",
           "--dataset.repo_id=local/ccvla_test", f"--dataset.root={data}", "--dataset.video_backend=pyav",
           f"--steps={steps}", "--batch_size=4", "--num_workers=0", f"--save_freq={steps}",
           "--wandb.enable=false", f"--output_dir={out / 'train'}"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    return out / "train" / "checkpoints" / "last" / "pretrained_model"


def fit_on_batch(policy: Any, pre: Any, d: dict, n: int, steps: int, lr: float = 3e-3) -> None:
    """Train ``policy`` for ``steps`` Adam steps on the first ``n`` samples of :func:`history_task`-like
    arrays ``d``, each through the pre-processor ``pre`` (training steps see the action chunk), seeded per
    step; leaves the policy in eval mode."""
    opt = torch.optim.Adam(policy.get_optim_params(), lr=lr)
    for i in range(steps):
        torch.manual_seed(i)
        loss, _ = policy.forward(pre(raw_batch(d, range(n))))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
