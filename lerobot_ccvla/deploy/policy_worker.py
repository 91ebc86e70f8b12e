"""Policies that infer chunks off the control thread: :class:`LocalPolicyWorker` (a thread in this process)
and :class:`RemotePolicyWorker` (a ``ccvla-policy-server`` over :mod:`.wire`).

The control loop submits the observation of step ``s`` and keeps going; the worker's thread computes the
whole ``(T, 13)`` chunk and hands it back with its latency (submit to ready). A failing policy, an error
reply or a dead server is reported through :meth:`poll` (the scheduler then holds), never raised into the
control loop.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from lerobot_ccvla import schema
from lerobot_ccvla.deploy import wire
from lerobot_ccvla.deploy.policy_runner import PolicyRunner

__all__ = ["ChunkResult", "LocalPolicyWorker", "RemotePolicyWorker"]


@dataclass
class ChunkResult:
    """One answer: the chunk ``(T, 13)`` (None on error), the observation step it was computed from, its
    latency (s, submit to ready) and the error message, if any."""

    chunk: np.ndarray | None
    obs_step: int
    latency_s: float
    error: str | None = None


class _ThreadedWorker:
    """One request at a time in a background thread; subclasses implement :meth:`infer`.

    ``frame`` dicts are lerobot dataset frames of one observation (see :class:`PolicyRunner`).
    ``extra_delay_s`` adds latency to every chunk (to measure what latency does to a task).
    """

    def __init__(self, task: str, extra_delay_s: float = 0.0) -> None:
        if extra_delay_s < 0:
            raise ValueError(f"extra_delay_s must be >= 0, got {extra_delay_s}")
        self.task, self.extra_delay_s = task, float(extra_delay_s)
        self._requests: queue.Queue = queue.Queue(maxsize=1)
        self._results: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._generation = 0  # bumped by new_episode(): answers to older requests are dropped
        self._thread = threading.Thread(target=self._run, name="ccvla-policy", daemon=True)
        self._thread.start()

    def infer(self, frame: dict[str, Any]) -> np.ndarray:
        raise NotImplementedError

    def _infer_at(self, frame: dict[str, Any], obs_step: int) -> np.ndarray:
        return self.infer(frame)

    def new_episode(self) -> None:
        """Forget requests made so far: one not started is dropped, an answer to one in flight is never
        returned."""
        self._generation += 1
        self._take_queued()

    def submit(self, frame: dict[str, Any], obs_step: int) -> None:
        """Queue one request; one queued and not yet started is replaced (the newer observation wins)."""
        item = (dict(frame), int(obs_step), time.perf_counter(), self._generation)
        while True:
            try:
                self._requests.put_nowait(item)
                return
            except queue.Full:
                self._take_queued()

    def _take_queued(self) -> None:
        try:
            self._requests.get_nowait()
        except queue.Empty:
            pass

    def poll(self) -> ChunkResult | None:
        """The next finished answer to a request of this episode, or None."""
        while True:
            try:
                generation, result = self._results.get_nowait()
            except queue.Empty:
                return None
            if generation == self._generation:
                return result

    def alive(self) -> bool:
        """Whether a request submitted now can be answered."""
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame, step, t0, generation = self._requests.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                chunk = self._infer_at(frame, step)
                wait = self.extra_delay_s - (time.perf_counter() - t0)
                if wait > 0 and self._stop.wait(wait):
                    return
                self._results.put((generation, ChunkResult(chunk, step, time.perf_counter() - t0)))
            except Exception as e:  # noqa: BLE001 - reported to the loop, which holds the robot
                error = f"{type(e).__name__}: {e}"
                self._results.put((generation, ChunkResult(None, step, time.perf_counter() - t0, error)))


class LocalPolicyWorker(_ThreadedWorker):
    """Run a :class:`PolicyRunner` in a thread of this process."""

    def __init__(self, runner: PolicyRunner, task: str, extra_delay_s: float = 0.0) -> None:
        self.runner = runner
        self.n_action_steps = runner.n_action_steps
        super().__init__(task, extra_delay_s)

    def infer(self, frame: dict[str, Any]) -> np.ndarray:
        """One chunk ``(T, 13)`` (float64, the robot's units) for ``frame``, in the calling thread."""
        return self.runner.infer(frame, self.task)


class RemotePolicyWorker(_ThreadedWorker):
    """Ask a ``ccvla-policy-server`` at ``url`` (``ws://host:port``) for chunks.

    Connects at construction (raises ``ConnectionError`` if the server is not there, or ``ValueError`` if it
    refuses the hello). A lost connection fails the request in flight; the next request reconnects, at most
    once every ``reconnect_s`` (meanwhile :meth:`alive` is False, so the loop holds instead of asking).
    """

    def __init__(
        self,
        url: str,
        task: str,
        robot_type: str = "",
        extra_delay_s: float = 0.0,
        timeout_s: float = 10.0,
        reconnect_s: float = 1.0,
        max_message_bytes: int = 64 << 20,
    ) -> None:
        self.task = task
        self.url, self.robot_type, self.timeout_s, self.reconnect_s = url, robot_type, timeout_s, reconnect_s
        self.max_message_bytes = max_message_bytes
        self._ws: Any = None
        self._down_since: float | None = None
        self.ready: dict[str, str] = {}
        try:
            self._connect()
        except OSError as e:
            raise ConnectionError(f"no ccvla-policy-server at {url}: {e}") from None
        self.n_action_steps = int(self.ready.get("n_action_steps", "0")) or None
        self.features = json.loads(self.ready.get("features", "{}"))
        super().__init__(task, extra_delay_s)

    def _connect(self) -> None:
        from websockets.sync.client import connect

        # entered by hand (websockets >= 17.1 wants a context); _drop()/close() end it
        ws = connect(self.url, open_timeout=self.timeout_s, max_size=self.max_message_bytes).__enter__()
        ws.send(wire.encode("hello", protocol=wire.PROTOCOL, task=self.task, robot_type=self.robot_type))
        kind, meta, _ = wire.decode(ws.recv(timeout=self.timeout_s))
        if kind != "ready":
            ws.close()
            raise ValueError(f"the policy server refused the hello: {meta.get('message', kind)}")
        self._ws, self.ready, self._down_since = ws, meta, None

    def alive(self) -> bool:
        if not super().alive():
            return False
        return self._down_since is None or time.monotonic() - self._down_since >= self.reconnect_s

    def close(self) -> None:
        super().close()
        if self._ws is not None:
            self._ws.close()

    def infer(self, frame: dict[str, Any]) -> np.ndarray:
        """One chunk ``(T, 13)`` for ``frame`` from the server, in the calling thread."""
        return self._infer_at(frame, -1)

    def _infer_at(self, frame: dict[str, Any], obs_step: int) -> np.ndarray:
        from websockets.exceptions import WebSocketException

        try:
            if self._ws is None:
                self._connect()
            self._ws.send(
                wire.encode("infer", {k: np.asarray(v) for k, v in frame.items()}, obs_step=obs_step)
            )
            kind, meta, tensors = wire.decode(self._ws.recv(timeout=self.timeout_s))
        except (OSError, TimeoutError, EOFError, WebSocketException) as e:  # closed, refused, timed out
            self._drop()
            raise ConnectionError(f"policy server {self.url}: {type(e).__name__}: {e}") from None
        if kind == "error":
            raise RuntimeError(f"policy server: {meta.get('message', '?')}")
        if meta.get("obs_step") != str(obs_step):
            self._drop()  # a reply to another request: never use it; a fresh connection resynchronises
            raise wire.ProtocolError(f"reply for obs_step {meta.get('obs_step')}, expected {obs_step}")
        chunk = tensors.get("action")
        if kind != "chunk" or chunk is None or chunk.ndim != 2 or chunk.shape[1] != schema.ACTION_DIM:
            raise wire.ProtocolError(f"unexpected reply {kind!r} with tensors {sorted(tensors)}")
        return chunk.astype(np.float64)

    def _drop(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 - already broken
                pass
        self._ws, self._down_since = None, time.monotonic()
