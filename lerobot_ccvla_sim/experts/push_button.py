"""Scripted PB expert: approach the e-stop, press with feed-forward force until the click, pull back.

The expert acts only through 13-D actions (pose target + gripper + desired wrench F_d) executed by VG-ACC;
it reads the privileged button pose to aim, and the *measured* wrench to decide when the button clicked.

Phases (one action per policy step, 1/fps s):

1. ``approach``: min-jerk from the start pose to a hover point 2–4 cm above the cap (pad tips above the cap
   top), with an operator-like lateral aim error (≤ ``AIM_NOISE`` = 3 mm in each axis), a random speed and a
   small random tilt; the gripper closes on the way (closed fingers make a 22 × 16 mm pressing face).
2. ``descend``: min-jerk straight down to 2 mm above contact, at 1.5–3 cm/s, no feed-forward force.
3. ``press``: *seat* for ``T_SEAT`` (1.2 s): the pose target goes to 1 mm below the contact height and the
   action's wrench ramps fz to ``F_SEAT`` = 12 N (``fz > 0`` = the button pushes up on the tool), so the
   force-demanded z axis of the "variable" mode softens to K_min = 400 N/m before the target moves on; then
   *push*: the pose target moves to ``PRESS_BELOW_LATCH`` (1.5 mm) below the *nominal* latch depth and fz
   ramps at 6–10 N/s (operator-like; ``press_rate`` fixes it) until the click, at most to ``F_MAX`` = 45 N
   (``press_force`` overrides the ceiling): the press is force-driven, so a latch the cameras cannot see (the
   hidden variation: 3–9.5 mm, 15–35 N) clicks whenever the ramp reaches it. The feed-forward is required:
   with F_d = 0 the demanded axis would not soften, and at K_min the spring term K·Δx (≈2.6 N) could never
   reach the ≈23 N latch force.
   Click detection (armed once the commanded fz ≥ ``ARM_FORCE`` = 16 N): with ``M`` the running maximum of
   the measured fz (the newest block mean of the session's wrench history and its filtered current wrench,
   read once per policy step), the click is the first step at which the newest block mean falls
   ``DROP_BLOCK`` (2 N) below ``M`` or the filtered fz falls ``DROP_NOW`` (5 N) below ``M``: at the latch the
   spring force collapses from ≈23 N to ≈2–4 N for ≈40 ms while the cap travels to its hard stop, and the
   slow ramp keeps the force after the hard stop (≈F_d) from masking that dip in the 0.1 s block mean.
   Before the latch the measured force only rises (worst pre-latch dip below ``M`` over 120 seeded episodes:
   0.8 N). A latch near the end of the stroke (the hidden variation's stiff catch 1 mm behind it) can
   give only a ≈20 ms dip, so the click also counts when the press *stops yielding*: over the last two
   policy steps the block-mean force rose ≥ ``YIELD_MIN_DF`` (1 N) while the TCP sank less than
   ΔF / ``YIELD_STIFFNESS`` (20 N/mm; the unlatched springs yield at ≤ 9 N/mm, the catch through the pads and
   servo at ≈ 40 N/mm). Without a click for ``PRESS_TIMEOUT`` (8 s) the expert withdraws anyway.
4. ``release``: F_d drops to 0 and the pose target is the measured pose for 0.2–0.4 s (operator's dwell).
5. ``withdraw``: min-jerk up to 5–7 cm above the cap (> the task's 3 cm success clearance); then hold.

:attr:`PushButtonExpert.click_step` (1-based policy step at which the click was detected, or ``None``),
:attr:`PushButtonExpert.click_kind` (``"drop"`` or ``"bottom"``), :attr:`PushButtonExpert.click_depth` (m,
TCP below the cap-contact height then), :attr:`PushButtonExpert.press_start_step`,
:attr:`PushButtonExpert.timed_out` and :attr:`PushButtonExpert.press_log` (per press step: step, newest block
mean fz, filtered fz, previous and new commanded fz, N) report how the press went.

Taking over mid-episode (:attr:`PushButtonExpert.takes_over`): :meth:`~PushButtonExpert.reset` starts from
wherever the arm is, as an operator who takes the device from a policy would (HG-DAgger-style recovery data,
:mod:`lerobot_ccvla_sim.takeover`). At an episode's start this is the approach above. Otherwise: a latched
button → ``release`` then ``withdraw``; the tool loaded on the cap (measured fz ≥ ``TAKEOVER_CONTACT_N``,
within ``TAKEOVER_ON_CAP_XY`` of the cap's axis) → ``press`` at the present load (the push ramp resumes from
the measured fz, the pose target at the present x, y); above the cap, at most ``TAKEOVER_HOVER_MAX`` above
the contact height → ``descend`` from the present height. :attr:`PushButtonExpert.entry` names which.
"""

from __future__ import annotations

import numpy as np

from lerobot_ccvla.control.rotations import action_rotvec_to_quat, slerp
from lerobot_ccvla_sim.experts.base import Expert
from lerobot_ccvla_sim.session import SimSession, action_from_pose

AIM_NOISE = 0.003  # m, max lateral aim error per axis
PRESS_BELOW_LATCH = 0.0015  # m, pose target below the latch depth
ARM_FORCE = 16.0  # N, commanded fz above which click detection is armed
F_MAX = 45.0  # N, the push ramp's ceiling (above the strongest hidden latch, below the 75 N stop)
YIELD_STIFFNESS = 20_000.0  # N/m: a press that stiffens beyond this has bottomed out (the click happened)
YIELD_MIN_DF = 1.0  # N, least force rise over the stiffness window for the bottom-out test
F_SEAT = 12.0  # N, feed-forward while seating on the cap
T_SEAT = 1.2  # s, seating time before the push ramp (the demanded axis reaches K_min first)
DROP_BLOCK = 2.0  # N, block-mean drop below the running max that counts as the click
DROP_NOW = 5.0  # N, filtered-wrench drop below the running max that counts as the click
PRESS_TIMEOUT = 8.0  # s in the press phase before withdrawing without a click
TAKEOVER_CONTACT_N = 1.0  # N, measured fz above which a takeover on the cap resumes the press
TAKEOVER_HOVER_MAX = 0.04  # m above the contact height: the highest hover point, below it a takeover descends
TAKEOVER_ON_CAP_XY = 0.006  # m, TCP distance from the cap's axis (x, y) that counts as on / above the cap


def _minjerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class PushButtonExpert(Expert):
    """Operator-like e-stop press; see the module docstring. ``noise=False`` gives the nominal operator."""

    takes_over = True  # reset() continues from any state of the arm and the button (see the module docstring)
    seat_below = 0.001  # m, the seat's pose target below the touch height
    seat_time = 0.3  # s, the seat's min-jerk move from 2 mm above the touch to that target

    def __init__(
        self, noise: bool = True, press_force: float | None = None, press_rate: float | None = None
    ) -> None:
        if press_rate is not None and not press_rate > 0:
            raise ValueError(f"press_rate must be > 0 N/s (None: operator-like 6-10 N/s), got {press_rate}")
        self.noise = noise
        self.press_force = press_force
        self.press_rate = press_rate
        self.phase = "approach"
        self.click_step: int | None = None
        self.timed_out = False

    # ------------------------------------------------------------------ planning
    def reset(self, session: SimSession, rng: np.random.Generator) -> None:
        p = session.task.privileged_state()
        n = 1.0 if self.noise else 0.0
        self._dt = 1.0 / session.config.fps
        self._step = 0
        self.phase = "approach"
        self.click_step = None
        self.timed_out = False
        self._t_phase = 0.0
        self._fmax = -np.inf
        self._armed = False
        xy = p["housing_pos"][:2] + n * rng.uniform(-AIM_NOISE, AIM_NOISE, 2)
        self._z_touch = p["cap_top_z"] + p["pad_tip"]  # TCP height where the pad tips touch the cap
        z_hover = self._z_touch + 0.02 + n * rng.uniform(0.0, 0.02)
        self._z_pre = self._z_touch + 0.002
        self._z_up = p["cap_top_z"] + 0.05 + n * rng.uniform(0.0, 0.02)
        self._quat = action_rotvec_to_quat(n * rng.normal(0.0, 0.01, 3))
        self._z_press = self._z_touch - p["latch_depth"] - PRESS_BELOW_LATCH  # the nominal latch depth
        self._force = self.press_force if self.press_force is not None else F_MAX
        # N/s, push ramp; drawn even when press_rate fixes it, so the later draws (the scene) stay the same
        self._rate = 8.0 * (1.0 + n * rng.uniform(-0.25, 0.25))
        if self.press_rate is not None:
            self._rate = float(self.press_rate)
        self._fd_prev = 0.0
        self._yield_hist: list[tuple[float, float]] = []  # (block-mean fz N, TCP z m) per armed press step
        self.press_log: list[tuple] = []
        self.press_start_step: int | None = None
        self.click_depth = float("nan")  # m, TCP below the contact height when the click was detected
        self.click_kind = ""  # "drop" (the force fell) or "bottom" (the press stopped yielding)
        self._dwell = 0.3 + n * rng.uniform(-0.1, 0.1)
        speed = 0.10 * (1.0 + n * rng.uniform(-0.3, 0.3))  # m/s, approach
        v_desc = 0.02 * (1.0 + n * rng.uniform(-0.25, 0.5))  # m/s, final descent
        pos0, quat0 = session.sim.tcp_pose()
        self._p0, self._q0 = pos0, quat0
        self._hover = np.array([xy[0], xy[1], z_hover])
        self._T_app = max(1.0, float(np.linalg.norm(self._hover - pos0)) / speed)
        self._T_desc = max(0.3, (z_hover - self._z_pre) / v_desc)
        self._v_desc = v_desc
        self._grip0 = session.sim.gripper_width()
        self.entry = self._enter_at_state(session, pos0)

    def _enter_at_state(self, session: SimSession, pos: np.ndarray) -> str:
        """Pick the first phase from the arm's and the button's present state; returns its name."""
        if getattr(session.task, "latched", False):  # the click already happened: let go and withdraw
            self.click_step, self.click_kind = 0, "before_takeover"
            self._release(session)
            return "release"
        cap_xy = session.task.privileged_state()["housing_pos"][:2]
        if float(np.linalg.norm(pos[:2] - cap_xy)) > TAKEOVER_ON_CAP_XY:
            return "approach"
        fz = float(session.current_wrench()[2])
        below_hover = pos[2] < self._z_touch + TAKEOVER_HOVER_MAX
        if fz >= TAKEOVER_CONTACT_N or below_hover:
            self._hover[:2] = pos[:2]  # on / above the cap: carry on from here, not from a fresh aim point
        if fz >= TAKEOVER_CONTACT_N:  # loaded on the cap: keep pressing from the present force
            f0 = min(max(fz, F_SEAT), self._force)
            self.phase, self._t_phase = "press", self._press_time_at(f0)
            self._fd_prev = f0
            return "press"
        if below_hover:  # above the cap, no higher than a hover point: straight down from here
            self._hover = np.array([self._hover[0], self._hover[1], max(float(pos[2]), self._z_pre)])
            self._T_desc = max(0.3, (self._hover[2] - self._z_pre) / self._v_desc)
            self.phase, self._t_phase = "descend", 0.0
            return "descend"
        return "approach"

    @property
    def done(self) -> bool:
        return self.phase == "done"

    # ------------------------------------------------------------------ acting
    def _action(self, pos: np.ndarray, quat: np.ndarray, fz: float = 0.0) -> np.ndarray:
        grip = self._grip if self.phase == "approach" else 0.0
        return action_from_pose(pos, quat, grip, np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0]))

    def _next_phase(self, name: str) -> None:
        self.phase = name
        self._t_phase = 0.0

    def act(self, session: SimSession) -> np.ndarray:
        self._step += 1
        self._t_phase += self._dt
        t = self._t_phase
        if self.phase == "approach":
            s = _minjerk(t / self._T_app)
            self._grip = self._grip0 * max(0.0, 1.0 - t / 0.6)
            a = self._action(self._p0 + s * (self._hover - self._p0), slerp(self._q0, self._quat, s))
            if t >= self._T_app:
                self._next_phase("descend")
            return a
        if self.phase == "descend":
            s = _minjerk(t / self._T_desc)
            pos = self._hover.copy()
            pos[2] = self._hover[2] + s * (self._z_pre - self._hover[2])
            if t >= self._T_desc:
                self._next_phase("press")
            return self._action(pos, self._quat)
        if self.phase == "press":
            return self._press(session, t)
        if self.phase == "release":
            if t >= self._dwell:
                self._up_from = session.sim.tcp_pose()[0]
                self._next_phase("withdraw")
            return self._action(self._hold_pos, self._quat)
        if self.phase == "withdraw":
            T = 1.0
            s = _minjerk(t / T)
            goal = np.array([self._hover[0], self._hover[1], self._z_up])
            if t >= T:
                self.phase = "done"
            return self._action(self._up_from + s * (goal - self._up_from), self._quat)
        return self._action(np.array([self._hover[0], self._hover[1], self._z_up]), self._quat)

    def _clicked(self, session: SimSession) -> str:
        """Click test on what was measured during the previous action: "drop", "bottom" or ""."""
        block = float(session.wrench_history()[-1, 2])
        now = float(session.current_wrench()[2])
        if block <= self._fmax - DROP_BLOCK or now <= self._fmax - DROP_NOW:
            return "drop"
        self._fmax = max(self._fmax, block, now)
        h = self._yield_hist
        h.append((block, float(session.sim.tcp_pose()[0][2])))
        if len(h) >= 3:
            df = h[-1][0] - h[-3][0]
            dz = h[-3][1] - h[-1][1]
            if df >= YIELD_MIN_DF and dz * YIELD_STIFFNESS <= df:
                return "bottom"
        return ""

    def _press(self, session: SimSession, t: float) -> np.ndarray:
        # Decide on what was measured during the previous action before commanding the next one.
        if self.press_start_step is None:
            self.press_start_step = self._step
        if self._armed:
            kind = self._clicked(session)
            if kind:
                self.click_step = self._step
                self.click_kind = kind
                self.click_depth = self._z_touch - float(session.sim.tcp_pose()[0][2])
                return self._release(session)
        if t > PRESS_TIMEOUT:
            self.timed_out = True
            return self._release(session)
        pos = self._hover.copy()
        z_seat = self._z_touch - self.seat_below
        if t <= T_SEAT:  # seat: touch the cap and load it lightly while the demanded axis softens
            pos[2] = self._z_pre + _minjerk(t / self.seat_time) * (z_seat - self._z_pre)
        else:  # push: target below the latch depth
            tp = t - T_SEAT
            pos[2] = z_seat + _minjerk(tp / 0.5) * (self._z_press - z_seat)
        fz = self._press_force_at(t)
        if fz >= ARM_FORCE and not self._armed:
            self._armed = True
        self.press_log.append(
            (
                self._step,
                float(session.wrench_history()[-1, 2]),
                float(session.current_wrench()[2]),
                self._fd_prev,
                fz,
            )
        )
        self._fd_prev = fz
        return self._action(pos, self._quat, fz)

    def _press_force_at(self, t: float) -> float:
        """Commanded fz (N) ``t`` s into the press: the seat's ``F_SEAT`` within 0.4 s, then after ``T_SEAT``
        the slow operator-like ramp toward the ceiling."""
        if t <= T_SEAT:
            return F_SEAT * min(1.0, t / 0.4)
        return min(self._force, F_SEAT + self._rate * (t - T_SEAT))

    def _press_time_at(self, f0: float) -> float:
        """The press time (s) at which :meth:`_press_force_at` reaches ``f0`` ≥ ``F_SEAT`` (a takeover on a
        loaded cap resumes the ramp there)."""
        return T_SEAT + (f0 - F_SEAT) / self._rate

    def _release(self, session: SimSession) -> np.ndarray:
        self._next_phase("release")
        self._hold_pos = session.sim.tcp_pose()[0]
        return self._action(self._hold_pos, self._quat)


FIRM_PRESS_RATE = 60.0  # N/s, FirmPushButtonExpert's push ramp: from F_SEAT to its ceiling in ≈ 0.5 s
FIRM_PRESS_FORCE = 40.0  # N, its ceiling: above the strongest hidden latch (35 N), below the 75 N stop


class FirmPushButtonExpert(PushButtonExpert):
    """A firm press: the push ramps at ``FIRM_PRESS_RATE`` (60 N/s) to ``FIRM_PRESS_FORCE`` (40 N) and holds
    it until the click, instead of the operator's slow 6–10 N/s ramp to 45 N.

    Why (a demonstration a learned policy might imitate): the recorded force label is the compensated
    contact force, which under the slow ramp is the force measured now plus 0.6–1 N per frame, a smaller
    increment than a tiny policy's error on it, so a policy that predicts "about the force I feel" stalls
    below the latch. Here the labels climb ≈ 6 N per frame to the latch, whatever the hidden latch force
    (15–35 N), and the click still comes from the measured force (the drop or bottom-out tests of
    :class:`PushButtonExpert`). Approach,
    descent, seat, release and withdraw are unchanged, as are the scenes (every random draw is the same).
    Measured (stop 30, README): CC-VLA trained on 50 of its demonstrations reaches 6 % on PB-base validation
    against 22–32 % with the default operator's, so the recipe keeps the default.
    Select it with ``--teleop.expert=lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert``
    (lerobot-record) or ``ccvla-generate-demos --expert`` (the same string).
    """

    def __init__(self, noise: bool = True) -> None:
        super().__init__(noise=noise, press_force=FIRM_PRESS_FORCE, press_rate=FIRM_PRESS_RATE)


class RampPushButtonExpert(PushButtonExpert):
    """One continuous force ramp from the touch: the commanded fz rises at the operator's push rate (6–10 N/s)
    from 0 at the start of the seat to the ceiling, instead of a step to ``F_SEAT`` (12 N within 0.4 s), a
    plateau until ``T_SEAT`` and then the ramp. Poses, click tests, release, withdraw and scenes are the
    default operator's (every random draw is the same).

    Why (stop 33, a trained CC-VLA's own training frames, deterministic chunks): at the frame before the
    touch the demonstrated next five ``wrench.fz`` labels average 10.4 N and the policy predicts 1.1 N; at the
    touch (1.6 N measured) 10.4 against 3.8 N. The seat's step is an event whose timing a chunk cannot place,
    so the policy averages it away, lands pose-driven with no force demand on a stiff axis, and the impact's
    rise and fall read like a click (probe traces: the tool lifts 1–2 cm and comes down again). During the
    push, where the label is the measured force plus < 1 N per frame, the same policy is within 4 N. With
    this operator every press frame is of that kind, from the touch on.
    Select it with ``--teleop.expert=lerobot_ccvla_sim.experts.push_button:RampPushButtonExpert``
    (lerobot-record) or ``ccvla-generate-demos --expert`` (the same string).
    """

    seat_below = 0.0  # the seat ends at the touch height: the force, not the pose, loads the cap
    seat_time = 0.5

    def _press_force_at(self, t: float) -> float:
        return min(self._force, self._rate * t)

    def _press_time_at(self, f0: float) -> float:
        return f0 / self._rate
