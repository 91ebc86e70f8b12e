"""The remote-inference protocol ``ccvla/1``: safetensors messages over one WebSocket.

Why not lerobot's async inference (gRPC)? Its server accepts only the policy types in a hard-coded list
(``lerobot.async_inference.constants.SUPPORTED_POLICIES``; a plugin cannot register there without patching
lerobot), and it ``pickle.loads`` every request it receives, which lets anyone who reaches the port run
code on the GPU machine. Here nothing is ever unpickled: every message is one binary WebSocket frame that
holds a safetensors file (tensors, plus string metadata in its header), parsed by the safetensors library,
which reads shapes, dtypes and bytes and nothing else.

Messages (``type`` in the metadata):

=========  =========  ==========================================  ============================================
type       direction  metadata                                    tensors
=========  =========  ==========================================  ============================================
hello      client →   ``protocol``, ``task``, ``robot_type``      none
ready      ← server   ``policy_type``, ``chunk_size``,            none
                      ``n_action_steps``, ``features`` (JSON)
infer      client →   ``obs_step`` (int), ``task`` (optional)     the observation frame: ``observation.state``
                                                                  (N,) float32, ``observation.images.<cam>``
                                                                  (H, W, 3) uint8
chunk      ← server   ``obs_step``, ``infer_s`` (server time)     ``action`` (T, 13) float64
error      ← server   ``message``; ``obs_step`` when known        none
=========  =========  ==========================================  ============================================

A request the server cannot use (not safetensors, a text frame, an unknown type, missing or extra features,
wrong shapes or dtypes, NaN/Inf state, an infer before hello, more than ``max_request_bytes``) gets an
``error`` reply on the same connection, which stays open. Frames beyond the transport limit (twice
``max_request_bytes``) are refused by the WebSocket layer itself: it closes that connection with code 1009
("message too big"); the server keeps serving others.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from safetensors.numpy import load as _st_load
from safetensors.numpy import save as _st_save

__all__ = ["PROTOCOL", "ProtocolError", "encode", "decode"]

PROTOCOL = "ccvla/1"


class ProtocolError(ValueError):
    """A message that is not a valid ``ccvla/1`` message (its text says why)."""


def encode(kind: str, tensors: dict[str, np.ndarray] | None = None, **meta: Any) -> bytes:
    """One message: ``kind`` plus string metadata (values are JSON-encoded unless already str)."""
    header = {"type": kind}
    for k, v in meta.items():
        header[k] = v if isinstance(v, str) else json.dumps(v)
    arrays = {k: np.ascontiguousarray(v) for k, v in (tensors or {}).items()}
    return _st_save(arrays, metadata=header)


def decode(data: Any) -> tuple[str, dict[str, str], dict[str, np.ndarray]]:
    """``(type, metadata, tensors)`` of a received message; :class:`ProtocolError` if it is not one."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError("expected a binary frame holding a safetensors message, got a text frame")
    data = bytes(data)
    try:
        tensors = _st_load(data)
        meta = _read_metadata(data)
    except Exception as e:  # noqa: BLE001 - whatever safetensors says, the message is unusable
        raise ProtocolError(f"not a safetensors message ({type(e).__name__}: {e})") from None
    kind = meta.get("type")
    if not kind:
        raise ProtocolError("the message's metadata has no 'type'")
    return kind, meta, tensors


def _read_metadata(data: bytes) -> dict[str, str]:
    """The ``__metadata__`` of a safetensors buffer (already validated by :func:`safetensors.numpy.load`)."""
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    meta = header.get("__metadata__") or {}
    if not isinstance(meta, dict):
        raise ProtocolError("the safetensors __metadata__ is not a mapping")
    return {str(k): str(v) for k, v in meta.items()}


def meta_int(meta: dict[str, str], key: str) -> int:
    """Integer metadata ``key``; :class:`ProtocolError` if missing or not an integer."""
    try:
        return int(json.loads(meta[key]))
    except (KeyError, ValueError, TypeError):
        raise ProtocolError(f"metadata {key!r} must be an integer, got {meta.get(key)!r}") from None
