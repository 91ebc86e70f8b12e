"""VGACC end to end on pure-numpy environments: boundedness, safety behaviour, force tracking on a spring."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lerobot_ccvla.control import (
    VGACC,
    FeedForwardRamp,
    VGACCConfig,
    action_rotvec_to_quat,
    stiffness_rate_bound,
)

Q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
P0 = np.array([0.4, 0.1, 0.003])


def _press_chunk(z=0.0, fz=40.0, n=1, xy=(0.4, 0.1)):
    a = np.zeros((n, 13))
    a[:, 0:2] = xy
    a[:, 2] = z
    a[:, 6] = 0.05
    a[:, 9] = fz
    return a


def _controller(**kw):
    c = VGACC(VGACCConfig(**kw))
    c.reset(0.0, P0, Q0, 0.05)
    return c


def _spring_run(c, ke, seconds, z_surface=0.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    dt = c.config.dt
    z = float(P0[2])
    forces = []
    for k in range(int(seconds / dt)):
        f = ke * max(0.0, z_surface - z)
        w = np.array([0.0, 0.0, f, 0.0, 0.0, 0.0])
        if noise:
            w[:3] += rng.normal(0.0, noise, 3)
        out = c.step(k * dt, w)
        z = out.pos[2]
        forces.append(f)
    return np.array(forces), out


# ---------------------------------------------------------------------------------------------------
def test_config_validation_names_the_bad_values():
    with pytest.raises(ValueError, match=r"mode='stiff'"):
        VGACCConfig(mode="stiff")
    with pytest.raises(ValueError, match=r"k_min=3000.0 must be <= k_max=2500.0"):
        VGACCConfig(k_min=3000.0)
    with pytest.raises(ValueError, match=r"mass=\(5.0, -1.0, 5.0\)"):
        VGACCConfig(mass=(5.0, -1.0, 5.0))
    with pytest.raises(ValueError, match=r"below 5.0 kg was unstable"):
        VGACCConfig(mass=(5.0, 5.0, 1.0))
    with pytest.raises(ValueError, match=r"zeta=0.5 must be in \[1.0, 10.0\]"):
        VGACCConfig(zeta=0.5)
    with pytest.raises(ValueError, match=r"zeta_rot=20.0"):
        VGACCConfig(zeta_rot=20.0)
    VGACCConfig(mass=(5.0, 8.0, 12.0), zeta=1.0)  # inside the stable range
    with pytest.raises(ValueError, match="stiffness_update_every"):
        VGACCConfig(stiffness_update_every=0)
    with pytest.raises(ValueError, match="v_max"):
        VGACCConfig(v_max=float("nan"))
    assert VGACCConfig().to_dict()["k_max"] == 2500.0


def test_requires_reset():
    c = VGACC()
    with pytest.raises(RuntimeError, match="reset"):
        c.step(0.0, np.zeros(6))


def test_wrong_wrench_shape_raises():
    c = _controller()
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        c.step(0.0, np.zeros(3))
    with pytest.raises(ValueError, match=r"\(N >= 1, 13\)"):
        c.set_chunk(np.zeros((4, 7)), 0.0, 0.1)


chunks = st.lists(
    st.tuples(
        st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5),  # pos offsets
        st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),  # rotvec
        st.floats(0.0, 0.084),
        st.floats(-60, 60), st.floats(-60, 60), st.floats(-60, 60),
        st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5),
    ),
    min_size=1, max_size=12,
)  # fmt: skip


@settings(max_examples=25, deadline=None)
@given(
    st.sampled_from(["variable", "fixed_low", "fixed_high", "position"]),
    st.sampled_from(["directional", "paper", "paper_ema"]),
    chunks,
    st.lists(st.tuples(*(st.floats(-1e4, 1e4),) * 6), min_size=1, max_size=40),
    st.floats(0.05, 0.3),
)
def test_random_inputs_stay_bounded_and_consistent(mode, law, chunk, wrench_pool, chunk_dt):
    cfg = VGACCConfig(mode=mode, stiffness_law=law)
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    a = np.array(chunk)
    a[:, :3] += P0
    c.set_chunk(a, 0.0, chunk_dt)
    prev = None
    stopped = False
    stop_pos, stop_quat, stop_n = P0, Q0, np.zeros(3)
    for k in range(300):
        w = np.array(wrench_pool[k % len(wrench_pool)]) * (0.02 if k < 150 else 1.0)
        out = c.step(k * cfg.dt, w)
        for f in ("pos", "quat", "twist", "stiffness", "damping", "wrench_d", "filtered_wrench"):
            assert np.all(np.isfinite(getattr(out, f))), f
        assert abs(np.linalg.norm(out.quat) - 1.0) < 1e-9
        assert np.linalg.norm(out.twist[:3]) <= cfg.v_max + 1e-9
        assert np.linalg.norm(out.twist[3:]) <= cfg.w_max + 1e-9
        assert np.all(out.stiffness[:3] >= cfg.k_min) and np.all(out.stiffness[:3] <= cfg.k_max)
        if prev is not None:
            assert np.linalg.norm(out.pos - prev.pos) <= cfg.v_max * cfg.dt + 1e-12
            if not out.protective_stop and mode == "variable":
                kp = prev.stiffness[:3]
                bound = [
                    c.law.update_dt * stiffness_rate_bound(kp[i], cfg.omega, cfg.zeta, cfg.mass[i])
                    for i in range(3)
                ]
                assert np.all(out.stiffness[:3] - kp <= np.array(bound) + 1e-9)
        if mode != "position" and not out.protective_stop:
            M = np.array(cfg.mass + cfg.inertia)
            zeta = np.array([cfg.zeta] * 3 + [cfg.zeta_rot] * 3)
            floor = np.array([cfg.d_min] * 3 + [cfg.d_min_rot] * 3)
            # the contact-stiffness floor (translation only), bounded by its clamp of K_e at 1e6 N/m
            contact = np.array([*c.admittance.contact_floor, 0.0, 0.0, 0.0])
            cap = 2 * cfg.contact_damping_ratio * np.sqrt(1e6 * np.array(cfg.mass))
            assert np.all(contact[:3] <= cap + 1e-9)
            nominal = np.maximum(2 * zeta * np.sqrt(out.stiffness * M), floor)
            np.testing.assert_allclose(out.damping, np.maximum(nominal, contact))
        if stopped:
            # after a trip the reference halts, then backs off along the trip's force direction only, at most
            # stop_backoff_m and never faster than the back-off speed; F_d = 0 and the orientation is held
            assert np.linalg.norm(out.twist[:3]) <= cfg.stop_backoff_speed + 1e-9
            moved = out.pos - stop_pos
            along = float(moved @ stop_n)
            assert -1e-12 <= along <= cfg.stop_backoff_m + 1e-9
            assert np.linalg.norm(moved - along * stop_n) <= 1e-9
            assert not np.any(out.wrench_d)
            np.testing.assert_allclose(out.quat, stop_quat, atol=1e-12)
        if out.protective_stop and not stopped:
            stop_pos, stop_quat = (P0, Q0) if prev is None else (prev.pos.copy(), prev.quat.copy())
            f = out.filtered_wrench[:3]
            stop_n = f / np.linalg.norm(f)
        stopped = stopped or out.protective_stop
        assert out.protective_stop == (np.linalg.norm(out.filtered_wrench[:3]) > cfg.stop_force or stopped)
        prev = out


def test_zero_force_error_on_target_gives_zero_correction():
    c = _controller(mode="variable")
    a = np.zeros((10, 13))
    a[:, :3] = P0 + np.outer(np.arange(1, 11), [0.002, -0.001, 0.0005])  # slow: 2 cm/s
    a[:, 3:6] = np.outer(np.arange(1, 11), [0.0, 0.0, 0.005])
    c.set_chunk(a, 0.0, 0.1)
    for k in range(500):
        out = c.step(k * 0.002, np.zeros(6))  # F_ext = 0 = F_d
        np.testing.assert_allclose(out.pos, out.target_pos, atol=1e-12)
        np.testing.assert_allclose(np.abs(out.quat @ out.target_quat), 1.0, atol=1e-12)


def test_new_chunk_mid_execution_gives_no_jump():
    c = _controller(mode="fixed_high")
    a = _press_chunk(z=0.005, fz=0.0, n=10)
    a[:, 0] += np.linspace(0.002, 0.02, 10)
    c.set_chunk(a, 0.0, 0.1)
    prev = None
    for k in range(600):
        t = k * 0.002
        if k == 213:
            b = _press_chunk(z=0.0, fz=0.0, n=10)
            b[:, 1] -= np.linspace(0.002, 0.02, 10)
            c.set_chunk(b, t, 0.1)
        out = c.step(t, np.zeros(6))
        if prev is not None:
            assert (
                np.linalg.norm(out.target_pos - prev.target_pos) < 0.25 * 0.002 * 2
            )  # the target itself is smooth
            assert np.linalg.norm(out.twist[:3]) <= np.linalg.norm(prev.twist[:3]) + 2.0 * 0.002 + 1e-12
        prev = out


def test_nan_wrench_holds_and_reports_then_resumes():
    c = _controller()
    c.set_chunk(_press_chunk(z=0.0, fz=0.0, xy=(0.45, 0.1), n=5), 0.0, 0.1)
    for k in range(100):
        out = c.step(k * 0.002, np.zeros(6))
    held = out.pos.copy()
    bad = np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    for k in range(100, 110):
        out = c.step(k * 0.002, bad)
        assert out.fault is not None and out.fault.startswith("nonfinite_wrench")
        np.testing.assert_array_equal(out.pos, held)
        assert not np.any(out.twist)
    assert c.fault.startswith("nonfinite_wrench") and not c.protective_stop
    out = c.step(0.22, np.zeros(6))
    assert out.fault is None and np.linalg.norm(out.pos - held) <= 2.0 * 0.002**2 + 1e-12  # gentle restart


def test_nan_action_is_rejected_and_held():
    c = _controller()
    c.set_chunk(_press_chunk(z=0.0, fz=0.0, xy=(0.45, 0.1), n=5), 0.0, 0.1)
    for k in range(50):
        out = c.step(k * 0.002, np.zeros(6))
    bad = _press_chunk(z=-0.1, n=3)
    bad[1, 2] = np.inf
    assert c.set_chunk(bad, 0.1, 0.1) is False
    out = c.step(0.1, np.zeros(6))
    assert out.fault.startswith("nonfinite_action")
    tgt = out.target_pos.copy()
    for k in range(51, 400):
        out = c.step(k * 0.002, np.zeros(6))
        np.testing.assert_array_equal(out.target_pos, tgt)  # the plan holds the target of the rejection time


def test_protective_stop_trips_on_filtered_force_and_latches():
    c = _controller(mode="fixed_low")
    c.set_chunk(_press_chunk(z=0.0, fz=0.0, xy=(0.42, 0.1), n=5), 0.0, 0.1)
    for k in range(50):
        out = c.step(k * 0.002, np.zeros(6))
    spike = np.array([0.0, 0.0, 150.0, 0.0, 0.0, 0.0])
    out = c.step(0.1, spike)  # a 2 ms, 150 N raw spike: filtered ≈ 47 N, no trip
    assert not out.protective_stop
    k = 51
    for _ in range(20):
        out = c.step(k * 0.002, np.zeros(6))
        k += 1
    tripped_at = None
    for _ in range(50):
        out = c.step(k * 0.002, np.array([0.0, 60.0, 60.0, 0.0, 0.0, 0.0]))  # |F| = 85 N sustained
        k += 1
        if out.protective_stop:
            tripped_at = out.pos.copy()
            break
    assert tripped_at is not None and "protective_stop" in out.fault
    assert np.linalg.norm(out.filtered_wrench[:3]) > 75.0
    assert c.set_chunk(_press_chunk(z=-0.2, n=5), k * 0.002, 0.1) is False  # ignored while stopped
    normal = np.array([0.0, 60.0, 60.0]) / np.linalg.norm([0.0, 60.0, 60.0])
    for _ in range(300):
        out = c.step(k * 0.002, np.zeros(6))  # force gone: still latched, backing off along the normal
        k += 1
        assert out.protective_stop and c.protective_stop
        assert not np.any(out.wrench_d)
    moved = out.pos - tripped_at
    assert np.linalg.norm(moved) == pytest.approx(c.config.stop_backoff_m, rel=1e-3)  # finished, holding
    np.testing.assert_allclose(moved / np.linalg.norm(moved), normal, atol=1e-3)
    assert not np.any(out.twist)
    c.reset(k * 0.002, out.pos, out.quat, 0.05)
    out = c.step(k * 0.002, np.zeros(6))
    assert not out.protective_stop and c.fault is None


def test_feedforward_ramp():
    r = FeedForwardRamp(0.002, 0.5)
    cmd = [0.0, 0.0, 40.0, 0.0, 0.0, 0.0]
    vals = [r.step(cmd)[2] for _ in range(250)]
    assert vals[124] == pytest.approx(20.0) and vals[248] < 40.0 and vals[249] == pytest.approx(40.0)
    assert r.step([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])[2] == 10.0  # withdrawing is immediate
    assert r.step([0.0, 0.0, -10.0, 0.0, 0.0, 0.0])[2] == pytest.approx(-0.04)  # sign change: from 0


def test_position_mode_tracks_the_chunk_and_ignores_fd():
    c = _controller(mode="position")
    c.set_chunk(_press_chunk(z=0.0, fz=40.0, n=3), 0.0, 0.1)
    for k in range(300):
        out = c.step(k * 0.002, np.array([0.0, 0.0, 30.0, 0.0, 0.0, 0.0]))
        np.testing.assert_allclose(out.pos, out.target_pos, atol=1e-12)
        assert not np.any(out.wrench_d)


@pytest.mark.parametrize(
    "mode,law", [("fixed_low", "directional"), ("variable", "directional"), ("variable", "paper")]
)
@pytest.mark.parametrize("ke", [2e4, 1e5])
def test_spring_environment_reaches_and_holds_40n(mode, law, ke):
    c = _controller(mode=mode, stiffness_law=law)
    c.set_chunk(_press_chunk(z=0.0, fz=40.0), 0.0, 0.1)  # target on the surface, press with 40 N
    forces, out = _spring_run(c, ke, 3.0)
    hold = forces[-500:]  # the last second
    assert abs(hold.mean() - 40.0) / 40.0 < 0.03
    assert hold.std() < 0.2
    assert out.wrench_d[2] == pytest.approx(40.0)
    assert not out.protective_stop


def test_spring_with_sensor_noise_still_tracks():
    c = _controller(mode="variable")
    c.set_chunk(_press_chunk(z=0.0, fz=40.0), 0.0, 0.1)
    forces, out = _spring_run(c, 5e4, 3.0, noise=0.5)
    assert abs(forces[-500:].mean() - 40.0) / 40.0 < 0.03
    assert out.stiffness[2] == pytest.approx(400.0)


@pytest.mark.parametrize("mode", ["fixed_low", "fixed_high", "variable"])
@pytest.mark.parametrize("ke", [1e3, 1e4, 1e5])
def test_spring_environment_is_stable(mode, ke):
    c = _controller(mode=mode)
    c.set_chunk(_press_chunk(z=0.0, fz=40.0), 0.0, 0.1)
    forces, out = _spring_run(c, ke, 4.0)
    hold = forces[-500:]
    assert np.all(np.isfinite(forces)) and forces.max() < 75.0 and not out.protective_stop
    assert hold.std() < 0.05 * max(hold.mean(), 1.0)  # settled, no oscillation
    if c.config.force_tracking_active:  # the force integral removes the spring's pull-back K·Δx
        assert hold.mean() == pytest.approx(40.0, rel=0.01)
    else:  # static equilibrium of the plain law: K (z − z_d) = F_ext − F_d with F_ext = k_e·(−z)
        k = out.stiffness[2]
        assert hold.mean() == pytest.approx(40.0 * ke / (ke + k), rel=0.01)
    assert math.isfinite(out.pos[2])


def test_advance_and_output_equal_step():
    """The 500 Hz loop calls advance() (plain floats) and packs output() only when asked: same numbers."""
    rng = np.random.default_rng(0)
    a, b = _controller(), _controller()
    chunk = _press_chunk(z=-0.01, fz=30.0, n=4)
    a.set_chunk(chunk, 0.0, 0.1)
    b.set_chunk(chunk, 0.0, 0.1)
    for k in range(400):
        w = np.array([0.0, 0.0, 30.0 if k > 100 else 0.0, 0.0, 0.0, 0.0]) + rng.normal(0.0, 0.5, 6)
        out = a.step(k * 0.002, w)
        pos, quat, vel, omega, grip = b.advance(k * 0.002, w.tolist())
        np.testing.assert_array_equal(out.pos, pos)
        np.testing.assert_array_equal(out.quat, quat)
        np.testing.assert_array_equal(out.twist, (*vel, *omega))
        assert out.gripper == grip
        ob = b.output()
        for f in ("stiffness", "damping", "wrench_d", "target_pos", "filtered_wrench", "force_integral"):
            np.testing.assert_array_equal(getattr(out, f), getattr(ob, f))
