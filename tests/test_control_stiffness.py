"""Stiffness laws: the paper's rule (literal), its EMA reading, the directional variant; bounds."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla.control import (
    DirectionalStiffnessLaw,
    PaperStiffnessLaw,
    make_stiffness_law,
    stiffness_rate_bound,
)

COMMON = dict(k_min=400.0, k_max=2500.0, update_dt=0.01, omega=10.0, zeta=3.0)
DIR = dict(
    lam=2.0, beta=0.5, alpha_min=40.0, f_demand_on=5.0, f_demand_off=2.0, f_contact_on=30.0,
    f_contact_off=15.0, t_contact_on=0.05, t_release=0.2,
)  # fmt: skip


def _law(name, **kw):
    params = dict(COMMON, lam=2.0, beta=0.5)
    if name == "directional":
        params = dict(COMMON, **DIR)
    params.update(kw)
    return make_stiffness_law(name, **params)


@pytest.mark.parametrize("w, z", [(10.0, 3.0), (4.0, 1.0), (25.0, 0.7)])
def test_rate_bound_has_the_papers_two_regimes(w, z):
    # eq. 7's two limits, independent of how it is written: a stiff spring (√K ≫ 2ζω) may grow at most
    # exponentially with rate 2ω; a soft one (√K ≪ 2ζω) at most as K^{3/2}/ζ
    stiff, soft = (2 * z * w * 1e4) ** 2, (2 * z * w * 1e-4) ** 2
    assert stiffness_rate_bound(stiff, w, z) / stiff == pytest.approx(2 * w, rel=1e-3)
    assert stiffness_rate_bound(soft, w, z) / soft**1.5 == pytest.approx(1 / z, rel=1e-3)
    ks = np.geomspace(1.0, 1e6, 50)
    rates = [stiffness_rate_bound(k, w, z) for k in ks]
    assert all(np.diff(rates) > 0)  # a stiffer spring may always grow faster in absolute terms


def test_rate_limited_stiffening_follows_the_continuous_bound():
    # the law steps K_k = K_{k-1} + dt·bound(K_{k-1}) when it wants more: forward Euler of K̇ = bound(K);
    # an ODE solver gives the continuous-time limit it must approach and never exceed (bound is convex)
    from scipy.integrate import solve_ivp

    law = _law("paper", k_init=400.0, lam=1e6, beta=1.0)
    law.update([1e3, 0, 0], [0, 0, 0])  # then the error falls every update: the law wants +∞ stiffness
    ks = [law.k[0]]
    for i in range(60):
        ks.append(law.update([1e3 / (i + 2), 0, 0], [0, 0, 0])[0])
    t = np.arange(len(ks)) * COMMON["update_dt"]
    sol = solve_ivp(
        lambda _, k: [stiffness_rate_bound(k[0], COMMON["omega"], COMMON["zeta"])],
        (0.0, t[-1]), [ks[0]], t_eval=t, rtol=1e-9, atol=1e-9,
    )  # fmt: skip
    ode = sol.y[0]
    reach = next(i for i, k in enumerate(ks) if k >= 2500.0)  # saturated at K_max from here on
    assert 10 < reach < len(ks) - 1
    assert all(k <= o + 1e-6 for k, o in zip(ks[:reach], ode[:reach], strict=True))
    np.testing.assert_allclose(ks[:reach], ode[:reach], rtol=0.12)  # Euler error at 2ω·dt = 0.2 per step
    assert ks[reach:] == [2500.0] * (len(ks) - reach)


@pytest.mark.parametrize("mass", [0.5, 5.0, 12.0])
@pytest.mark.parametrize("k", [100.0, 400.0, 2500.0])
def test_rate_bound_scales_with_the_virtual_mass_like_the_dynamics(mass, k):
    # M ẍ + 2ζ√(K M) ẋ + K x = 0 is the unit-mass system with K/M (same ζ) after dividing by M, and
    # K̇ = M · d(K/M)/dt: the bound for mass M must be M × the unit-mass bound evaluated at K/M.
    w, z = 10.0, 3.0
    assert stiffness_rate_bound(k, w, z, mass) == pytest.approx(mass * stiffness_rate_bound(k / mass, w, z))
    assert (stiffness_rate_bound(k, w, z, mass) < stiffness_rate_bound(k, w, z)) == (mass > 1.0)


def test_rate_bound_uses_each_axis_mass():
    law = _law("directional", mass=(1.0, 5.0, 20.0))
    caps = [law.max_increase(400.0, axis) for axis in range(3)]
    assert caps[0] > caps[1] > caps[2]
    with pytest.raises(ValueError, match="mass"):
        _law("directional", mass=(1.0, -5.0, 20.0))


forces = st.lists(st.tuples(*(st.floats(-1e4, 1e4, allow_nan=False),) * 6), min_size=1, max_size=150)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["paper", "paper_ema", "directional"]), forces, st.floats(0.05, 1.0), st.floats(0, 5))
def test_bounds_and_rate_bound_every_update(name, seq, beta, lam):
    law = _law(name, beta=beta, lam=lam)
    k_prev = list(law.k)
    for row in seq:
        k = list(law.update(row[:3], row[3:]))
        for kp, kn in zip(k_prev, k, strict=True):
            assert 400.0 <= kn <= 2500.0
            assert kn - kp <= law.max_increase(kp, 0) + 1e-9
            assert math.isfinite(kn)
        k_prev = k


def test_paper_law_literal_step_by_hand():
    law = PaperStiffnessLaw(lam=2.0, beta=0.5, filter="fir2", k_init=1000.0, **COMMON)
    # update 1: |e| = 10 rises from |e⁰| = 0 → K_ori = 1000 − 2·10 = 980; K = 0.5·980 + 0.5·1000 (K_ori⁰ = K⁰)
    assert law.update([10.0, 0.0, 0.0], [0.0] * 3)[0] == pytest.approx(990.0)
    # update 2: |e| = 5 falls → K_ori = 990 + 2·5 = 1000; K = 0.5·1000 + 0.5·980 = 990 (2-tap on K_ori)
    assert law.update([-5.0, 0.0, 0.0], [0.0] * 3)[0] == pytest.approx(990.0)
    # update 3: |e| = 5 unchanged → sign 0 → K_ori = 990; K = 0.5·990 + 0.5·1000 = 995 (≤ rate bound from 990)
    assert law.update([5.0, 0.0, 0.0], [0.0] * 3)[0] == pytest.approx(995.0)
    ema = PaperStiffnessLaw(lam=2.0, beta=0.5, filter="ema", k_init=1000.0, **COMMON)
    assert ema.update([10.0, 0.0, 0.0], [0.0] * 3)[0] == pytest.approx(990.0)
    assert ema.update([-5.0, 0.0, 0.0], [0.0] * 3)[0] == pytest.approx(995.0)  # 0.5·1000 + 0.5·990


def test_paper_law_starts_at_kmin_and_growing_error_softens():
    law = _law("paper")
    assert law.k == [400.0] * 3
    law = _law("paper", k_init=2000.0)
    for i in range(50):
        law.update([float(i), 0.0, 0.0], [0.0] * 3)  # growing error on x
    assert law.k[0] < 1000.0 and law.k[1] == 2000.0


def test_rate_bound_limits_stiffening():
    law = _law("paper", k_init=400.0, lam=1000.0, beta=1.0)
    law.update([100.0, 0, 0], [0, 0, 0])
    k = law.update([50.0, 0, 0], [0, 0, 0])[0]  # error falls: wants +5e4 N/m; the bound allows ~20 N/m
    assert k == pytest.approx(400.0 + law.max_increase(400.0))


def test_directional_roles():
    law = _law("directional")
    assert law.k == [2500.0] * 3  # nothing demanded at reset: all axes stiff
    for _ in range(200):  # 2 s pressing with F_d,z = 40 N and 12 N friction on x
        k = law.update([12.0, 0.0, -3.0], [0.0, 0.0, 40.0])
    assert k[2] == 400.0 and k[0] == 2500.0 and k[1] == 2500.0
    assert law.soft == [False, False, True]
    # release the demand: z stays soft for t_release, then stiffens, never faster than the rate bound
    law.update([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert law.soft[2]
    for _ in range(25):
        law.update([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert not law.soft[2]
    for _ in range(300):
        law.update([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert law.k[2] == 2500.0


def test_directional_unexpected_contact_softens_with_hysteresis():
    law = _law("directional")
    law.update([40.0, 0, 0], [0, 0, 0])  # one spike does not switch (needs 50 ms)
    assert not law.soft[0]
    for _ in range(6):
        law.update([40.0, 0, 0], [0, 0, 0])
    assert law.soft[0]
    for _ in range(10):  # between off (15 N) and on (30 N): stays soft (hysteresis)
        law.update([20.0, 0, 0], [0, 0, 0])
    assert law.soft[0]
    k_soft = law.k[0]
    assert k_soft < 2500.0
    for _ in range(25):
        law.update([5.0, 0, 0], [0, 0, 0])
    assert not law.soft[0]


def test_directional_dither_free_across_both_thresholds():
    """|F_d| dithering across the on (5 N) *and* the off (2 N) threshold must not flip the role: it switches
    on once, and the release needs t_release (0.2 s = 20 updates) below the off threshold, which the noise
    never gives; a real release (held below 2 N) still happens, and only after t_release."""
    law = _law("directional")
    rng = np.random.default_rng(0)
    flips, prev, below_off = 0, law.soft[2], 0
    for _ in range(500):
        fd = 3.5 + rng.uniform(-2.5, 2.5)
        below_off += fd < DIR["f_demand_off"]
        law.update([0, 0, 0], [0, 0, fd])
        flips += law.soft[2] != prev
        prev = law.soft[2]
    assert below_off > 50, "the dither must cross the release threshold often"
    assert flips == 1 and law.soft[2]
    for _ in range(15):  # 0.15 s below the off threshold: still force-controlled
        law.update([0, 0, 0], [0, 0, 1.0])
    assert law.soft[2]
    for _ in range(10):  # past 0.2 s: released
        law.update([0, 0, 0], [0, 0, 1.0])
    assert not law.soft[2]


def test_bad_parameters():
    with pytest.raises(ValueError, match="k_min"):
        PaperStiffnessLaw(lam=1, beta=0.5, k_min=3000, k_max=2500, update_dt=0.01, omega=10, zeta=3)
    with pytest.raises(ValueError, match="filter"):
        PaperStiffnessLaw(lam=1, beta=0.5, filter="iir", **COMMON)
    with pytest.raises(ValueError, match="hysteresis"):
        DirectionalStiffnessLaw(**dict(DIR, f_demand_off=10.0), **COMMON)
    with pytest.raises(ValueError, match="unknown stiffness law"):
        make_stiffness_law("qp")
