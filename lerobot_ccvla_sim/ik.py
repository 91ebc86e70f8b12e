"""Kinematics of the simulated UR5e on a private ``MjData``: FK, the TCP Jacobian and damped-least-squares IK.

Everything here works in the base frame (= MuJoCo world frame) on a private ``MjData`` of the same model,
so it never disturbs the live simulation. Poses are ``(pos (3,) m, quat (4,) wxyz)`` of the ``tcp`` site.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

ARM_JOINTS: tuple[str, ...] = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def quat_error(target: np.ndarray, current: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in the base frame taking ``current`` to ``target`` (both wxyz): log(q_t q_c⁻¹)."""
    qc = np.empty(4)
    qe = np.empty(4)
    mujoco.mju_negQuat(qc, current)
    mujoco.mju_mulQuat(qe, target, qc)
    mujoco.mju_quat2Vel(out, qe, 1.0)
    return out


def normalize_quat(quat: np.ndarray, what: str = "quat") -> np.ndarray:
    """Return a unit float (4,) wxyz copy of ``quat`` or raise ``ValueError``."""
    q = np.asarray(quat, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{what} must be a finite (4,) quaternion (w, x, y, z); got {np.asarray(quat)!r}")
    n = math.sqrt(float(q @ q))
    if n < 1e-9:
        raise ValueError(f"{what} has zero norm; pass a unit quaternion (w, x, y, z)")
    return q / n


def as_vec(x: np.ndarray, n: int, what: str) -> np.ndarray:
    """Return ``x`` as a finite float (n,) array or raise ``ValueError`` naming ``what``."""
    v = np.asarray(x, dtype=float).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be a finite array of shape ({n},); got {np.asarray(x)!r}")
    return v


class ArmKinematics:
    """FK / Jacobian / IK for the six arm joints of ``model``, addressed by name.

    Args:
        model: the compiled scene (may hold task bodies and joints; they stay at ``qpos0`` here).
        tcp_site: name of the TCP site.
    """

    def __init__(self, model: mujoco.MjModel, tcp_site: str = "tcp") -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.jnt_ids = np.array([model.joint(n).id for n in ARM_JOINTS])
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in self.jnt_ids])
        self.site_id = model.site(tcp_site).id
        self.q_lo = model.jnt_range[self.jnt_ids, 0].copy()
        self.q_hi = model.jnt_range[self.jnt_ids, 1].copy()
        self._quat = np.empty(4)
        self._err = np.empty(6)
        self._eye6 = np.eye(6)

    def set_q(self, q: np.ndarray) -> None:
        """Place the private data at arm configuration ``q`` (6,) rad and run ``mj_kinematics``."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP (pos (3,), quat (4,) wxyz) of the private data's current configuration."""
        mujoco.mju_mat2Quat(self._quat, self.data.site_xmat[self.site_id])
        return self.data.site_xpos[self.site_id].copy(), self._quat.copy()

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose at arm configuration ``q`` (6,) rad: (pos (3,) m, quat (4,) wxyz), base frame."""
        self.set_q(as_vec(q, 6, "q"))
        return self.pose()

    def jacobian(self) -> np.ndarray:
        """(6, 6) geometric Jacobian of the TCP (rows: linear m/rad then angular) at the private configuration.

        All arm joints are revolute, so column i is (a_i × (p − o_i), a_i) with the joint axis a_i and
        anchor o_i from ``mj_kinematics``; no ``mj_comPos`` needed.
        """
        d = self.data
        axes = d.xaxis[self.jnt_ids]
        jac = np.empty((6, 6))
        jac[:3] = np.cross(axes, d.site_xpos[self.site_id] - d.xanchor[self.jnt_ids]).T
        jac[3:] = axes.T
        return jac

    def pose_error(self, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(6,) error (target − current): position (m) then rotation vector (rad), base frame."""
        d = self.data
        err = self._err
        err[:3] = pos - d.site_xpos[self.site_id]
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self.site_id])
        quat_error(quat, self._quat, err[3:])
        return err

    def dls_step(
        self, q: np.ndarray, pos: np.ndarray, quat: np.ndarray, damping: float, twist: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None, float]:
        """One DLS iteration from ``q``: returns (q_new (6,), q̇ for ``twist`` or None, |error| before the step).

        ``dq = Jᵀ (J Jᵀ + damping·I)⁻¹ e``; the optional twist (6,) (m/s, rad/s) is mapped with the same
        damped inverse, giving the joint velocity feed-forward.
        """
        self.set_q(q)
        err = self.pose_error(pos, quat)
        jac = self.jacobian()
        a = jac @ jac.T + damping * self._eye6
        if twist is None:
            sol = np.linalg.solve(a, err)
            return q + jac.T @ sol, None, float(np.sqrt(err @ err))
        sol = np.linalg.solve(a, np.column_stack((err, twist)))
        step = jac.T @ sol
        return q + step[:, 0], step[:, 1], float(np.sqrt(err @ err))

    def solve(
        self,
        pos: np.ndarray,
        quat: np.ndarray,
        q_init: np.ndarray,
        iterations: int = 50,
        tol: float = 1e-6,
        damping: float = 1e-6,
        max_step: float = 0.5,
    ) -> np.ndarray:
        """Iterative DLS IK for the TCP pose; returns q (6,) within the joint limits.

        Raises:
            ValueError: if the pose error is still above ``tol`` (m + rad) after ``iterations`` steps,
                i.e. the pose is out of reach or needs a better ``q_init``.
        """
        pos = as_vec(pos, 3, "pos")
        quat = normalize_quat(quat)
        q = as_vec(q_init, 6, "q_init").copy()
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        err_norm = math.inf
        for _ in range(iterations + 1):
            self.set_q(q)
            err = self.pose_error(pos, quat)
            err_norm = float(np.sqrt(err @ err))
            if err_norm < tol:
                return q
            jac = self.jacobian()
            dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * self._eye6, err)
            n = float(np.abs(dq).max())
            if n > max_step:
                dq *= max_step / n
            q = np.clip(q + dq, self.q_lo, self.q_hi)
        raise ValueError(
            f"IK did not reach pos={pos.tolist()} quat={quat.tolist()} within tol={tol} after {iterations} "
            f"iterations (residual {err_norm:.3g}); the pose may be out of reach (UR5e reach ≈ 0.85 m) or "
            f"needs a q_init closer to the solution."
        )
