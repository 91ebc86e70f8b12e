"""Input backends of ``ccvla_shared_teleop``: what an operator (or a script) commands each tick.

Every backend returns an :class:`OperatorCommand` per record-loop tick: either a normalised *twist* in [−1, 1]
(device deflection; the teleop integrates it into the operator pose x_h) or an absolute operator *pose*
(scripted operators), plus the gripper command. Device packages are optional and imported only when their
backend is selected; a missing package or device raises :class:`BackendUnavailable` naming what to install or
plug in.

* ``keyboard`` — ``pynput`` (needs a desktop session / X display). Keys (held = move at full speed):
  ``w/s`` +x/−x, ``a/d`` +y/−y, ``t/g`` up/down (z), ``u/o`` roll ±, ``i/k`` pitch ±, ``j/l`` yaw ±,
  ``c`` close the gripper, ``v`` open it, ``shift`` held = 25 % speed for fine contact work. The arrow keys,
  Esc and the letters ``n``/``r``/``q`` stay lerobot-record's own (next episode, re-record, stop).
* ``gamepad`` — ``pygame`` joystick 0 (Xbox/PS layout): left stick x/y, right stick vertical z, right stick
  horizontal yaw, LB/RB roll ∓/±, A close, B open.
* ``spacemouse`` — ``pyspacemouse`` (3Dconnexion SpaceMouse; on Linux it needs ``libhidapi`` and read access
  to the hidraw device): translation → x/y/z, tilt → roll/pitch/yaw, left button close, right button open.
* ``scripted`` — the task's scripted expert acting as the operator (headless, CI): it plans the contact
  *pose*, and as a human would it pushes the operator pose ``K_adm⁻¹ F_d`` beyond it to get the expert's
  force, and in contact leads the pose on the force-free axes by ``--teleop.operator_lead`` × the lag it sees
  (friction and the contact damping drag the compliant tool millimetres behind a sliding plan).
"""

from __future__ import annotations

import importlib
import math
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from lerobot_ccvla_sim.experts.base import Expert
    from lerobot_ccvla_sim.session import SimSession

BACKENDS = ("scripted", "keyboard", "gamepad", "spacemouse")


class BackendUnavailable(RuntimeError):
    """An input backend cannot start: a package is missing or no device is connected."""


@dataclass
class OperatorCommand:
    """One tick of operator input (base frame).

    ``twist`` (6,): normalised (vx, vy, vz, wx, wy, wz) in [−1, 1], or None; ``pos`` (3,) m and ``quat`` (4,)
    wxyz: an absolute operator pose (scripted), or None; ``gripper``: absolute width target (m) or None;
    ``gripper_rate`` in [−1, 1]: open (+) / close (−) at the teleop's gripper speed; ``wrench`` (6,): the
    contact wrench the operator demands (N, N·m; environment on tool, base frame) when the backend knows it
    (scripted: the expert's F_d), else None.
    """

    twist: np.ndarray | None = None
    pos: np.ndarray | None = None
    quat: np.ndarray | None = None
    gripper: float | None = None
    gripper_rate: float = 0.0
    wrench: np.ndarray | None = None


class InputBackend(ABC):
    """A source of :class:`OperatorCommand` s."""

    name = "base"

    def connect(self) -> None:  # noqa: B027 - optional
        """Open the device (raise :class:`BackendUnavailable` with a clear message when impossible)."""

    def disconnect(self) -> None:  # noqa: B027 - optional
        """Release the device."""

    def reset(self, session: SimSession, rng: np.random.Generator) -> None:  # noqa: B027 - optional
        """A new episode starts in ``session`` (scripted operators replan here)."""

    @abstractmethod
    def read(self, session: SimSession) -> OperatorCommand:
        """The operator's command for this tick."""


def _require(module: str, package: str, backend: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise BackendUnavailable(
            f"the {backend!r} teleop backend needs the optional package {package!r}: pip install {package} "
            f"(import failed: {e}); or use --teleop.backend=scripted"
        ) from e


def _deadzone(v: float, dz: float) -> float:
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v)


class KeyboardBackend(InputBackend):
    """pynput key listener; see the module docstring for the key map."""

    name = "keyboard"
    _AXES = {
        "w": (0, 1),
        "s": (0, -1),
        "a": (1, 1),
        "d": (1, -1),
        "t": (2, 1),
        "g": (2, -1),
        "u": (3, 1),
        "o": (3, -1),
        "i": (4, 1),
        "k": (4, -1),
        "j": (5, 1),
        "l": (5, -1),
    }

    def __init__(self) -> None:
        self._held: set[str] = set()
        self._lock = threading.Lock()
        self._listener = None

    def connect(self) -> None:
        kb = _require("pynput.keyboard", "pynput", self.name)
        self._kb = kb

        def key_name(key) -> str | None:
            if hasattr(key, "char") and key.char:
                return key.char.lower()
            return "shift" if key in (kb.Key.shift, kb.Key.shift_r) else None

        def on_press(key) -> None:
            n = key_name(key)
            if n:
                with self._lock:
                    self._held.add(n)

        def on_release(key) -> None:
            n = key_name(key)
            if n:
                with self._lock:
                    self._held.discard(n)

        try:
            self._listener = kb.Listener(on_press=on_press, on_release=on_release)
            self._listener.start()
        except Exception as e:  # pynput raises backend-specific errors without a display
            raise BackendUnavailable(
                f"pynput could not start a keyboard listener ({e}); the keyboard backend needs a desktop "
                "session "
                "(X display or macOS accessibility permission). Headless: use --teleop.backend=scripted"
            ) from e

    def disconnect(self) -> None:
        if self._listener is not None:
            self._listener.stop()
            self._listener = None

    def read(self, session: SimSession) -> OperatorCommand:
        with self._lock:
            held = set(self._held)
        tw = np.zeros(6)
        for key, (axis, sign) in self._AXES.items():
            if key in held:
                tw[axis] += sign
        if "shift" in held:
            tw *= 0.25
        rate = (1.0 if "v" in held else 0.0) - (1.0 if "c" in held else 0.0)
        return OperatorCommand(twist=tw, gripper_rate=rate)


class GamepadBackend(InputBackend):
    """pygame joystick; see the module docstring for the mapping."""

    name = "gamepad"

    def __init__(self, index: int = 0, deadzone: float = 0.1) -> None:
        self.index, self.deadzone = index, deadzone
        self._js = None

    def connect(self) -> None:
        pg = _require("pygame", "pygame", self.name)
        pg.init()
        pg.joystick.init()
        n = pg.joystick.get_count()
        if n <= self.index:
            raise BackendUnavailable(
                f"no gamepad at index {self.index}: pygame sees {n} joystick(s). Plug in a gamepad "
                "(or pick --teleop.gamepad_index), or use --teleop.backend=scripted"
            )
        self._pg = pg
        self._js = pg.joystick.Joystick(self.index)
        self._js.init()

    def disconnect(self) -> None:
        if self._js is not None:
            self._js.quit()
            self._js = None

    def read(self, session: SimSession) -> OperatorCommand:
        self._pg.event.pump()
        js, dz = self._js, self.deadzone

        def ax(i: int) -> float:
            return _deadzone(float(js.get_axis(i)), dz) if i < js.get_numaxes() else 0.0

        def btn(i: int) -> float:
            return float(js.get_button(i)) if i < js.get_numbuttons() else 0.0

        tw = np.array([-ax(1), -ax(0), -ax(4), btn(5) - btn(4), 0.0, -ax(3)])
        return OperatorCommand(twist=tw, gripper_rate=btn(1) - btn(0))


class SpaceMouseBackend(InputBackend):
    """pyspacemouse 6-DoF device; see the module docstring for the mapping."""

    name = "spacemouse"

    def __init__(self, deadzone: float = 0.05) -> None:
        self.deadzone = deadzone
        self._dev = None

    def connect(self) -> None:
        sm = _require("pyspacemouse", "pyspacemouse", self.name)
        try:
            ok = sm.open()
        except Exception as e:  # hidapi missing, permission denied, ...
            raise BackendUnavailable(
                f"pyspacemouse could not open a 3D mouse ({e}); check libhidapi, permissions"
            ) from e
        if not ok:
            raise BackendUnavailable(
                "no 3D mouse (SpaceMouse) found by pyspacemouse: plug one in and give your user read access "
                "to "
                "its "
                "hidraw device, or use --teleop.backend=scripted"
            )
        self._sm, self._dev = sm, ok

    def disconnect(self) -> None:
        if self._dev is not None:
            try:
                self._sm.close()
            finally:
                self._dev = None

    def read(self, session: SimSession) -> OperatorCommand:
        st = self._sm.read()
        dz = self.deadzone
        tw = np.array([_deadzone(float(v), dz) for v in (st.y, -st.x, st.z, -st.roll, st.pitch, -st.yaw)])
        buttons = list(getattr(st, "buttons", []) or [])
        close = float(buttons[0]) if len(buttons) > 0 else 0.0
        opn = float(buttons[1]) if len(buttons) > 1 else 0.0
        return OperatorCommand(twist=tw, gripper_rate=opn - close)


def make_expert(task_id: str, name: str | None = None) -> Expert:
    """The scripted expert of a task (``name``: an explicit ``module:Class`` overrides the family default)."""
    from lerobot_ccvla_sim import experts

    try:
        if name:
            return experts.expert_class(name)()
        return experts.make_expert(task_id)
    except (ImportError, AttributeError, KeyError, ValueError) as e:
        raise BackendUnavailable(
            f"no scripted expert available for task {task_id!r} ({e}); pass --teleop.expert=module:Class "
            f"(families: {sorted(experts.EXPERT_CLASSES)})"
        ) from e


LEAD_CONTACT_N = 3.0  # N, measured contact force above which the scripted operator corrects the tool's drag
LEAD_MAX = 0.01  # m, largest per-axis drag correction of the scripted operator
LEAD_FREE_AXIS_N = 1.0  # N, |F_d,i| below which an axis carries no operator push (K_adm⁻¹ F_d) and may lead


class ScriptedBackend(InputBackend):
    """The task's scripted expert as the operator. Its targets (pose, gripper, desired wrench F_d) become the
    operator pose ``x_h = x_target − K_adm⁻¹ F_d`` (a human presses the device further until the force shows),
    so the recorded forces come from the compensated contact, not from a feed-forward the operator cannot
    give."""

    name = "scripted"

    def __init__(
        self,
        k_adm: float,
        expert: Expert | None = None,
        expert_name: str | None = None,
        compensated: bool = True,
        lead_gain: float = 0.0,
    ) -> None:
        self.k_adm = float(k_adm)
        self.expert = expert
        self.expert_name = expert_name
        self.compensated = compensated
        self.lead_gain = float(lead_gain)

    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        if self.expert is None:
            self.expert = make_expert(session.task.info.task_id, self.expert_name)
        self.expert.reset(session, rng)

    @property
    def done(self) -> bool:
        return bool(self.expert is not None and self.expert.done)

    def read(self, session: SimSession) -> OperatorCommand:
        from lerobot_ccvla.control.rotations import action_rotvec_to_quat
        from lerobot_ccvla.control.shared_teleop import operator_pose_for_wrench

        a = np.asarray(self.expert.act(session), dtype=float)
        pos = operator_pose_for_wrench(a[:3], a[7:13], self.k_adm) if self.compensated else a[:3]
        if self.compensated and self.lead_gain > 0:
            pos = pos + self._drag_lead(session, a[:3], a[7:10])
        return OperatorCommand(
            pos=pos, quat=action_rotvec_to_quat(a[3:6]), gripper=float(a[6]), wrench=a[7:13].copy()
        )

    def _drag_lead(self, session: SimSession, target: np.ndarray, force_d: np.ndarray) -> np.ndarray:
        """What a watching operator adds to the device pose in contact: ``lead_gain`` × the tool's lag behind
        the expert's target (m, base frame), on the axes that carry no force demand (|F_d,i| <
        ``LEAD_FREE_AXIS_N``; elsewhere ``K_adm⁻¹ F_d`` is the operator's push), while the measured contact
        force exceeds ``LEAD_CONTACT_N``; each axis clipped to ``LEAD_MAX`` m. Friction and the contact
        damping drag the compliant tool behind a sliding target by millimetres (a 2.7 N friction on
        K_adm = 1000 N/m alone: 2.7 mm), more than a peg's clearance; a human sees it and pushes further.
        Zero in free motion."""
        if float(np.linalg.norm(session.current_wrench()[:3])) <= LEAD_CONTACT_N:
            return np.zeros(3)
        lag = np.asarray(target, dtype=float) - session.sim.tcp_pose()[0]
        lead = np.clip(self.lead_gain * lag, -LEAD_MAX, LEAD_MAX)
        return np.where(np.abs(np.asarray(force_d, dtype=float)) < LEAD_FREE_AXIS_N, lead, 0.0)


def make_backend(
    name: str,
    *,
    k_adm: float,
    compensated: bool = True,
    expert: str | None = None,
    lead_gain: float = 0.0,
    gamepad_index: int = 0,
    deadzone: float = 0.1,
) -> InputBackend:
    """Build a backend by name (``BACKENDS``); device packages are imported on ``connect()``."""
    if name == "scripted":
        return ScriptedBackend(k_adm, expert_name=expert, compensated=compensated, lead_gain=lead_gain)
    if name == "keyboard":
        return KeyboardBackend()
    if name == "gamepad":
        return GamepadBackend(gamepad_index, deadzone)
    if name == "spacemouse":
        return SpaceMouseBackend(deadzone)
    raise ValueError(f"unknown teleop backend {name!r}; choose one of {BACKENDS}")
