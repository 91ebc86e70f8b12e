"""Force tracking along the demanded force for VG-ACC (plain floats, base frame, SI units).

Without it the static force error at a misplaced contact target is the spring's pull-back K·Δx (Δx = pose
error along the contact normal): 1 %/mm of the 40 N press at K_min. With it, along the demanded direction
n = F_d/|F_d|::

    φ̇ = k_i · n·(F_ext,filt − F_d)          only while n·F_ext,filt > contact_force (in contact)
    |φ| ≤ (nᵀ K n) · max_excursion           (anti-windup: clamped, integration stops at the bound)
    φ → 0 with time constant leak_s once |F_d| < f_demand_off (release)
    φ̇ = −(nᵀ K n) · seek_speed              demanded (|F_d| ≥ f_demand_on) and not felt, if ``seek_speed``

and the admittance's input gains φ·n.

Tangential drag. While pressing, the friction drag F_t (the measured force's part ⟂ n) would make the
reference lag the path by F_t/K in the free directions. A bounded low-pass ψ of −F_t (rate ``drag_gain``,
|ψ| ≤ ``drag_mu``·|F_d|) is added to the admittance input, so the path error returns to zero while the
contact force stays within a friction cone of the demand; it leaks away on release like φ.

At steady state in contact φ = K·Δx exactly, so the force error is zero for any pose error up to
``max_excursion``, while the free directions keep the admittance's own stiffness (stiff under the
directional law). The integral loop sees the environment through the stiff contact with unit static gain,
so its time constant is 1/k_i (0.1 s at the default 10 s⁻¹), well below the ≈ 90 rad/s admittance–contact
mode. Out of contact it is frozen (no wind-up during the approach), except a pull-back (φ > 0, wound up
by an overshoot that then lifted the tool off) leaks away with ``leak_s``: frozen, it would hold the tool
off the surface for good (K·x_offset = φ − |F_d| > 0 with nothing to integrate). With ``seek_speed`` set, a
demand that finds nothing (a surface lower than the pose expects by more than K⁻¹|F_d|) moves the reference
on toward it at that speed, as a force-controlled arm's guarded move does, until the contact is felt or φ
reaches its bound; the integral then tracks from the offset it has built, which is the steady state's
φ = K·Δx.
"""

from __future__ import annotations

import math

__all__ = ["ForceIntegral"]


class ForceIntegral:
    """The bounded force integral φ along n = F_d/|F_d| and the tangential drag compensation ψ (module
    docstring). :meth:`step` once per control tick of period ``dt`` (s); forces in N, stiffness in N/m."""

    def __init__(
        self,
        dt: float,
        gain: float,
        max_excursion: float,
        contact_force: float,
        leak_s: float,
        drag_gain: float,
        drag_mu: float,
        f_demand_on: float,
        f_demand_off: float,
        seek_speed: float | None = None,
    ) -> None:
        self._dt = dt
        self._gain = gain
        self._excursion = max_excursion
        self._contact = contact_force
        self._leak = math.exp(-dt / leak_s)
        self._drag_rate = min(1.0, dt * drag_gain)
        self._mu = drag_mu
        self._on = f_demand_on
        self._off = f_demand_off
        self._seek = seek_speed
        self.reset()

    def reset(self) -> None:
        """φ = 0, ψ = 0 (a new episode, a protective stop, a breakthrough hold)."""
        self.phi = 0.0  # force integral along `direction` (N)
        self.psi = (0.0, 0.0, 0.0)  # tangential drag compensation (N)
        self.direction = (0.0, 0.0, 1.0)  # n of the last demand (kept while φ leaks away)

    def step(self, fd, fn: float, filt, k) -> tuple[float, float, float]:
        """Advance one tick: ``fd`` the ramped demand (≥ 3 floats, N), ``fn`` = |F_d[:3]| (N), ``filt`` the
        filtered measured wrench (≥ 3 floats, N), ``k`` the translational stiffness (≥ 3 floats, N/m).
        Returns φ·n + ψ (3 floats, N), added to the admittance's force input."""
        phi = self.phi
        p0, p1, p2 = self.psi
        if fn >= self._off:
            n0, n1, n2 = fd[0] / fn, fd[1] / fn, fd[2] / fn
            self.direction = (n0, n1, n2)
            f_along = n0 * filt[0] + n1 * filt[1] + n2 * filt[2]
            kn = n0 * n0 * k[0] + n1 * n1 * k[1] + n2 * n2 * k[2]  # stiffness along n (N/m)
            lim = kn * self._excursion
            if f_along <= self._contact:
                if phi > 0.0:  # lost contact while pulling back: a frozen pull-back would hold it off
                    phi *= self._leak
                elif self._seek is not None and fn >= self._on:
                    # seek: the reference advances along -n at seek_speed until the contact is felt
                    phi = max(phi - self._dt * kn * self._seek, -lim)
            else:
                phi += self._dt * self._gain * (f_along - fn)
                phi = lim if phi > lim else (-lim if phi < -lim else phi)
                if self._drag_rate:
                    # tangential part of the measured force, and ψ → −F_t, bounded by μ·|F_d|
                    t0, t1, t2 = filt[0] - f_along * n0, filt[1] - f_along * n1, filt[2] - f_along * n2
                    r = self._drag_rate
                    p0, p1, p2 = p0 - r * (t0 + p0), p1 - r * (t1 + p1), p2 - r * (t2 + p2)
                    along = p0 * n0 + p1 * n1 + p2 * n2  # keep ψ in the tangent plane as n turns
                    p0, p1, p2 = p0 - along * n0, p1 - along * n1, p2 - along * n2
                    mag = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                    cap = self._mu * fn
                    if mag > cap:
                        c = cap / mag
                        p0, p1, p2 = p0 * c, p1 * c, p2 * c
        else:
            leak = self._leak
            phi *= leak
            p0, p1, p2 = p0 * leak, p1 * leak, p2 * leak
            n0, n1, n2 = self.direction
        self.phi = phi
        self.psi = (p0, p1, p2)
        return (phi * n0 + p0, phi * n1 + p1, phi * n2 + p2)
