"""Admittance: the law's equilibria, critical damping, quaternion integration, and the reference limiter."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla.control import Admittance, ReferenceLimiter, action_rotvec_to_quat, quat_error

Q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
DT = 0.002


def test_damping_is_critical_with_floor():
    adm = Admittance(DT, mass=(5, 6, 7), inertia=(0.5, 0.4, 0.3), zeta=3.0, zeta_rot=4.0, d_min=300.0)
    K = [400.0, 2500.0, 1000.0, 100.0, 50.0, 10.0]
    D = adm.damping(K)
    m = [5, 6, 7, 0.5, 0.4, 0.3]
    z = [3, 3, 3, 4, 4, 4]
    expect = [2 * z[i] * math.sqrt(K[i] * m[i]) for i in range(6)]
    expect[0] = max(expect[0], 300.0)  # 2·3·√2000 = 268 < floor
    np.testing.assert_allclose(D, expect)


def _step_response(mass: float, k: float, zeta: float, f: float = -40.0, seconds: float = 1.5) -> np.ndarray:
    """x(t) of the z axis after a constant F_ext − F_d = ``f`` from rest at the target (a sample per step)."""
    adm = Admittance(DT, mass=(mass,) * 3, zeta=zeta)
    adm.reset([0.0, 0.0, 0.0], Q0)
    K = (k, k, k, 100.0, 100.0, 100.0)
    F = (0.0, 0.0, f, 0.0, 0.0, 0.0)
    return np.array([adm.step([0, 0, 0], Q0, K, F).pos[2] for _ in range(round(seconds / DT))])


@pytest.mark.parametrize("mass,k", [(5.0, 2000.0), (20.0, 400.0), (5.0, 400.0)])
def test_zeta_one_is_the_critically_damped_closed_form(mass, k):
    """Integrated response vs the closed form x(t) = x∞ (1 − (1 + ω t) e^{−ω t}), ω = √(K/M), of
    M ẍ + D ẋ + K x = F with D = 2√(K M): independent of how the code writes D."""
    x = _step_response(mass, k, zeta=1.0)
    w, x_inf = math.sqrt(k / mass), -40.0 / k
    t = DT * np.arange(1, len(x) + 1)
    closed = x_inf * (1.0 - (1.0 + w * t) * np.exp(-w * t))
    assert np.max(np.abs(x - closed)) < 0.03 * abs(x_inf)  # semi-implicit Euler at ω·dt ≤ 0.04
    assert np.all(x / x_inf <= 1.0 + 1e-9), "critical damping never overshoots"
    # the neighbours differ visibly: ζ = 0.7 overshoots by ≈ 4.6 %, ζ = 1.5 lags the closed form
    assert np.max(_step_response(mass, k, zeta=0.7) / x_inf) > 1.03
    slow = _step_response(mass, k, zeta=1.5)
    assert np.max(np.abs(slow - closed)) > 0.08 * abs(x_inf)


def test_zero_error_and_on_target_gives_zero_correction_even_while_moving():
    adm = Admittance(DT, limiter=ReferenceLimiter(DT, 0.25, 2.0, 1.0, 10.0))
    adm.reset([0.4, 0.1, 0.3], Q0)
    K = [1000.0] * 3 + [100.0] * 3
    for k in range(500):  # a smooth target within the limiter's bounds (starts at rest)
        t = k * DT
        c, sn = 1.0 - math.cos(2.0 * t), math.sin(2.0 * t)
        xd = (0.4 + 0.02 * c, 0.1, 0.3 - 0.01 * c)
        qd = tuple(action_rotvec_to_quat([0.0, 0.0, 0.1 * c]))
        vd = [0.04 * sn, 0.0, -0.02 * sn]
        out = adm.step(xd, qd, K, np.zeros(6), target_vel=vd, target_omega=[0, 0, 0.2 * sn])
        np.testing.assert_allclose(out.pos, xd, atol=1e-12)
        np.testing.assert_allclose(quat_error(out.quat, qd), 0.0, atol=1e-9)


@pytest.mark.parametrize("k", [400.0, 2500.0])
def test_free_space_feedforward_sinks_to_fd_over_k(k):
    adm = Admittance(DT)
    adm.reset([0.0, 0.0, 0.0], Q0)
    K = [k] * 3 + [100.0] * 3
    F = np.array([0.0, 0.0, -40.0, 0.0, 0.0, 0.0])  # F_ext − F_d with F_ext = 0, F_d,z = +40
    for _ in range(5000):
        out = adm.step([0, 0, 0], Q0, K, F)
    assert out.pos[2] == pytest.approx(-40.0 / k, rel=1e-3)
    np.testing.assert_allclose(out.pos[:2], 0.0, atol=1e-15)


def test_rotation_integrates_on_the_quaternion_to_tau_over_k():
    adm = Admittance(DT)
    qd = action_rotvec_to_quat([0.1, -0.2, 0.05])
    adm.reset([0, 0, 0], qd)
    tau = np.array([0.0, 0.0, 0.0, 3.0, -2.0, 1.0])
    for _ in range(3000):
        out = adm.step([0, 0, 0], qd, [1000.0] * 3 + [100.0] * 3, tau)
    np.testing.assert_allclose(quat_error(out.quat, qd), tau[3:] / 100.0, atol=2e-4)
    assert abs(np.linalg.norm(out.quat) - 1.0) < 1e-12


def test_absolute_damping_lags_a_moving_target_by_dv_over_k():
    adm = Admittance(DT, damping_reference="absolute")
    adm.reset([0, 0, 0], Q0)
    K = [2500.0] * 3 + [100.0] * 3
    v = 0.05
    for k in range(3000):
        out = adm.step([v * k * DT, 0, 0], Q0, K, np.zeros(6))
    D = adm.damping(K)[0]
    assert v * 2999 * DT - out.pos[0] == pytest.approx(D * v / K[0], rel=0.02)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(*(st.floats(-1e4, 1e4, allow_nan=False),) * 6), min_size=5, max_size=80))
def test_limiter_bounds_speed_and_speed_up(wrenches):
    lim = ReferenceLimiter(DT, 0.25, 2.0, 1.0, 10.0)
    adm = Admittance(DT, limiter=lim)
    adm.reset([0.4, 0.1, 0.3], Q0)
    v_prev = np.zeros(3)
    w_prev = np.zeros(3)
    for w in wrenches:
        out = adm.step([0.4, 0.1, 0.3], Q0, [400.0] * 3 + [100.0] * 3, w)
        assert np.linalg.norm(out.vel) <= 0.25 + 1e-12
        assert np.linalg.norm(out.omega) <= 1.0 + 1e-12
        # the speed can only grow by a_max·dt per step (braking is not limited)
        assert np.linalg.norm(out.vel) <= np.linalg.norm(v_prev) + 2.0 * DT + 1e-12
        assert np.linalg.norm(out.omega) <= np.linalg.norm(w_prev) + 10.0 * DT + 1e-12
        v_prev, w_prev = out.vel, out.omega
        assert np.all(np.isfinite(out.pos)) and np.all(np.isfinite(out.quat))


def test_limiter_pose_is_the_integral_of_its_twist():
    lim = ReferenceLimiter(DT, 0.25, 2.0, 1.0, 10.0)
    adm = Admittance(DT, limiter=lim)
    adm.reset([0, 0, 0], Q0)
    prev = adm.pos
    for _ in range(200):
        out = adm.step([1.0, 0, 0], Q0, [2500.0] * 3 + [100.0] * 3, np.zeros(6))  # far target: clipped
        np.testing.assert_allclose(out.pos - np.array(prev), out.vel * DT, atol=1e-15)
        prev = tuple(out.pos)
    assert np.linalg.norm(out.vel) == pytest.approx(0.25)


def test_bad_parameters():
    with pytest.raises(ValueError, match="mass"):
        Admittance(DT, mass=(5, 0, 5))
    with pytest.raises(ValueError, match="damping_reference"):
        Admittance(DT, damping_reference="both")
    with pytest.raises(ValueError, match="v_max"):
        ReferenceLimiter(DT, 0.0, 2.0, 1.0, 10.0)
