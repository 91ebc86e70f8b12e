"""Wrist F/T pipeline: MuJoCo force/torque sensors → environment wrench on the tool (schema.py convention).

MuJoCo's ``<force>``/``<torque>`` sensors on the jointless ``ft_body`` give what the *parent* (flange)
exerts on the child subtree (sensor housing, gripper, attached tools), in the sensor-site frame, torque
about the site. That includes the subtree's weight and inertial force. The environment's wrench on the
tool, base frame, is then

    F_env = −R f − m g,            τ_site = −R t − (c − p_site) × m g,
    τ_tcp = τ_site − (p_tcp − p_site) × F_env

with R the site orientation, m and c the subtree mass and centre of mass, g = (0, 0, −9.81). The reading
is tared at reset (like URScript ``zero_ftsensor()``); Gaussian noise is added to the raw signal, then a
first-order low-pass filter runs at the physics rate. Inertial forces of the tool (m·a) remain in it,
as on a real sensor.

Fault injection (tests, robustness studies): :meth:`FTSensor.inject_fault` plans an :class:`FTFault` over a
window of sim time. ``"nan"`` / ``"inf"`` replace the delivered reading's ``axes`` by NaN / +Inf,
``"spike"`` adds ``offset`` to it (e.g. a 1000 N packet: far beyond any contact), ``"freeze"`` keeps
delivering the last reading while :attr:`FTSensor.age` grows (a stalled stream), ``"noise"`` adds Gaussian
noise of ``std`` N (torques ``torque_std`` N·m) to the raw signal. The physical pipeline underneath keeps
running, so the reading is the true one again when the window ends. No fault planned: the update is the
plain one (one list check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_ccvla.control.safety import WrenchFilter

_NOISE_BLOCK = 4096
FT_FAULT_KINDS = ("nan", "inf", "spike", "freeze", "noise")


@dataclass(frozen=True)
class FTFault:
    """One injected F/T fault, active over sim time ``[start_s, start_s + duration_s)`` (see the module
    docstring for the kinds). ``axes``: entries corrupted by ``"nan"``/``"inf"`` (0–5 = fx … tz);
    ``offset`` (6, N and N·m): added by ``"spike"``; ``std`` (N) / ``torque_std`` (N·m, None = std × 0.01 m)
    and ``seed``: the ``"noise"`` burst."""

    kind: str
    start_s: float
    duration_s: float
    axes: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    offset: tuple[float, ...] = (0.0, 0.0, 1000.0, 0.0, 0.0, 0.0)
    std: float = 50.0
    torque_std: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        bad = []
        if self.kind not in FT_FAULT_KINDS:
            bad.append(f"kind={self.kind!r} not in {FT_FAULT_KINDS}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            bad.append(f"start_s={self.start_s!r} must be >= 0 s (sim time since the reset)")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            bad.append(f"duration_s={self.duration_s!r} must be > 0 s")
        axes = tuple(int(a) for a in self.axes)
        if not axes or any(a < 0 or a > 5 for a in axes):
            bad.append(f"axes={self.axes!r} must be indices 0..5 (fx, fy, fz, tx, ty, tz)")
        offset = tuple(float(v) for v in self.offset)
        if len(offset) != 6:
            bad.append(f"offset={self.offset!r} must have 6 entries (N, N·m)")
        if not (self.std >= 0 and (self.torque_std is None or self.torque_std >= 0)):
            bad.append(f"std={self.std!r} and torque_std={self.torque_std!r} must be >= 0")
        if bad:
            raise ValueError("invalid FTFault: " + "; ".join(bad))
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "offset", offset)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


class FTSensor:
    """Computes the measured wrench (6,) = (fx, fy, fz, tx, ty, tz) in N / N·m every physics step.

    Args:
        model: compiled scene with the sensors ``ft_force`` / ``ft_torque`` on site ``ft_site``.
        data: live data.
        noise_std: force noise std (N) per axis; torque_noise_std: torque noise std (N·m) per axis.
        lpf_hz: first-order low-pass cut-off (Hz); 0 disables the filter.
        seed: seed of the noise generator.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        noise_std: float,
        torque_noise_std: float,
        lpf_hz: float,
        seed: int,
    ) -> None:
        self.model = model
        self.data = data
        fs = model.sensor("ft_force")
        ts = model.sensor("ft_torque")
        f_adr = int(model.sensor_adr[fs.id])
        t_adr = int(model.sensor_adr[ts.id])
        site = model.site("ft_site").id
        body = model.body("ft_body").id
        self.mass = float(model.body_subtreemass[body])
        self._mg = (self.mass * np.asarray(model.opt.gravity, dtype=float)).tolist()  # weight vector, N
        # Views into the live data buffers (stable for the MjData's lifetime); read as floats each step.
        self._force = data.sensordata[f_adr : f_adr + 3]
        self._torque = data.sensordata[t_adr : t_adr + 3]
        self._rot = data.site_xmat[site]
        self._p_site = data.site_xpos[site]
        self._p_tcp = data.site_xpos[model.site("tcp").id]
        self._com = data.subtree_com[body]
        dt = float(model.opt.timestep)
        self._lpf = WrenchFilter(dt, lpf_hz if lpf_hz > 0 else None)
        self._noise_scale = np.array([noise_std] * 3 + [torque_noise_std] * 3)
        self._noisy = bool(noise_std > 0 or torque_noise_std > 0)
        self._rng = np.random.default_rng(seed)
        self._noise: list[list[float]] = []
        self._noise_i = 0
        self.offset = [0.0] * 6
        self.raw = [0.0] * 6  # last tared, noisy, unfiltered reading
        self.filtered = self._lpf.value  # the delivered reading: tared, noisy, filtered (6 floats)
        self.age = 0.0  # s since the delivered reading was produced (> 0 only while a "freeze" is active)
        self._dt = dt
        self._faults: list[tuple[FTFault, np.random.Generator | None]] = []
        self._frozen = 0

    def seed(self, seed: int) -> None:
        """Restart the noise generator from ``seed``."""
        self._rng = np.random.default_rng(seed)
        self._noise_i = len(self._noise)

    def compensated(self) -> list[float]:
        """Environment wrench on the tool (6 floats) from the current sensor data: base frame, torque about
        the TCP, weight removed; not tared, no noise, not filtered. Plain-float math: numpy calls on
        3-vectors would cost more than the whole physics step."""
        f0, f1, f2 = self._force.tolist()
        t0, t1, t2 = self._torque.tolist()
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._rot.tolist()
        px, py, pz = self._p_site.tolist()
        gx, gy, gz = self._mg
        fx = -(r0 * f0 + r1 * f1 + r2 * f2) - gx
        fy = -(r3 * f0 + r4 * f1 + r5 * f2) - gy
        fz = -(r6 * f0 + r7 * f1 + r8 * f2) - gz
        cx, cy, cz = self._com.tolist()
        cx, cy, cz = cx - px, cy - py, cz - pz
        tx = -(r0 * t0 + r1 * t1 + r2 * t2) - (cy * gz - cz * gy)
        ty = -(r3 * t0 + r4 * t1 + r5 * t2) - (cz * gx - cx * gz)
        tz = -(r6 * t0 + r7 * t1 + r8 * t2) - (cx * gy - cy * gx)
        qx, qy, qz = self._p_tcp.tolist()
        qx, qy, qz = qx - px, qy - py, qz - pz
        return [
            fx,
            fy,
            fz,
            tx - (qy * fz - qz * fy),
            ty - (qz * fx - qx * fz),
            tz - (qx * fy - qy * fx),
        ]

    def update(self) -> None:
        """Advance the pipeline by one physics step (call after every ``mj_step``). Unrolled floats."""
        c0, c1, c2, c3, c4, c5 = self.compensated()
        o0, o1, o2, o3, o4, o5 = self.offset
        w0, w1, w2, w3, w4, w5 = c0 - o0, c1 - o1, c2 - o2, c3 - o3, c4 - o4, c5 - o5
        if self._noisy:
            if self._noise_i >= len(self._noise):
                self._noise = (self._rng.standard_normal((_NOISE_BLOCK, 6)) * self._noise_scale).tolist()
                self._noise_i = 0
            n0, n1, n2, n3, n4, n5 = self._noise[self._noise_i]
            w0, w1, w2, w3, w4, w5 = w0 + n0, w1 + n1, w2 + n2, w3 + n3, w4 + n4, w5 + n5
            self._noise_i += 1
        if self._faults:
            self._update_with_faults([w0, w1, w2, w3, w4, w5])
            return
        self.raw = [w0, w1, w2, w3, w4, w5]
        self.filtered = self._lpf.step(self.raw)

    def tare(self) -> None:
        """Zero the sensor on the current state; the filter restarts at zero."""
        self.offset = self.compensated()
        self.raw = [0.0] * 6
        self._lpf.reset()
        self.filtered = self._lpf.value
        self.age = 0.0

    def reset_filter(self) -> None:
        """Restart the filter at the current (tared, noise-free) value instead of at zero."""
        self.raw = [a - b for a, b in zip(self.compensated(), self.offset, strict=True)]
        self._lpf.reset(self.raw)
        self.filtered = self._lpf.value
        self.age = 0.0

    # ------------------------------------------------------------------ fault injection
    def inject_fault(self, kind: str, start_s: float, duration_s: float, **params) -> FTFault:
        """Plan a fault (:class:`FTFault` fields as keywords) over ``[start_s, start_s + duration_s)`` of sim
        time (s since the last reset); returns it. Several faults may overlap."""
        return self.add_fault(FTFault(kind, float(start_s), float(duration_s), **params))

    def add_fault(self, fault: FTFault) -> FTFault:
        """Plan an :class:`FTFault` (or a dict of its fields)."""
        if isinstance(fault, dict):
            fault = FTFault(**fault)
        if not isinstance(fault, FTFault):
            raise TypeError(f"expected an FTFault or a dict of its fields, got {type(fault).__name__}")
        rng = np.random.default_rng(fault.seed) if fault.kind == "noise" else None
        self._faults.append((fault, rng))
        return fault

    def clear_faults(self) -> None:
        """Remove every planned fault; the reading is the true one from the next update on."""
        self._faults = []
        self._frozen = 0
        self.age = 0.0

    @property
    def faults(self) -> tuple[FTFault, ...]:
        """The faults planned and not yet over."""
        return tuple(f for f, _ in self._faults)

    def _update_with_faults(self, w: list[float]) -> None:
        t = float(self.data.time)
        active = [(f, rng) for f, rng in self._faults if f.start_s <= t < f.end_s]
        frozen = False
        for f, rng in active:
            if f.kind == "noise":
                n = rng.standard_normal(6).tolist()
                ts = f.std * 0.01 if f.torque_std is None else f.torque_std
                for i in range(6):
                    w[i] += n[i] * (f.std if i < 3 else ts)
            elif f.kind == "freeze":
                frozen = True
        self.raw = w
        y = self._lpf.step(w)
        if frozen:  # deliver the last reading again; it gets older
            self._frozen += 1
            self.age = self._frozen * self._dt
        else:
            self._frozen = 0
            self.age = 0.0
            out = y
            for f, _ in active:
                if f.kind in ("nan", "inf"):
                    out = list(out)
                    bad = math.nan if f.kind == "nan" else math.inf
                    for a in f.axes:
                        out[a] = bad
                elif f.kind == "spike":
                    out = [v + d for v, d in zip(out, f.offset, strict=True)]
            self.filtered = out
        self._faults = [(f, rng) for f, rng in self._faults if t < f.end_s]
