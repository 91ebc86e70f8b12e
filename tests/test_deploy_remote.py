"""Remote inference (``ccvla-policy-server`` + ``ccvla-rollout --policy_server``): the server answers every
unusable request with an error and keeps serving; a rollout over loopback completes its episode, logs the
latency, and holds safely when the server process is killed mid-episode."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from safetensors.numpy import save as st_save
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from lerobot_ccvla.deploy import wire
from lerobot_ccvla.deploy.policy_runner import PolicyRunner
from lerobot_ccvla.deploy.policy_server import PolicyServer
from lerobot_ccvla.deploy.policy_worker import RemotePolicyWorker

TASK = "press the red emergency stop button until it clicks, then pull back"
LIMIT = 64 * 1024  # the server's max_request_bytes in the in-process tests
N_STATE = 73  # tiny_policy(10): 13 + 6 * 10 history entries


def good_frame(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "observation.state": rng.normal(size=N_STATE).astype(np.float32),
        "observation.images.front": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
        "observation.images.wrist": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
    }


@pytest.fixture(scope="module")
def server(trained_ccvla):
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_ccvla.policies.ccvla  # noqa: F401 - registers the config type, as plugin discovery does

    cfg = PreTrainedConfig.from_pretrained(trained_ccvla)
    cfg.pretrained_path = trained_ccvla
    srv = PolicyServer(PolicyRunner.from_pretrained(cfg), "127.0.0.1", 0, max_request_bytes=LIMIT)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    thread.join(timeout=5)


def ask(ws, data) -> tuple[str, dict, dict]:
    ws.send(data)
    return wire.decode(ws.recv(timeout=30))


def test_server_answers_bad_requests_with_an_error_and_keeps_serving(server):
    rng = np.random.default_rng(0)
    errors0 = server.errors
    with connect(server.url, max_size=None) as ws:
        bad_state = {**good_frame(rng), "observation.state": np.zeros(5, np.float32)}
        nan_state = good_frame(rng)
        nan_state["observation.state"][3] = np.nan
        gray = {**good_frame(rng), "observation.images.front": np.zeros((32, 32), np.float32)}
        missing = {k: v for k, v in good_frame(rng).items() if k != "observation.images.wrist"}
        extra = {**good_frame(rng), "observation.velocity": np.zeros(3, np.float32)}
        cases = [
            (wire.encode("infer", good_frame(rng), obs_step=1), "send hello before infer"),
            (wire.encode("hello", protocol="ccvla/0"), "this server speaks ccvla/1"),
            (wire.encode("hello", protocol=wire.PROTOCOL, task=TASK), None),  # accepted: "ready"
            ("a text frame", "got a text frame"),
            (b"\x00garbage that is not safetensors", "not a safetensors message"),
            (st_save({"x": np.zeros(2)}), "has no 'type'"),
            (wire.encode("subscribe"), "unknown message type 'subscribe'"),
            (wire.encode("infer", good_frame(rng)), "'obs_step' must be an integer"),
            (wire.encode("infer", missing, obs_step=2), "missing features ['observation.images.wrist']"),
            (wire.encode("infer", extra, obs_step=3), "does not take ['observation.velocity']"),
            (wire.encode("infer", bad_state, obs_step=4), "observation.state: need float (73,)"),
            (wire.encode("infer", nan_state, obs_step=5), "observation.state has NaN/Inf"),
            (wire.encode("infer", gray, obs_step=6), "observation.images.front: need an (H, W, 3) uint8"),
            (wire.encode("infer", {**good_frame(rng), "pad": np.zeros(LIMIT, np.uint8)}, obs_step=7),
             f"exceeds the server's max_request_bytes={LIMIT}"),
        ]  # fmt: skip
        for data, expect in cases:
            kind, meta, tensors = ask(ws, data)
            if expect is None:
                assert kind == "ready" and meta["chunk_size"] == "8" and meta["n_action_steps"] == "4"
                assert set(json.loads(meta["features"])) == set(good_frame(rng))
                continue
            assert kind == "error" and expect in meta["message"], (expect, meta)
            assert not tensors
        # the same connection still serves a good request, and the reply names its observation step
        kind, meta, tensors = ask(ws, wire.encode("infer", good_frame(rng), obs_step=42))
        assert kind == "chunk" and meta["obs_step"] == "42" and float(meta["infer_s"]) > 0
        assert tensors["action"].shape == (8, 13) and np.all(np.isfinite(tensors["action"]))
    assert server.errors - errors0 == len(cases) - 1

    # beyond the transport limit (2 x max_request_bytes) the WebSocket layer closes that connection (1009)
    with connect(server.url, max_size=None) as ws:
        ws.send(wire.encode("hello", protocol=wire.PROTOCOL))
        ws.recv(timeout=30)
        ws.send(np.zeros(3 * LIMIT, np.uint8).tobytes())
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=30)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    # ... and the server goes on serving new connections
    worker = RemotePolicyWorker(server.url, TASK)
    try:
        assert worker.n_action_steps == 4
        chunk = worker.infer(good_frame(rng))
        assert chunk.shape == (8, 13) and chunk.dtype == np.float64
    finally:
        worker.close()


def test_a_missing_server_is_a_clear_connection_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket closes
    with pytest.raises(ConnectionError, match=f"no ccvla-policy-server at ws://127.0.0.1:{port}"):
        RemotePolicyWorker(f"ws://127.0.0.1:{port}", TASK, timeout_s=2.0)


ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}


def test_remote_rollout_over_loopback_holds_safely_when_the_server_is_killed(tmp_path, trained_ccvla):
    ckpt = trained_ccvla
    server_log = tmp_path / "server.log"
    with open(server_log, "w") as err:
        server = subprocess.Popen(
            [sys.executable, "-m", "lerobot_ccvla.deploy.policy_server", f"--policy.path={ckpt}", "--port=0"],
            stdout=subprocess.PIPE, stderr=err, text=True, env=ENV,
        )  # fmt: skip
    try:
        line = server.stdout.readline()  # "ccvla-policy-server: serving ccvla on ws://127.0.0.1:PORT"
        assert "serving ccvla on ws://127.0.0.1:" in line, line + server_log.read_text()[-2000:]
        url = line.split()[-1]
        log = tmp_path / "rollout.jsonl"
        rollout = subprocess.Popen(
            [sys.executable, "-m", "lerobot_ccvla.deploy.rollout", "--robot.type=ccvla_ur5e_sim",
             "--robot.task=pb_base", "--robot.image_size=32", f"--policy_server={url}", f"--task={TASK}",
             "--episodes=1", "--episode_time_s=6.0", f"--log_path={log}"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
        )  # fmt: skip
        deadline = time.monotonic() + 240
        while "chunk 3 for obs_step" not in server_log.read_text():  # three chunks served: mid-episode
            assert rollout.poll() is None and time.monotonic() < deadline, server_log.read_text()[-2000:]
            time.sleep(0.05)
        server.send_signal(signal.SIGKILL)
        out, _ = rollout.communicate(timeout=240)
    finally:
        server.kill()
        server.wait()
    assert rollout.returncode == 0, out[-3000:]
    (row,) = [json.loads(x) for x in log.read_text().splitlines()]
    assert row["steps"] == 60 and row["protective_stop"] is False  # the episode ran to its end, no trip
    assert row["chunks"] >= 3 and 0 < row["latency_s_median"] < 2.0  # latency logged
    assert row["policy_errors"] >= 1 and "ConnectionError" in row["first_error"]
    # after the last chunk (8 steps from an observation before the kill) every step is held
    assert row["starved_steps"] >= 20
