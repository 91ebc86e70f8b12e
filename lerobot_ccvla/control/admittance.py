"""Cartesian admittance (translation + rotation, per axis, base frame, plain floats).

The law, per axis (the paper's eq. 2 with the predicted wrench as feed-forward)::

    M ẍ + D ẋ + K (x − x_d) = F_ext − F_d          (translation; rotation alike with I, K_r, D_r, τ)

``x`` is the compliant reference pose the servo tracks. In free space with F_d,z = +40 N the reference
sinks toward ``x_d,z − F_d/K`` until the contact pushes back with 40 N.

``damping_reference`` picks what the damper acts on:

* ``"relative"`` (default): ``D (ẋ − ẋ_d)`` and ``M (ẍ − ẍ_d)`` — the law is written on the deviation
  ``e = x − x_d``, so a moving target is tracked without lag (x = x_d exactly when F_ext = F_d) and the
  only path error is the force one, F/K. This is the usual admittance around a moving set-point.
* ``"absolute"``: ``D ẋ`` exactly as printed; a target moving at v lags by ``D·v/K`` (2.4 cm at 9 cm/s
  with K = 2500, ζ = 3, M = 5) — kept for the ablation.

Damping: ``D = max(2ζ√(K·M), d_min)`` per axis, recomputed every step from the current (filtered) K; the
floor keeps enough damping against stiff contact when K adapts down; :meth:`Admittance.set_contact_floor`
raises it per translational axis (VG-ACC sets it from the estimated contact stiffness). Integration:
semi-implicit Euler at ``dt``. Rotation is integrated on the quaternion (``q ← exp(ω dt) ⊗ q``, base-frame
ω), the orientation error is the quaternion log, never Euler angles. An optional
:class:`~.safety.ReferenceLimiter` clips the output; the internal state is then re-synchronised to the
clipped pose (anti-windup).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotations import _qexp, _qlog, _qmul, _qrot, _unit_quat, _vec
from .safety import ReferenceLimiter

__all__ = ["DAMPING_REFERENCES", "Admittance", "AdmittanceOutput"]

DAMPING_REFERENCES = ("relative", "absolute")


@dataclass(slots=True)
class AdmittanceOutput:
    """Compliant reference: pos (3,) m, quat (4,) (w, x, y, z), vel (3,) m/s, omega (3,) rad/s (base
    frame), damping (6,) N·s/m and N·m·s/rad used in this step."""

    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    damping: np.ndarray


def _positive3(v, what: str) -> tuple[float, float, float]:
    a = np.broadcast_to(np.asarray(v, dtype=float), (3,))
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ValueError(f"{what} must be 3 positive finite values (x, y, z), got {a.tolist()}")
    return tuple(a.tolist())


class Admittance:
    """Per-axis admittance, virtual mass ``mass`` (kg) and ``inertia`` (kg·m²); see the module docstring."""

    def __init__(
        self,
        dt: float,
        mass=(5.0, 5.0, 5.0),
        inertia=(0.5, 0.5, 0.5),
        zeta: float = 3.0,
        zeta_rot: float = 4.0,
        d_min: float = 0.0,
        d_min_rot: float = 0.0,
        damping_reference: str = "relative",
        limiter: ReferenceLimiter | None = None,
        spring_force_max: float | None = None,
    ) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt}")
        if not (zeta > 0.0 and zeta_rot > 0.0 and d_min >= 0.0 and d_min_rot >= 0.0):
            raise ValueError(
                "need zeta, zeta_rot > 0 and d_min, d_min_rot >= 0; "
                f"got {zeta}, {zeta_rot}, {d_min}, {d_min_rot}"
            )
        if damping_reference not in DAMPING_REFERENCES:
            raise ValueError(
                f"damping_reference must be one of {DAMPING_REFERENCES}, got {damping_reference!r}"
            )
        self.dt = float(dt)
        self.mass = _positive3(mass, "mass (kg)")
        self.inertia = _positive3(inertia, "inertia (kg·m²)")
        self.zeta, self.zeta_rot = float(zeta), float(zeta_rot)
        self.d_min, self.d_min_rot = float(d_min), float(d_min_rot)
        self.relative = damping_reference == "relative"
        self.limiter = limiter
        if spring_force_max is not None and not (spring_force_max > 0.0 and math.isfinite(spring_force_max)):
            raise ValueError(
                f"spring_force_max must be a positive finite force (N) or None, got {spring_force_max}"
            )
        # bound (N) on |K ⊙ (x − x_d)|, the translational spring force; None = unbounded
        self.spring_force_max = spring_force_max
        # 2ζ√M per axis, so that D = c·√K
        self._cm = [2.0 * self.zeta * math.sqrt(m) for m in self.mass] + [
            2.0 * self.zeta_rot * math.sqrt(m) for m in self.inertia
        ]
        self._dmin = (self.d_min,) * 3 + (self.d_min_rot,) * 3
        self.reset((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    # -- state ----------------------------------------------------------------------------------
    def reset(self, pos, quat) -> None:
        """Start at rest at ``pos`` (3,) m and ``quat`` (4,), with x_d = x (zero deviation)."""
        p = tuple(_vec(pos, 3, "pos").tolist())
        q = _unit_quat(quat, "quat")
        self.pos, self.quat = p, q
        self.vel = (0.0, 0.0, 0.0)
        self.omega = (0.0, 0.0, 0.0)
        self.e = [0.0, 0.0, 0.0]  # x − x_d
        self.ed = [0.0, 0.0, 0.0]  # ẋ − ẋ_d
        self.qe = (1.0, 0.0, 0.0, 0.0)  # q ⊗ q_d⁻¹
        self.we = (0.0, 0.0, 0.0)  # ω − R(q_e) ω_d
        self.damp = [0.0] * 6
        self._damp_for = None
        self.contact_floor = (0.0, 0.0, 0.0)  # extra translational damping floors (N·s/m), set per contact
        self.floor_absolute = (False, False, False)  # per axis: the floor's excess damps ẋ, not ẋ − ẋ_d
        self.damp_abs = (0.0, 0.0, 0.0)  # the part of D (N·s/m) that acts on the absolute velocity ẋ
        if self.limiter is not None:
            self.limiter.reset(p, q)

    def damping(self, stiffness) -> list[float]:
        """D (6 floats) for stiffness K (6 floats): ``max(2ζ√(K·M), d_min, contact floor)`` per axis."""
        out = []
        for i in range(6):
            d = self._cm[i] * math.sqrt(stiffness[i])
            n = max(self._dmin[i], self.contact_floor[i]) if i < 3 else self._dmin[i]
            out.append(d if d > n else n)
        return out

    def set_contact_floor(self, floor, absolute=(False, False, False)) -> None:
        """Per-step translational damping floors ``floor`` (3 floats, N·s/m; see :class:`~.vgacc.VGACC`).

        ``absolute`` (3 bools, relative damping only): on those axes the floor's excess over the nominal
        damping acts on the absolute velocity ẋ instead of ẋ − ẋ_d. The contact dynamics are the same
        (x_d moves slowly), but a target sliding into the surface no longer drags the reference in with a
        force D·ẋ_d: on a force-controlled axis the force is F_d's to command, not the target speed's."""
        floor = (float(floor[0]), float(floor[1]), float(floor[2]))
        absolute = (bool(absolute[0]), bool(absolute[1]), bool(absolute[2]))
        if floor != self.contact_floor or absolute != self.floor_absolute:
            self.contact_floor = floor
            self.floor_absolute = absolute
            self._damp_for = None  # recompute D on the next step

    # -- float hot path -------------------------------------------------------------------------
    def _step(self, xd, vd, qd, wd, K, F) -> None:
        """Advance one step. xd, vd (3), qd (4), wd (3): target pose and velocity at this step;
        K (6): stiffness; F (6): F_ext − F_d. Results in pos, quat, vel, omega, damp.

        Unrolled on purpose: this runs at 500 Hz in Python and every call / list costs ~0.1 µs."""
        dt = self.dt
        k0, k1, k2, k3, k4, k5 = K
        if K is self._damp_for:  # the same stiffness object as last step: D is unchanged
            d0, d1, d2, d3, d4, d5 = self.damp
        else:
            sqrt = math.sqrt
            c0, c1, c2, c3, c4, c5 = self._cm
            n0, n1, n2, n3, n4, n5 = self._dmin
            d0, d1, d2 = c0 * sqrt(k0), c1 * sqrt(k1), c2 * sqrt(k2)
            d3, d4, d5 = c3 * sqrt(k3), c4 * sqrt(k4), c5 * sqrt(k5)
            d3, d4, d5 = (d3 if d3 > n3 else n3), (d4 if d4 > n4 else n4), (d5 if d5 > n5 else n5)
            d = [d0 if d0 > n0 else n0, d1 if d1 > n1 else n1, d2 if d2 > n2 else n2]
            da = [0.0, 0.0, 0.0]
            for i in range(3):
                c = self.contact_floor[i]
                if c > d[i]:
                    if self.floor_absolute[i] and self.relative:
                        da[i] = c - d[i]
                    d[i] = c
            d0, d1, d2 = d
            self.damp = (d0, d1, d2, d3, d4, d5)
            self.damp_abs = (da[0], da[1], da[2])
            # cache only for immutable K (VG-ACC passes a new tuple whenever the stiffness changes)
            self._damp_for = K if type(K) is tuple else None
        f0, f1, f2, t0, t1, t2 = F
        m0, m1, m2 = self.mass
        i0, i1, i2 = self.inertia
        if self.relative:
            # translation on e = x − x_d
            e0, e1, e2 = self.e
            g0, g1, g2 = self.ed
            a0, a1, a2 = self.damp_abs  # D·ė with D = d_rel + d_abs, plus d_abs·ẋ_d: d_abs damps ẋ
            s0, s1, s2 = k0 * e0, k1 * e1, k2 * e2
            if self.spring_force_max is not None:
                s0, s1, s2 = self._spring(s0, s1, s2)
            g0 += dt * (f0 - d0 * g0 - s0 - a0 * vd[0]) / m0
            g1 += dt * (f1 - d1 * g1 - s1 - a1 * vd[1]) / m1
            g2 += dt * (f2 - d2 * g2 - s2 - a2 * vd[2]) / m2
            e0, e1, e2 = e0 + dt * g0, e1 + dt * g1, e2 + dt * g2
            self.e = [e0, e1, e2]
            self.ed = [g0, g1, g2]
            x = (xd[0] + e0, xd[1] + e1, xd[2] + e2)
            # rotation on q_e = q ⊗ q_d⁻¹
            qw, qx, qy, qz = self.qe
            r0, r1, r2 = _qlog(qw, qx, qy, qz)
            u0, u1, u2 = self.we
            u0 += dt * (t0 - d3 * u0 - k3 * r0) / i0
            u1 += dt * (t1 - d4 * u1 - k4 * r1) / i1
            u2 += dt * (t2 - d5 * u2 - k5 * r2) / i2
            qe = _qmul(*_qexp(u0 * dt, u1 * dt, u2 * dt), qw, qx, qy, qz)
            q = _qmul(*qe, *qd)
            lim = self.limiter
            if lim is None:
                self._commit(x, q, xd, vd, qd, wd, None, (u0, u1, u2), qe)
                return
            # common path inlined: limiter, then re-sync only what was clipped
            p0, p1, p2, clipped_t = lim.translate(*x)
            q0, q1, q2, q3, clipped_r = lim.rotate(*q)
            self.pos = (p0, p1, p2)
            self.quat = (q0, q1, q2, q3)
            self.vel = v = lim.vel
            self.omega = w = lim.omega
            if clipped_t:
                self.e = [p0 - xd[0], p1 - xd[1], p2 - xd[2]]
                self.ed = [v[0] - vd[0], v[1] - vd[1], v[2] - vd[2]]
            if clipped_r:
                qe = _qmul(q0, q1, q2, q3, qd[0], -qd[1], -qd[2], -qd[3])
                rw = _qrot(*qe, *wd)
                self.we = (w[0] - rw[0], w[1] - rw[1], w[2] - rw[2])
            else:
                self.we = (u0, u1, u2)
            self.qe = qe
            return
        x0, v0 = self.pos, self.vel
        s0, s1, s2 = k0 * (x0[0] - xd[0]), k1 * (x0[1] - xd[1]), k2 * (x0[2] - xd[2])
        if self.spring_force_max is not None:
            s0, s1, s2 = self._spring(s0, s1, s2)
        v = (
            v0[0] + dt * (f0 - d0 * v0[0] - s0) / m0,
            v0[1] + dt * (f1 - d1 * v0[1] - s1) / m1,
            v0[2] + dt * (f2 - d2 * v0[2] - s2) / m2,
        )
        x = (x0[0] + dt * v[0], x0[1] + dt * v[1], x0[2] + dt * v[2])
        q0, w0 = self.quat, self.omega
        qdw, qdx, qdy, qdz = qd
        r0, r1, r2 = _qlog(*_qmul(*q0, qdw, -qdx, -qdy, -qdz))
        we = (
            w0[0] + dt * (t0 - d3 * w0[0] - k3 * r0) / i0,
            w0[1] + dt * (t1 - d4 * w0[1] - k4 * r1) / i1,
            w0[2] + dt * (t2 - d5 * w0[2] - k5 * r2) / i2,
        )
        q = _qmul(*_qexp(we[0] * dt, we[1] * dt, we[2] * dt), *q0)
        self._commit(x, q, xd, vd, qd, wd, v, we, None)

    def _spring(self, s0: float, s1: float, s2: float) -> tuple[float, float, float]:
        """The translational spring force K ⊙ (x − x_d) (N), scaled down to ``spring_force_max`` (set) if
        longer; callers skip it while the bound is off (500 Hz hot path)."""
        cap = self.spring_force_max
        ss = s0 * s0 + s1 * s1 + s2 * s2
        if ss > cap * cap:
            c = cap / math.sqrt(ss)
            return s0 * c, s1 * c, s2 * c
        return s0, s1, s2

    def _track(self, xd, vd, qd, wd) -> None:
        """Position mode: the reference is the target itself (then the limiter)."""
        self.damp = [0.0] * 6
        self._damp_for = None
        self.e = [0.0, 0.0, 0.0]
        self.ed = [0.0, 0.0, 0.0]
        we = (0.0, 0.0, 0.0) if self.relative else tuple(wd)
        self._commit(tuple(xd), tuple(qd), xd, vd, qd, wd, tuple(vd), we, (1.0, 0.0, 0.0, 0.0))

    def _hold(self, xd, vd, qd, wd) -> None:
        """Keep the current pose at zero velocity; the state is re-expressed against the target (xd, qd)."""
        p, q = self.pos, self.quat
        self.vel = (0.0, 0.0, 0.0)
        self.omega = (0.0, 0.0, 0.0)
        self.e = [p[i] - xd[i] for i in range(3)]
        self.ed = [-vd[i] for i in range(3)]
        qe = _qmul(*q, qd[0], -qd[1], -qd[2], -qd[3])
        self.qe = qe
        rw = _qrot(*qe, *wd)
        self.we = (-rw[0], -rw[1], -rw[2]) if self.relative else (0.0, 0.0, 0.0)
        if self.limiter is not None:
            self.limiter.halt()

    def _commit(self, x, q, xd, vd, qd, wd, v_abs, we, qe) -> None:
        """Apply the limiter to the proposed pose and store a consistent state.

        Relative mode: the state is (e, ė, q_e, ω_e) and ``v_abs`` is unused; absolute mode: the state is
        (pos, vel, quat, ω) with ``v_abs`` the new velocity and ``we`` the new ω (``qe`` unused).
        """
        lim = self.limiter
        clipped_t = clipped_r = False
        if lim is not None:
            x0, x1, x2, clipped_t = lim.translate(*x)
            x = (x0, x1, x2)
            q0, q1, q2, q3, clipped_r = lim.rotate(*q)
            q = (q0, q1, q2, q3)
        else:
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self.pos, self.quat = x, q
        if self.relative:
            if clipped_t:
                v = lim.vel
                self.e = [x[i] - xd[i] for i in range(3)]
                self.ed = [v[i] - vd[i] for i in range(3)]
            if lim is not None:
                self.vel = lim.vel
                self.omega = lim.omega
                if clipped_r:
                    qe = _qmul(*q, qd[0], -qd[1], -qd[2], -qd[3])
                    rw = _qrot(*qe, *wd)
                    w = lim.omega
                    we = (w[0] - rw[0], w[1] - rw[1], w[2] - rw[2])
            else:
                ed = self.ed
                self.vel = (vd[0] + ed[0], vd[1] + ed[1], vd[2] + ed[2])
                rw = _qrot(*qe, *wd)
                self.omega = (we[0] + rw[0], we[1] + rw[1], we[2] + rw[2])
            self.qe = qe
            self.we = tuple(we)
        else:
            self.vel = lim.vel if clipped_t else tuple(v_abs)
            self.omega = lim.omega if clipped_r else tuple(we)
            self.e = [x[i] - xd[i] for i in range(3)]

    # -- public (validating, numpy) -------------------------------------------------------------
    def step(
        self,
        target_pos,
        target_quat,
        stiffness,
        wrench_error,
        target_vel=None,
        target_omega=None,
    ) -> AdmittanceOutput:
        """One step toward ``target_pos`` (3,) / ``target_quat`` (4,) with ``stiffness`` (6,) N/m, N·m/rad
        and ``wrench_error`` = F_ext − F_d (6,); optional target velocity (3,) m/s and ω (3,) rad/s."""
        xd = tuple(_vec(target_pos, 3, "target_pos").tolist())
        qd = _unit_quat(target_quat, "target_quat")
        K = _vec(stiffness, 6, "stiffness").tolist()
        if min(K) < 0.0:
            raise ValueError(f"stiffness must be >= 0, got {K}")
        F = _vec(wrench_error, 6, "wrench_error").tolist()
        vd = (0.0,) * 3 if target_vel is None else tuple(_vec(target_vel, 3, "target_vel").tolist())
        wd = (0.0,) * 3 if target_omega is None else tuple(_vec(target_omega, 3, "target_omega").tolist())
        self._step(xd, vd, qd, wd, K, F)
        return AdmittanceOutput(
            pos=np.array(self.pos),
            quat=np.array(self.quat),
            vel=np.array(self.vel),
            omega=np.array(self.omega),
            damping=np.array(self.damp),
        )
