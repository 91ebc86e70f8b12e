"""Quaternion and rotation-vector helpers for the 500 Hz controller (numpy + ``math``, no MuJoCo).

Conventions
-----------
* Quaternions are ``(w, x, y, z)`` (Hamilton product, like MuJoCo). ``mat(a ⊗ b) = mat(a) @ mat(b)``.
* Angular velocities and rotation vectors live in the **base frame** and act on the left:
  ``q(t + dt) = exp(ω dt) ⊗ q(t)``.
* The action / observation orientation is a rotation vector ``r`` relative to tool-down
  (``lerobot_ccvla.schema.R_TOOL_DOWN``): ``R = exp([r]) @ R_TOOL_DOWN``, i.e. ``q = exp(r) ⊗ q_tool_down``.

The public functions take array-likes, validate, and return numpy arrays. The underscore-prefixed
``_q*`` kernels work on plain floats and tuples; the controller's hot path uses those because a
numpy call on a 4-vector costs about a microsecond, far more than the arithmetic itself.
"""

from __future__ import annotations

import math

import numpy as np

from lerobot_ccvla.schema import R_TOOL_DOWN

__all__ = [
    "Q_TOOL_DOWN",
    "action_rotvec_to_quat",
    "mat_from_quat",
    "quat_conj",
    "quat_error",
    "quat_from_mat",
    "quat_from_rotvec",
    "quat_mul",
    "quat_to_action_rotvec",
    "rotvec_from_quat",
    "slerp",
]

_SMALL_ANGLE = 1e-6  # rad: below this, exp/log use Taylor series (exact to double precision)
_SMALL_RATIO = 1e-4  # |v|/w below this: log uses its series


# ----------------------------------------------------------------------------------------------
# float kernels (hot path)
# ----------------------------------------------------------------------------------------------
def _qmul(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float):
    """Hamilton product a ⊗ b on floats; returns a 4-tuple."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qexp(rx: float, ry: float, rz: float):
    """Unit quaternion of the rotation vector ``r`` (angle |r| about r/|r|); returns a 4-tuple."""
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < _SMALL_ANGLE * _SMALL_ANGLE:
        w = 1.0 - th2 / 8.0
        k = 0.5 - th2 / 48.0
    else:
        th = math.sqrt(th2)
        w = math.cos(0.5 * th)
        k = math.sin(0.5 * th) / th
    return (w, k * rx, k * ry, k * rz)


def _qlog(w: float, x: float, y: float, z: float):
    """Rotation vector of ``q`` along the shortest path (q and −q give the same result).

    ``q`` need not be normalised (any positive scale gives the same angle). Returns a 3-tuple.
    """
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n2 = x * x + y * y + z * z
    if w > 0.0 and n2 < (_SMALL_RATIO * w) ** 2:
        # atan2(n, w) / n = (1 / w) (1 − n²/(3w²) + …), error O((n/w)^4) ≈ 1e-16
        k = 2.0 / w * (1.0 - n2 / (3.0 * w * w))
    else:
        n = math.sqrt(n2)
        if n == 0.0:
            return (0.0, 0.0, 0.0)
        k = 2.0 * math.atan2(n, w) / n
    return (k * x, k * y, k * z)


def _qrot(w: float, x: float, y: float, z: float, vx: float, vy: float, vz: float):
    """Rotate the vector v by the unit quaternion q (v' = R(q) v); returns a 3-tuple."""
    # t = 2 u × v ; v' = v + w t + u × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _qnormalize(w: float, x: float, y: float, z: float):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------
def _vec(v, n: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN/Inf: {a.tolist()}")
    return a


def _unit_quat(q, what: str = "quaternion") -> tuple[float, float, float, float]:
    a = _vec(q, 4, f"{what} (w, x, y, z)")
    n = float(np.sqrt(a @ a))
    if n < 1e-9:
        raise ValueError(
            f"{what} has (near) zero norm {n:g}; a rotation needs a unit quaternion (w, x, y, z)"
        )
    return (a[0] / n, a[1] / n, a[2] / n, a[3] / n)


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------
def quat_mul(q1, q2) -> np.ndarray:
    """Hamilton product ``q1 ⊗ q2`` of two (4,) quaternions (w, x, y, z); not normalised."""
    a = _vec(q1, 4, "q1")
    b = _vec(q2, 4, "q2")
    return np.array(_qmul(*a.tolist(), *b.tolist()))


def quat_conj(q) -> np.ndarray:
    """Conjugate (= inverse for a unit quaternion) of a (4,) quaternion (w, x, y, z)."""
    a = _vec(q, 4, "q")
    return np.array([a[0], -a[1], -a[2], -a[3]])


def quat_from_rotvec(r) -> np.ndarray:
    """Unit quaternion (4,) of a base-frame rotation vector ``r`` (3,) in rad."""
    return np.array(_qexp(*_vec(r, 3, "rotation vector").tolist()))


def rotvec_from_quat(q) -> np.ndarray:
    """Rotation vector (3,) in rad, |r| ≤ π, of a quaternion (the shortest of q and −q)."""
    return np.array(_qlog(*_unit_quat(q)))


def mat_from_quat(q) -> np.ndarray:
    """3×3 rotation matrix of a quaternion (normalised first)."""
    w, x, y, z = _unit_quat(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_mat(R) -> np.ndarray:
    """Unit quaternion (4,), sign chosen so w ≥ 0, of a 3×3 rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"rotation matrix must have shape (3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("rotation matrix contains NaN/Inf")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = m.tolist()
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    q = _qnormalize(*q)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return np.array(q)


Q_TOOL_DOWN: tuple[float, float, float, float] = tuple(quat_from_mat(R_TOOL_DOWN).tolist())  # (0, 1, 0, 0)


def slerp(q0, q1, s: float) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (s = 0) to ``q1`` (s = 1) along the shortest geodesic.

    ``q1`` and ``−q1`` give the same rotation path. Computed as ``exp(s · log(q1 ⊗ q0⁻¹)) ⊗ q0``, which is
    exact at constant angular rate and stays well conditioned when q0 ≈ q1 (series log/exp).
    ``s`` outside [0, 1] extrapolates along the same geodesic. Returns a unit (4,) quaternion.
    """
    a = _unit_quat(q0, "q0")
    b = _unit_quat(q1, "q1")
    s = float(s)
    if not math.isfinite(s):
        raise ValueError(f"slerp parameter s must be finite, got {s}")
    rx, ry, rz = _qlog(*_qmul(*b, a[0], -a[1], -a[2], -a[3]))
    return np.array(_qnormalize(*_qmul(*_qexp(s * rx, s * ry, s * rz), *a)))


def quat_error(q, q_ref) -> np.ndarray:
    """Orientation error: the base-frame rotation vector (3,) of ``q ⊗ q_ref⁻¹`` (log map, |e| ≤ π).

    It is the rotation that takes ``q_ref`` to ``q``: ``q = exp(e) ⊗ q_ref``.
    """
    a = _unit_quat(q, "q")
    b = _unit_quat(q_ref, "q_ref")
    return np.array(_qlog(*_qmul(*a, b[0], -b[1], -b[2], -b[3])))


def action_rotvec_to_quat(r) -> np.ndarray:
    """Quaternion (4,) of an action/state orientation ``r`` (3,): ``R = exp([r]) @ R_TOOL_DOWN``."""
    return np.array(_qmul(*_qexp(*_vec(r, 3, "action rotation vector").tolist()), *Q_TOOL_DOWN))


def quat_to_action_rotvec(q) -> np.ndarray:
    """Action/state orientation ``r`` (3,) of a quaternion: ``r = log(q ⊗ q_tool_down⁻¹)``."""
    tw, tx, ty, tz = Q_TOOL_DOWN
    return np.array(_qlog(*_qmul(*_unit_quat(q), tw, -tx, -ty, -tz)))


def _action_rotvec_to_quat_f(rx: float, ry: float, rz: float):
    """Float version of :func:`action_rotvec_to_quat` (no validation)."""
    return _qmul(*_qexp(rx, ry, rz), *Q_TOOL_DOWN)
