"""The data contract shared by the robot, the gym env, the teleop, the experts and the policy.

Frames and units (SI: m, rad, N, N·m, s)
-----------------------------------------
* Poses are in the robot **base frame** (z up). Orientation is a rotation vector ``r`` *relative to
  the nominal tool-down orientation*, applied on the base-frame side::

      R_tcp = exp([r]_x) @ R_TOOL_DOWN

  so ``r = 0`` is tool pointing straight down, and small tilts never cross the ±π wrap that
  absolute Euler angles and rotation vectors have exactly at tool-down.
* A **wrench** is the force/torque the *environment exerts on the tool*, in the base frame, torque
  about the TCP, tared, with the tool's own weight removed. Pressing down on a table with 40 N
  therefore reads ``fz = +40`` (the table pushes up). The action's wrench part (the controller's
  feed-forward ``F_d``) uses the same sign: "press down with 40 N" is ``wrench.fz = +40``.
* ``gripper.width`` is the opening between the finger pads in metres (0 … 0.084).

Feature layout
--------------
``observation.state`` = ``tcp.{x,y,z,rx,ry,rz}``, ``gripper.width``, ``wrench.{fx..tz}`` (filtered
current wrench), then ``wrench_history.{k}.{fx..tz}`` for k = 0 (oldest) … h−1, each entry the block
mean of the 500 Hz wrench over one history period, then, only when the robot records it (``tcp_history``),
``tcp_history.{k}.{x,y,z}``: the measured TCP position (m, base frame) at the end of the same h blocks, so
block k of both histories covers the same interval. ``action`` = ``tcp.*`` target pose,
``gripper.width``, ``wrench.*`` desired contact wrench. Consumers split the state **by name** (the policy's
``ccvla_split_state`` processor step, with :func:`state_names`), never by position guesses.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
POSITION_AXES = ("x", "y", "z")
POSE_NAMES: tuple[str, ...] = ("tcp.x", "tcp.y", "tcp.z", "tcp.rx", "tcp.ry", "tcp.rz")
GRIPPER_NAME = "gripper.width"
WRENCH_NAMES: tuple[str, ...] = tuple(f"wrench.{a}" for a in AXES)
PROPRIO_NAMES: tuple[str, ...] = (*POSE_NAMES, GRIPPER_NAME, *WRENCH_NAMES)
ACTION_NAMES: tuple[str, ...] = (*POSE_NAMES, GRIPPER_NAME, *WRENCH_NAMES)

PROPRIO_DIM = len(PROPRIO_NAMES)  # 13
ACTION_DIM = len(ACTION_NAMES)  # 13
POSE_SLICE = slice(0, 6)
GRIPPER_INDEX = 6
WRENCH_SLICE = slice(7, 13)

# Defaults of the contract (configurable; recorded in the dataset's features / config).
DEFAULT_FPS = 10
DEFAULT_HISTORY_LEN = 10
DEFAULT_HISTORY_PERIOD_S = 0.1
CONTROL_HZ = 500
GRIPPER_MAX_WIDTH = 0.084

CAMERA_NAMES = ("front", "wrist")
IMAGE_KEY_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"

# Tool-down: tool z along base −z, tool x along base +x (a rotation of π about base x).
R_TOOL_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def wrench_history_names(history_len: int = DEFAULT_HISTORY_LEN) -> tuple[str, ...]:
    """Names of the flattened wrench history, oldest (k = 0) first, 6 per entry."""
    if history_len < 1:
        raise ValueError(f"history_len must be >= 1, got {history_len}")
    return tuple(f"wrench_history.{k}.{a}" for k in range(history_len) for a in AXES)


def tcp_history_names(history_len: int = DEFAULT_HISTORY_LEN) -> tuple[str, ...]:
    """Names of the flattened TCP-position history, oldest (k = 0) first, 3 per entry (m, base frame)."""
    if history_len < 1:
        raise ValueError(f"history_len must be >= 1, got {history_len}")
    return tuple(f"tcp_history.{k}.{a}" for k in range(history_len) for a in POSITION_AXES)


def state_names(history_len: int = DEFAULT_HISTORY_LEN, tcp_history: bool = False) -> tuple[str, ...]:
    """All names of ``observation.state``: 13 proprio entries, ``6·history_len`` wrench-history entries and,
    with ``tcp_history``, ``3·history_len`` TCP-position-history entries."""
    tcp = tcp_history_names(history_len) if tcp_history else ()
    return (*PROPRIO_NAMES, *wrench_history_names(history_len), *tcp)


def has_tcp_history(names: Sequence[str]) -> bool:
    """Whether state ``names`` carry a TCP-position history (``tcp_history.*``)."""
    return any(str(n).startswith("tcp_history.") for n in names)


def _missing(pos: dict[str, int], wanted: Sequence[str], show: int) -> tuple[list[str], str]:
    """The names of ``wanted`` absent from ``pos``, and the first ``show`` of them joined for a message."""
    missing = [n for n in wanted if n not in pos]
    return missing, ", ".join(missing[:show]) + (" …" if len(missing) > show else "")


def tcp_history_indices(names: Sequence[str], history_len: int) -> np.ndarray:
    """Indices ``(3h,)`` of ``tcp_history.{k}.{x,y,z}`` in ``names`` (oldest first); ``ValueError`` names the
    missing entries and how to record them."""
    pos = {str(n): i for i, n in enumerate(names)}
    wanted = tcp_history_names(history_len)
    missing, shown = _missing(pos, wanted, 6)
    if missing:
        raise ValueError(
            f"observation.state lacks {len(missing)} of the {len(wanted)} TCP-history entries "
            f"(missing: {shown}). Record the dataset with the TCP history "
            "(ccvla-generate-demos --tcp-history, or lerobot-record --robot.tcp_history=true), "
            "or train without --policy.tcp_history."
        )
    return np.array([pos[n] for n in wanted], dtype=np.int64)


def history_len_from_names(names: Sequence[str]) -> int:
    """Infer h from state names; raises ``ValueError`` naming what is missing."""
    hist = [n for n in names if n.startswith("wrench_history.")]
    if not hist or len(hist) % 6:
        raise ValueError(
            f"observation.state names hold {len(hist)} 'wrench_history.*' entries; expected 6·h > 0 "
            f"(names like 'wrench_history.0.fx'). Record the dataset with lerobot_ccvla's schema."
        )
    return len(hist) // 6


def state_indices(names: Sequence[str], history_len: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays that pick the 13-D proprio state and the (h·6) history out of a state vector.

    Raises ``ValueError`` listing every missing name, so a user sees what their dataset lacks.
    """
    names = list(names)
    h = history_len_from_names(names) if history_len is None else history_len
    pos = {n: i for i, n in enumerate(names)}
    wanted = (*PROPRIO_NAMES, *wrench_history_names(h))
    missing, shown = _missing(pos, wanted, 8)
    if missing:
        raise ValueError(
            f"observation.state is missing {len(missing)} named entries required by CC-VLA: {shown}. "
            f"Expected the names of lerobot_ccvla.schema.state_names({h})."
        )
    proprio = np.array([pos[n] for n in PROPRIO_NAMES], dtype=np.int64)
    hist = np.array([pos[n] for n in wrench_history_names(h)], dtype=np.int64)
    return proprio, hist


CONTRACT_FILE = "meta/ccvla_rates.json"  # the rate contract, beside a dataset's meta/info.json


def rate_contract(fps: int, history_len: int, history_period_s: float) -> dict[str, float | int]:
    """The rates a dataset, a policy and an env must share: policy fps (Hz), wrench-history length h and the
    length of one history block mean (s), plus the control rate (Hz). Written to :data:`CONTRACT_FILE` of a
    dataset by the recording robot (lerobot's ``info.json`` schema has no room for it) and into the policy
    config at training."""
    return {
        "fps": int(fps),
        "history_len": int(history_len),
        "history_period_s": float(history_period_s),
        "control_hz": CONTROL_HZ,
    }


def read_rate_contract(dataset_root: str | Path) -> dict | None:
    """The rate contract stored with the dataset at ``dataset_root``, or None if it has none."""
    path = Path(dataset_root) / CONTRACT_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def write_rate_contract(dataset_root: str | Path, contract: dict) -> None:
    """Store ``contract`` with the dataset at ``dataset_root`` (atomic replace)."""
    path = Path(dataset_root) / CONTRACT_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(contract, indent=2))
    tmp.replace(path)


def contract_mismatch(expected: dict, actual: dict) -> list[str]:
    """Names of the contract entries present in both dicts that differ (floats compared to 1e-9)."""
    bad = []
    for key in ("fps", "history_len", "history_period_s"):
        a, b = expected.get(key), actual.get(key)
        if a is None or b is None:
            continue
        if abs(float(a) - float(b)) > 1e-9:
            bad.append(key)
    return bad
