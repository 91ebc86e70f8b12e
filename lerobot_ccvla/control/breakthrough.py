"""Breakthrough detection: a pushing contact that suddenly gives way (plain Python, no MuJoCo, no numpy).

Why. When a surface the tool presses on yields at once (a button's latch snapping through, a seal or a foil
tearing, a part slipping off its seat), the admittance keeps driving the reference along the force demand, and
the pose targets that pressed the contact now pull the tool into the gap: within the 1 mm overtravel of an
e-stop the tool reaches the stiff catch behind the latch at several cm/s, and the impact trips the
protective stop (PB, a policy trained with ``--policy.height_augment_m``: 21 of its 32 latched episodes, 18
of them within 0.3 s of the latch). A planner running at 10 Hz cannot react in time; the 500 Hz loop can.

What. :class:`BreakthroughDetector` watches the filtered contact force ``F`` (environment on tool, base
frame) and the reference velocity ``v``. It fires when ``|F|`` has fallen more than ``drop_n`` below its
largest value over the last ``window_s`` while the reference moves *into* that contact, against the direction
``n`` of the force at that maximum, faster than ``min_speed``: ``v · n < −min_speed``. A planned release
(``F_d`` lowered: the spring then moves the tool away, ``v · n > 0``) and a lift-off (moving away) do not
fire, nor does a slow force decay. :class:`~lerobot_ccvla.control.vgacc.VGACC` (``breakthrough_drop_n``) then
holds its reference where it is, with the feed-forward and the force integral reset, until the next chunk
arrives: the planner decides what comes after the breakthrough, on an observation that shows it.
"""

from __future__ import annotations

import math
from collections import deque


class BreakthroughDetector:
    """Fires on a sudden loss of a pushing contact (module docstring). ``dt`` (s) is the update period."""

    def __init__(self, dt: float, drop_n: float, window_s: float = 0.05, min_speed: float = 0.005) -> None:
        for name, v in (("dt", dt), ("drop_n", drop_n), ("window_s", window_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BreakthroughDetector: {name}={v!r} must be > 0")
        if not (math.isfinite(min_speed) and min_speed >= 0):
            raise ValueError(f"BreakthroughDetector: min_speed={min_speed!r} must be >= 0 (m/s)")
        self.drop_n = float(drop_n)
        self.min_speed = float(min_speed)
        self._window = max(1, round(window_s / dt))
        self._peaks: deque[tuple[int, float, float, float, float]] = deque()  # (tick, |F|, Fx, Fy, Fz)
        self._n = 0

    def reset(self) -> None:
        """Forget the force window (after a hold, a stop or a controller reset)."""
        self._peaks.clear()

    def update(self, f, v) -> float | None:
        """One tick: ``f`` the filtered force (3, N), ``v`` the reference velocity (3, m/s). Returns the drop
        (N, > ``drop_n``) when a breakthrough fires this tick, else None. Non-finite forces are ignored."""
        f0, f1, f2 = f[0], f[1], f[2]
        mag = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        n = self._n
        self._n = n + 1
        if not math.isfinite(mag):
            return None
        peaks = self._peaks
        while peaks and peaks[0][0] <= n - self._window:
            peaks.popleft()
        while peaks and peaks[-1][1] <= mag:  # monotonic deque: the front is the window's maximum
            peaks.pop()
        peaks.append((n, mag, f0, f1, f2))
        _, pmag, p0, p1, p2 = peaks[0]
        drop = pmag - mag
        if drop <= self.drop_n:
            return None
        into = (v[0] * p0 + v[1] * p1 + v[2] * p2) / pmag  # speed along the force at the peak (m/s)
        if into >= -self.min_speed:
            return None
        return drop
