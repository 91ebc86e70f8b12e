"""VG-ACC, the VLA-guided adaptive compliance controller (robot-agnostic: numpy + math, no MuJoCo, no torch).

* :mod:`.rotations` — quaternion / rotation-vector helpers and the tool-down action convention;
* :mod:`.trajectory` — chunk → 500 Hz interpolation (min-jerk / linear position, SLERP orientation);
* :mod:`.stiffness` — the paper's variable-stiffness law and the role-aware ("directional") variant;
* :mod:`.admittance` — per-axis admittance with critical damping, integrated on the quaternion;
* :mod:`.safety` — reference rate limits, F_d ramp, wrench filter, protective stop;
* :mod:`.vgacc` — :class:`VGACC` and :class:`VGACCConfig`, the one object a robot backend uses.
"""

from .admittance import Admittance, AdmittanceOutput
from .rotations import (
    Q_TOOL_DOWN,
    action_rotvec_to_quat,
    mat_from_quat,
    quat_conj,
    quat_error,
    quat_from_mat,
    quat_from_rotvec,
    quat_mul,
    quat_to_action_rotvec,
    rotvec_from_quat,
    slerp,
)
from .safety import FeedForwardRamp, ProtectiveStop, ReferenceLimiter, WrenchFilter
from .stiffness import (
    STIFFNESS_LAWS,
    DirectionalStiffnessLaw,
    FixedStiffness,
    PaperStiffnessLaw,
    make_stiffness_law,
    stiffness_rate_bound,
)
from .trajectory import TrajectoryLayer, TrajectorySample
from .vgacc import CONTROLLER_MODES, VGACC, ControlOutput, VGACCConfig

__all__ = [
    "CONTROLLER_MODES",
    "Q_TOOL_DOWN",
    "STIFFNESS_LAWS",
    "VGACC",
    "Admittance",
    "AdmittanceOutput",
    "ControlOutput",
    "DirectionalStiffnessLaw",
    "FeedForwardRamp",
    "FixedStiffness",
    "PaperStiffnessLaw",
    "ProtectiveStop",
    "ReferenceLimiter",
    "TrajectoryLayer",
    "TrajectorySample",
    "VGACCConfig",
    "WrenchFilter",
    "action_rotvec_to_quat",
    "make_stiffness_law",
    "mat_from_quat",
    "quat_conj",
    "quat_error",
    "quat_from_mat",
    "quat_from_rotvec",
    "quat_mul",
    "quat_to_action_rotvec",
    "rotvec_from_quat",
    "slerp",
    "stiffness_rate_bound",
]
