"""How closely a trained policy reproduces its own demonstrations, frame by frame, in contact.

``python -m lerobot_ccvla_sim.experiments.action_error --policy <…/pretrained_model> --dataset <root>``
samples frames of the dataset whose measured ``wrench.fz`` exceeds ``--contact-n`` (the tool pressing on
something), runs the checkpoint with its own saved pre/post-processors on each frame (decoded by lerobot's
``LeRobotDataset``, as in training), and compares the first ``--horizon`` actions of the predicted chunk with
the demonstrated next actions of the same episode: the TCP position error (mm) and the ``wrench.fz`` error
(N). The same error of *holding still* (every target = the TCP position of the frame) is printed beside it: a
policy whose targets are no closer than that has not learned the motion in contact, whatever its loss says.
``--noise`` is ``--policy.inference_noise_scale`` (0: the deterministic chunk).

``--phases`` groups the frames by the phase of the contact instead (:func:`contact_phase`: just before a
touch, the touch, a rising push, a steady press, just after a force drop) and prints, per phase, the mean
demonstrated next ``wrench.fz`` against the mean predicted one: a policy can imitate a steady press and still
never start one (stop 33 of the README: 10.4 N demonstrated at the touch, 1.1 N predicted one frame before).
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


PHASES = ("before touch", "touch", "rising", "steady", "after drop")
FREE_N = 1.0  # |fz| (N) below which the tool counts as touching nothing
RISE_N = 2.0  # demonstrated next-horizon fz above the measured one by this much (N): a rising push
DROP_N = 10.0  # the measured fz this far below its history's peak (N): just after a click or breakthrough


def contact_phase(fz: float, history_fz: np.ndarray, future_fz: np.ndarray, contact_n: float) -> str | None:
    """The contact phase of one frame (one of :data:`PHASES`, or None: none of them), from the measured
    ``fz`` (N), the ``wrench_history.*.fz`` entries (N, the last second) and the demonstrated next labels'
    ``future_fz`` (N, the comparison horizon):

    * ``before touch``: nothing felt now or in the history, a press ≥ ``contact_n`` demonstrated ahead;
    * ``touch``: a force ≥ ``contact_n`` now, the history still below it (the first frames of a contact);
    * ``after drop``: the force ``DROP_N`` below the history's peak (a click, a breakthrough);
    * ``rising``: in contact for the whole history, the demonstrated force ``RISE_N`` above the measured one;
    * ``steady``: in contact for the whole history, the demonstrated force within ``RISE_N`` of it.
    """
    ahead = float(np.mean(future_fz))
    if abs(fz) < FREE_N and np.abs(history_fz).max() < FREE_N:
        return "before touch" if np.max(future_fz) >= contact_n else None
    if fz >= contact_n and history_fz.max() < contact_n:
        return "touch"
    if history_fz.max() - fz > DROP_N:
        return "after drop"
    if history_fz.min() >= contact_n and fz >= contact_n:
        return "rising" if ahead - fz > RISE_N else ("steady" if abs(ahead - fz) <= RISE_N else None)
    return None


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


def _frames(dataset_root: str, repo_id: str):
    """The dataset (decoded by lerobot as in training), its state names, states (N, S), actions (N, 13) and
    episode indices (N,)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=dataset_root, video_backend="pyav")
    names = [str(n) for n in ds.meta.features[schema.STATE_KEY]["names"]]
    table = ds.hf_dataset.with_format("numpy")
    states = np.stack(table[schema.STATE_KEY])
    return ds, names, states, np.stack(table[schema.ACTION_KEY]), np.asarray(table["episode_index"])


def _predictor(policy_path: str, ds, noise: float, seed: int):
    """``predict(i) -> (chunk_len, 13)``: the checkpoint's un-normalised chunk for dataset frame ``i``."""
    import torch

    policy, pre, post = _load(policy_path)
    if hasattr(policy.config, "inference_noise_scale"):
        policy.config.inference_noise_scale = noise
    keys = [k for k in ds.meta.features if k.startswith(schema.IMAGE_KEY_PREFIX)] + [schema.STATE_KEY]
    torch.manual_seed(seed)

    def predict(i: int) -> np.ndarray:
        item = ds[i]
        batch = {k: item[k].unsqueeze(0) for k in keys}
        batch["task"] = [item["task"]]
        with torch.no_grad():
            return post(policy.predict_action_chunk(pre(batch)))[0].cpu().numpy()

    return predict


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
    ds, names, states, actions, episodes = _frames(dataset_root, repo_id)
    cand = contact_frames(states, names, contact_n)
    if not len(cand):
        raise ValueError(f"no frame of {dataset_root} has wrench.fz > {contact_n} N; lower --contact-n")
    pick = np.random.default_rng(seed).choice(cand, size=min(frames, len(cand)), replace=False)
    predict = _predictor(policy_path, ds, noise, seed)
    pos_idx = [names.index(n) for n in schema.POSE_NAMES[POS]]
    out: dict[str, list] = {"frame": [], "policy_mm": [], "hold_mm": [], "policy_fz": [], "hold_fz": []}
    for i in map(int, pick):
        demo = future_actions(actions, episodes, i, horizon)
        pred = predict(i)[: len(demo)]
        now = states[i, pos_idx]
        out["frame"].append(i)
        out["policy_mm"].append(1000 * np.linalg.norm(pred[:, POS] - demo[:, POS], axis=1).mean())
        out["hold_mm"].append(1000 * np.linalg.norm(now[None] - demo[:, POS], axis=1).mean())
        out["policy_fz"].append(np.abs(pred[:, FZ] - demo[:, FZ]).mean())
        out["hold_fz"].append(np.abs(states[i, names.index("wrench.fz")] - demo[:, FZ]).mean())
    return {k: np.asarray(v) for k, v in out.items()}


def measure_phases(
    policy_path: str,
    dataset_root: str,
    repo_id: str,
    frames: int = 8,
    horizon: int = 5,
    noise: float = 0.0,
    contact_n: float = 3.0,
    seed: int = 0,
) -> dict[str, dict[str, np.ndarray]]:
    """Per contact phase (:func:`contact_phase`) up to ``frames`` sampled frames: ``frame``, ``measured``
    (the frame's ``wrench.fz``, N), ``demonstrated`` and ``predicted`` (the mean ``wrench.fz`` of the next
    ``horizon`` demonstrated / predicted actions, N) and ``available`` (the phase's frames in the dataset).
    Phases with no frame are left out."""
    ds, names, states, actions, episodes = _frames(dataset_root, repo_id)
    fz = states[:, names.index("wrench.fz")]
    hist_idx = [i for i, n in enumerate(names) if n.startswith("wrench_history.") and n.endswith(".fz")]
    hist = states[:, hist_idx]
    if hist.shape[1] == 0:
        raise ValueError(f"{dataset_root}: observation.state has no wrench_history.*.fz entries")
    by_phase: dict[str, list[int]] = {p: [] for p in PHASES}
    for i in range(len(states)):
        demo = future_actions(actions, episodes, i, horizon)
        phase = contact_phase(float(fz[i]), hist[i], demo[:, FZ], contact_n)
        if phase is not None:
            by_phase[phase].append(i)
    rng = np.random.default_rng(seed)
    predict = _predictor(policy_path, ds, noise, seed)
    out: dict[str, dict[str, np.ndarray]] = {}
    for phase, idx in by_phase.items():
        if not idx:
            continue
        rows = []
        for i in map(int, rng.choice(idx, size=min(frames, len(idx)), replace=False)):
            demo = future_actions(actions, episodes, i, horizon)
            pred = predict(i)[: len(demo)]
            rows.append((i, fz[i], demo[:, FZ].mean(), pred[:, FZ].mean()))
        r = np.asarray(rows)
        out[phase] = {
            "frame": r[:, 0].astype(int),
            "measured": r[:, 1],
            "demonstrated": r[:, 2],
            "predicted": r[:, 3],
            "available": np.asarray(len(idx)),
        }
    return out


def phase_summary(result: dict[str, dict[str, np.ndarray]]) -> str:
    """A markdown table: per phase the frames (sampled / available), mean measured, demonstrated and
    predicted ``wrench.fz`` (N) and the mean |predicted − demonstrated|."""
    lines = [
        "| phase | frames (of) | measured fz (N) | demonstrated next fz (N) | predicted (N) | |error| (N) |",
        "|---|---|---|---|---|---|",
    ]
    for phase, r in result.items():
        err = np.abs(r["predicted"] - r["demonstrated"]).mean()
        lines.append(
            f"| {phase} | {len(r['frame'])} ({int(r['available'])}) | {r['measured'].mean():.1f} | "
            f"{r['demonstrated'].mean():.1f} | {r['predicted'].mean():.1f} | {err:.1f} |"
        )
    return "\n".join(lines)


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
    ap.add_argument(
        "--phases",
        action="store_true",
        help="group the frames by contact phase (before touch, touch, rising, steady, after drop) and "
        "compare the demonstrated and predicted wrench.fz per phase (--frames per phase)",
    )
    args = ap.parse_args(argv)
    if not Path(args.policy, "config.json").is_file():
        ap.error(f"--policy {args.policy} has no config.json: pass a …/pretrained_model directory")
    if args.phases:
        phases = measure_phases(
            args.policy, args.dataset, args.repo_id, args.frames, args.horizon, args.noise, args.contact_n,
            args.seed,
        )  # fmt: skip
        print(phase_summary(phases))
        return 0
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
