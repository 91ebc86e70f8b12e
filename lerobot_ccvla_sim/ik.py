"""Kinematics of the simulated UR5e on a private ``MjData``: FK, the TCP Jacobian and damped-least-squares IK.

Everything here works in the base frame (= MuJoCo world frame) on a private ``MjData`` of the same model,
so it never disturbs the live simulation. Poses are ``(pos (3,) m, quat (4,) wxyz)`` of the ``tcp`` site.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

ARM_JOINTS: tuple[str, ...] = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def _index(adrs: list[int]) -> slice | np.ndarray:
    """A slice when the addresses are contiguous (cheap views), else an index array."""
    if all(b == a + 1 for a, b in zip(adrs, adrs[1:], strict=False)):
        return slice(adrs[0], adrs[-1] + 1)
    return np.array(adrs)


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
        self.data = d = mujoco.MjData(model)
        self.jnt_ids = np.array([model.joint(n).id for n in ARM_JOINTS])
        self.qpos_adr = _index([int(model.jnt_qposadr[j]) for j in self.jnt_ids])
        self.dof_adr = _index([int(model.jnt_dofadr[j]) for j in self.jnt_ids])
        self.site_id = model.site(tcp_site).id
        self.q_lo = model.jnt_range[self.jnt_ids, 0].copy()
        self.q_hi = model.jnt_range[self.jnt_ids, 1].copy()
        # Preallocated buffers and views: the servoJ path calls dls_step at 500 Hz.
        self._site_pos = d.site_xpos[self.site_id]
        self._site_mat = d.site_xmat[self.site_id]
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, 6))
        self._jac_rr = np.zeros((6, 6))  # the Jacobian factorised in _a by the last dls_step
        self._resid = np.zeros(6)  # linearised pose error left by the last damped step
        self._jdq = np.empty(6)
        self._a = np.zeros((6, 6))
        self._lam_eye = np.eye(6)
        self._lam = 1.0
        self._quat = np.empty(4)
        self._quat_c = np.empty(4)
        self._quat_e = np.empty(4)
        self._err = np.empty(6)
        self._sol = np.empty(6)
        self._dq = np.empty(6)
        self._qd = np.empty(6)

    def set_q(self, q: np.ndarray) -> None:
        """Place the private data at arm configuration ``q`` (6,) rad and run ``mj_kinematics``."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP (pos (3,), quat (4,) wxyz) of the private data's current configuration."""
        mujoco.mju_mat2Quat(self._quat, self._site_mat)
        return self._site_pos.copy(), self._quat.copy()

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose at arm configuration ``q`` (6,) rad: (pos (3,) m, quat (4,) wxyz), base frame."""
        self.set_q(as_vec(q, 6, "q"))
        return self.pose()

    def jacobian(self) -> np.ndarray:
        """(6, 6) TCP Jacobian (rows: linear m/rad, then angular) at the private configuration (after set_q).

        Returns an internal buffer; copy it to keep it.
        """
        m, d = self.model, self.data
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
        self._jac[:3] = self._jacp[:, self.dof_adr]
        self._jac[3:] = self._jacr[:, self.dof_adr]
        return self._jac

    def pose_error(self, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(6,) error (target − current): position (m), rotation vector (rad), base frame; internal buffer."""
        err = self._err
        np.subtract(pos, self._site_pos, out=err[:3])
        mujoco.mju_mat2Quat(self._quat, self._site_mat)
        mujoco.mju_negQuat(self._quat_c, self._quat)
        mujoco.mju_mulQuat(self._quat_e, quat, self._quat_c)
        mujoco.mju_quat2Vel(err[3:], self._quat_e, 1.0)
        return err

    def dls_step(
        self,
        q: np.ndarray,
        pos: np.ndarray,
        quat: np.ndarray,
        damping: float,
        twist: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """One DLS iteration from ``q`` (6,): returns (q_new (6,), q̇ (6,) for ``twist`` or None).

        ``dq = Jᵀ (J Jᵀ + damping·I)⁻¹ e`` with e the pose error; the optional twist (6,) (m/s, rad/s) is
        mapped by the same damped inverse, which gives the joint-velocity feed-forward. ``quat`` must be unit.
        """
        self.set_q(q)
        err = self.pose_error(pos, quat)
        jac = self.jacobian()
        a = self._a
        mujoco.mju_mulMatMatT(a, jac, jac)
        if damping != self._lam:
            self._lam_eye = np.eye(6) * damping
            self._lam = damping
        a += self._lam_eye
        mujoco.mju_cholFactor(a, 0.0)  # kept (with a copy of J) for resolved_rate_step
        self._jac_rr[:] = jac
        return self._damped_solve(q, err, twist)

    def _damped_solve(
        self, q: np.ndarray, err: np.ndarray, twist: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``q + Jᵀ(J Jᵀ + λI)⁻¹ err`` (and the same map of ``twist``) with the factor in ``_a`` and J in
        ``_jac_rr``; records the linearised residual ``err − J dq`` for :meth:`resolved_rate_step`."""
        a, jac = self._a, self._jac_rr
        mujoco.mju_cholSolve(self._sol, a, err)
        mujoco.mju_mulMatTVec(self._dq, jac, self._sol)
        mujoco.mju_mulMatVec(self._jdq, jac, self._dq)
        np.subtract(err, self._jdq, out=self._resid)
        q_new = q + self._dq
        if twist is None:
            return q_new, None
        mujoco.mju_cholSolve(self._sol, a, twist)
        qd = np.empty(6)
        mujoco.mju_mulMatTVec(qd, jac, self._sol)
        return q_new, qd

    def resolved_rate_step(
        self, q: np.ndarray, dx: tuple[float, ...], twist: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``q + J⁺ (dx + r)`` with the damped inverse factorised by the last :meth:`dls_step` (its Jacobian
        and damping): ``dx`` 6 floats (m, rad; base frame) = the target's increment since the last step, ``r``
        the linearised residual the damped steps left so far (so the result tracks like a DLS step on the
        FK error, to second order); optional ``twist`` (6,) mapped the same way."""
        err = self._err
        err[:] = dx
        err += self._resid
        return self._damped_solve(q, err, twist)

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
            dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
            n = float(np.abs(dq).max())
            if n > max_step:
                dq *= max_step / n
            q = np.clip(q + dq, self.q_lo, self.q_hi)
        raise ValueError(
            f"IK did not reach pos={pos.tolist()} quat={quat.tolist()} within tol={tol} after {iterations} "
            f"iterations (residual {err_norm:.3g}); the pose may be out of reach (UR5e reach ≈ 0.85 m) or "
            f"needs a q_init closer to the solution."
        )
