"""VG-ACC: the VLA-guided adaptive compliance controller (paper §III-E) as one 500 Hz step function.

Per :meth:`VGACC.step` (all in the base frame, SI units):

1. Sensor guard on the measured wrench (NaN/Inf, implausible, stale: "Faults" below); 30 Hz low-pass of the
   wrench; protective stop on the filtered |F|.
2. Trajectory layer: the chunk is sampled at ``t`` → target pose x_d, its velocity, gripper width, F_d.
3. Feed-forward ramp on F_d (rises over ``ff_ramp_s``).
4. Stiffness law every ``stiffness_update_every`` steps on the filtered force error F_ext − F_d.
5. Force tracking along F_d (see below): a bounded integral φ of the force error along n = F_d/|F_d|.
6. Admittance ``M ẍ + D ẋ + K (x − x_d) = F_ext − F_d + φ n`` with ``D = 2ζ√(K·M)`` → compliant reference.
7. Velocity / acceleration limits on the reference; toward a demanded contact not yet touched, the speed
   along −F_d is capped at ``approach_speed`` (guarded approach, :meth:`VGACC._contact_guards`); pressing a
   touched one, the motion across F_d is bounded by ``slide_speed`` / ``slide_accel`` (sliding contact,
   :meth:`VGACC._contact_guards`).

Force tracking (``force_tracking``): a bounded integral φ of the force error along n = F_d/|F_d|, with a
tangential drag compensation and an optional seek toward a demanded contact not yet felt; the law, its
bounds and why are in :mod:`.force_tracking`.

Protective stop response. On a trip the feed-forward drops to zero at once, the stiffness law and the force
integral are frozen, the chunk is ignored, and the reference backs off along the contact normal (the
direction of the filtered force at the trip) by ``stop_backoff_m`` at ``stop_backoff_speed`` through the
reference limiter, then holds; the orientation and gripper are held. Latched until :meth:`VGACC.reset`;
``fault`` carries the reason.

Faults (``fault`` names the class first, then the reason; :attr:`VGACC.fault_counts` counts them):

* ``nonfinite_wrench`` / ``implausible_wrench`` / ``stale_wrench``: the F/T sample is NaN/Inf, beyond the
  plausibility limit (``sensor_fault_force``, default 10 × ``stop_force`` = 750 N: a sensor fault, never
  contact) or older than ``sensor_timeout_s`` (20 ms; the caller passes the sample's age to :meth:`VGACC.step`
  / :meth:`VGACC.advance`, default 0 = fresh). The sample reaches neither the filter, the stop nor the
  admittance; the reference is held (zero velocity) until a good sample arrives, then restarts from rest.
  A real collision cannot get there unseen: on its way up the filtered force trips the 75 N stop (which then
  backs off whatever the readings); jumping past 750 N within one 2 ms sample would take 3.5 m/s into a
  1e5 N/m surface. A fault that persists is held, not escalated (a robot backend watches its own stream).
* ``ft_noise``: the stream looks like a noise burst (report only, see :class:`~.safety.SensorGuard`).
* ``nonfinite_action``: a chunk with NaN/Inf is rejected, the current target is held.
* ``workspace``: chunk targets outside ``workspace`` (a box, base frame) are clamped into it.
* ``chunk_exhausted`` (only with ``chunk_timeout_s``): no new chunk arrived ``chunk_timeout_s`` after the last
  one ended. The plan is replaced by a glide of the target to the current compliant reference (where the
  tool is) while F_d ramps linearly to zero over ``chunk_ramp_s``; then the pose is held with F_d = 0. So the
  feed-forward push is gone at most ``chunk_timeout_s + chunk_ramp_s`` after the last chunk ended.
* ``protective_stop``: see above.

The controller never touches a robot: the caller sends ``pos``/``quat`` (and ``twist`` as velocity feed-
forward) to its servo (sim IK or UR servoj) and feeds back the measured wrench. No MuJoCo, no torch.

Modes (the paper's Table II ablation): ``"variable"`` (adaptive translational K by ``stiffness_law``),
``"fixed_low"`` (K = k_min), ``"fixed_high"`` (K = k_max), ``"position"`` ("wo VG-ACC": the reference is
the interpolated chunk itself, F_d ignored; the reported stiffness is the nominal k_max).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_ccvla.schema import ACTION_DIM

from .admittance import Admittance
from .breakthrough import BreakthroughDetector
from .force_tracking import ForceIntegral
from .rotations import _unit_quat, _vec, quat_to_action_rotvec
from .safety import FeedForwardRamp, ProtectiveStop, ReferenceLimiter, SensorGuard, WrenchFilter
from .stiffness import FixedStiffness, make_stiffness_law
from .trajectory import TrajectoryLayer
from .vgacc_config import CONTROLLER_MODES, FORCE_TRACKING, VGACCConfig

__all__ = ["FORCE_TRACKING", "CONTROLLER_MODES", "VGACC", "ControlOutput", "VGACCConfig"]


@dataclass(slots=True)
class ControlOutput:
    """One controller step. Arrays are fresh views into one per-step buffer (base frame, SI units).

    pos (3,) m and quat (4,) (w, x, y, z): the compliant reference to servo to;
    gripper: commanded width (m); twist (6,): reference (v m/s, ω rad/s) for servo velocity feed-forward;
    stiffness (6,) N/m, N·m/rad and damping (6,) N·s/m, N·m·s/rad used this step;
    wrench_d (6,): the feed-forward F_d after the ramp (zero in position mode and while stopped);
    target_pos (3,), target_quat (4,): the un-compliant x_d from the trajectory layer;
    protective_stop: latched stop flag; fault: why this step deviated (module docstring, "Faults") or None;
    filtered_wrench (6,): the low-passed measured wrench the stop and the stiffness law use;
    force_integral (3,): the force-tracking terms φ n + ψ added to the admittance input (N), zero when off.
    """

    pos: np.ndarray
    quat: np.ndarray
    gripper: float
    twist: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    wrench_d: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    protective_stop: bool
    fault: str | None
    filtered_wrench: np.ndarray
    force_integral: np.ndarray


_ZERO6 = (0.0,) * 6
_ZERO3 = (0.0,) * 3
_BLOCK = 50  # control ticks of trajectory samples evaluated at once


class VGACC:
    """The controller; see the module docstring. Call :meth:`reset` at the measured pose first."""

    def __init__(self, config: VGACCConfig | None = None) -> None:
        self.config = cfg = VGACCConfig() if config is None else config
        self.traj = TrajectoryLayer(cfg.interpolation)
        self.limiter = ReferenceLimiter(cfg.dt, cfg.v_max, cfg.a_max, cfg.w_max, cfg.alpha_max)
        self.admittance = Admittance(
            cfg.dt,
            mass=cfg.mass,
            inertia=cfg.inertia,
            zeta=cfg.zeta,
            zeta_rot=cfg.zeta_rot,
            d_min=cfg.d_min,
            d_min_rot=cfg.d_min_rot,
            damping_reference=cfg.damping_reference,
            limiter=self.limiter,
            spring_force_max=cfg.spring_force_max,
        )
        if cfg.mode == "variable":
            common = dict(
                k_min=cfg.k_min,
                k_max=cfg.k_max,
                update_dt=cfg.dt * cfg.stiffness_update_every,
                omega=cfg.omega,
                zeta=cfg.zeta,
                k_init=cfg.k_init,
                mass=cfg.mass,
                lam=cfg.lam,
                beta=cfg.beta,
            )
            if cfg.stiffness_law == "directional":
                common.update(
                    alpha_min=cfg.alpha_min,
                    f_demand_on=cfg.f_demand_on,
                    f_demand_off=cfg.f_demand_off,
                    f_contact_on=cfg.f_contact_on,
                    f_contact_off=cfg.f_contact_off,
                    t_contact_on=cfg.t_contact_on,
                    t_release=cfg.t_release,
                )
            self.law = make_stiffness_law(cfg.stiffness_law, **common)
        else:
            self.law = FixedStiffness(cfg.k_min if cfg.mode == "fixed_low" else cfg.k_max)
        self.ramp = FeedForwardRamp(cfg.dt, cfg.ff_ramp_s, cfg.ff_ramp_force_ref, cfg.ff_ramp_torque_ref)
        self.wrench_filter = WrenchFilter(cfg.dt, cfg.wrench_lpf_hz)
        self.adm_filter = (
            None if cfg.admittance_lpf_hz is None else WrenchFilter(cfg.dt, cfg.admittance_lpf_hz)
        )
        self.stop = ProtectiveStop(cfg.stop_force, cfg.stop_torque)
        self.guard = SensorGuard(cfg.dt, *cfg.sensor_fault_limits, cfg.sensor_timeout_s, cfg.sensor_noise_std)
        ws = cfg.workspace
        self._workspace = None if ws is None else (np.array(ws[0]), np.array(ws[1]))
        self.fault_counts: dict[str, int] = {}
        self._krot = (cfg.k_rot,) * 3
        self._position = cfg.mode == "position"
        self._every = cfg.stiffness_update_every
        self._zc = cfg.contact_damping_ratio
        self._zc2sqm = [2.0 * cfg.contact_damping_ratio * math.sqrt(m) for m in cfg.mass]
        self._ke_decay = math.exp(-cfg.dt * cfg.stiffness_update_every / cfg.contact_memory_s)
        self._ft_on = cfg.force_tracking_active
        self.force_integral = ForceIntegral(
            cfg.dt,
            cfg.ft_gain,
            cfg.ft_max_excursion,
            cfg.ft_contact_force,
            cfg.ft_leak_s,
            cfg.ft_drag_gain,
            cfg.ft_drag_mu,
            cfg.f_demand_on,
            cfg.f_demand_off,
            cfg.seek_speed,
        )
        self._inv_dt = 1.0 / cfg.dt
        self._tcache: tuple | None = None
        self._approach = cfg.approach_speed
        self._slide = None if cfg.slide_speed is None else (cfg.slide_speed, cfg.slide_accel * cfg.dt)
        self._bt = (
            None
            if cfg.breakthrough_drop_n is None or cfg.mode == "position"
            else BreakthroughDetector(
                cfg.dt, cfg.breakthrough_drop_n, cfg.breakthrough_window_s, cfg.breakthrough_min_speed
            )
        )
        self._bt_hold = False
        self._ready = False

    # -- lifecycle ------------------------------------------------------------------------------
    def reset(self, t: float, pos, quat, gripper: float) -> None:
        """Start at the measured pose ``pos`` (3,) m, ``quat`` (4,), ``gripper`` width (m) at time ``t`` (s).

        Holds that pose, F_d = 0, K per the mode (the paper's law: K_min), clears faults and the stop.
        """
        p = _vec(pos, 3, "pos")
        q = np.array(_unit_quat(quat, "quat"))
        self.traj.reset(t, p, q, gripper)
        self.admittance.reset(p, q)
        self.law.reset()
        self.ramp.reset()
        self.wrench_filter.reset()
        if self.adm_filter is not None:
            self.adm_filter.reset()
        self.stop.reset()
        self.guard.reset()
        self.fault_counts = {}
        self._deadline = math.inf  # chunk_timeout_s: when the chunks are overdue (inf: not armed)
        self._fault: str | None = None
        self._pending_fault: str | None = None
        self._n = 0
        self._ke = [0.0, 0.0, 0.0]  # estimated contact stiffness per translational axis (N/m)
        self._ke_prev = (*(float(x) for x in p), 0.0, 0.0, 0.0)
        self.admittance.set_contact_floor((0.0, 0.0, 0.0))
        self.force_integral.reset()
        self._backoff: list | None = None  # [distance backed off, normal, quat] once the stop tripped
        self._bt_hold = False
        if self._bt is not None:
            self._bt.reset()
        self._k = (
            [*self.law.k, *self._krot] if not self._position else [self.config.k_max] * 3 + list(self._krot)
        )
        self._d_nominal = self.admittance.damping(self._k)
        # what output() reports should the first steps hold (a bad first F/T sample); a step recomputes it
        self.admittance.damp = list(self._d_nominal)
        self._last = (self.traj._sample(float(t)), _ZERO6, _ZERO3, list(self.wrench_filter.value), None)
        self._ready = True

    def set_chunk(self, actions, t_start: float, dt: float) -> bool:
        """Execute ``actions`` (N, 13) (action convention); action i is reached at ``t_start + (i+1)·dt``.

        Returns False when the chunk was not taken: while the protective stop is latched (ignored), or when
        it holds NaN/Inf (the current target is then held and a fault is reported; a rejected chunk does not
        count as a new one for ``chunk_timeout_s``). With a ``workspace`` box, targets outside it are clamped
        into it (``workspace`` fault) and the chunk is taken. Wrong shapes or a bad ``dt`` raise
        ``ValueError``.
        """
        self._check_ready()
        if self.stop.tripped:
            return False
        a = np.asarray(actions, dtype=float)
        if a.ndim == 2 and a.shape[1] == ACTION_DIM and a.shape[0] >= 1 and not np.all(np.isfinite(a)):
            self.traj.hold_current(float(t_start))
            self._fault = self._pending_fault = (
                "nonfinite_action: chunk with NaN/Inf at (row, col) "
                f"{np.argwhere(~np.isfinite(a))[:3].tolist()} "
                "rejected; holding the current target"
            )
            self._count("nonfinite_action")
            return False
        if self._workspace is not None and a.ndim == 2 and a.shape[1] == ACTION_DIM:
            a = self._clamp_to_workspace(a)
        self.traj.set_chunk(a, t_start, dt)
        self._bt_hold = False  # a breakthrough hold lasts until the planner has seen it
        if self.config.chunk_timeout_s is not None:
            self._deadline = self.traj.end_time + self.config.chunk_timeout_s
        return True

    def _clamp_to_workspace(self, a: np.ndarray) -> np.ndarray:
        lo, hi = self._workspace
        p = a[:, 0:3]
        out = (p < lo) | (p > hi)
        if not out.any():
            return a
        a = a.copy()
        a[:, 0:3] = np.clip(p, lo, hi)
        rows = np.flatnonzero(out.any(axis=1)).tolist()
        moved = float(np.abs(a[:, 0:3] - p).max())
        self._fault = self._pending_fault = (
            f"workspace: target position(s) of chunk row(s) {rows[:5]} outside the workspace box "
            f"min {lo.tolist()} max {hi.tolist()} m; clamped into it (by up to {moved:.3f} m)"
        )
        self._count("workspace")
        return a

    def _count(self, kind: str) -> None:
        c = self.fault_counts
        c[kind] = c.get(kind, 0) + 1

    # -- properties -----------------------------------------------------------------------------
    @property
    def protective_stop(self) -> bool:
        """True once the protective stop has tripped (latched until :meth:`reset`)."""
        return self.stop.tripped

    @property
    def fault(self) -> str | None:
        """The most recent fault message since :meth:`reset` (sticky), or None."""
        return self._fault if self._ready else None

    @property
    def stiffness(self) -> np.ndarray:
        """Current stiffness (6,): translational N/m then rotational N·m/rad."""
        self._check_ready()
        return np.array(self._k)

    def _check_ready(self) -> None:
        if not self._ready:
            raise RuntimeError("VGACC: call reset(t, pos, quat, gripper) at the measured pose first")

    # -- the 500 Hz step ------------------------------------------------------------------------
    def step(self, t: float, wrench_ext, age: float = 0.0) -> ControlOutput:
        """One control step at time ``t`` (s) with the measured wrench ``wrench_ext`` (6,) (environment on
        tool, base frame, N and N·m about the TCP), a sample ``age`` seconds old (0 = fresh; older than
        ``sensor_timeout_s`` = stale). Returns the :class:`ControlOutput`.

        Validating wrapper of :meth:`advance` + :meth:`output`; a 500 Hz loop that only needs the reference
        calls :meth:`advance` directly."""
        if not self._ready:
            self._check_ready()
        if type(wrench_ext) is np.ndarray:
            if wrench_ext.shape != (6,):
                raise ValueError(
                    f"wrench_ext must have shape (6,) = (fx, fy, fz, tx, ty, tz), got {wrench_ext.shape}"
                )
            w = wrench_ext.tolist()
        else:
            w = [float(v) for v in wrench_ext]
            if len(w) != 6:
                raise ValueError(f"wrench_ext must have 6 entries (fx, fy, fz, tx, ty, tz), got {len(w)}")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        self.advance(t, w, float(age))
        return self.output()

    def advance(self, t: float, w: list[float], age: float = 0.0) -> tuple:
        """The hot path of :meth:`step`: ``t`` a finite float (s), ``w`` 6 floats (NaN/Inf and absurd values
        allowed: they are guarded), ``age`` the sample's age (s, 0 = fresh). Returns the compliant reference
        as plain floats ``(pos (3), quat (4), vel (3), omega (3), gripper)``; :meth:`output` packs the whole
        step afterwards."""
        adm = self.admittance
        fault = self._pending_fault
        self._pending_fault = None
        if t > self._deadline and not self.stop.tripped:
            fault = self._chunks_exhausted(t)

        status = self.guard.check(w, age)
        good = status != 2  # SensorGuard.BAD
        if good:
            filt = self.wrench_filter.step(w)
            if status:  # SensorGuard.NOISY: reported only
                fault = self._fault = self.guard.message
                self._count("ft_noise")
        else:
            filt = self.wrench_filter.value
            fault = self._fault = self.guard.message
            self._count(self.guard.kind)

        s = self._sample(t)
        xd, qd, vd, wd = s[0:3], s[3:7], s[14:17], s[20:23]
        fd = _ZERO6
        fi = _ZERO3
        lim = self.limiter
        if lim.cap is not None:  # re-armed below on a force-controlled step, lifted otherwise
            lim.cap = None
        if lim.slide is not None:
            lim.slide = None
        if self.stop.tripped or (good and self.stop.check(filt)):
            self._protective_backoff(filt)
            fault = self._fault = self.stop.reason
        elif not good:
            adm._hold(xd, vd, qd, wd)
        elif self._position:
            adm._track(xd, vd, qd, wd)
        elif self._bt_hold or (self._bt is not None and self._breakthrough_fires(filt)):
            if not self._bt_hold:
                self._bt_hold = True
                fault = self._fault
            adm._hold(xd, vd, qd, wd)  # until the next chunk (set_chunk), F_d and the integral reset
        else:
            fd = self.ramp.step(s[8:14])
            fn = math.sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2])  # |F_d|, shared below
            if fn >= self.config.f_demand_on and (self._approach is not None or self._slide is not None):
                self._contact_guards(fd, fn, filt, lim)
            if self._n % self._every == 0:
                kt = self.law.update((filt[0] - fd[0], filt[1] - fd[1], filt[2] - fd[2]), (s[8], s[9], s[10]))
                self._k = (kt[0], kt[1], kt[2], *self._krot)
                if self._zc:
                    self._contact_damping(filt, s[8:11])
            wa = w if self.adm_filter is None else self.adm_filter.step(w)
            if self._ft_on:
                fi = self.force_integral.step(fd, fn, filt, self._k)
            adm._step(
                xd,
                vd,
                qd,
                wd,
                self._k,
                (
                    wa[0] - fd[0] + fi[0],
                    wa[1] - fd[1] + fi[1],
                    wa[2] - fd[2] + fi[2],
                    wa[3] - fd[3],
                    wa[4] - fd[4],
                    wa[5] - fd[5],
                ),
            )
        self._n += 1
        self._last = (s, fd, fi, filt, fault)
        return adm.pos, adm.quat, adm.vel, adm.omega, s[7]

    def _breakthrough_fires(self, filt) -> bool:
        """Feed the breakthrough detector (:mod:`.breakthrough`); when it fires, report the fault and reset
        the feed-forward ramp and the force integral (the reference is then held until the next chunk)."""
        drop = self._bt.update(filt, self.admittance.vel)
        if drop is None:
            return False
        self._fault = (
            f"breakthrough: the contact force fell {drop:.1f} N within "
            f"{self.config.breakthrough_window_s:g} s while the reference moved into it; holding the "
            "reference until the next chunk"
        )
        self._count("breakthrough")
        self.ramp.reset()
        self.force_integral.reset()
        self._bt.reset()
        return True

    def _contact_damping(self, filt, fd) -> None:
        """Per translational axis, estimate the contact stiffness K_e = |ΔF / Δx| over one stiffness update
        (the filtered force against the compliant reference, in contact only) and floor the damping at
        2ζ_c√(K_e·M). A stiff contact seen through servo lag rings at ≈ √(K_e/M) (tens of Hz), where the
        damping that suits soft contact is too light: with d ticks of lag the loop's phase margin at its
        crossover ≈ K_e/D needs D of the order of 2·1.3·√(K_e·M) at 1e5 N/m and 3 + 1 ticks (0.6 left
        a 10 N bounce limit cycle at 7e4 N/m). The sim's boards, springs and sockets (K_e ≈ 3e3–3e4 N/m) raise
        the floor to 0.4–1 kN·s/m along the contact normal. Out of contact (|F| < ``contact_force_gate``) the
        estimate decays with time constant ``contact_memory_s`` (45 ms): a longer memory keeps a bounce damped
        through its flight phase, but it also brakes a tool that loses its support on purpose (PI's pins
        sinking into the holes: 23/30 expert successes at 0.5 s, 27/30 at 0.1 s, 30/30 at 45 ms).
        On an axis with a force demand (|F_d,i| > ``f_demand_on``, ``fd`` the
        chunk's demand) and on the axis of the largest contact force (the contact normal of an axis-aligned
        surface: a pose target driven into it) the floor's excess damps the absolute velocity
        (:meth:`~.admittance.Admittance.set_contact_floor`)."""
        pos, prev = self.admittance.pos, self._ke_prev
        ke, floor = self._ke, []
        gate, decay = self.config.contact_force_gate, self._ke_decay
        for i in range(3):
            f = filt[i]
            dx, df = pos[i] - prev[i], f - prev[3 + i]
            if abs(f) < gate:
                ke[i] *= decay
            elif abs(dx) > 5e-5:
                sample = min(abs(df / dx), 1e6)
                ke[i] += 0.3 * (sample - ke[i])
            floor.append(self._zc2sqm[i] * math.sqrt(ke[i]))
        self._ke_prev = (pos[0], pos[1], pos[2], filt[0], filt[1], filt[2])
        on = self.config.f_demand_on
        a0, a1, a2 = abs(filt[0]), abs(filt[1]), abs(filt[2])
        top = max(a0, a1, a2)
        if top < gate:
            top = math.inf  # no contact: only demanded axes
        self.admittance.set_contact_floor(
            floor, (abs(fd[0]) > on or a0 >= top, abs(fd[1]) > on or a1 >= top, abs(fd[2]) > on or a2 >= top)
        )

    def _chunks_exhausted(self, t: float) -> str:
        """No chunk for ``chunk_timeout_s`` after the last one ended: glide the target to the current
        compliant reference while F_d ramps linearly to zero over ``chunk_ramp_s`` (module docstring)."""
        cfg = self.config
        end = self._deadline - cfg.chunk_timeout_s
        self._deadline = math.inf
        adm = self.admittance
        grip = self.traj._sample(t)[7]
        hold = np.array((*adm.pos, *quat_to_action_rotvec(adm.quat), grip, *_ZERO6))
        self.traj.set_chunk(hold[None, :], t, cfg.chunk_ramp_s)
        self._count("chunk_exhausted")
        self._fault = (
            f"chunk_exhausted: no new chunk {cfg.chunk_timeout_s:g} s after the last one ended "
            f"(t = {end:.3f} s); holding the current pose, the feed-forward wrench ramps linearly to zero "
            f"over {cfg.chunk_ramp_s:g} s"
        )
        return self._fault

    def _sample(self, t: float):
        """The trajectory sample at ``t``, from a block of the next ``_BLOCK`` control ticks evaluated at once
        (vectorised) whenever ``t`` leaves the block or the plan changes."""
        traj = self.traj
        c = self._tcache
        if c is not None and c[0] == traj.revision:
            j = round((t - c[1]) * self._inv_dt)
            if 0 <= j < len(c[2]) and abs(t - c[1] - j * self.config.dt) < 1e-9:
                return c[2][j]
        block = traj.sample_block(t, self.config.dt, _BLOCK)
        self._tcache = (traj.revision, t, block)
        return block[0]

    def output(self) -> ControlOutput:
        """The :class:`ControlOutput` of the last :meth:`advance` (fresh arrays)."""
        s, fd, fi, filt, fault = self._last
        adm = self.admittance
        K = self._k
        D = self._d_nominal if self._position else adm.damp
        buf = np.array((*adm.pos, *adm.quat, *adm.vel, *adm.omega, *K, *D, *fd, *s[0:3], *s[3:7], *filt, *fi))
        return ControlOutput(
            buf[0:3],
            buf[3:7],
            s[7],
            buf[7:13],
            buf[13:19],
            buf[19:25],
            buf[25:31],
            buf[31:34],
            buf[34:38],
            self.stop.tripped,
            fault,
            buf[38:44],
            buf[44:47],
        )

    @property
    def filtered_wrench(self) -> list[float]:
        """The low-passed measured wrench (6 floats) of the last step."""
        return self.wrench_filter.value

    # -- contact guards and stop response -------------------------------------------------------
    def _contact_guards(self, fd, fn: float, filt, lim) -> None:
        """Arm the reference limiter for a force-demanded step (``fn`` = |F_d| ≥ ``f_demand_on``, N), by
        whether the filtered force along n = F_d/|F_d| exceeds ``ft_contact_force``:

        * not yet touching (or lifted off): the *guarded approach*, ``lim.cap`` = (−n, ``approach_speed``):
          the reference may move toward the surface at most at that speed. Without it a demand sent before
          contact (a policy's feed-forward 6 mm above a board, or a board lower than the pose expects) drives
          the reference K⁻¹|F_d| past the target at up to ``v_max``, and the impact (≈ v·√(K_e·M) on top of
          F_d: 0.25 m/s into 3e4 N/m is ≈ 100 N) trips the protective stop.
        * pressing a touched surface: the *sliding-contact bound*, ``lim.slide`` = (n, ``slide_speed``,
          ``slide_accel``·dt): the reference's velocity across n is bounded and its change too (braking
          free). A chunk that jumps ahead along the surface (a new chunk starting centimetres from where the
          last one left the tool) otherwise drags the loaded pad to ≈ 0.1 m/s within 40 ms at ``a_max``: the
          friction (≈ 20 N at 40 N) tilts the pad, its leading edge digs in and the normal force passes the
          protective stop (a trained WB policy on probe seed 6000: 42 → 75 N in 40 ms). The demonstrations
          slide at ≤ 6 cm/s and ≤ 0.2 m/s².

        Either guard is skipped when its config field is None."""
        n0, n1, n2 = fd[0] / fn, fd[1] / fn, fd[2] / fn
        if n0 * filt[0] + n1 * filt[1] + n2 * filt[2] > self.config.ft_contact_force:
            if self._slide is not None:
                lim.slide = (n0, n1, n2, *self._slide)
        elif self._approach is not None:
            lim.cap = (-n0, -n1, -n2, self._approach)

    def _protective_backoff(self, filt) -> None:
        """Latched stop: F_d = 0, back the reference off along the contact normal, then hold.

        Each tick proposes the next point ``stop_backoff_speed · dt`` farther along the normal (never past
        ``stop_backoff_m`` in total) at the trip orientation; the reference halts at the trip (braking is
        never limited) and the reference limiter bounds the acceleration of the back-off."""
        adm = self.admittance
        cfg = self.config
        if self._backoff is None:
            f = math.sqrt(filt[0] * filt[0] + filt[1] * filt[1] + filt[2] * filt[2])
            normal = (filt[0] / f, filt[1] / f, filt[2] / f) if f > 1e-9 else (0.0, 0.0, 0.0)
            self._backoff = [0.0, normal, adm.quat]
            adm._hold(adm.pos, (0.0, 0.0, 0.0), adm.quat, (0.0, 0.0, 0.0))  # halt at once (braking is free)
            self.ramp.reset()
            self.force_integral.reset()
        travelled, nrm, q0 = self._backoff
        step = min(cfg.stop_backoff_speed * cfg.dt, cfg.stop_backoff_m - travelled)
        p = adm.pos
        x = (p[0] + step * nrm[0], p[1] + step * nrm[1], p[2] + step * nrm[2])
        v = step / cfg.dt
        adm._track(x, (v * nrm[0], v * nrm[1], v * nrm[2]), q0, (0.0, 0.0, 0.0))
        p1 = adm.pos
        self._backoff[0] = travelled + (
            (p1[0] - p[0]) * nrm[0] + (p1[1] - p[1]) * nrm[1] + (p1[2] - p[2]) * nrm[2]
        )
