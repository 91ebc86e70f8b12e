"""One trained policy, ready to answer observations with chunks: :class:`PolicyRunner`.

Shared by the local worker (a thread beside the control loop) and the policy server (another process or
machine), so both run exactly the same code: lerobot's observation preparation, the checkpoint's
preprocessor, ``predict_action_chunk`` and the postprocessor. Checkpoints load from safetensors only
(lerobot's ``from_pretrained`` reads ``model.safetensors`` and the processors' ``.safetensors`` states; no
pickle is ever unpickled).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ccvla import schema

__all__ = ["PolicyRunner", "FrameSpec"]

MAX_IMAGE_SIDE = 4096  # a camera image larger than this (pixels) is refused as malformed

FrameSpec = dict[str, tuple[str, tuple[int, ...] | None]]
"""``{feature: (kind, shape)}``: kind ``"state"`` with its exact shape, or ``"image"`` (any ``(H, W, 3)``
uint8: the policy resizes)."""


class PolicyRunner:
    """``policy`` with its pre/post processors; :meth:`infer` maps one observation frame to a chunk.

    Frames are lerobot dataset frames of one observation (``observation.state`` (N,) float32,
    ``observation.images.<cam>`` (H, W, 3) uint8), as ``lerobot.utils.feature_utils.build_dataset_frame``
    makes them; chunks are ``(T, 13)`` float64 ``schema.ACTION_NAMES`` actions (base frame, SI units).
    """

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any, robot_type: str = "") -> None:
        self.policy, self.pre, self.post, self.robot_type = policy, preprocessor, postprocessor, robot_type

    @classmethod
    def from_pretrained(cls, config: Any, robot_type: str = "") -> PolicyRunner:
        """Load the checkpoint at ``config.pretrained_path`` (a ``--policy.path`` config) on its device."""
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        if config is None or getattr(config, "pretrained_path", None) is None:
            raise ValueError(
                "a trained policy is needed: --policy.path=<run>/checkpoints/last/pretrained_model"
            )
        path = str(config.pretrained_path)
        if not (Path(path) / "model.safetensors").is_file():
            raise ValueError(f"{path} has no model.safetensors; checkpoints load from safetensors only")
        policy = get_policy_class(config.type).from_pretrained(path, config=config)
        policy.eval()
        device = str(getattr(config, "device", "cpu") or "cpu")
        pre, post = make_pre_post_processors(
            config, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": device}}
        )
        return cls(policy, pre, post, robot_type)

    # ---- what the policy takes and gives -------------------------------------------------------
    @property
    def chunk_size(self) -> int:
        return int(self.policy.config.chunk_size)

    @property
    def n_action_steps(self) -> int:
        return int(getattr(self.policy.config, "n_action_steps", self.chunk_size))

    def frame_spec(self) -> FrameSpec:
        """The observation features a frame must carry, from the checkpoint's ``input_features``."""
        spec: FrameSpec = {}
        for name, feat in self.policy.config.input_features.items():
            kind = getattr(feat.type, "value", str(feat.type)).upper()
            spec[name] = ("image", None) if kind == "VISUAL" else ("state", tuple(int(d) for d in feat.shape))
        return spec

    def check_frame(self, frame: dict[str, Any]) -> dict[str, np.ndarray]:
        """``frame`` as arrays if it is what the policy takes; else ``ValueError`` naming every problem."""
        spec, problems, out = self.frame_spec(), [], {}
        missing = sorted(set(spec) - set(frame))
        unknown = sorted(set(frame) - set(spec))
        if missing:
            problems.append(f"missing features {missing}")
        if unknown:
            problems.append(f"features the policy does not take {unknown}")
        for name in sorted(set(spec) & set(frame)):
            kind, shape = spec[name]
            a = np.asarray(frame[name])
            if kind == "image":
                ok = a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3
                if not ok or max(a.shape[:2]) > MAX_IMAGE_SIDE or min(a.shape[:2]) < 1:
                    problems.append(
                        f"{name}: need an (H, W, 3) uint8 image with sides 1..{MAX_IMAGE_SIDE}, "
                        f"got {a.dtype} {a.shape}"
                    )
            else:
                if a.shape != shape or not np.issubdtype(a.dtype, np.floating):
                    problems.append(f"{name}: need float {shape}, got {a.dtype} {a.shape}")
                elif not np.all(np.isfinite(a)):
                    problems.append(f"{name} has NaN/Inf entries (a faulty sensor?)")
            out[name] = a
        if problems:
            raise ValueError("observation frame rejected: " + "; ".join(problems))
        return out

    def infer(self, frame: dict[str, Any], task: str) -> np.ndarray:
        """One chunk ``(T, 13)`` (float64, the robot's units) for ``frame`` under instruction ``task``."""
        import torch
        from lerobot.policies.utils import prepare_observation_for_inference

        obs = self.check_frame(frame)
        device = torch.device(getattr(self.policy.config, "device", "cpu") or "cpu")
        with torch.inference_mode():
            batch = prepare_observation_for_inference(obs, device, task, self.robot_type)
            batch = self.pre(batch)
            chunk = self.policy.predict_action_chunk(batch)
            chunk = self.post(chunk)
        out = chunk[0].detach().cpu().double().numpy()
        if out.ndim != 2 or out.shape[1] != schema.ACTION_DIM:
            raise ValueError(
                f"the policy returned a chunk of shape {out.shape}, not (T, {schema.ACTION_DIM})"
            )
        return out
