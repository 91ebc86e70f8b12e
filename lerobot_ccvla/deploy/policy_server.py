"""Serve a trained policy to remote control loops: ``ccvla-policy-server`` (protocol: :mod:`.wire`).

::

    ccvla-policy-server --policy.path=<run>/checkpoints/last/pretrained_model [--host=0.0.0.0] [--port=8765]
    ccvla-rollout ... --policy_server=ws://<gpu-machine>:8765

The server binds to localhost unless ``--host`` says otherwise. It answers each ``infer`` request with the
chunk of its observation; one inference runs at a time (requests from several clients queue). Nothing a
client sends can crash it: every unusable request gets an ``error`` reply (see :mod:`.wire`).
"""

import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig

from lerobot_ccvla.deploy import wire
from lerobot_ccvla.deploy.cli import policy_config_from_cli, run_cli
from lerobot_ccvla.deploy.policy_runner import PolicyRunner

logger = logging.getLogger(__name__)

__all__ = ["PolicyServer", "PolicyServerConfig", "serve"]


class PolicyServer:
    """A WebSocket server around one :class:`PolicyRunner`; :meth:`serve_forever` blocks until
    :meth:`shutdown`. ``port=0`` picks a free port (see :attr:`port`)."""

    def __init__(
        self,
        runner: PolicyRunner,
        host: str = "127.0.0.1",
        port: int = 8765,
        max_request_bytes: int = 8 << 20,
    ) -> None:
        from websockets.sync.server import serve as ws_serve

        if max_request_bytes < 1024:
            raise ValueError(f"max_request_bytes={max_request_bytes} is too small for any observation")
        self.runner, self.max_request_bytes = runner, int(max_request_bytes)
        self._lock = threading.Lock()
        self.requests = 0  # infer requests answered with a chunk
        self.errors = 0  # requests answered with an error
        self._server = ws_serve(self._handle, host, port, max_size=2 * self.max_request_bytes)
        self.host, self.port = self._server.socket.getsockname()[:2]

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def shutdown(self) -> None:
        self._server.shutdown()

    # ---- one connection ------------------------------------------------------------------------
    def _handle(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        session: dict[str, str] | None = None  # the client's hello
        try:
            for message in ws:
                reply, session = self._answer(message, session)
                ws.send(reply)
        except ConnectionClosed as e:
            logger.info(
                "connection closed (%s %s)", e.rcvd.code if e.rcvd else "-", e.rcvd.reason if e.rcvd else ""
            )

    def _answer(self, message: Any, session: dict[str, str] | None) -> tuple[bytes, dict[str, str] | None]:
        obs_step = None
        try:
            size = len(message)
            if size > self.max_request_bytes:
                raise wire.ProtocolError(
                    f"request of {size} bytes exceeds the server's max_request_bytes={self.max_request_bytes}"
                )
            kind, meta, tensors = wire.decode(message)
            if kind == "hello":
                if meta.get("protocol") != wire.PROTOCOL:
                    raise wire.ProtocolError(
                        f"protocol {meta.get('protocol')!r}; this server speaks {wire.PROTOCOL}"
                    )
                return self._ready(), {"task": meta.get("task", ""), "robot_type": meta.get("robot_type", "")}
            if kind != "infer":
                raise wire.ProtocolError(f"unknown message type {kind!r} (expected hello or infer)")
            if session is None:
                raise wire.ProtocolError("send hello before infer")
            obs_step = wire.meta_int(meta, "obs_step")
            task = meta.get("task", session["task"])
            t0 = time.perf_counter()
            with self._lock:
                chunk = self.runner.infer(tensors, task)
            dt = time.perf_counter() - t0
            self.requests += 1
            logger.info("chunk %d for obs_step %d in %.0f ms", self.requests, obs_step, 1e3 * dt)
            return wire.encode("chunk", {"action": chunk}, obs_step=obs_step, infer_s=dt), session
        except Exception as e:  # noqa: BLE001 - a bad request is answered, never fatal
            self.errors += 1
            msg = f"{type(e).__name__}: {e}"
            logger.warning("request refused: %s", msg)
            extra = {} if obs_step is None else {"obs_step": obs_step}
            return wire.encode("error", message=msg, **extra), session

    def _ready(self) -> bytes:
        r = self.runner
        return wire.encode(
            "ready",
            policy_type=str(r.policy.config.type),
            chunk_size=r.chunk_size,
            n_action_steps=r.n_action_steps,
            features=json.dumps(
                {k: [kind, list(s) if s else None] for k, (kind, s) in r.frame_spec().items()}
            ),
        )


@dataclass
class PolicyServerConfig:
    policy: PreTrainedConfig | None = None  # the trained policy: --policy.path=<checkpoint dir>
    host: str = "127.0.0.1"  # address to bind (localhost unless given; 0.0.0.0 = every interface)
    port: int = 8765  # TCP port (0: any free port, printed at start)
    max_request_mb: float = 8.0  # a request larger than this gets an error reply

    def __post_init__(self) -> None:
        self.policy = policy_config_from_cli() or self.policy
        if not (0 <= self.port <= 65535) or self.max_request_mb <= 0:
            raise ValueError(
                f"need 0 <= port <= 65535 and max_request_mb > 0, got {self.port}, {self.max_request_mb}"
            )

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]


@parser.wrap()
def serve(cfg: PolicyServerConfig) -> None:
    """Load the checkpoint and serve it until interrupted."""
    server = PolicyServer(
        PolicyRunner.from_pretrained(cfg.policy), cfg.host, cfg.port, int(cfg.max_request_mb * (1 << 20))
    )
    print(f"ccvla-policy-server: serving {cfg.policy.type} on {server.url}", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()


def main() -> None:
    run_cli(serve)


if __name__ == "__main__":
    main()
