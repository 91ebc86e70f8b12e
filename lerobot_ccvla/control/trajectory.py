"""Asynchronous action-trajectory layer: a chunk of 13-D actions at the policy rate → 500 Hz references.

A chunk ``actions[i]`` (action convention of ``lerobot_ccvla.schema``: ``tcp.{x,y,z,rx,ry,rz}``,
``gripper.width``, ``wrench.{fx..tz}``) is the target reached at ``t_start + (i + 1)·dt``. The path starts
from the layer's **own current reference at t_start** (sampled from the previous plan), so a chunk that
arrives mid-execution blends in with no jump in value.

* Position, ``interpolation="minjerk"`` (default): piecewise quintic (minimum-jerk) segments between the
  knots with knot velocities from central differences (the last knot keeps the last segment's mean
  velocity) and zero knot accelerations, except the first knot, which takes the current reference's
  velocity *and* acceleration. The path is C² inside a chunk and across chunk switches, and a stream of
  one-action chunks (one per policy period, as ``send_action`` does) cruises at constant speed instead
  of stopping at every action. A chunk that arrives at, or up to half a period after, the end of the
  previous one continues from that plan's end velocity.
* Position, ``interpolation="linear"``: piecewise linear (C⁰; the velocity jumps at knots).
* Orientation: SLERP on SO(3) per segment at constant angular rate (the geodesic); C⁰ at knots.
* Gripper width and wrench: piecewise linear.
* Time is continuous: any policy ``dt`` works (no tick counting). After the last action the layer holds it
  (velocity zero); before ``t_start`` it returns the start state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_ccvla.schema import ACTION_DIM

from .rotations import _action_rotvec_to_quat_f, _qexp, _qlog, _qmul, _unit_quat, _vec

__all__ = ["INTERPOLATIONS", "TrajectoryLayer", "TrajectorySample"]

INTERPOLATIONS = ("minjerk", "linear")
_POW = np.arange(6)
_DER1 = np.arange(1, 6, dtype=float)  # d/dτ of τ^i, i = 1..5
_DER2 = np.array([2.0, 6.0, 12.0, 20.0])  # d²/dτ² of τ^i, i = 2..5


@dataclass(slots=True)
class TrajectorySample:
    """The desired action at one instant (base frame, SI units).

    pos (3,) m; quat (4,) (w, x, y, z); gripper width m; wrench (6,) desired contact wrench F_d
    (environment on tool, N / N·m); vel (3,) m/s and acc (3,) m/s² of the position path; omega (3,) rad/s
    base-frame angular velocity of the orientation path.
    """

    pos: np.ndarray
    quat: np.ndarray
    gripper: float
    wrench: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    omega: np.ndarray


class TrajectoryLayer:
    """Time-indexed interpolation of action chunks (see the module docstring for the method)."""

    def __init__(self, interpolation: str = "minjerk") -> None:
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
        self.interpolation = interpolation
        self.revision = 0  # bumps whenever the plan changes (cache key of sample_block users)
        self._ready = False

    # -- setup ----------------------------------------------------------------------------------
    def reset(self, t: float, pos, quat, gripper: float, wrench=None) -> None:
        """Hold ``pos`` (3,) m, ``quat`` (4,), ``gripper`` m, ``wrench`` (6,) (default zeros) from ``t``."""
        t = _finite_float(t, "t")
        p = _vec(pos, 3, "pos").tolist()
        q = _unit_quat(quat, "quat")
        g = _finite_float(gripper, "gripper")
        w = [0.0] * 6 if wrench is None else _vec(wrench, 6, "wrench").tolist()
        self._set_hold(t, p, q, g, w)

    def _set_hold(self, t: float, p, q, g: float, w) -> None:
        self._t0 = t
        self._dt = 1.0
        self._n = 0
        self._pcoef: list[tuple[float, ...]] = []
        self._qseg: list[tuple[float, ...]] = []
        self._lseg: list[tuple[float, ...]] = []
        self._hold = (*p, *q, g, *w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.revision += 1
        self._ready = True

    def hold_current(self, t: float) -> None:
        """Replace the plan by holding the current reference at time ``t`` (value only, zero velocity)."""
        s = self._sample(t)
        self._set_hold(t, s[0:3], s[3:7], s[7], s[8:14])

    def set_chunk(self, actions, t_start: float, dt: float) -> None:
        """Plan through ``actions`` (N, 13): action i is reached at ``t_start + (i+1)·dt`` (s).

        Raises ``ValueError`` on a wrong shape, NaN/Inf, or a non-positive ``dt``; the old plan is kept.
        """
        if not self._ready:
            raise RuntimeError(
                "TrajectoryLayer.set_chunk() called before reset(); reset at the measured pose first"
            )
        a = np.asarray(actions, dtype=float)
        if a.ndim != 2 or a.shape[1] != ACTION_DIM or a.shape[0] < 1:
            raise ValueError(
                f"actions must have shape (N >= 1, {ACTION_DIM}) = tcp.{{x,y,z,rx,ry,rz}}, gripper.width, "
                f"wrench.{{fx..tz}}; got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[:5].tolist()
            raise ValueError(f"actions contain NaN/Inf at (row, col) {bad}; the chunk was rejected")
        t_start = _finite_float(t_start, "t_start")
        dt = _finite_float(dt, "dt")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0 s (the policy period, e.g. 1/fps), got {dt}")

        end = self._t0 + self._n * self._dt
        if self._n > 0 and end <= t_start <= end + 0.5 * self._dt:
            # streaming (one chunk per policy period, possibly a tick late): continue from the left limit at
            # the end of the old plan, so consecutive chunks join with continuous velocity, no stop-and-go
            s = self._eval(self._n - 1, 1.0)
        else:
            s = self._sample(t_start)
        n = a.shape[0]
        rows = a.tolist()
        # knots 0..n: 0 = the current reference, k = action k-1
        P = [list(s[0:3])] + [r[0:3] for r in rows]
        Q = [tuple(s[3:7])]
        for r in rows:  # keep consecutive knots in one hemisphere so the output quaternion never flips sign
            qk = _action_rotvec_to_quat_f(r[3], r[4], r[5])
            qp = Q[-1]
            if qk[0] * qp[0] + qk[1] * qp[1] + qk[2] * qp[2] + qk[3] * qp[3] < 0.0:
                qk = (-qk[0], -qk[1], -qk[2], -qk[3])
            Q.append(qk)
        L = [[s[7], *s[8:14]]] + [r[6:13] for r in rows]

        pcoef = []
        if self.interpolation == "linear":
            for k in range(n):
                p0, p1 = P[k], P[k + 1]
                c = []
                for j in range(3):
                    c.extend((p0[j], p1[j] - p0[j], 0.0, 0.0, 0.0, 0.0))
                pcoef.append(tuple(c))
        else:
            V = [list(s[14:17])]
            for k in range(1, n):
                V.append([(P[k + 1][j] - P[k - 1][j]) / (2.0 * dt) for j in range(3)])
            # last knot: keep the final segment's mean velocity, so that a stream of chunks cruises smoothly
            # (a chunk that is not followed by another stops there and holds; the reference limiter and the
            # admittance absorb that one step in velocity)
            V.append([(P[n][j] - P[n - 1][j]) / dt for j in range(3)])
            A0 = s[17:20]
            h = dt
            for k in range(n):
                c = []
                for j in range(3):
                    p0, p1 = P[k][j], P[k + 1][j]
                    v0, v1 = V[k][j] * h, V[k + 1][j] * h
                    a0 = A0[j] * h * h if k == 0 else 0.0
                    d = p1 - p0
                    # quintic Hermite with p, p', p'' given at τ = 0, 1 (p''(1) = 0): the min-jerk segment
                    c.extend(
                        (
                            p0,
                            v0,
                            0.5 * a0,
                            10.0 * d - 6.0 * v0 - 4.0 * v1 - 1.5 * a0,
                            -15.0 * d + 8.0 * v0 + 7.0 * v1 + 1.5 * a0,
                            6.0 * d - 3.0 * v0 - 3.0 * v1 - 0.5 * a0,
                        )
                    )
                pcoef.append(tuple(c))

        qseg = []
        for k in range(n):
            qa, qb = Q[k], Q[k + 1]
            r = _qlog(*_qmul(*qb, qa[0], -qa[1], -qa[2], -qa[3]))
            qseg.append((*qa, *r))
        lseg = []
        for k in range(n):
            l0, l1 = L[k], L[k + 1]
            lseg.append((*l0, *[l1[j] - l0[j] for j in range(7)]))

        last = rows[-1]
        self._t0 = t_start
        self._dt = dt
        self._n = n
        self._pcoef = pcoef
        self._qseg = qseg
        self._lseg = lseg
        self.revision += 1
        self._hold = (*last[0:3], *Q[-1], *last[6:13], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    # -- evaluation -----------------------------------------------------------------------------
    @property
    def end_time(self) -> float:
        """Time (s) at which the last action is reached and the layer starts holding."""
        return self._t0 + self._n * self._dt

    def _sample(self, t: float) -> tuple[float, ...]:
        """Float sample: pos(3), quat(4), gripper, wrench(6), vel(3), acc(3), omega(3) — 23 floats."""
        u = (t - self._t0) / self._dt
        if u >= self._n:
            return self._hold
        if u < 0.0:
            u = 0.0
        k = int(u)
        return self._eval(k, u - k)

    def _eval(self, k: int, tau: float) -> tuple[float, ...]:
        """Evaluate segment ``k`` at ``tau`` ∈ [0, 1] (same layout as :meth:`_sample`)."""
        h = self._dt
        # Horner, unrolled for x, y, z (this runs at 500 Hz)
        a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5 = self._pcoef[k]
        px = a0 + tau * (a1 + tau * (a2 + tau * (a3 + tau * (a4 + tau * a5))))
        py = b0 + tau * (b1 + tau * (b2 + tau * (b3 + tau * (b4 + tau * b5))))
        pz = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        vx = (a1 + tau * (2.0 * a2 + tau * (3.0 * a3 + tau * (4.0 * a4 + tau * 5.0 * a5)))) / h
        vy = (b1 + tau * (2.0 * b2 + tau * (3.0 * b3 + tau * (4.0 * b4 + tau * 5.0 * b5)))) / h
        vz = (c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5)))) / h
        h2 = h * h
        ax = (2.0 * a2 + tau * (6.0 * a3 + tau * (12.0 * a4 + tau * 20.0 * a5))) / h2
        ay = (2.0 * b2 + tau * (6.0 * b3 + tau * (12.0 * b4 + tau * 20.0 * b5))) / h2
        az = (2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))) / h2
        qw, qx, qy, qz, rx, ry, rz = self._qseg[k]
        ew, ex, ey, ez = _qexp(tau * rx, tau * ry, tau * rz)
        g, w0, w1, w2, w3, w4, w5, dg, dw0, dw1, dw2, dw3, dw4, dw5 = self._lseg[k]
        return (
            px,
            py,
            pz,
            *_qmul(ew, ex, ey, ez, qw, qx, qy, qz),
            g + tau * dg,
            w0 + tau * dw0,
            w1 + tau * dw1,
            w2 + tau * dw2,
            w3 + tau * dw3,
            w4 + tau * dw4,
            w5 + tau * dw5,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            rx / h,
            ry / h,
            rz / h,
        )

    def sample_block(self, t0: float, dt: float, n: int) -> list[list[float]]:
        """:meth:`_sample` at ``t0 + j·dt`` for j = 0 … m−1 (m ≤ n), as lists of the same 23 floats, evaluated
        in a few small matrix products instead of m Python evaluations. The block stops at the end of the
        segment that contains ``t0`` (m ≥ 1), so every sample in it shares one set of coefficients."""
        u0 = (t0 - self._t0) / self._dt
        if u0 >= self._n:
            return [list(self._hold)] * n
        if u0 < 0.0:
            return [list(self._sample(t0))]
        k = int(u0)
        step = dt / self._dt
        m = max(1, min(n, int(math.floor((k + 1 - u0) / step - 1e-9)) + 1))
        tau = u0 - k + step * np.arange(m)
        h = self._dt
        c = np.asarray(self._pcoef[k]).reshape(3, 6)  # x, y, z rows of quintic coefficients
        powers = tau[:, None] ** _POW  # (m, 6): 1, τ, …, τ⁵
        out = np.empty((m, 23))
        out[:, 0:3] = powers @ c.T
        out[:, 14:17] = (powers[:, :5] @ (c[:, 1:] * _DER1).T) / h
        out[:, 17:20] = (powers[:, :4] @ (c[:, 2:] * _DER2).T) / (h * h)
        qw, qx, qy, qz, rx, ry, rz = self._qseg[k]
        th = math.sqrt(rx * rx + ry * ry + rz * rz)
        if th < 1e-9:
            e = np.zeros((m, 4))
            e[:, 0] = 1.0
        else:
            half = 0.5 * th * tau
            e = np.empty((m, 4))
            e[:, 0] = np.cos(half)
            e[:, 1:] = np.sin(half)[:, None] * (np.array((rx, ry, rz)) / th)
        # exp(τ r) ⊗ q_a as a matrix product: rows of e times the right-multiplication matrix of q_a
        right = np.array(
            ((qw, qx, qy, qz), (-qx, qw, -qz, qy), (-qy, qz, qw, -qx), (-qz, -qy, qx, qw)), dtype=float
        )
        out[:, 3:7] = e @ right
        ls = self._lseg[k]
        out[:, 7:14] = np.asarray(ls[0:7]) + tau[:, None] * np.asarray(ls[7:14])
        out[:, 20:23] = (rx / h, ry / h, rz / h)
        return out.tolist()

    def sample(self, t: float) -> TrajectorySample:
        """The desired action at time ``t`` (s) as a :class:`TrajectorySample`."""
        if not self._ready:
            raise RuntimeError("TrajectoryLayer.sample() called before reset()")
        s = self._sample(_finite_float(t, "t"))
        return TrajectorySample(
            pos=np.array(s[0:3]),
            quat=np.array(s[3:7]),
            gripper=s[7],
            wrench=np.array(s[8:14]),
            vel=np.array(s[14:17]),
            acc=np.array(s[17:20]),
            omega=np.array(s[20:23]),
        )


def _finite_float(v, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a real number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{what} must be finite, got {f}")
    return f
