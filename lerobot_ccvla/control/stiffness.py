"""Translational stiffness laws for VG-ACC (per axis x, y, z of the base frame; plain floats).

Every law is called once per *update* (every ``N`` control steps, ``update_dt = N·dt``) with the force
error ``F_err = F_ext − F_d`` (3 floats, N) and the commanded desired force ``F_d`` (3 floats, N) and
returns the new stiffness (3 floats, N/m). All laws end with the same two guards:

* saturation ``Π_[K_min, K_max]``;
* the paper's stiffness-rate bound ``K̇ < 2ω√K³ / (√K + 2ζω)`` (eq. 7, after Kronander & Billard 2016),
  applied as a clamp on the *increase* per update, evaluated at the previous K:
  ``K^k ≤ K^{k−1} + update_dt · rate_bound(K^{k−1})``. Decreasing stiffness is never limited (it only
  removes energy from the virtual spring). ``ω`` (rad/s) is a parameter.

  *Mass.* The paper writes the bound for unit mass (``ẍ + 2ζ√K ẋ + K x = 0``). The admittance here has a
  virtual mass M per axis and ``D = 2ζ√(K·M)``. Dividing ``M ẍ + 2ζ√(K M) ẋ + K x = 0`` by M gives the
  unit-mass system with stiffness ``K' = K/M`` and the *same* ζ, so the unit-mass condition
  ``K̇' < 2ω√K'³ / (√K' + 2ζω)`` holds for ``K' = K/M``; multiplying by M::

      K̇ < M · r₁(K/M) = 2ω√K³ / (√K + 2ζω√M)

  which is what :func:`stiffness_rate_bound` returns for ``mass=M`` (``mass=1`` is eq. 7 as printed). With
  M = 5 kg the bound is ≈ 2× stricter than the unit-mass one at K = 400 N/m.

Laws
----
``"paper"`` — eq. (4)–(6) of §III-E, literally::

    α        = λ |F_err^k|
    K_ori^k  = K^{k−1} − α ⊙ sign(|F_err^k| − |F_err^{k−1}|),   K^0 = K_min
    K^k      = β K_ori^k + (1 − β) K_ori^{k−1}                   (2-tap filter as printed)
    K_d      = Π_[K_min, K_max](K^k)  then the rate bound

  Reading of the ambiguities: ``K^{k−1}`` is the previous *output* (filtered, saturated, rate-limited)
  stiffness — the K the controller actually used — which keeps the recursion inside the bounds;
  ``F_err^{0} = 0``; ``sign(0) = 0`` (equal errors leave K unchanged).
``"paper_ema"`` — the same with the filter read as a first-order low-pass
  ``K^k = β K_ori^k + (1 − β) K^{k−1}`` (which just scales the step by β).
``"directional"`` — the better-behaved variant (default of the "variable" mode, see below). The sign
  no longer comes from the error's trend but from each axis' *role*, with hysteresis:

  * an axis is **force-controlled** while ``|F_d|`` is demanded (on above ``f_demand_on``, off only after
    ``|F_d| < f_demand_off`` for ``t_release`` s) or while an *unexpected* contact force persists on it
    (``|F_err| > f_contact_on`` for ``t_contact_on`` s, off after ``|F_err|·K_max/K < f_contact_off`` for
    ``t_release`` s, i.e. once the force would stay low at K_max too, so a contact whose force lies inside
    the band at K_min and above it at K_max holds the axis soft instead of relay-cycling): it adapts
    **down** toward K_min, since the static force error at a misplaced target is K·Δx;
  * every other axis adapts **up** toward K_max, since its path error under friction is F/K;
  * step ``α = λ|F_err| + α_min`` (RPROP-like magnitude, never stalls), then the EMA filter, saturation
    and the rate bound of the paper.

  The paper's law has no notion of direction: with F_d = 0 on the sliding axes it only random-walks on
  friction noise and starts at K_min, so a 12 N friction drag lags 3 cm behind the path at 400 N/m.
"""

from __future__ import annotations

import math

__all__ = [
    "STIFFNESS_LAWS",
    "DirectionalStiffnessLaw",
    "FixedStiffness",
    "PaperStiffnessLaw",
    "make_stiffness_law",
    "stiffness_rate_bound",
]

STIFFNESS_LAWS = ("directional", "paper", "paper_ema")


def stiffness_rate_bound(k: float, omega: float, zeta: float, mass: float = 1.0) -> float:
    """Largest allowed stiffness rate K̇ (N/m/s) at stiffness ``k`` (N/m) for virtual mass ``mass`` (kg):
    ``2ω√k³ / (√k + 2ζω√M)`` (paper eq. 7 for M = 1; see the module docstring for the mass scaling)."""
    sk = math.sqrt(k)
    return 2.0 * omega * sk * sk * sk / (sk + 2.0 * zeta * omega * math.sqrt(mass))


class _BoundedLaw:
    """Shared parameters, saturation and rate bound."""

    def __init__(
        self,
        k_min: float,
        k_max: float,
        update_dt: float,
        omega: float,
        zeta: float,
        k_init: float | None = None,
        n_axes: int = 3,
        mass: float | tuple[float, ...] = 1.0,
    ) -> None:
        if not (0.0 < k_min <= k_max and math.isfinite(k_max)):
            raise ValueError(f"need 0 < k_min <= k_max < inf, got k_min={k_min}, k_max={k_max}")
        if not (update_dt > 0.0 and omega > 0.0 and zeta > 0.0):
            raise ValueError(f"need update_dt, omega, zeta > 0; got {update_dt}, {omega}, {zeta}")
        if k_init is not None and not (k_min <= k_init <= k_max):
            raise ValueError(f"k_init={k_init} must lie in [k_min, k_max] = [{k_min}, {k_max}]")
        self.k_min = float(k_min)
        self.k_max = float(k_max)
        self.update_dt = float(update_dt)
        self.omega = float(omega)
        self.zeta = float(zeta)
        self.k_init = k_init
        self.n_axes = n_axes
        m = (float(mass),) * n_axes if isinstance(mass, int | float) else tuple(float(v) for v in mass)
        if len(m) != n_axes or not all(math.isfinite(v) and v > 0.0 for v in m):
            raise ValueError(f"mass must be a positive value or {n_axes} positive values (kg), got {mass!r}")
        self.mass = m
        self._zw = [2.0 * self.zeta * self.omega * math.sqrt(v) for v in m]  # 2ζω√M per axis
        self.k: list[float] = []
        self.reset()

    def _default_init(self) -> float:
        return self.k_min

    def reset(self) -> None:
        k0 = self._default_init() if self.k_init is None else float(self.k_init)
        self.k = [k0] * self.n_axes

    def max_increase(self, k: float, axis: int = 0) -> float:
        """Largest allowed increase (N/m) in one update from stiffness ``k`` on ``axis`` (its mass)."""
        return self.update_dt * stiffness_rate_bound(k, self.omega, self.zeta, self.mass[axis])

    def _guard(self, k_prev: float, k_new: float, axis: int) -> float:
        lo, hi = self.k_min, self.k_max
        k_new = lo if k_new < lo else (hi if k_new > hi else k_new)
        sk = math.sqrt(k_prev)
        k_cap = k_prev + self.update_dt * 2.0 * self.omega * sk * sk * sk / (sk + self._zw[axis])
        return k_cap if k_new > k_cap else k_new


class FixedStiffness:
    """Constant stiffness (the "fixed_low" / "fixed_high" / "position" modes)."""

    def __init__(self, k: float, n_axes: int = 3) -> None:
        if not (k > 0.0 and math.isfinite(k)):
            raise ValueError(f"fixed stiffness must be a positive finite N/m value, got {k}")
        self.k = [float(k)] * n_axes

    def reset(self) -> None:
        pass

    def update(self, f_err, f_d) -> list[float]:
        return self.k


class PaperStiffnessLaw(_BoundedLaw):
    """The paper's sign rule, eq. (4)–(6), with the literal 2-tap filter (``filter="fir2"``) or an EMA."""

    def __init__(self, *, lam: float, beta: float, filter: str = "fir2", **kw) -> None:
        if filter not in ("fir2", "ema"):
            raise ValueError(f"filter must be 'fir2' (as printed) or 'ema', got {filter!r}")
        if not (0.0 < beta <= 1.0) or not (lam >= 0.0):
            raise ValueError(f"need 0 < beta <= 1 and lam >= 0; got beta={beta}, lam={lam}")
        self.lam = float(lam)
        self.beta = float(beta)
        self.filter = filter
        super().__init__(**kw)

    def reset(self) -> None:
        super().reset()
        self._k_ori_prev = list(self.k)
        self._abs_err_prev = [0.0] * self.n_axes

    def update(self, f_err, f_d) -> list[float]:
        """One update from the force error ``f_err`` (3 floats, N); ``f_d`` is unused by this law."""
        b = self.beta
        fir = self.filter == "fir2"
        for i in range(self.n_axes):
            ae = abs(f_err[i])
            d = ae - self._abs_err_prev[i]
            s = 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)
            k_prev = self.k[i]
            k_ori = k_prev - self.lam * ae * s
            k_f = b * k_ori + (1.0 - b) * (self._k_ori_prev[i] if fir else k_prev)
            self.k[i] = self._guard(k_prev, k_f, i)
            self._k_ori_prev[i] = k_ori
            self._abs_err_prev[i] = ae
        return self.k


class DirectionalStiffnessLaw(_BoundedLaw):
    """Role-aware sign rule: force-demanded / unexpectedly loaded axes → K_min, free axes → K_max."""

    def __init__(
        self,
        *,
        lam: float,
        beta: float,
        alpha_min: float,
        f_demand_on: float,
        f_demand_off: float,
        f_contact_on: float,
        f_contact_off: float,
        t_contact_on: float,
        t_release: float,
        **kw,
    ) -> None:
        if not (0.0 < beta <= 1.0) or lam < 0.0 or alpha_min < 0.0:
            raise ValueError(f"need 0 < beta <= 1, lam >= 0, alpha_min >= 0; got {beta}, {lam}, {alpha_min}")
        if not (0.0 <= f_demand_off <= f_demand_on) or not (0.0 <= f_contact_off <= f_contact_on):
            raise ValueError(
                "hysteresis thresholds need off <= on: "
                f"f_demand_off={f_demand_off}, f_demand_on={f_demand_on}, "
                f"f_contact_off={f_contact_off}, f_contact_on={f_contact_on}"
            )
        if t_contact_on < 0.0 or t_release < 0.0:
            raise ValueError(f"need t_contact_on, t_release >= 0; got {t_contact_on}, {t_release}")
        self.lam = float(lam)
        self.beta = float(beta)
        self.alpha_min = float(alpha_min)
        self.f_demand_on = float(f_demand_on)
        self.f_demand_off = float(f_demand_off)
        self.f_contact_on = float(f_contact_on)
        self.f_contact_off = float(f_contact_off)
        self.t_contact_on = float(t_contact_on)
        self.t_release = float(t_release)
        super().__init__(**kw)

    def _default_init(self) -> float:
        # at reset nothing is demanded, so every axis is "free" and starts stiff
        return self.k_max

    def reset(self) -> None:
        super().reset()
        n = self.n_axes
        self.demand = [False] * n  # force demanded on the axis (latched with hysteresis)
        self.contact = [False] * n  # unexpected persistent contact force (latched with hysteresis)
        self._t_demand_low = [0.0] * n
        self._t_err_high = [0.0] * n
        self._t_err_low = [0.0] * n

    @property
    def soft(self) -> list[bool]:
        """Per axis: True while the axis adapts toward K_min."""
        return [a or b for a, b in zip(self.demand, self.contact, strict=True)]

    def update(self, f_err, f_d) -> list[float]:
        """One update from ``f_err`` = F_ext − F_d (3 floats, N) and the commanded ``f_d`` (3 floats, N)."""
        h = self.update_dt
        for i in range(self.n_axes):
            fd = abs(f_d[i])
            ae = abs(f_err[i])
            # role 1: force demand, on at once, off after t_release below the off threshold
            if fd >= self.f_demand_on:
                self.demand[i] = True
                self._t_demand_low[i] = 0.0
            elif self.demand[i] and fd < self.f_demand_off:
                self._t_demand_low[i] += h
                if self._t_demand_low[i] >= self.t_release:
                    self.demand[i] = False
            else:
                self._t_demand_low[i] = 0.0
            # role 2: unexpected contact force, on after t_contact_on above, off after t_release below
            if ae > self.f_contact_on:
                self._t_err_high[i] += h
                self._t_err_low[i] = 0.0
                if self._t_err_high[i] >= self.t_contact_on:
                    self.contact[i] = True
            else:
                self._t_err_high[i] = 0.0
                # release only once the force would stay below f_contact_off at K_max too: quasi-statically
                # the contact force scales at most with K, so testing the force at K_min alone relay-cycles
                # whenever the contact force lies between f_contact_off at K_min and f_contact_on at K_max
                at_k_max = ae * self.k_max / max(self.k[i], 1e-9)
                if self.contact[i] and at_k_max < self.f_contact_off:
                    self._t_err_low[i] += h
                    if self._t_err_low[i] >= self.t_release:
                        self.contact[i] = False
                else:
                    self._t_err_low[i] = 0.0
            s = 1.0 if (self.demand[i] or self.contact[i]) else -1.0
            k_prev = self.k[i]
            k_ori = k_prev - (self.lam * ae + self.alpha_min) * s
            k_f = self.beta * k_ori + (1.0 - self.beta) * k_prev
            self.k[i] = self._guard(k_prev, k_f, i)
        return self.k


def make_stiffness_law(name: str, **params):
    """Build a law by name (``"directional"``, ``"paper"``, ``"paper_ema"``); ``params`` go to the class."""
    if name == "paper":
        return PaperStiffnessLaw(filter="fir2", **params)
    if name == "paper_ema":
        return PaperStiffnessLaw(filter="ema", **params)
    if name == "directional":
        return DirectionalStiffnessLaw(**params)
    raise ValueError(f"unknown stiffness law {name!r}; choose one of {STIFFNESS_LAWS}")
