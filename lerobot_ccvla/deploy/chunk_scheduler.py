"""The slow–fast glue: which action to send at each control step from chunks that arrive asynchronously.

The VLA infers a chunk in a few hundred milliseconds while the robot takes one action every 1/fps s and
VG-ACC runs at 500 Hz underneath. :class:`ChunkScheduler` decides, per control step ``s`` (an integer, the
step at which an observation was taken or an action is sent):

* **when to ask** for the next chunk (:meth:`should_request`): as soon as the current plan has at most
  ``latency + request_margin_steps`` steps left before its replanning point, ``latency`` being the measured
  per-chunk latency (an exponential average, in steps). The replanning point is ``replan_steps`` actions
  after the chunk's observation (the policy's ``n_action_steps``, the rate ``lerobot-eval`` replans at) or the
  chunk's end; the actions after it stay planned, a buffer against a late answer. With one request in flight
  at a time the plan never runs dry as long as a chunk lasts at least twice the latency (a request can only
  leave once the previous chunk is in);
* **what to send** (:meth:`action`): a chunk computed from the observation of step ``s_obs`` holds the actions
  for steps ``s_obs, s_obs + 1, …``; when it arrives at step ``s_arr`` its stale head (steps before
  ``s_arr``) is dropped and its first ``blend_steps`` actions are cross-faded with the previous plan, so a new
  chunk never makes the target jump;
* **what to do when starved** (no plan for this step: the policy is slow, stalled or dead): hold the last
  action's pose and gripper while its feed-forward wrench ramps linearly to zero over ``hold_ramp_s``;
  counted in :attr:`starved_steps`.

Plain numpy, no robot and no policy: the rollout command and a real robot's loop both drive it. Actions are
the 13-D ``schema.ACTION_NAMES`` vectors (pose, gripper, wrench, base frame, SI units).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_ccvla import schema

__all__ = ["ChunkScheduler", "SchedulerConfig", "SchedulerStats"]


@dataclass
class SchedulerConfig:
    """Timing of :class:`ChunkScheduler` (steps are control steps of 1/fps s)."""

    fps: float  # control steps per second (= the dataset's fps)
    blend_steps: int = 3  # actions over which a new chunk is cross-faded into the current plan
    request_margin_steps: int = 1  # ask this many steps earlier than the latency estimate says
    latency_init_s: float = 0.5  # latency estimate before the first chunk has arrived (s)
    latency_ema: float = 0.3  # weight of a new latency measurement in the estimate
    hold_ramp_s: float = 0.5  # starved: the feed-forward wrench ramps to zero over this (s)
    replan_steps: int | None = None  # replan this many actions after a chunk's observation (None: its end)

    def __post_init__(self) -> None:
        bad = []
        if self.replan_steps is not None and self.replan_steps < 1:
            bad.append(f"replan_steps={self.replan_steps} must be >= 1 (or None: replan at a chunk's end)")
        if not (self.fps > 0 and np.isfinite(self.fps)):
            bad.append(f"fps={self.fps} must be > 0")
        if self.blend_steps < 0 or self.request_margin_steps < 0:
            bad.append(
                f"blend_steps={self.blend_steps}, request_margin_steps={self.request_margin_steps} >= 0"
            )
        if not (self.latency_init_s >= 0 and 0 < self.latency_ema <= 1 and self.hold_ramp_s > 0):
            bad.append(
                "need latency_init_s >= 0, 0 < latency_ema <= 1, hold_ramp_s > 0; got "
                f"{self.latency_init_s}, {self.latency_ema}, {self.hold_ramp_s}"
            )
        if bad:
            raise ValueError("SchedulerConfig: " + "; ".join(bad))


@dataclass
class SchedulerStats:
    """What happened so far: chunks accepted, per-chunk latency (s), starved steps, blends."""

    chunks: int = 0
    latencies_s: list[float] = field(default_factory=list)
    starved_steps: int = 0
    stale_actions_dropped: int = 0


class ChunkScheduler:
    """Per-step action selection from asynchronous chunks; see the module docstring."""

    def __init__(self, config: SchedulerConfig) -> None:
        self.config = config
        self.reset(None)

    def reset(self, hold_action: np.ndarray | None) -> None:
        """Start an episode: no plan; ``hold_action`` (13,) is what a starved first step holds (None: the
        first step must come from a chunk)."""
        self._plan: np.ndarray | None = None  # (n, 13) actions for steps _start, _start + 1, …
        self._start = 0
        self._replan_at: int | None = None  # step from which the current plan should be replaced
        self._last = None if hold_action is None else self._check_action(hold_action)
        self._starved_since: int | None = None
        self._hold_wrench = None if self._last is None else self._last[schema.WRENCH_SLICE].copy()
        self._in_flight: int | None = None  # observation step of the request in flight
        self.latency_steps = self.config.latency_init_s * self.config.fps
        self.stats = SchedulerStats()

    # ---- requests ------------------------------------------------------------------------------
    def remaining(self, step: int) -> int:
        """Planned actions left from ``step`` on (this step's included)."""
        if self._plan is None:
            return 0
        return max(0, self._start + len(self._plan) - step)

    def should_request(self, step: int) -> bool:
        """True when a chunk should be requested now, from the observation of ``step``."""
        if self._in_flight is not None:
            return False
        left = self.remaining(step)
        if self._replan_at is not None:
            left = min(left, max(0, self._replan_at - step))
        return left <= self.latency_steps + self.config.request_margin_steps

    def on_request(self, step: int) -> None:
        """A request was sent with the observation of ``step``."""
        self._in_flight = int(step)

    def on_failure(self) -> None:
        """The request in flight failed (error reply, dead worker): the next step may ask again."""
        self._in_flight = None

    def on_chunk(self, chunk: np.ndarray, obs_step: int, arrival_step: int, latency_s: float) -> None:
        """Accept ``chunk`` ``(T, 13)`` computed from the observation of ``obs_step``, arriving before the
        action of ``arrival_step`` is chosen; ``latency_s`` is its measured latency."""
        chunk = np.asarray(chunk, dtype=float)
        if chunk.ndim != 2 or chunk.shape[1] != schema.ACTION_DIM or len(chunk) == 0:
            raise ValueError(f"a chunk must have shape (T >= 1, {schema.ACTION_DIM}), got {chunk.shape}")
        if not np.all(np.isfinite(chunk)):
            raise ValueError("the chunk has NaN/Inf actions; it was not accepted")
        if arrival_step < obs_step:
            raise ValueError(f"arrival_step={arrival_step} is before obs_step={obs_step}")
        cfg = self.config
        self._in_flight = None
        self.stats.chunks += 1
        self.stats.latencies_s.append(float(latency_s))
        self.latency_steps += cfg.latency_ema * (float(latency_s) * cfg.fps - self.latency_steps)
        skip = arrival_step - obs_step
        self.stats.stale_actions_dropped += min(skip, len(chunk))
        new = chunk[skip:]
        if len(new) == 0:  # every action already stale: keep the current plan
            return
        old = self._plan
        blended = new.copy()
        for j in range(min(cfg.blend_steps, len(new))):
            step = arrival_step + j
            prev = self._planned(step) if old is not None else None
            if prev is None:
                prev = self._last
            if prev is None:
                break
            w = (j + 1) / (cfg.blend_steps + 1)
            blended[j] = (1.0 - w) * prev + w * new[j]
        self._plan, self._start = blended, int(arrival_step)
        if cfg.replan_steps is not None:
            self._replan_at = int(obs_step) + cfg.replan_steps

    # ---- actions -------------------------------------------------------------------------------
    def _planned(self, step: int) -> np.ndarray | None:
        if self._plan is None:
            return None
        k = step - self._start
        return self._plan[k] if 0 <= k < len(self._plan) else None

    def action(self, step: int) -> tuple[np.ndarray | None, bool]:
        """The action for ``step`` and whether the step is starved (held with the wrench ramping to 0).

        Returns ``(None, True)`` only when nothing was ever planned and no hold action was given."""
        a = self._planned(step)
        if a is not None:
            self._starved_since = None
            self._last = a.copy()
            self._hold_wrench = a[schema.WRENCH_SLICE].copy()
            return a.copy(), False
        self.stats.starved_steps += 1
        if self._last is None:
            return None, True
        if self._starved_since is None:
            self._starved_since = step
        elapsed = (step - self._starved_since + 1) / self.config.fps
        hold = self._last.copy()
        hold[schema.WRENCH_SLICE] = self._hold_wrench * max(0.0, 1.0 - elapsed / self.config.hold_ramp_s)
        self._last = hold
        return hold.copy(), True

    @staticmethod
    def _check_action(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.shape != (schema.ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"a hold action must be {schema.ACTION_DIM} finite values, got {a!r}")
        return a.copy()
