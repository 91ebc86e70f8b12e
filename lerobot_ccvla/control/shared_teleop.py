"""Force-compensated shared teleoperation (paper §III-B), as numpy math with no MuJoCo and no robot I/O.

The paper's compensated virtual impedance
-----------------------------------------
A position-controlled robot pressed by an operator a distance Δx_o "into" a rigid environment of stiffness
K_e feels ``F = K_e Δx_o``: a millimetre of operator error against a 1e5 N/m contact is 100 N, and the robot
enters a protective stop. The paper shifts the commanded reference by the compensated virtual impedance
``K_adm⁻¹ F_e`` so the robot's penetration becomes ``Δx_d = Δx_o + K_adm⁻¹ F_e`` and (eq. 9–12)::

    −F_e = K_e (Δx_o + K_adm⁻¹ F_e)   ⇒   −F_e = K_e (I + K_e K_adm⁻¹)⁻¹ Δx_o = K_enew Δx_o,   K_enew < K_e.

For diagonal K_e, K_adm this is the series connection of two springs, ``1/K_enew = 1/K_e + 1/K_adm``: against
a rigid surface (K_e ≫ K_adm) the operator feels ≈ K_adm.

How it is realised (and why not literally)
-------------------------------------------
A literal ``x_cmd = x_h + K_adm⁻¹ F_ext`` evaluated at 500 Hz is unstable even in free space (the F/T reading
includes the tool's inertial force m·a, which an algebraic force-to-position shift feeds straight back: in
the sim the sensor then oscillates at ≈ 1 kN with no contact). It is therefore realised as the *admittance*

    M ẍ + D ẋ + K_adm (x − x_h) = F_ext,        D = 2ζ√(K_adm M),  M ≥ 5 kg,

i.e. VG-ACC with a fixed translational stiffness ``K = K_adm``, target ``x_d = x_h`` (the operator's pose)
and no feed-forward (F_d = 0), run at the 500 Hz control rate with VG-ACC's rate limits. The damper acts on
the robot's own velocity (VG-ACC's ``damping_reference="absolute"``), not on ẋ − ẋ_h: in contact the force
then depends only on *where* the operator is (K_adm (x − x_h)), not on how fast the device moves, which with
the relative damper added D·ẋ_h (40 N at 9 cm/s) and tripped the stop; in free space the robot follows x_h
through a first-order lag D/K_adm (0.4 s at the defaults), which the operator closes visually. Its static
solution is exactly the paper's shifted reference ``x = x_h + K_adm⁻¹ F_ext``; the mass and damper only
low-pass the shift (a stable, filtered version of the same law). Closing the loop through the environment,
``F_ext = K_e (x_e − x)`` gives ``F_ext = K_e (I + K_e K_adm⁻¹)⁻¹ (x_e − x_h)``: the paper's K_enew.
:func:`shared_controller_config` builds that VG-ACC configuration; ``compensated=False`` gives the baseline
the paper starts from (a position-controlled robot: VG-ACC's ``"position"`` mode, reference = x_h).

The operator side
-----------------
:class:`OperatorPose` integrates device twists (normalised to [−1, 1]) into the operator pose x_h, and bounds
how far x_h may lead the robot's measured pose (a *leash* of ``max_operator_force / K_adm`` per axis), so a
key held down never winds up an unbounded spring: quasi-statically the contact force stays below
``max_operator_force`` (< the 75 N stop). :func:`operator_pose_for_wrench` is what a scripted operator uses to
turn a desired contact force into an operator pose: ``x_h = x_target − K_adm⁻¹ F_d``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .rotations import quat_error, quat_from_rotvec, quat_mul
from .vgacc import VGACCConfig

__all__ = [
    "OperatorPose",
    "equivalent_stiffness",
    "operator_pose_for_wrench",
    "shared_controller_config",
]


def equivalent_stiffness(k_env, k_adm) -> np.ndarray:
    """The paper's ``K_enew = K_e (I + K_e K_adm⁻¹)⁻¹`` (N/m).

    ``k_env``, ``k_adm``: scalars, (n,) diagonals or (n, n) matrices (positive definite). Returns the same
    kind (scalar → 0-d array, vector → vector, matrix → matrix).
    """
    ke = np.asarray(k_env, dtype=float)
    ka = np.asarray(k_adm, dtype=float)
    if ke.ndim <= 1 and ka.ndim <= 1:
        if np.any(ke <= 0) or np.any(ka <= 0):
            raise ValueError(f"stiffnesses must be > 0, got K_e={ke.tolist()}, K_adm={ka.tolist()}")
        return ke / (1.0 + ke / ka)
    ke = np.diag(ke) if ke.ndim == 1 else (ke * np.eye(ka.shape[0]) if ke.ndim == 0 else ke)
    ka = np.diag(ka) if ka.ndim == 1 else (ka * np.eye(ke.shape[0]) if ka.ndim == 0 else ka)
    n = ke.shape[0]
    return ke @ np.linalg.inv(np.eye(n) + ke @ np.linalg.inv(ka))


def shared_controller_config(
    k_adm: float,
    base: VGACCConfig | None = None,
    compensated: bool = True,
    k_adm_rot: float | None = None,
    wrench_lpf_hz: float | None = None,
) -> VGACCConfig:
    """VG-ACC configuration that realises the compensated virtual impedance (see the module docstring).

    ``k_adm`` (N/m): translational K_adm; ``k_adm_rot`` (N·m/rad): rotational one (None keeps ``base.k_rot``);
    ``wrench_lpf_hz``: optional extra low-pass on the wrench fed to the admittance (None: the sensor's own);
    ``compensated=False``: the uncompensated baseline, a position-controlled robot (mode ``"position"``).
    Everything else (mass, damping, rate limits, the 75 N stop) comes from ``base``.
    """
    if not (math.isfinite(k_adm) and k_adm > 0):
        raise ValueError(f"k_adm must be a positive stiffness in N/m, got {k_adm}")
    base = base or VGACCConfig()
    if not compensated:
        return replace(base, mode="position")
    return replace(
        base,
        mode="fixed_high",
        k_max=float(k_adm),
        k_min=min(base.k_min, float(k_adm)),
        k_init=None,
        damping_reference="absolute",
        k_rot=base.k_rot if k_adm_rot is None else float(k_adm_rot),
        admittance_lpf_hz=wrench_lpf_hz,
    )


def operator_pose_for_wrench(target_pos, wrench_d, k_adm: float) -> np.ndarray:
    """Operator position (3,) m that makes the compensated robot settle at ``target_pos`` with contact force
    ``wrench_d[:3]`` (N, environment on tool): ``x_h = x_target − K_adm⁻¹ F_d`` (pressing down with F_d,z =
    +40 N puts the operator 40/K_adm below the contact height)."""
    return np.asarray(target_pos, dtype=float)[:3] - np.asarray(wrench_d, dtype=float)[:3] / float(k_adm)


class OperatorPose:
    """The operator's commanded pose x_h, integrated from device twists and leashed to the measured pose.

    ``linear_speed`` (m/s) and ``angular_speed`` (rad/s) are the speeds at full device deflection;
    ``leash`` (m) bounds |x_h − x_measured| per axis; ``leash_rot`` (rad) bounds the orientation lead.
    """

    def __init__(
        self, linear_speed: float, angular_speed: float, leash: float, leash_rot: float = 0.5
    ) -> None:
        for name, v in (
            ("linear_speed", linear_speed),
            ("angular_speed", angular_speed),
            ("leash", leash),
            ("leash_rot", leash_rot),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"OperatorPose: {name} must be > 0, got {v}")
        self.linear_speed, self.angular_speed = float(linear_speed), float(angular_speed)
        self.leash, self.leash_rot = float(leash), float(leash_rot)
        self.pos = np.zeros(3)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])

    def reset(self, pos, quat) -> None:
        """Start at the measured pose: ``pos`` (3,) m, ``quat`` (4,) wxyz (base frame)."""
        self.pos = np.asarray(pos, dtype=float).copy()
        self.quat = np.asarray(quat, dtype=float) / np.linalg.norm(quat)

    def integrate(self, twist, dt: float) -> None:
        """Advance by a normalised device twist (6,) in [−1, 1] (vx vy vz wx wy wz, base frame) for ``dt``
        s."""
        tw = np.clip(np.asarray(twist, dtype=float).reshape(6), -1.0, 1.0)
        self.pos = self.pos + self.linear_speed * dt * tw[:3]
        dq = quat_from_rotvec(self.angular_speed * dt * tw[3:])
        self.quat = quat_mul(dq, self.quat)
        self.quat /= np.linalg.norm(self.quat)

    def set(self, pos, quat) -> None:
        """Set an absolute operator pose (scripted operators)."""
        self.pos = np.asarray(pos, dtype=float).copy()
        self.quat = np.asarray(quat, dtype=float) / np.linalg.norm(quat)

    def leash_to(self, pos_measured, quat_measured) -> None:
        """Clamp x_h to within the leash of the measured pose (position per axis, orientation by angle)."""
        p = np.asarray(pos_measured, dtype=float)
        self.pos = p + np.clip(self.pos - p, -self.leash, self.leash)
        err = quat_error(self.quat, quat_measured)  # rotvec of q_h ⊗ q_meas⁻¹ (base frame)
        ang = float(np.linalg.norm(err))
        if ang > self.leash_rot:
            self.quat = quat_mul(
                quat_from_rotvec(err * (self.leash_rot / ang)), np.asarray(quat_measured, float)
            )
