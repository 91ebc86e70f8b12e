"""Configuration of the VG-ACC controller (:class:`VGACCConfig`): every gain, limit and mode, validated.

The controller itself, and what each field does inside its step, is :mod:`lerobot_ccvla.control.vgacc`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .admittance import DAMPING_REFERENCES
from .stiffness import STIFFNESS_LAWS
from .trajectory import INTERPOLATIONS

CONTROLLER_MODES = ("variable", "fixed_low", "fixed_high", "position")
FORCE_TRACKING = ("auto", "on", "off")
MIN_STABLE_MASS = 5.0  # kg: the smallest translational virtual mass that was stable in the sim (DESIGN.md §5)
MIN_DAMPING_RATIO = 1.0  # ζ of D = 2ζ√(K·M): at least critically damped
MAX_DAMPING_RATIO = 10.0


def vgacc_config_with(overrides: dict | None, **base) -> VGACCConfig:
    """A :class:`VGACCConfig` from ``base`` fields plus user ``overrides``
    (``--env.vgacc='{f_demand_on: 10}'``).

    ``overrides`` names VGACCConfig fields; a YAML list becomes the tuple the field holds. Raises
    ``ValueError`` naming an unknown field (with the valid ones) or a field also set in ``base`` (say it
    once: e.g. the mode is ``--env.controller_mode``); the values are checked by VGACCConfig's own rules.
    """
    overrides = dict(overrides or {})
    known = {f.name for f in fields(VGACCConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown VG-ACC field(s) {unknown}; valid: {sorted(known)}")
    twice = sorted(k for k in overrides if k in base and base[k] is not None)
    if twice:
        raise ValueError(
            f"VG-ACC field(s) {twice} set twice (by a dedicated flag and in the overrides "
            f"{ {k: overrides[k] for k in twice} }); set each once"
        )
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return VGACCConfig(**{**base, **overrides})


@dataclass
class VGACCConfig:
    """Configuration of :class:`VGACC`. Defaults follow the paper and the measured sim facts."""

    mode: str = (
        "variable"  # "variable" | "fixed_low" (K=k_min) | "fixed_high" (K=k_max) | "position" (no VG-ACC)
    )
    stiffness_law: str = "directional"  # law of the "variable" mode: "directional" | "paper" | "paper_ema"
    dt: float = 0.002  # control period (s); 500 Hz
    interpolation: str = "minjerk"  # trajectory position interpolation: "minjerk" | "linear"
    damping_reference: str = "relative"  # damper on ẋ − ẋ_d ("relative") or on ẋ as printed ("absolute")
    k_min: float = 400.0  # translational stiffness lower bound K_min (N/m), the paper's value
    k_max: float = 2500.0  # translational stiffness upper bound K_max (N/m), the paper's value
    k_init: float | None = (
        None  # variable mode start K (N/m); None = the law's own (paper: K_min, directional: K_max)
    )
    k_rot: float = 100.0  # rotational stiffness (N·m/rad), fixed in every mode
    mass: tuple[float, float, float] = (
        5.0,
        5.0,
        5.0,
    )  # translational virtual mass (kg); < 5 kg was unstable in sim
    inertia: tuple[float, float, float] = (0.5, 0.5, 0.5)  # rotational virtual inertia (kg·m²)
    zeta: float = 3.0  # damping ratio ζ of D = 2ζ√(K·M) (translation); also ζ of the stiffness-rate bound
    zeta_rot: float = 4.0  # damping ratio for rotation
    d_min: float = 100.0  # damping floor (N·s/m) against stiff contact when K is low
    d_min_rot: float = 5.0  # rotational damping floor (N·m·s/rad)
    contact_damping_ratio: float = 1.3  # ζ_c of the floor 2ζ_c√(K_e·M), K_e = estimated contact stiffness
    contact_force_gate: float = 1.0  # |F| (N, filtered, per axis) above which an axis counts as in contact
    contact_memory_s: float = 0.045  # decay time (s) of the K_e estimate while an axis is out of contact
    stiffness_update_every: int = 5  # control steps per stiffness update (1 = every step; 5 = 10 ms)
    lam: float = 2.0  # λ of α = λ|F_err| ((N/m)/N per update)
    beta: float = 0.5  # stiffness low-pass coefficient β, 0 < β ≤ 1
    omega: float = 10.0  # ω (rad/s) of the rate bound K̇ < 2ω√K³/(√K + 2ζω)
    alpha_min: float = 40.0  # directional law: minimum step (N/m per update) so K always reaches its bound
    f_demand_on: float = 5.0  # directional law: |F_d| (N) above which an axis is force-controlled
    f_demand_off: float = 2.0  # directional law: |F_d| (N) below which (for t_release) it is released
    f_contact_on: float = 30.0  # directional law: unexpected |F_err| (N) that softens a free axis ...
    f_contact_off: float = 15.0  # ... until |F_err| falls below this (N) for t_release
    t_contact_on: float = 0.05  # directional law: persistence (s) before an unexpected force softens an axis
    t_release: float = 0.2  # directional law: dwell (s) before an axis goes back to stiff
    wrench_lpf_hz: float = 30.0  # cut-off (Hz) of the wrench low-pass used by the stiffness law and the stop
    admittance_lpf_hz: float | None = (
        None  # optional low-pass (Hz) on the wrench fed to the admittance; None = raw
    )
    v_max: float = 0.25  # reference speed limit (m/s)
    approach_speed: float | None = (
        0.05  # guarded approach: reference speed (m/s) toward a demanded contact not yet touched; None = off
    )
    slide_speed: float | None = (
        0.08  # pressing a touched contact: reference speed (m/s) across the force demand; None = off
    )
    slide_accel: float = 0.5  # pressing a touched contact: reference acceleration (m/s²) across the demand
    a_max: float = 2.0  # reference acceleration limit (m/s²); braking is never limited
    w_max: float = 1.0  # reference angular speed limit (rad/s)
    alpha_max: float = 10.0  # reference angular acceleration limit (rad/s²)
    ff_ramp_s: float = 0.5  # a rise of F_d reaches its commanded value within this time (s); 0 = no ramp
    ff_ramp_force_ref: float = (
        10.0  # smallest force (N) the ramp rate is scaled to (rate = max(|F_d|, ref)/ramp)
    )
    ff_ramp_torque_ref: float = 1.0  # same for torques (N·m)
    stop_force: float = 75.0  # protective stop: filtered |F| limit (N), latched until reset()
    spring_force_max: float | None = (
        None  # bound (N) on the admittance's spring force |K(x − x_d)| (pose errors), e.g. 40; None = off
    )
    stop_torque: float | None = None  # optional filtered |τ| limit (N·m)
    # breakthrough guard: a pushing contact's filtered |F| falling more than this (N) within
    # breakthrough_window_s while the reference moves into it holds the reference until the next chunk;
    # None: off
    breakthrough_drop_n: float | None = None
    breakthrough_window_s: float = 0.05  # window (s) of the breakthrough guard's force maximum
    breakthrough_min_speed: float = 0.005  # reference speed (m/s) into the contact above which a drop counts
    stop_backoff_m: float = 0.01  # after a trip, back the reference off along the contact normal by this (m)
    stop_backoff_speed: float = 0.05  # back-off speed (m/s)
    force_tracking: str = "auto"  # integral force tracking along F_d: auto (variable+directional) | on | off
    ft_gain: float = 10.0  # k_i of the force integral (1/s): its time constant is 1/k_i
    ft_max_excursion: float = 0.08  # bound on the integral's pose correction φ/K along F_d (m)
    ft_contact_force: float = 1.0  # integrate only while the measured force along F_d exceeds this (N)
    # seek: a force demanded (|F_d| >= f_demand_on) and not felt moves the reference toward the contact at
    # this speed (m/s) through the force integral, up to ft_max_excursion past K⁻¹F_d; None: off (frozen)
    seek_speed: float | None = None
    ft_leak_s: float = 0.05  # decay time constant (s) of the integral after the demand is released
    ft_drag_gain: float = 5.0  # 1/s: rate of the tangential drag compensation while pressing (0 = off)
    ft_drag_mu: float = 0.5  # the drag compensation is bounded by this × |F_d| (a friction coefficient)
    # -- fault handling (module docstring, "Faults")
    sensor_fault_force: float | None = None  # |F| (N) of an F/T sample that is a sensor fault; None: 10×stop
    sensor_fault_torque: float | None = None  # |τ| (N·m) likewise; None: 10 × stop_torque (or 0.1 m × force)
    sensor_timeout_s: float = 0.02  # an F/T sample older than this (s) is stale: hold the reference
    sensor_noise_std: float | None = 25.0  # report an F/T noise burst above this rms per axis (N); None = off
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = (
        None  # (min xyz, max xyz) box (m, base frame) chunk targets are clamped into; None = no box
    )
    chunk_timeout_s: float | None = None  # s after the last chunk ended before F_d ramps down; None = never
    chunk_ramp_s: float = 0.5  # F_d ramps linearly to zero over this (s) once the chunks stopped coming

    def __post_init__(self) -> None:
        bad: list[str] = []

        def need(ok: bool, msg: str) -> None:
            if not ok:
                bad.append(msg)

        def pos(name: str) -> None:
            v = getattr(self, name)
            need(isinstance(v, int | float) and math.isfinite(v) and v > 0, f"{name}={v!r} must be > 0")

        need(self.mode in CONTROLLER_MODES, f"mode={self.mode!r} must be one of {CONTROLLER_MODES}")
        need(
            self.force_tracking in FORCE_TRACKING,
            f"force_tracking={self.force_tracking!r} must be one of {FORCE_TRACKING}",
        )
        need(
            self.stiffness_law in STIFFNESS_LAWS,
            f"stiffness_law={self.stiffness_law!r} not in {STIFFNESS_LAWS}",
        )
        need(
            self.interpolation in INTERPOLATIONS,
            f"interpolation={self.interpolation!r} not in {INTERPOLATIONS}",
        )
        need(
            self.damping_reference in DAMPING_REFERENCES,
            f"damping_reference={self.damping_reference!r} not in {DAMPING_REFERENCES}",
        )
        for name in (
            "dt", "k_min", "k_max", "k_rot", "zeta", "zeta_rot", "omega", "beta", "wrench_lpf_hz",
            "v_max", "a_max", "w_max", "alpha_max", "ff_ramp_force_ref", "ff_ramp_torque_ref", "stop_force",
            "stop_backoff_speed", "ft_max_excursion", "ft_leak_s",
        ):  # fmt: skip
            pos(name)
        if not bad:
            need(self.k_min <= self.k_max, f"k_min={self.k_min} must be <= k_max={self.k_max}")
            need(self.beta <= 1.0, f"beta={self.beta} must be in (0, 1]")
            need(self.dt <= 0.1, f"dt={self.dt} s is not a control period (expected ~0.002)")
        if self.k_init is not None:
            need(self.k_min <= self.k_init <= self.k_max, f"k_init={self.k_init} must lie in [k_min, k_max]")
        for name in ("mass", "inertia"):
            v = tuple(getattr(self, name))
            need(
                len(v) == 3 and all(math.isfinite(x) and x > 0 for x in v),
                f"{name}={v!r} must be 3 positive values",
            )
        m = tuple(self.mass)
        if len(m) == 3 and all(math.isfinite(x) for x in m) and min(m) < MIN_STABLE_MASS and min(m) > 0:
            bad.append(
                f"mass={m!r}: a virtual mass below {MIN_STABLE_MASS} kg was unstable against the stiff "
                "contact of the sim (DESIGN.md §5: 1 kg diverged at every K); use >= 5 kg per axis"
            )
        for name in ("zeta", "zeta_rot"):
            v = getattr(self, name)
            if isinstance(v, int | float) and math.isfinite(v) and v > 0:
                need(
                    MIN_DAMPING_RATIO <= v <= MAX_DAMPING_RATIO,
                    f"{name}={v!r} must be in [{MIN_DAMPING_RATIO}, {MAX_DAMPING_RATIO}]: below 1 the "
                    "admittance is under-damped (the paper asks for critical damping), above "
                    f"{MAX_DAMPING_RATIO} it barely moves",
                )
        pos("contact_memory_s")
        if self.approach_speed is not None:
            pos("approach_speed")
        if self.seek_speed is not None:
            pos("seek_speed")
            if self.approach_speed is not None:
                need(
                    self.seek_speed <= self.approach_speed,
                    f"seek_speed={self.seek_speed} > approach_speed={self.approach_speed}: the guarded "
                    "approach would cap the seek anyway; pick seek_speed <= approach_speed",
                )
        if self.spring_force_max is not None:
            pos("spring_force_max")
        if self.breakthrough_drop_n is not None:
            pos("breakthrough_drop_n")
        pos("breakthrough_window_s")
        v = self.breakthrough_min_speed
        need(math.isfinite(v) and v >= 0, f"breakthrough_min_speed={v!r} must be >= 0")
        if self.slide_speed is not None:
            pos("slide_speed")
            pos("slide_accel")
        for name in ("d_min", "d_min_rot", "contact_damping_ratio", "contact_force_gate", "lam", "alpha_min",
                     "f_demand_off", "f_contact_off", "t_contact_on",
                     "t_release", "ff_ramp_s", "stop_backoff_m", "ft_gain", "ft_contact_force",
                     "ft_drag_gain", "ft_drag_mu"):  # fmt: skip
            v = getattr(self, name)
            need(math.isfinite(v) and v >= 0, f"{name}={v!r} must be >= 0")
        need(
            self.f_demand_off <= self.f_demand_on,
            f"f_demand_off={self.f_demand_off} > f_demand_on={self.f_demand_on}",
        )
        need(
            self.f_contact_off <= self.f_contact_on,
            f"f_contact_off={self.f_contact_off} > f_contact_on={self.f_contact_on}",
        )
        need(
            isinstance(self.stiffness_update_every, int) and self.stiffness_update_every >= 1,
            f"stiffness_update_every={self.stiffness_update_every!r} must be an int >= 1",
        )
        if self.admittance_lpf_hz is not None:
            need(
                self.admittance_lpf_hz > 0, f"admittance_lpf_hz={self.admittance_lpf_hz} must be > 0 or None"
            )
        if self.stop_torque is not None:
            need(self.stop_torque > 0, f"stop_torque={self.stop_torque} must be > 0 or None")
        for name in ("sensor_fault_force", "sensor_fault_torque", "sensor_noise_std", "chunk_timeout_s"):
            v = getattr(self, name)
            need(
                v is None or (isinstance(v, int | float) and math.isfinite(v) and v > 0),
                f"{name}={v!r} must be > 0 or None",
            )
        for name in ("sensor_timeout_s", "chunk_ramp_s"):
            pos(name)
        if self.workspace is not None:
            try:
                lo, hi = (tuple(float(x) for x in b) for b in self.workspace)
                ok = len(lo) == len(hi) == 3 and all(math.isfinite(x) for x in (*lo, *hi))
                ok = ok and all(a < b for a, b in zip(lo, hi, strict=True))
            except (TypeError, ValueError):
                ok = False
            if ok:
                self.workspace = (lo, hi)
            else:
                bad.append(f"workspace={self.workspace!r} must be None or (min xyz, max xyz) with min < max")
        if bad:
            raise ValueError("invalid VGACCConfig: " + "; ".join(bad))
        self.mass = tuple(float(x) for x in self.mass)
        self.inertia = tuple(float(x) for x in self.inertia)

    @property
    def sensor_fault_limits(self) -> tuple[float, float]:
        """(|F| N, |τ| N·m) above which an F/T sample is a sensor fault (the defaults resolved)."""
        f = 10.0 * self.stop_force if self.sensor_fault_force is None else self.sensor_fault_force
        if self.sensor_fault_torque is not None:
            return f, self.sensor_fault_torque
        return f, 10.0 * (self.stop_torque if self.stop_torque is not None else 0.1 * self.stop_force)

    @property
    def force_tracking_active(self) -> bool:
        """Whether the force integral runs: ``on``; or ``auto`` in the variable mode with the directional
        law (the paper's law as printed and the fixed-K ablations stay plain admittance)."""
        if self.mode == "position" or self.force_tracking == "off":
            return False
        if self.force_tracking == "on":
            return True
        return self.mode == "variable" and self.stiffness_law == "directional"

    def to_dict(self) -> dict:
        """Plain dict of the fields (for logging / dataset metadata)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
