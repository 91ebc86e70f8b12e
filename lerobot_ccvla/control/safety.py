"""Safety layer of VG-ACC (plain floats): reference rate limits, feed-forward ramp, wrench filter and
protective stop, plus a cheap NaN/Inf check.

* :class:`ReferenceLimiter` bounds the compliant reference's speed and acceleration (translation: norm of
  the linear velocity / acceleration; rotation: norm of the base-frame angular velocity / acceleration).
  Velocities are taken from the pose increments themselves, so the output pose is always exactly the
  integral of the output twist. *Braking is never limited*: the acceleration bound applies only to the part
  of a velocity change that is not a pure reduction of the current velocity. Limiting deceleration would
  make the reference overshoot into a surface it has just hit (2 m/s² needs 4 mm to stop from 0.13 m/s,
  i.e. hundreds of newtons against a 1e5 N/m contact).
* :class:`FeedForwardRamp` slews the desired wrench F_d: a rise of |F_d| on an axis is limited to
  ``max(|F_d,cmd|, f_ref) / ramp_s`` per second, so F_d reaches any commanded value at most ``ramp_s`` after
  reset or after a chunk raises it sharply (0 → 40 N takes exactly 0.5 s at the default 0.5 s). A fall
  of |F_d| (toward zero) passes at once — it only withdraws the push; a sign change drops to zero first.
* :class:`WrenchFilter` is a first-order low-pass (exact discretisation ``α = 1 − exp(−2π f_c dt)``).
* :class:`ProtectiveStop` trips when the *filtered* force norm (optionally the torque norm) exceeds its limit
  and stays latched until :meth:`ProtectiveStop.reset`; raw 1–2 ms impact spikes do not trip it.
"""

from __future__ import annotations

import math

from .rotations import _qexp, _qlog, _qmul

__all__ = ["FeedForwardRamp", "ProtectiveStop", "ReferenceLimiter", "WrenchFilter", "all_finite"]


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
        ux, uy, uz = self.vel
        dx, dy, dz = vx - ux, vy - uy, vz - uz
        dvm = self.a_max * dt
        if (
            dx * dx + dy * dy + dz * dz <= dvm * dvm
            and vx * vx + vy * vy + vz * vz <= self.v_max * self.v_max
        ):
            self.pos = (px, py, pz)
            self.vel = (vx, vy, vz)
            return px, py, pz, False
        v = [vx, vy, vz]
        clipped = _limit_dv(self.vel, v, dvm, self.v_max)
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
