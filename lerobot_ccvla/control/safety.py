"""Safety layer of VG-ACC (plain floats): reference rate limits, feed-forward ramp, wrench filter and
protective stop, plus a cheap NaN/Inf check.

* :class:`ReferenceLimiter` bounds the compliant reference's speed and acceleration (translation: norm of
  the linear velocity / acceleration; rotation: norm of the base-frame angular velocity / acceleration).
  Velocities are taken from the pose increments themselves, so the output pose is always exactly the
  integral of the output twist. *Braking is never limited*: the acceleration bound applies only to the part
  of a velocity change that is not a pure reduction of the current velocity. Limiting deceleration would
  make the reference overshoot into a surface it has just hit (2 m/s² needs 4 mm to stop from 0.13 m/s,
  i.e. hundreds of newtons against a 1e5 N/m contact). Two optional bounds act on top: a speed cap along one
  direction (``cap``, VG-ACC's guarded approach) and a speed / acceleration bound across one direction
  (``slide``, VG-ACC's sliding contact).
* :class:`FeedForwardRamp` slews the desired wrench F_d: a rise of |F_d| on an axis is limited to
  ``max(|F_d,cmd|, f_ref) / ramp_s`` per second, so F_d reaches any commanded value at most ``ramp_s`` after
  reset or after a chunk raises it sharply (0 → 40 N takes exactly 0.5 s at the default 0.5 s). A fall
  of |F_d| (toward zero) passes at once — it only withdraws the push; a sign change drops to zero first.
* :class:`WrenchFilter` is a first-order low-pass (exact discretisation ``α = 1 − exp(−2π f_c dt)``).
* :class:`ProtectiveStop` trips when the *filtered* force norm (optionally the torque norm) exceeds its limit
  and stays latched until :meth:`ProtectiveStop.reset`; raw 1–2 ms impact spikes do not trip it.
* :class:`SensorGuard` decides, per F/T sample and before anything else sees it, whether the sample is
  usable: finite, plausible (|F| and |τ| far below what any contact could produce: by default 10 × the
  protective stop) and fresh (no older than ``timeout_s``). A sample that fails is a *sensor* fault, not
  contact: it never reaches the filter, the stop or the admittance, and the controller holds its last good
  reference. It also estimates the white-noise level of the stream (report only, see the class).
"""

from __future__ import annotations

import math

from .rotations import _qexp, _qlog, _qmul

__all__ = [
    "FeedForwardRamp",
    "ProtectiveStop",
    "ReferenceLimiter",
    "SensorGuard",
    "WrenchFilter",
    "all_finite",
]


def all_finite(values) -> bool:
    """True when every float in ``values`` is finite (one sum: NaN/Inf propagate; a sum that overflows
    from absurd finite values (> 1e307) also counts as non-finite, which is the safe answer)."""
    return math.isfinite(sum(values))


def _limit_dv(v0: tuple[float, float, float], v1: list[float], dv_max: float, v_max: float) -> bool:
    """Limit the velocity change v0 → v1 in place; returns True when anything was clipped.

    The change is split into a *braking* part along −v0 (kept, up to a full stop) and the rest, whose norm is
    limited to ``dv_max``; finally |v1| ≤ v_max.
    """
    dx, dy, dz = v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]
    clipped = False
    if dx * dx + dy * dy + dz * dz > dv_max * dv_max:
        n0sq = v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2]
        bx = by = bz = 0.0
        if n0sq > 0.0:
            proj = (dx * v0[0] + dy * v0[1] + dz * v0[2]) / n0sq  # dv = proj·v0 + rest
            if proj < 0.0:
                c = max(proj, -1.0)  # braking, up to a full stop
                bx, by, bz = c * v0[0], c * v0[1], c * v0[2]
        rx, ry, rz = dx - bx, dy - by, dz - bz
        rn2 = rx * rx + ry * ry + rz * rz
        if rn2 > dv_max * dv_max:
            s = dv_max / math.sqrt(rn2)
            rx, ry, rz = rx * s, ry * s, rz * s
            clipped = True
        v1[0], v1[1], v1[2] = v0[0] + bx + rx, v0[1] + by + ry, v0[2] + bz + rz
    n2 = v1[0] * v1[0] + v1[1] * v1[1] + v1[2] * v1[2]
    if n2 > v_max * v_max:
        s = v_max / math.sqrt(n2)
        v1[0], v1[1], v1[2] = v1[0] * s, v1[1] * s, v1[2] * s
        clipped = True
    return clipped


class ReferenceLimiter:
    """Velocity / acceleration limits on the compliant reference pose (see the module docstring).

    ``v_max`` m/s, ``a_max`` m/s², ``w_max`` rad/s, ``alpha_max`` rad/s², ``dt`` s.
    """

    def __init__(self, dt: float, v_max: float, a_max: float, w_max: float, alpha_max: float) -> None:
        for name, v in (
            ("dt", dt),
            ("v_max", v_max),
            ("a_max", a_max),
            ("w_max", w_max),
            ("alpha_max", alpha_max),
        ):
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"ReferenceLimiter: {name} must be a positive finite number, got {v}")
        self.dt = float(dt)
        self.v_max, self.a_max = float(v_max), float(a_max)
        self.w_max, self.alpha_max = float(w_max), float(alpha_max)
        self.reset((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    def reset(self, pos, quat) -> None:
        """Start at rest at ``pos`` (3 floats) and ``quat`` (4 floats)."""
        self.pos = tuple(float(v) for v in pos)
        self.quat = tuple(float(v) for v in quat)
        self.vel = (0.0, 0.0, 0.0)
        self.omega = (0.0, 0.0, 0.0)
        self.cap: tuple[float, float, float, float] | None = None  # (unit u, v_u max): speed cap along u
        # (unit n, v max, Δv max per step): speed / acceleration bound across n (VG-ACC's sliding contact)
        self.slide: tuple[float, float, float, float, float] | None = None

    def halt(self) -> None:
        """Zero the remembered velocities (the reference is being held)."""
        self.vel = (0.0, 0.0, 0.0)
        self.omega = (0.0, 0.0, 0.0)

    def translate(self, px: float, py: float, pz: float) -> tuple[float, float, float, bool]:
        """Limit a proposed position; returns the position actually taken and whether it was clipped.

        The resulting velocity is in :attr:`vel`.
        """
        x0, y0, z0 = self.pos
        dt = self.dt
        vx, vy, vz = (px - x0) / dt, (py - y0) / dt, (pz - z0) / dt
        capped = False
        if self.cap is not None:  # directional cap (VG-ACC's guarded approach): v·u ≤ v_u, braking is free
            c0, c1, c2, vu = self.cap
            over = vx * c0 + vy * c1 + vz * c2 - vu
            if over > 0.0:
                vx, vy, vz = vx - over * c0, vy - over * c1, vz - over * c2
                px, py, pz = x0 + vx * dt, y0 + vy * dt, z0 + vz * dt
                capped = True
        if self.slide is not None:  # sliding contact: bound the part of v across n (braking is free)
            n0, n1, n2, vs, dvs = self.slide
            vn = vx * n0 + vy * n1 + vz * n2
            ux, uy, uz = self.vel
            un = ux * n0 + uy * n1 + uz * n2
            t = [vx - vn * n0, vy - vn * n1, vz - vn * n2]
            if _limit_dv((ux - un * n0, uy - un * n1, uz - un * n2), t, dvs, vs):
                vx, vy, vz = vn * n0 + t[0], vn * n1 + t[1], vn * n2 + t[2]
                px, py, pz = x0 + vx * dt, y0 + vy * dt, z0 + vz * dt
                capped = True
        ux, uy, uz = self.vel
        dx, dy, dz = vx - ux, vy - uy, vz - uz
        dvm = self.a_max * dt
        if (
            dx * dx + dy * dy + dz * dz <= dvm * dvm
            and vx * vx + vy * vy + vz * vz <= self.v_max * self.v_max
        ):
            self.pos = (px, py, pz)
            self.vel = (vx, vy, vz)
            return px, py, pz, capped
        v = [vx, vy, vz]
        clipped = _limit_dv(self.vel, v, dvm, self.v_max) or capped
        if self.cap is not None:  # the cap holds after the acceleration limit too (braking is free)
            c0, c1, c2, vu = self.cap
            over = v[0] * c0 + v[1] * c1 + v[2] * c2 - vu
            if over > 0.0:
                v = [v[0] - over * c0, v[1] - over * c1, v[2] - over * c2]
                clipped = True
        if clipped:
            px, py, pz = x0 + v[0] * dt, y0 + v[1] * dt, z0 + v[2] * dt
        self.pos = (px, py, pz)
        self.vel = (v[0], v[1], v[2])
        return px, py, pz, clipped

    def rotate(self, qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float, float, bool]:
        """Limit a proposed orientation; returns the (renormalised) quaternion actually taken and whether it
        was clipped. The resulting base-frame angular velocity is in :attr:`omega`."""
        w0, x0, y0, z0 = self.quat
        dt = self.dt
        # ω = log(q ⊗ q0⁻¹) / dt
        rx, ry, rz = _qlog(
            qw * w0 + qx * x0 + qy * y0 + qz * z0,
            -qw * x0 + qx * w0 - qy * z0 + qz * y0,
            -qw * y0 + qx * z0 + qy * w0 - qz * x0,
            -qw * z0 - qx * y0 + qy * x0 + qz * w0,
        )
        wx, wy, wz = rx / dt, ry / dt, rz / dt
        ux, uy, uz = self.omega
        dx, dy, dz = wx - ux, wy - uy, wz - uz
        dvm = self.alpha_max * dt
        clipped = False
        if dx * dx + dy * dy + dz * dz > dvm * dvm or wx * wx + wy * wy + wz * wz > self.w_max * self.w_max:
            w = [wx, wy, wz]
            clipped = _limit_dv(self.omega, w, dvm, self.w_max)
            wx, wy, wz = w
            if clipped:
                qw, qx, qy, qz = _qmul(*_qexp(wx * dt, wy * dt, wz * dt), w0, x0, y0, z0)
        # renormalise (cheap) so round-off never accumulates over hours at 500 Hz
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        self.quat = (qw, qx, qy, qz)
        self.omega = (wx, wy, wz)
        return qw, qx, qy, qz, clipped


class FeedForwardRamp:
    """Slew limit on rises of the desired wrench F_d (6 floats, N and N·m); see the module docstring."""

    def __init__(self, dt: float, ramp_s: float, f_ref: float = 10.0, t_ref: float = 1.0) -> None:
        if not (dt > 0.0 and ramp_s >= 0.0 and f_ref > 0.0 and t_ref > 0.0):
            raise ValueError(
                f"need dt > 0, ramp_s >= 0, f_ref > 0, t_ref > 0; got {dt}, {ramp_s}, {f_ref}, {t_ref}"
            )
        self.dt = float(dt)
        self.ramp_s = float(ramp_s)
        self.ref = (f_ref,) * 3 + (t_ref,) * 3
        self.reset()

    def reset(self) -> None:
        self.value = [0.0] * 6
        self._settled: tuple | None = None  # the command the value has fully reached (fast path)

    def step(self, cmd) -> list[float]:
        """Advance one control step toward ``cmd`` (6 floats); returns the applied F_d (6 floats)."""
        if cmd == self._settled:
            return self.value
        if self.ramp_s == 0.0:
            self.value = [float(c) for c in cmd]
            return self.value
        k = self.dt / self.ramp_s
        out = self.value
        for i in range(6):
            c = cmd[i]
            v = out[i]
            if c * v < 0.0:  # sign change: withdraw the old push at once, then ramp the new one
                v = 0.0
            if abs(c) <= abs(v):
                v = c
            else:
                r = c if c > 0.0 else -c
                step = k * (r if r > self.ref[i] else self.ref[i])
                v = (v + step if v + step < c else c) if c > 0.0 else (v - step if v - step > c else c)
            out[i] = v
        if out == list(cmd):
            self._settled = tuple(cmd)
        return out


class WrenchFilter:
    """First-order low-pass on a wrench (6 floats); ``cutoff_hz`` None or 0 passes the signal through."""

    def __init__(self, dt: float, cutoff_hz: float | None) -> None:
        if cutoff_hz is None or cutoff_hz == 0.0:
            self.alpha = 1.0
        elif cutoff_hz > 0.0 and dt > 0.0:
            self.alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
        else:
            raise ValueError(f"need dt > 0 and cutoff_hz > 0 (or None); got dt={dt}, cutoff_hz={cutoff_hz}")
        self.reset()

    def reset(self, value=None) -> None:
        self.value = [0.0] * 6 if value is None else [float(v) for v in value]

    def step(self, w) -> list[float]:
        a = self.alpha
        y0, y1, y2, y3, y4, y5 = self.value
        self.value = y = [
            y0 + a * (w[0] - y0),
            y1 + a * (w[1] - y1),
            y2 + a * (w[2] - y2),
            y3 + a * (w[3] - y3),
            y4 + a * (w[4] - y4),
            y5 + a * (w[5] - y5),
        ]
        return y


class ProtectiveStop:
    """Latched trip on the filtered force norm (N) and, optionally, the filtered torque norm (N·m)."""

    def __init__(self, force_limit: float, torque_limit: float | None = None) -> None:
        if not force_limit > 0.0 or (torque_limit is not None and not torque_limit > 0.0):
            raise ValueError(
                f"protective stop limits must be > 0; got force {force_limit}, torque {torque_limit}"
            )
        self.force_limit = float(force_limit)
        self.torque_limit = None if torque_limit is None else float(torque_limit)
        self.reset()

    def reset(self) -> None:
        self.tripped = False
        self.reason: str | None = None

    def check(self, w) -> bool:
        """Check a filtered wrench (6 floats); returns True (and latches) when a limit is exceeded."""
        if self.tripped:
            return True
        f = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if f > self.force_limit:
            self.tripped = True
            self.reason = f"protective_stop: filtered |F| = {f:.1f} N > {self.force_limit:g} N"
        elif self.torque_limit is not None:
            tq = math.sqrt(w[3] * w[3] + w[4] * w[4] + w[5] * w[5])
            if tq > self.torque_limit:
                self.tripped = True
                self.reason = f"protective_stop: filtered |tau| = {tq:.2f} N·m > {self.torque_limit:g} N·m"
        return self.tripped


class SensorGuard:
    """Plausibility gate on each F/T sample (6 floats, N and N·m) and its age (s); see the module docstring.

    :meth:`check` returns :data:`GOOD`, :data:`NOISY` (usable, but the stream looks like a noise burst) or
    :data:`BAD` (unusable: :attr:`kind` and :attr:`message` say why). Classes of a bad sample, first match:

    * ``nonfinite_wrench``: NaN/Inf in any entry;
    * ``stale_wrench``: the sample is older than ``timeout_s`` (the stream froze);
    * ``implausible_wrench``: |F| > ``force_limit`` (N) or |τ| > ``torque_limit`` (N·m): far beyond the
      protective stop, so a sensor or transport fault (a bit flip, a wrong scale), never a contact force.

    The clean path costs two squared norms, three comparisons (NaN fails every comparison) and the noise
    monitor's few multiplications: plain floats, no numpy.

    Noise monitor (``noise_std`` N, None = off). For white noise of σ per force axis the increments
    Δf_k = f_k − f_{k−1} are anti-correlated: E[−Δf_k·Δf_{k−1}] = 3σ² (summed over x, y, z), while a contact
    transient or a ramp gives positively correlated increments. An exponential average of −Δf_k·Δf_{k−1}
    (time constant ``noise_tau_s``), each term clipped to ±4× the threshold so that a single contact
    snap (one large up-and-down) cannot reach it, above 3·``noise_std``² flags the stream as :data:`NOISY`.
    On the scripted episodes of every task (clean, with and without 0.5 N sensor noise and the hidden physics)
    the estimate peaked at 12 N rms (the eraser pad's stick-slip while wiping, WB-OOD); VG-ACC's default
    ``sensor_noise_std`` is 25 N. It only
    *reports*: a noisy sample within the plausibility limits is still used, since no control change can
    be made on a statistic that a clean chattering contact might also reach; the 30 Hz filter (stop and
    stiffness law), the implausible-sample gate and the reference speed/acceleration limits bound the
    response to it.
    """

    GOOD = 0
    NOISY = 1
    BAD = 2

    def __init__(
        self,
        dt: float,
        force_limit: float,
        torque_limit: float,
        timeout_s: float,
        noise_std: float | None = None,
        noise_tau_s: float = 0.02,
    ) -> None:
        for name, v in (("dt", dt), ("force_limit", force_limit), ("torque_limit", torque_limit),
                        ("timeout_s", timeout_s), ("noise_tau_s", noise_tau_s)):  # fmt: skip
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"SensorGuard: {name} must be a positive finite number, got {v}")
        if noise_std is not None and not (noise_std > 0.0 and math.isfinite(noise_std)):
            raise ValueError(f"SensorGuard: noise_std must be > 0 or None, got {noise_std}")
        self.dt = float(dt)
        self.force_limit, self.torque_limit = float(force_limit), float(torque_limit)
        self.timeout_s = float(timeout_s)
        self.noise_std = noise_std
        self._f2, self._t2 = self.force_limit**2, self.torque_limit**2
        self._beta = min(1.0, self.dt / noise_tau_s)
        self._noise_thr = 3.0 * noise_std * noise_std if noise_std is not None else math.inf
        self._cap = 4.0 * self._noise_thr  # one impact's up-and-down moves the average by <= 0.4·threshold
        self.reset()

    def reset(self) -> None:
        self.kind: str | None = None  # class of the last bad (or noisy) sample
        self.message: str | None = None
        self.bad_s = 0.0  # how long the samples have been bad in a row (s)
        self.noise = 0.0  # the exponential average of −Δf_k·Δf_{k−1} (N²), ≈ 3σ² for white noise
        self._prev = (0.0, 0.0, 0.0)
        self._dprev = (0.0, 0.0, 0.0)

    def check(self, w, age: float = 0.0) -> int:
        """Classify one sample ``w`` (6 floats) that is ``age`` seconds old; see the class docstring."""
        w0, w1, w2, w3, w4, w5 = w
        if (
            w0 * w0 + w1 * w1 + w2 * w2 <= self._f2
            and w3 * w3 + w4 * w4 + w5 * w5 <= self._t2
            and age <= self.timeout_s
        ):
            self.bad_s = 0.0
            p0, p1, p2 = self._prev
            d0, d1, d2 = w0 - p0, w1 - p1, w2 - p2
            e0, e1, e2 = self._dprev
            self._prev = (w0, w1, w2)
            self._dprev = (d0, d1, d2)
            c = -(d0 * e0 + d1 * e1 + d2 * e2)
            c = self._cap if c > self._cap else (-self._cap if c < -self._cap else c)
            self.noise += self._beta * (c - self.noise)
            if self.noise > self._noise_thr:
                self.kind = "ft_noise"
                self.message = (
                    f"ft_noise: the F/T stream looks like white noise of about "
                    f"{math.sqrt(self.noise / 3.0):.0f} N rms per axis (> {self.noise_std:g} N); reported "
                    "only: the 30 Hz filter, the implausible-sample gate and the reference limits bound the "
                    "response"
                )
                return self.NOISY
            return self.GOOD
        self.bad_s += self.dt
        if not all_finite(w):
            self.kind = "nonfinite_wrench"
            self.message = f"nonfinite_wrench: {list(w)}; holding the last good reference"
        elif age > self.timeout_s:
            self.kind = "stale_wrench"
            self.message = (
                f"stale_wrench: no new F/T sample for {age * 1e3:.0f} ms (> {self.timeout_s * 1e3:.0f} ms): "
                f"the stream froze; holding the last good reference for {self.bad_s * 1e3:.0f} ms"
            )
        else:
            f = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            tq = math.sqrt(w3 * w3 + w4 * w4 + w5 * w5)
            self.kind = "implausible_wrench"
            self.message = (
                f"implausible_wrench: |F| = {f:.0f} N, |tau| = {tq:.1f} N·m exceeds the plausibility limit "
                f"({self.force_limit:g} N, {self.torque_limit:g} N·m): an F/T sensor fault, not contact; the "
                "sample is discarded (not filtered, not fed to the admittance or the stop) and the last good "
                "reference is held"
            )
        return self.BAD
