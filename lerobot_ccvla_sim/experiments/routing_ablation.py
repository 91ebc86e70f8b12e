"""Routing ablation: does the MoE router do at least as well on the fused VLM output as on the raw input?

::

    python -m lerobot_ccvla_sim.experiments.routing_ablation --src outputs/data/pb_hidden \\
        --work-dir outputs/routing_ablation

A task where **the instruction selects the phase**: every frame of a recorded push-button dataset appears
twice, with the same images, state and wrench history,

* under the dataset's own instruction, with the recorded action (press the button), and
* under :data:`HOVER_TASK`, with the action "go :data:`HOVER_LIFT_M` above the current pose with no contact
  wrench" (lift off and hover).

Only the instruction tells the two apart. The plan (resumable, one command at a time, :mod:`.pipeline`):

1. build the training set (source episodes ``[0, n_train)``) and a validation set (the next ``n_val``);
2. ``lerobot-train`` stage I on the training set;
3. two stage-II runs from that checkpoint with the same budget and seed, one per
   ``--policy.moe_router_input`` (``vlm_output``: the paper's fused feature; ``prefix_embeddings``: the
   pooled input embeddings, the routing before this change);
4. score each on the validation set: the flow-matching loss per instruction with the same noise and flow
   times for both (paired), and how often the router's top-k experts differ between the two instructions
   of the same observation (0 = the router ignores the instruction).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ccvla_sim.experiments.pipeline import Step, console_script, run_steps

HOVER_TASK = "Lift the tool off the button and hover above it."
HOVER_LIFT_M = 0.03
ROUTER_INPUTS = ("vlm_output", "prefix_embeddings")


def build_instruction_dataset(src_root: Path, out_root: Path, episodes: range, repo_id: str) -> int:
    """Write ``out_root``: each source episode in ``episodes`` twice (own task, then :data:`HOVER_TASK`).

    Returns the number of frames written. Images are copied frame by frame (decoded, re-encoded to video).
    """
    import torch
    from lerobot.datasets import LeRobotDataset

    from lerobot_ccvla import schema

    src = LeRobotDataset("local/src", root=src_root, video_backend="pyav")
    if episodes.stop > src.meta.total_episodes:
        raise ValueError(f"{src_root} has {src.meta.total_episodes} episodes, need {episodes.stop}")
    features = {k: v for k, v in src.meta.features.items() if k not in _DEFAULT_KEYS}
    out = LeRobotDataset.create(
        repo_id, src.meta.fps, root=out_root, robot_type=src.meta.robot_type, features=features,
        use_videos=True, video_backend="pyav",
    )  # fmt: skip
    for extra in Path(src_root, "meta").glob("ccvla_*.json"):  # the rate contract travels with the frames
        shutil.copy(extra, Path(out_root, "meta", extra.name))
    names = src.meta.features[schema.STATE_KEY]["names"]
    z = names.index("tcp.z")
    cams = [k for k in features if k.startswith(schema.IMAGE_KEY_PREFIX)]
    written = 0
    for ep in episodes:
        lo = int(src.meta.episodes["dataset_from_index"][ep])
        hi = int(src.meta.episodes["dataset_to_index"][ep])
        frames = [src[i] for i in range(lo, hi)]
        for hover in (False, True):
            for f in frames:
                state = f[schema.STATE_KEY].numpy().astype(np.float32)
                action = f[schema.ACTION_KEY].numpy().astype(np.float32).copy()
                if hover:
                    action[schema.POSE_SLICE] = state[schema.POSE_SLICE]
                    action[z] += HOVER_LIFT_M
                    action[schema.WRENCH_SLICE] = 0.0
                frame: dict[str, Any] = {schema.STATE_KEY: state, schema.ACTION_KEY: action}
                for cam in cams:
                    img = (f[cam].permute(1, 2, 0) * 255.0).round().clamp(0, 255).to(torch.uint8)
                    frame[cam] = img.numpy()
                frame["task"] = HOVER_TASK if hover else f["task"]
                out.add_frame(frame)
            out.save_episode(parallel_encoding=False)  # no fork of a process that runs torch threads
            written += len(frames)
    out.finalize()
    return written


_DEFAULT_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def score(checkpoint: Path, data_root: Path, out_json: Path, batch_size: int = 16, seed: int = 0) -> dict:
    """Validation loss per instruction (paired noise) and the router's instruction sensitivity.

    The validation set's episodes come in pairs (own task, hover) over the same frames, so frame ``i`` of
    episode ``2j`` and of episode ``2j + 1`` share their observation.
    """
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_ccvla.policies.ccvla.modeling_ccvla import CCVLAPolicy

    torch.manual_seed(seed)
    policy = CCVLAPolicy.from_pretrained(checkpoint)
    policy.eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    meta_ds = LeRobotDataset("local/val", root=data_root, video_backend="pyav")
    deltas = resolve_delta_timestamps(policy.config, meta_ds.meta)
    ds = LeRobotDataset("local/val", root=data_root, delta_timestamps=deltas, video_backend="pyav")
    layer = policy.model.action_out_proj
    contexts: list[Any] = []
    hook = layer.register_forward_pre_hook(lambda mod, args: contexts.append(mod.router_context))
    losses: dict[str, list[float]] = {}
    topk: dict[int, list[Any]] = {}
    eps = ds.meta.episodes
    try:
        for ep in range(ds.meta.total_episodes):
            lo, hi = int(eps["dataset_from_index"][ep]), int(eps["dataset_to_index"][ep])
            g = torch.Generator().manual_seed(seed + ep // 2)  # the pair shares its noise and flow times
            for start in range(lo, hi, batch_size):
                items = [ds[i] for i in range(start, min(start + batch_size, hi))]
                batch = {k: (torch.stack([it[k] for it in items]) if torch.is_tensor(items[0][k])
                             else [it[k] for it in items]) for k in items[0]}  # fmt: skip
                batch = pre(batch)
                torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=g)))
                contexts.clear()
                with torch.no_grad():
                    per_sample, _ = policy.forward(batch, reduction="none")
                task = items[0]["task"]
                losses.setdefault(task, []).extend(per_sample.tolist())
                if contexts and contexts[0] is not None:
                    _, _, idx = layer.moe.route(contexts[0])
                    topk.setdefault(ep, []).extend(sorted(r) for r in idx.tolist())
    finally:
        hook.remove()
    differ = []
    for ep in range(0, ds.meta.total_episodes - 1, 2):
        a, b = topk.get(ep, []), topk.get(ep + 1, [])
        differ.extend(x != y for x, y in zip(a, b, strict=True))
    result = {
        "checkpoint": str(checkpoint),
        "router_input": policy.config.moe_router_input,
        "loss": {t: float(np.mean(v)) for t, v in losses.items()},
        "loss_mean": float(np.mean([x for v in losses.values() for x in v])),
        "n_frames": {t: len(v) for t, v in losses.items()},
        "topk_differs_between_instructions": float(np.mean(differ)) if differ else None,
    }
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(result, indent=1))
    return result


def plan(args: argparse.Namespace) -> list[Step]:
    """The steps of the ablation (see the module docstring)."""
    w = Path(args.work_dir)
    py = [sys.executable, "-m", "lerobot_ccvla_sim.experiments.routing_ablation"]
    train_root, val_root = w / "data" / "train", w / "data" / "val"
    n_tr, n_val = args.train_episodes, args.val_episodes
    common = [
        "--policy.model_size=tiny", "--policy.device=cpu", "--policy.push_to_hub=false",
        f"--policy.optimizer_lr={args.lr}", "--policy.scheduler_warmup_steps=200",
        f"--policy.scheduler_decay_lr={args.lr / 10}", f"--policy.chunk_size={args.chunk}",
        f"--policy.n_action_steps={args.chunk // 4}", "--dataset.repo_id=local/routing_train",
        f"--dataset.root={train_root}", "--dataset.video_backend=pyav", f"--batch_size={args.batch_size}",
        "--num_workers=1", "--log_freq=100", f"--seed={args.seed}", "--wandb.enable=false",
    ]  # fmt: skip
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    train = console_script("lerobot-train")
    s1 = w / "train" / "stage1"
    steps = [
        Step("data/train", [*py, "build", "--src", args.src, "--out", str(train_root), "--episodes",
                            f"0:{n_tr}", "--repo-id", "local/routing_train"], train_root, 4.0 * n_tr),
        Step("data/val", [*py, "build", "--src", args.src, "--out", str(val_root), "--episodes",
                          f"{n_tr}:{n_tr + n_val}", "--repo-id", "local/routing_val"], val_root, 4.0 * n_val),
        Step("train/stage1", [train, *common, f"--output_dir={s1}", "--policy.type=ccvla", "--policy.stage=1",
                              f"--steps={args.stage1_steps}", f"--save_freq={args.stage1_steps}",
                              f"--policy.scheduler_decay_steps={args.stage1_steps}"], s1,
             0.2 * args.stage1_steps, env),
    ]  # fmt: skip
    ckpt1 = s1 / "checkpoints" / "last" / "pretrained_model"
    for r in ROUTER_INPUTS:
        out = w / "train" / f"stage2_{r}"
        steps.append(Step(f"train/stage2_{r}", [
            train, *common, f"--output_dir={out}", "--policy.type=ccvla", "--policy.stage=2",
            f"--policy.init_from={ckpt1}", f"--policy.moe_router_input={r}", f"--steps={args.stage2_steps}",
            f"--save_freq={args.stage2_steps}", f"--policy.scheduler_decay_steps={args.stage2_steps}",
        ], out, 0.25 * args.stage2_steps, env))  # fmt: skip
        ck = out / "checkpoints" / "last" / "pretrained_model"
        sc = w / "score" / r
        steps.append(
            Step(
                f"score/{r}",
                [
                    *py,
                    "score",
                    "--checkpoint",
                    str(ck),
                    "--data",
                    str(val_root),
                    "--out",
                    str(sc / "score.json"),
                ],
                sc,
                0.05 * 80 * 2 * n_val,
                env,
            )
        )
    return steps


def table(work_dir: Path) -> str:
    """Markdown table of the finished scores."""
    rows = ["| router input | val loss (own task) | val loss (hover) | val loss (all) | top-k differs |",
            "|---|---|---|---|---|"]  # fmt: skip
    for r in ROUTER_INPUTS:
        p = Path(work_dir) / "score" / r / "score.json"
        if not p.exists():
            continue
        s = json.loads(p.read_text())
        own = [v for t, v in s["loss"].items() if t != HOVER_TASK]
        hover = s["loss"].get(HOVER_TASK, float("nan"))
        diff = s["topk_differs_between_instructions"]
        rows.append(f"| {r} | {np.mean(own):.4f} | {hover:.4f} | {s['loss_mean']:.4f} | "
                    f"{'—' if diff is None else f'{100 * diff:.0f} %'} |")  # fmt: skip
    return "\n".join(rows)


def _range(text: str) -> range:
    lo, hi = (int(x) for x in text.split(":"))
    return range(lo, hi)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd")
    b = sub.add_parser("build", help="write the instruction-selects-the-phase dataset")
    b.add_argument("--src", required=True)
    b.add_argument("--out", required=True)
    b.add_argument("--episodes", type=_range, required=True, help="source episodes lo:hi")
    b.add_argument("--repo-id", default="local/routing")
    s = sub.add_parser("score", help="validation loss and routing sensitivity of one checkpoint")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--data", required=True)
    s.add_argument("--out", required=True)
    p.add_argument("--src", help="a recorded push-button dataset (ccvla-generate-demos or lerobot-record)")
    p.add_argument("--work-dir", default="outputs/routing_ablation")
    p.add_argument("--train-episodes", type=int, default=40)
    p.add_argument("--val-episodes", type=int, default=10)
    p.add_argument("--stage1-steps", type=int, default=1000)
    p.add_argument("--stage2-steps", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--chunk", type=int, default=20)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "build":
        n = build_instruction_dataset(Path(a.src), Path(a.out), a.episodes, a.repo_id)
        print(f"wrote {n} frames (each source frame under both instructions) to {a.out}")
    elif a.cmd == "score":
        print(json.dumps(score(Path(a.checkpoint), Path(a.data), Path(a.out)), indent=1))
    else:
        if not a.src:
            p.error("--src is required to run the plan")
        run_steps(plan(a), Path(a.work_dir) / "logs", progress=not a.no_progress)
        print(table(Path(a.work_dir)))


if __name__ == "__main__":
    main()
