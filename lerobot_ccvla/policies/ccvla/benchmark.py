"""Benchmark CC-VLA against the same-size pi0 ablation: ``python -m lerobot_ccvla.policies.ccvla.benchmark``.

Prints:
1. parameter counts at the paper size (and the small size), built on the meta device (no memory);
2. inference latency per chunk (median) of the tiny CC-VLA vs the tiny pi0 ablation, same run;
3. the tiny preset's train-step time (forward + backward + AdamW) at batch 8 with two 96×96 cameras.

Targets: ≤ 3 % parameter overhead at the paper size, ≤ 10 % latency overhead at the tiny size.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from lerobot.configs import FeatureType, PolicyFeature  # noqa: E402

from lerobot_ccvla import schema  # noqa: E402
from lerobot_ccvla.policies.ccvla.configuration_ccvla import OBS_WRENCH_HISTORY, CCVLAConfig  # noqa: E402
from lerobot_ccvla.policies.ccvla.modeling_ccvla import NEW_MODULE_PREFIXES, CCVLAPolicy, CCVLAPytorch  # noqa: E402
from lerobot_ccvla.policies.ccvla.presets import count_parameters  # noqa: E402

CAMERA = 96


def _meta_counts(size: str) -> tuple[int, int, int]:
    """(pi0 ablation, ccvla stage II, new-module) parameter counts for ``size``, without allocating."""
    with torch.device("meta"):
        pi0 = CCVLAPytorch(CCVLAConfig(device="cpu", model_size=size, variant="pi0"))
        cc = CCVLAPytorch(CCVLAConfig(device="cpu", model_size=size, variant="ccvla", stage=2))
    new = sum(p.numel() for n, p in cc.named_parameters() if f"model.{n}".startswith(NEW_MODULE_PREFIXES))
    return count_parameters(pi0), count_parameters(cc), new


def _tiny_policy(variant: str, stage: int, chunk: int, size: str = "tiny") -> CCVLAPolicy:
    cfg = CCVLAConfig(
        device="cpu",
        model_size=size,
        variant=variant,
        stage=stage,
        chunk_size=chunk,
        n_action_steps=min(10, chunk),
    )
    cfg.input_features = {
        f"{schema.IMAGE_KEY_PREFIX}{cam}": PolicyFeature(FeatureType.VISUAL, (3, CAMERA, CAMERA))
        for cam in schema.CAMERA_NAMES
    }
    cfg.input_features[schema.STATE_KEY] = PolicyFeature(
        FeatureType.STATE, (len(schema.state_names(cfg.history_len)),)
    )
    cfg.output_features = {schema.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (schema.ACTION_DIM,))}
    cfg.state_feature_names = list(schema.state_names(cfg.history_len))
    torch.manual_seed(0)
    return CCVLAPolicy(cfg)


def _batch(policy: CCVLAPolicy, b: int, with_actions: bool) -> dict[str, Any]:
    """A pre-processed batch (what the policy sees after its preprocessor)."""
    cfg = policy.config
    batch: dict[str, Any] = {
        f"{schema.IMAGE_KEY_PREFIX}{cam}": torch.rand(b, 3, CAMERA, CAMERA) for cam in schema.CAMERA_NAMES
    }
    batch[schema.STATE_KEY] = torch.randn(b, schema.PROPRIO_DIM)
    batch[OBS_WRENCH_HISTORY] = torch.randn(b, cfg.history_len, 6)
    batch["observation.language.tokens"] = torch.randint(0, 256, (b, cfg.tokenizer_max_length))
    batch["observation.language.attention_mask"] = torch.ones(b, cfg.tokenizer_max_length, dtype=torch.bool)
    if with_actions:
        batch[schema.ACTION_KEY] = torch.randn(b, cfg.chunk_size, schema.ACTION_DIM)
        batch["action_is_pad"] = torch.zeros(b, cfg.chunk_size, dtype=torch.bool)
    return batch


def _interleaved_medians_ms(fns: list[Callable[[], Any]], repeats: int, warmup: int = 3) -> list[float]:
    """Median wall time of each function, calls interleaved so that load drift hits all alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
    return [statistics.median(ts) for ts in times]


def _inference_fn(policy: CCVLAPolicy) -> Callable[[], Any]:
    batch = _batch(policy, 1, with_actions=False)
    policy.eval()
    return lambda: policy.predict_action_chunk(batch)


def _train_step_fn(policy: CCVLAPolicy, batch_size: int = 8) -> Callable[[], None]:
    batch = _batch(policy, batch_size, with_actions=True)
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)

    def step() -> None:
        policy.train()
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed repetitions per measurement")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (1: stable on a shared CPU)"
    )
    parser.add_argument("--chunk", type=int, default=40, help="chunk size of the tiny policies")
    parser.add_argument(
        "--latency-size",
        default=None,
        choices=("small", "paper"),
        help="also time one chunk at this size on the CPU (fp32; small ≈ 2×7.3 GB RAM, minutes)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    print("== parameters (meta device, no memory) ==")
    print(f"{'size':<7}{'pi0 ablation':>16}{'CC-VLA':>16}{'new modules':>14}{'overhead':>10}")
    for size in ("paper", "small"):
        pi0, cc, new = _meta_counts(size)
        print(f"{size:<7}{pi0:>16,}{cc:>16,}{new:>14,}{100 * (cc - pi0) / pi0:>9.3f}%")

    pi0 = _tiny_policy("pi0", 1, args.chunk)
    cc = _tiny_policy("ccvla", 2, args.chunk)
    n_pi0, n_cc = count_parameters(pi0), count_parameters(cc)
    print(f"{'tiny':<7}{n_pi0:>16,}{n_cc:>16,}{n_cc - n_pi0:>14,}{100 * (n_cc - n_pi0) / n_pi0:>9.3f}%")

    print(
        f"\n== tiny, CPU ({args.threads} threads), two {CAMERA}x{CAMERA} cameras, image_resolution "
        f"{cc.config.image_resolution[0]}, chunk {args.chunk}, "
        f"{cc.config.num_inference_steps} denoising steps =="
    )
    lat_pi0, lat_cc = _interleaved_medians_ms([_inference_fn(pi0), _inference_fn(cc)], args.repeats)
    step_pi0, step_cc = _interleaved_medians_ms([_train_step_fn(pi0), _train_step_fn(cc)], args.repeats)
    print(f"{'metric':<38}{'pi0 ablation':>14}{'CC-VLA':>10}{'overhead':>10}")
    print(
        f"{'inference latency / chunk (median, B=1)':<38}{lat_pi0:>11.1f} ms{lat_cc:>7.1f} ms"
        f"{100 * (lat_cc - lat_pi0) / lat_pi0:>9.1f}%"
    )
    print(
        f"{'train step (median, B=8, fwd+bwd+AdamW)':<38}{step_pi0:>11.1f} ms{step_cc:>7.1f} ms"
        f"{100 * (step_cc - step_pi0) / step_pi0:>9.1f}%"
    )
    if args.latency_size:
        big = [
            _tiny_policy("pi0", 1, args.chunk, args.latency_size),
            _tiny_policy("ccvla", 2, args.chunk, args.latency_size),
        ]
        lat_pi0, lat_cc = _interleaved_medians_ms(
            [_inference_fn(p) for p in big], max(3, args.repeats // 5), warmup=1
        )
        print(
            f"{'inference / chunk, ' + args.latency_size + ' (B=1)':<38}{lat_pi0:>11.0f} ms{lat_cc:>7.0f} ms"
            f"{100 * (lat_cc - lat_pi0) / lat_pi0:>9.1f}%"
        )


if __name__ == "__main__":
    main()
