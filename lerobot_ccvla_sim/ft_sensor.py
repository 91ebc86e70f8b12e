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
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

_NOISE_BLOCK = 4096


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
        self._f_adr = int(model.sensor_adr[fs.id])
        self._t_adr = int(model.sensor_adr[ts.id])
        self._site = model.site("ft_site").id
        self._tcp = model.site("tcp").id
        self._body = model.body("ft_body").id
        self.mass = float(model.body_subtreemass[self._body])
        self._mg = self.mass * np.asarray(model.opt.gravity, dtype=float)  # (3,) weight vector, N
        dt = float(model.opt.timestep)
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * lpf_hz * dt) if lpf_hz > 0 else 1.0
        self._noise_scale = np.array([noise_std] * 3 + [torque_noise_std] * 3)
        self._noisy = bool(noise_std > 0 or torque_noise_std > 0)
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros((0, 6))
        self._noise_i = 0
        self.offset = np.zeros(6)
        self.raw = np.zeros(6)  # last tared, noisy, unfiltered reading
        self.filtered = np.zeros(6)  # last tared, noisy, filtered reading
        self._w = np.empty(6)

    def seed(self, seed: int) -> None:
        """Restart the noise generator from ``seed``."""
        self._rng = np.random.default_rng(seed)
        self._noise_i = len(self._noise)

    def compensated(self) -> np.ndarray:
        """(6,) environment wrench on the tool from the current sensor data: base frame, torque about the TCP,
        weight removed, not tared, no noise, not filtered. Returns an internal buffer (copy to keep it)."""
        d = self.data
        sd = d.sensordata
        rot = d.site_xmat[self._site].reshape(3, 3)
        p_site = d.site_xpos[self._site]
        w = self._w
        force = -(rot @ sd[self._f_adr : self._f_adr + 3]) - self._mg
        torque = -(rot @ sd[self._t_adr : self._t_adr + 3]) - np.cross(d.subtree_com[self._body] - p_site, self._mg)
        w[:3] = force
        w[3:] = torque - np.cross(d.site_xpos[self._tcp] - p_site, force)
        return w

    def update(self) -> None:
        """Advance the pipeline by one physics step (call after every ``mj_step``)."""
        w = self.compensated()
        w -= self.offset
        if self._noisy:
            if self._noise_i >= len(self._noise):
                self._noise = self._rng.standard_normal((_NOISE_BLOCK, 6)) * self._noise_scale
                self._noise_i = 0
            w += self._noise[self._noise_i]
            self._noise_i += 1
        self.raw[:] = w
        self.filtered += self._alpha * (w - self.filtered)

    def tare(self) -> None:
        """Zero the sensor on the current state; the filter restarts at zero."""
        self.offset[:] = self.compensated()
        self.raw[:] = 0.0
        self.filtered[:] = 0.0

    def reset_filter(self) -> None:
        """Restart the filter at the current (tared, noise-free) value instead of at zero."""
        self.raw[:] = self.compensated() - self.offset
        self.filtered[:] = self.raw
