"""Inference-time smoothing of a sampled action chunk along time (``--policy.chunk_smoothing``).

A flow-matching policy trained briefly on few demonstrations leaves part of its start noise in every sample:
consecutive actions of one chunk jitter by millimetres to centimetres around a smooth path (measured on the
tiny CPU policies: the z target of one PI chunk alternated by 1–2 cm from step to step, and the pins' impacts
on the socket face tripped the protective stop). Smoothing the chunk along time removes that high-frequency
residue while it keeps what differs between chunks (a harder or softer press, the search direction).

The smoother is a Savitzky–Golay filter written as one ``(T, T)`` matrix: action ``t`` becomes the value at
``t`` of the least-squares polynomial of degree ``order`` (default 1: a local line) fitted to the ``window``
actions centred on ``t``; near the chunk's ends the window is shifted inwards (not shrunk), so the first
action, the one executed next, is not delayed, and any polynomial of degree ≤ ``order`` passes unchanged.
With a window of 7 a local line passes 13 % of white step-to-step jitter over the first actions (order 2:
15–41 %), and 68 % of the first action's own offset. Applied to the normalised
actions; it commutes with lerobot's per-channel affine unnormalisation.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import Tensor

from lerobot_ccvla import schema


def savgol_matrix(length: int, window: int, order: int = 1) -> np.ndarray:
    """``(length, length)`` matrix ``S`` with ``S @ x`` = the Savitzky–Golay smoothing of ``x`` (length,).

    Raises ``ValueError`` unless ``window`` is odd, ``order < window`` and ``window <= length``.
    """
    if window % 2 != 1 or window < 1:
        raise ValueError(f"chunk smoothing window must be odd and >= 1, got {window}")
    if not 0 <= order < window:
        raise ValueError(f"chunk smoothing order {order} must be in [0, window={window})")
    if window > length:
        raise ValueError(f"chunk smoothing window {window} is longer than the chunk ({length} actions)")
    s = np.zeros((length, length))
    half = window // 2
    for t in range(length):
        start = min(max(t - half, 0), length - window)
        idx = np.arange(start, start + window)
        vander = np.vander(idx - t, order + 1, increasing=True)  # columns 1, (i - t), (i - t)^2, ...
        # the fitted polynomial's value at t is its constant coefficient: row 0 of the pseudo-inverse
        s[t, idx] = np.linalg.pinv(vander)[0]
    return s


class ChunkSmoother:
    """Smooths ``(B, T, D)`` chunks along T on the ``channels`` indices (the rest passes unchanged)."""

    def __init__(self, length: int, window: int, channels: list[int], order: int = 1) -> None:
        self.matrix = torch.as_tensor(savgol_matrix(length, window, order), dtype=torch.float32)
        self.channels = list(channels)
        self.length = length

    def __call__(self, chunk: Tensor) -> Tensor:
        if chunk.ndim != 3 or chunk.shape[1] != self.length:
            raise ValueError(f"expected a (B, {self.length}, D) chunk, got {tuple(chunk.shape)}")
        out = chunk.clone()
        m = self.matrix.to(device=chunk.device, dtype=chunk.dtype)
        out[..., self.channels] = torch.einsum("ts,bsd->btd", m, chunk[..., self.channels])
        return out


def check_sampling_flags(noise_scale: float, smoothing: int, chunk_size: int) -> None:
    """Raise ``ValueError`` unless ``--policy.inference_noise_scale`` is finite and >= 0 and
    ``--policy.chunk_smoothing`` is 0 (off) or an odd window in [3, chunk_size]."""
    if not (noise_scale >= 0.0 and math.isfinite(noise_scale)):
        raise ValueError(f"inference_noise_scale={noise_scale} must be finite and >= 0")
    if smoothing and not (smoothing % 2 == 1 and 3 <= smoothing <= chunk_size):
        raise ValueError(
            f"chunk_smoothing={smoothing} must be 0 (off) or an odd window in [3, chunk_size={chunk_size}]"
        )


@functools.lru_cache(maxsize=8)
def _smoother(length: int, window: int, dim: int) -> ChunkSmoother:
    return ChunkSmoother(length, window, [i for i in range(dim) if i != schema.GRIPPER_INDEX])


def smooth_chunk(chunk: Tensor, window: int) -> Tensor:
    """``--policy.chunk_smoothing``: Savitzky–Golay along the chunk ``(B, T, D)`` on every channel but the
    gripper's (a gripper command is a step, not a path)."""
    return _smoother(chunk.shape[1], window, chunk.shape[-1])(chunk)
