"""A policy that infers chunks off the control thread: :class:`LocalPolicyWorker`.

The control loop submits the observation of step ``s`` and keeps going; the worker thread runs lerobot's
observation preparation, the checkpoint's preprocessor, ``predict_action_chunk`` and the postprocessor, and
hands back the whole ``(T, 13)`` chunk with its latency. A failing policy is reported through :meth:`poll`
(the scheduler then holds), never raised into the control loop.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ChunkResult", "LocalPolicyWorker"]


@dataclass
class ChunkResult:
    """One answer: the chunk ``(T, 13)`` (None on error), the observation step it was computed from, its
    latency (s, submit to ready) and the error message, if any."""

    chunk: np.ndarray | None
    obs_step: int
    latency_s: float
    error: str | None = None


class LocalPolicyWorker:
    """Run ``policy`` in a background thread, one request at a time.

    ``frame`` dicts are lerobot dataset frames of one observation (``observation.state`` (N,) float32,
    ``observation.images.<cam>`` (H, W, 3) uint8), as ``lerobot.utils.feature_utils.build_dataset_frame``
    makes them. ``extra_delay_s`` adds latency to every chunk (to measure what latency does to a task).
    """

    def __init__(
        self,
        policy: Any,
        preprocessor: Any,
        postprocessor: Any,
        task: str,
        robot_type: str = "",
        extra_delay_s: float = 0.0,
    ) -> None:
        if extra_delay_s < 0:
            raise ValueError(f"extra_delay_s must be >= 0, got {extra_delay_s}")
        self.policy, self.pre, self.post = policy, preprocessor, postprocessor
        self.task, self.robot_type, self.extra_delay_s = task, robot_type, float(extra_delay_s)
        self._requests: queue.Queue = queue.Queue(maxsize=1)
        self._results: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ccvla-policy", daemon=True)
        self._thread.start()

    def submit(self, frame: dict[str, Any], obs_step: int) -> None:
        """Queue one request (the scheduler keeps at most one in flight)."""
        self._requests.put_nowait((dict(frame), int(obs_step), time.perf_counter()))

    def poll(self) -> ChunkResult | None:
        """The next finished answer, or None."""
        try:
            return self._results.get_nowait()
        except queue.Empty:
            return None

    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def infer(self, frame: dict[str, Any]) -> np.ndarray:
        """One chunk ``(T, 13)`` (float64, the robot's units) for ``frame``, in the calling thread."""
        import torch
        from lerobot.policies.utils import prepare_observation_for_inference

        obs = {k: np.asarray(v) for k, v in frame.items()}
        device = torch.device(getattr(self.policy.config, "device", "cpu") or "cpu")
        with torch.inference_mode():
            batch = prepare_observation_for_inference(obs, device, self.task, self.robot_type)
            batch = self.pre(batch)
            chunk = self.policy.predict_action_chunk(batch)
            chunk = self.post(chunk)
        return chunk[0].detach().cpu().double().numpy()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame, step, t0 = self._requests.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                chunk = self.infer(frame)
                wait = self.extra_delay_s - (time.perf_counter() - t0)
                if wait > 0 and self._stop.wait(wait):
                    return
                self._results.put(ChunkResult(chunk, step, time.perf_counter() - t0))
            except Exception as e:  # noqa: BLE001 - reported to the loop, which holds the robot
                self._results.put(
                    ChunkResult(None, step, time.perf_counter() - t0, f"{type(e).__name__}: {e}")
                )
