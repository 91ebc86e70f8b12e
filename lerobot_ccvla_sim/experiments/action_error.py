"""How closely a trained policy reproduces its own demonstrations, frame by frame, in contact.

``python -m lerobot_ccvla_sim.experiments.action_error --policy <…/pretrained_model> --dataset <root>``
samples frames of the dataset whose measured ``wrench.fz`` exceeds ``--contact-n`` (the tool pressing on
something), runs the checkpoint with its own saved pre/post-processors on each frame (decoded by lerobot's
``LeRobotDataset``, as in training), and compares the first ``--horizon`` actions of the predicted chunk with
the demonstrated next actions of the same episode: the TCP position error (mm) and the ``wrench.fz`` error
(N). The same error of *holding still* (every target = the TCP position of the frame) is printed beside it: a
policy whose targets are no closer than that has not learned the motion in contact, whatever its loss says.
``--noise`` is ``--policy.inference_noise_scale`` (0: the deterministic chunk).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lerobot_ccvla import schema

POS = slice(0, 3)
FZ = schema.ACTION_NAMES.index("wrench.fz")


def contact_frames(states: np.ndarray, names: list[str], contact_n: float) -> np.ndarray:
    """Indices of the frames whose measured ``wrench.fz`` (N) exceeds ``contact_n``."""
    return np.flatnonzero(states[:, names.index("wrench.fz")] > contact_n)


def future_actions(actions: np.ndarray, episodes: np.ndarray, i: int, horizon: int) -> np.ndarray:
    """The demonstrated actions ``i … i + horizon − 1`` of frame ``i``'s episode, ``(≤ horizon, D)``."""
    j = np.arange(i, min(i + horizon, len(actions)))
    return actions[j[episodes[j] == episodes[i]]]


def _load(policy_path: str):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    cfg = PreTrainedConfig.from_pretrained(policy_path)
    cfg.device = "cpu"
    policy = get_policy_class(cfg.type).from_pretrained(policy_path, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(
        cfg,
        pretrained_path=policy_path,
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
        },
    )
    return policy, pre, post


def measure(
    policy_path: str,
    dataset_root: str,
    repo_id: str,
    frames: int = 40,
    horizon: int = 5,
    noise: float = 0.0,
    contact_n: float = 3.0,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Per sampled frame: ``policy_mm``, ``hold_mm`` (mean TCP position error over the horizon),
    ``policy_fz``, ``hold_fz`` (mean |fz| error, N; holding = keeping the measured force) and ``frame``."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=dataset_root, video_backend="pyav")
    names = [str(n) for n in ds.meta.features[schema.STATE_KEY]["names"]]
    table = ds.hf_dataset.with_format("numpy")
    states = np.stack(table[schema.STATE_KEY])
    actions = np.stack(table[schema.ACTION_KEY])
    episodes = np.asarray(table["episode_index"])
    cand = contact_frames(states, names, contact_n)
    if not len(cand):
        raise ValueError(f"no frame of {dataset_root} has wrench.fz > {contact_n} N; lower --contact-n")
    pick = np.random.default_rng(seed).choice(cand, size=min(frames, len(cand)), replace=False)
    policy, pre, post = _load(policy_path)
    if hasattr(policy.config, "inference_noise_scale"):
        policy.config.inference_noise_scale = noise
    pos_idx = [names.index(n) for n in schema.POSE_NAMES[POS]]
    keys = [k for k in ds.meta.features if k.startswith(schema.IMAGE_KEY_PREFIX)] + [schema.STATE_KEY]
    out: dict[str, list] = {"frame": [], "policy_mm": [], "hold_mm": [], "policy_fz": [], "hold_fz": []}
    torch.manual_seed(seed)
    for i in map(int, pick):
        item = ds[i]
        batch = {k: item[k].unsqueeze(0) for k in keys}
        batch["task"] = [item["task"]]
        with torch.no_grad():
            chunk = post(policy.predict_action_chunk(pre(batch)))
        demo = future_actions(actions, episodes, i, horizon)
        pred = chunk[0, : len(demo)].cpu().numpy()
        now = states[i, pos_idx]
        out["frame"].append(i)
        out["policy_mm"].append(1000 * np.linalg.norm(pred[:, POS] - demo[:, POS], axis=1).mean())
        out["hold_mm"].append(1000 * np.linalg.norm(now[None] - demo[:, POS], axis=1).mean())
        out["policy_fz"].append(np.abs(pred[:, FZ] - demo[:, FZ]).mean())
        out["hold_fz"].append(np.abs(states[i, names.index("wrench.fz")] - demo[:, FZ]).mean())
    return {k: np.asarray(v) for k, v in out.items()}


def summary(result: dict[str, np.ndarray]) -> str:
    """A markdown table: median and 90th percentile of each error."""

    def cell(x: np.ndarray) -> str:
        return f"{np.median(x):.2f} [{np.percentile(x, 90):.2f}]"

    return "\n".join(
        [
            f"{len(result['frame'])} frames in contact, median [90th percentile]",
            "| targets | TCP position error (mm) | wrench.fz error (N) |",
            "|---|---|---|",
            f"| the policy's | {cell(result['policy_mm'])} | {cell(result['policy_fz'])} |",
            f"| holding still | {cell(result['hold_mm'])} | {cell(result['hold_fz'])} |",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="…/checkpoints/last/pretrained_model")
    ap.add_argument("--dataset", required=True, help="LeRobotDataset root the policy was trained on")
    ap.add_argument(
        "--repo-id", default="local/ccvla", help="the dataset's repo id (any name for a local root)"
    )
    ap.add_argument("--frames", type=int, default=40, help="frames sampled")
    ap.add_argument("--horizon", type=int, default=5, help="actions compared per frame")
    ap.add_argument("--noise", type=float, default=0.0, help="--policy.inference_noise_scale")
    ap.add_argument(
        "--contact-n", type=float, default=3.0, help="frames whose measured wrench.fz exceeds this (N)"
    )
    ap.add_argument("--seed", type=int, default=0, help="frame sampling and flow-matching noise")
    args = ap.parse_args(argv)
    if not Path(args.policy, "config.json").is_file():
        ap.error(f"--policy {args.policy} has no config.json: pass a …/pretrained_model directory")
    result = measure(
        args.policy,
        args.dataset,
        args.repo_id,
        args.frames,
        args.horizon,
        args.noise,
        args.contact_n,
        args.seed,
    )
    print(summary(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
