"""VG-ACC force tracking when the contact pose is off, and the protective-stop back-off.

Numpy spring environments (a board at z = 0 with stiffness k_e) check the law itself; the MuJoCo WB scene
checks the same behaviour through the whole 500 Hz loop (IK, servo, soft eraser pad, F/T sensor).
"""

import numpy as np
import pytest

from lerobot_ccvla.control import VGACC, VGACCConfig, action_rotvec_to_quat

Q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
P0 = np.array([0.4, 0.1, 0.03])  # start 3 cm above the surface


def _approach_and_press(z_target: float, fz: float) -> np.ndarray:
    """A 2 s chunk: descend from P0 to ``z_target`` while F_d ramps to ``fz``, then hold."""
    n = 20
    a = np.zeros((n, 13))
    a[:, 0:2] = P0[:2]
    s = np.clip(np.arange(1, n + 1) / 10.0, 0.0, 1.0)
    a[:, 2] = P0[2] + s * (z_target - P0[2])
    a[:, 6] = 0.05
    a[:, 9] = s * fz
    return a


def _surface_run(cfg: VGACCConfig, ke: float, z_target: float, fz: float, seconds: float = 4.0):
    """Press on a spring board at z = 0 (one-tick sensor delay); returns (forces (N,), last output)."""
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(z_target, fz), 0.0, 0.1)
    z = float(P0[2])
    forces = []
    out = None
    for k in range(int(seconds / cfg.dt)):
        f = ke * max(0.0, -z)
        out = c.step(k * cfg.dt, np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
        z = float(out.pos[2])
        forces.append(f)
    return np.array(forces), out


@pytest.mark.parametrize("fz", [20.0, 40.0, 60.0])
@pytest.mark.parametrize("offset", [-0.02, 0.02])  # target 20 mm into / above the real surface
def test_force_tracks_the_demand_with_the_surface_20mm_off(fz, offset):
    forces, out = _surface_run(VGACCConfig(), 5e4, offset, fz)
    hold = forces[-500:]
    assert not out.protective_stop
    assert abs(hold.mean() - fz) / fz < 0.01
    assert hold.std() < 0.01 * fz
    # the integral carries the spring's pull-back K·(x − x_d), x = −F/k_e the loaded surface height
    k_z = out.stiffness[2]
    assert out.force_integral[2] == pytest.approx(k_z * (-fz / 5e4 - offset), rel=0.02)
    # without the force term the same pose error costs K_min·Δx (8 N at 20 mm): the test can tell
    plain, _ = _surface_run(VGACCConfig(force_tracking="off"), 5e4, offset, fz)
    assert abs(plain[-500:].mean() - fz) > 0.8 * 400.0 * abs(offset)


def test_force_term_is_off_for_the_fixed_and_paper_ablations_and_bounded():
    assert VGACCConfig().force_tracking_active
    assert not VGACCConfig(mode="fixed_low").force_tracking_active
    assert not VGACCConfig(stiffness_law="paper").force_tracking_active
    assert VGACCConfig(mode="fixed_low", force_tracking="on").force_tracking_active
    with pytest.raises(ValueError, match="force_tracking='always'"):
        VGACCConfig(force_tracking="always")
    # a surface 15 cm below the target: the excursion bound caps the integral (anti-windup) at K·0.08 m
    cfg = VGACCConfig(ft_max_excursion=0.08)
    forces, out = _surface_run(cfg, 5e4, 0.15, 40.0, seconds=5.0)
    assert abs(out.force_integral[2]) <= out.stiffness[2] * 0.08 + 1e-6
    assert forces[-500:].mean() < 40.0 - 1.0  # out of reach: the bound, not the demand, decides


def test_free_space_does_not_wind_up():
    # no contact at all: F_d pulls the reference down, but the integral stays frozen at zero
    c = VGACC(VGACCConfig())
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(P0[2], 40.0), 0.0, 0.1)
    for k in range(1500):
        out = c.step(k * 0.002, np.zeros(6))
    assert not np.any(out.force_integral)


def test_integral_leaks_away_after_the_release():
    c = VGACC(VGACCConfig())
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(0.02, 40.0), 0.0, 0.1)
    z = float(P0[2])
    for k in range(1500):
        out = c.step(k * 0.002, np.array([0.0, 0.0, 5e4 * max(0.0, -z), 0.0, 0.0, 0.0]))
        z = float(out.pos[2])
    assert abs(out.force_integral[2]) > 5.0
    release = np.tile(_approach_and_press(0.05, 0.0)[-1], (5, 1))
    c.set_chunk(release, 3.0, 0.1)
    for k in range(1500, 1700):  # 0.1 s ramp-down of F_d, then 0.3 s = 6 leak time constants
        out = c.step(k * 0.002, np.array([0.0, 0.0, 5e4 * max(0.0, -z), 0.0, 0.0, 0.0]))
        z = float(out.pos[2])
    assert abs(out.force_integral[2]) < 0.05


def test_protective_stop_backs_off_below_10n_within_200ms_and_stays_latched():
    cfg = VGACCConfig(mode="fixed_high")
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(-0.04, 40.0), 0.0, 0.1)  # 4 cm into a stiff board at K_high: trips
    ke = 1e5
    z = float(P0[2])
    t_trip = None
    forces = []
    for k in range(2000):
        f = ke * max(0.0, -z)
        forces.append(f)
        out = c.step(k * cfg.dt, np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
        z = float(out.pos[2])
        if out.protective_stop and t_trip is None:
            t_trip = k
            assert "protective_stop" in out.fault
    assert t_trip is not None
    after = np.array(forces[t_trip:])
    assert after[: int(0.2 / cfg.dt)].max() >= 50.0 or after[0] > 10.0  # it was pressing hard at the trip
    assert after[int(0.2 / cfg.dt) :].max() < 10.0  # < 10 N from 0.2 s after the trip on
    assert c.protective_stop and not np.any(out.wrench_d)
    assert c.set_chunk(_approach_and_press(-0.04, 40.0), 4.0, 0.1) is False  # latched: chunks ignored
    c.reset(4.0, out.pos, out.quat, 0.05)
    assert not c.protective_stop


# ------------------------------------------------------------------------------ through the MuJoCo loop
@pytest.fixture(scope="module")
def wb_sessions():
    from lerobot_ccvla_sim.session import SessionConfig, SimSession
    from lerobot_ccvla_sim.tasks.wipe_board import WipeBoardTask

    cfg = SessionConfig(render=False, log_profiles=True)
    out = {f: SimSession(WipeBoardTask("base", desired_force=f), cfg) for f in (20.0, 40.0, 60.0)}
    yield out
    for s in out.values():
        s.close()


@pytest.mark.parametrize("fz", [20.0, 40.0, 60.0])
def test_sim_wipe_tracks_force_with_the_board_20mm_below_the_target(wb_sessions, fz):
    from lerobot_ccvla_sim.benchmarks.wb_controller import windowed_errors
    from lerobot_ccvla_sim.experts.base import run_episode
    from lerobot_ccvla_sim.experts.wipe import WipeExpert

    session = wb_sessions[fz]
    errors = {}
    for name, kw in (("variable", {}), ("no force term", {"force_tracking": "off"})):
        session.controller = VGACC(VGACCConfig(**kw))
        expert = WipeExpert(misplace_z=0.02)
        m = run_episode(session, expert, np.random.default_rng(3))
        assert not m["protective_stop"]
        errors[name] = windowed_errors(session, expert, fz)[0]
    assert errors["variable"] < 5.0
    assert errors["no force term"] > 2 * errors["variable"]


def test_sim_protective_stop_backs_off_the_board(wb_sessions):
    from lerobot_ccvla_sim.session import action_from_pose

    session = wb_sessions[40.0]
    session.controller = VGACC(VGACCConfig(mode="fixed_high"))
    session.reset(np.random.default_rng(0))
    p = session.task.privileged_state()
    pos, quat = session.sim.tcp_pose()
    z_face = p["board_top_z"] + p["face_offset"]
    target = np.array([pos[0], pos[1], z_face - 0.03])  # 3 cm into the board, stiff: must trip
    action = action_from_pose(target, quat, session.sim.gripper_width(), np.zeros(6))
    session.controller.set_chunk(action[None, :], session.sim.time, 1.0)  # reach it within 1 s
    trip_t = None
    gt = []
    for _ in range(int(2.0 / session.dt)):  # tick by tick
        session.run_for(session.dt)
        if session.protective_stop and trip_t is None:
            trip_t = session.sim.time
        if trip_t is not None:
            gt.append((session.sim.time - trip_t, session.task.pad_normal_force(session.sim)))
            if session.sim.time - trip_t > 0.5:
                break
    assert trip_t is not None
    assert "protective_stop" in session.controller.fault
    late = [f for dt, f in gt if dt >= 0.2]
    assert late and max(late) < 10.0
    assert session.protective_stop  # still latched


def _moving_surface_run(cfg: VGACCConfig, chunks, surface, seconds: float, ke: float = 5e4):
    """A board of stiffness ``ke`` whose height is ``surface(t)`` (m); ``chunks``: (t_start, actions) sent
    at t_start with 0.1 s spacing. Returns per-tick (t, force, reference z, reference z-speed) and the last
    output."""
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    plan = list(chunks)
    z = float(P0[2])
    rows, out = [], None
    for k in range(int(seconds / cfg.dt)):
        t = k * cfg.dt
        while plan and plan[0][0] <= t + 1e-12:
            c.set_chunk(plan.pop(0)[1], t, 0.1)
        f = ke * max(0.0, surface(t) - z)
        out = c.step(t, np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
        rows.append((t, f, float(out.pos[2]), float(out.twist[2])))
        z = float(out.pos[2])
    return np.array(rows), out


def test_guarded_approach_caps_the_speed_toward_a_demanded_contact_until_it_is_touched():
    """The pose target 5 cm above a stiff (1e5 N/m) board with a 60 N demand: F_d alone must bring the tool
    down. Until contact the reference moves toward the board at ≤ approach_speed, lands at ≈ F_d and tracks
    it. Unguarded, F_d drives the reference at 0.14 m/s and the impact (≈ v·√(K_e·M) on top of F_d) trips
    the protective stop at ≈ 108 N."""
    press = _approach_and_press(0.05, 60.0)
    rows, out = _moving_surface_run(VGACCConfig(), [(0.0, press)], lambda t: 0.0, 4.0, ke=1e5)
    t, f, z, vz = rows.T
    first = int(np.argmax(f > 0.0))
    assert first > 0 and np.all(-vz[:first] <= 0.05 + 1e-9)  # never faster than 5 cm/s toward the board
    assert not out.protective_stop and f.max() < 65.0
    assert abs(f[-500:].mean() - 60.0) < 0.5
    unguarded = VGACCConfig(approach_speed=None)
    off, out_off = _moving_surface_run(unguarded, [(0.0, press)], lambda t: 0.0, 4.0, ke=1e5)
    assert -off[:, 3].min() > 0.1 and out_off.protective_stop and off[:, 1].max() > 90.0


def test_guarded_approach_is_off_without_a_demand_and_in_position_mode():
    down = _approach_and_press(-0.01, 0.0)  # a pose-only move 4 cm down, no F_d: full speed
    rows, _ = _moving_surface_run(VGACCConfig(), [(0.0, down)], lambda t: -0.5, 2.0)
    assert -rows[:, 3].min() > 0.05
    pos_rows, _ = _moving_surface_run(
        VGACCConfig(mode="position"), [(0.0, _approach_and_press(-0.01, 40.0))], lambda t: -0.5, 2.0
    )
    assert -pos_rows[:, 3].min() > 0.05
    with pytest.raises(ValueError, match="approach_speed"):
        VGACCConfig(approach_speed=0.0)


def test_a_pull_back_wound_up_in_contact_does_not_hold_the_tool_off_after_a_lift_off():
    """Pressing 10 N with the target 5 mm into a board, the board bumps the tool 0.5 mm up for 0.3 s (the
    force overshoots, the integral winds up a pull-back φ > 10 N) and then drops 5 mm (contact lost).
    Frozen, φ would hold the reference off the board for good (0 N to the end, φ ≈ 16 N); it leaks away out
    of contact, F_d brings the tool back down and the integral tracks 10 N on the lowered board."""
    press = _approach_and_press(-0.005, 10.0)
    rows, out = _moving_surface_run(
        VGACCConfig(), [(0.0, press)], lambda t: 0.0 if t < 2.0 else (0.0005 if t < 2.3 else -0.005), 6.0
    )
    t, f, z, _ = rows.T
    assert abs(f[(t > 1.5) & (t < 2.0)].mean() - 10.0) < 0.5 and f[(t > 2.0) & (t < 2.3)].max() > 20.0
    assert not out.protective_stop
    assert abs(f[-500:].mean() - 10.0) < 0.5, f[-500:].mean()


@pytest.mark.parametrize("ke", [5e4, 1e5])
def test_a_pose_target_driven_into_a_stiff_board_without_a_demand_does_not_trip_the_stop(ke):
    """No F_d, the target descends at 5 cm/s to 2 cm inside the board (a pose error). On the axis of the
    largest contact force the contact floor's excess damps the absolute velocity: on ẋ − ẋ_d the damper
    pushed D·ẋ_d into the board and tripped the 75 N stop at 5e4 and 1e5 N/m; now the force peaks ≈ 43 N
    and the unexpected contact softens the axis."""
    rows, out = _moving_surface_run(
        VGACCConfig(), [(0.0, _approach_and_press(-0.02, 0.0))], lambda t: 0.0, 3.0, ke
    )
    assert not out.protective_stop
    assert rows[:, 1].max() < 50.0 and rows[-1, 1] < 10.0


def test_sliding_contact_bounds_speed_and_acceleration_across_the_demand_only_while_pressing():
    """Pressing 40 N on a board, a new chunk jumps the target 3 cm along the surface. Pressing, the reference
    slides there at ≤ slide_speed with ≤ slide_accel; without the bound it reaches ≈ 0.2 m/s within 50 ms.
    Off the board (no contact) the same jump runs at full speed: the bound is for a loaded contact only."""
    cfg = VGACCConfig()
    press = _approach_and_press(-0.002, 40.0)
    hold = press[-1].copy()
    jump = np.tile(hold, (10, 1))
    jump[:, 0] += 0.03  # 3 cm along x, reached by the chunk's first action (0.1 s)

    def ref_x_speed(cfg, surface):
        c = VGACC(cfg)
        c.reset(0.0, P0, Q0, 0.05)
        c.set_chunk(press, 0.0, 0.1)
        z, xs, forces = float(P0[2]), [], []
        for k in range(int(3.5 / cfg.dt)):
            t = k * cfg.dt
            if k == int(2.5 / cfg.dt):
                c.set_chunk(jump, t, 0.1)
            f = 5e4 * max(0.0, surface - z)
            out = c.step(t, np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
            z = float(out.pos[2])
            xs.append(float(out.pos[0]))
            forces.append(f)
        v = np.diff(xs) / cfg.dt
        return v[int(2.5 / cfg.dt) :], np.array(forces), out

    v, f, out = ref_x_speed(cfg, 0.0)
    assert f[int(2.4 / cfg.dt)] > 30.0 and not out.protective_stop  # loaded when the jump comes
    assert v.max() <= cfg.slide_speed + 1e-9 and v.max() > 0.5 * cfg.slide_speed
    assert np.diff(np.abs(v)).max() <= cfg.slide_accel * cfg.dt + 1e-9  # speeding up (braking is free)
    assert abs(out.pos[0] - (P0[0] + 0.03)) < 2e-3  # it gets there (within the soft axis's settling)
    free, _, _ = ref_x_speed(VGACCConfig(slide_speed=None), 0.0)
    assert free[: int(0.05 / cfg.dt)].max() > cfg.slide_speed  # at a_max; bounded: 0.025 m/s by then
    off_board, f_off, _ = ref_x_speed(cfg, -0.5)  # the board far below: no contact, no bound
    assert not f_off.any() and off_board[: int(0.05 / cfg.dt)].max() > cfg.slide_speed
    with pytest.raises(ValueError, match="slide_accel"):
        VGACCConfig(slide_accel=0.0)


def test_the_spring_force_of_a_pose_error_is_bounded_so_a_target_deep_in_a_board_does_not_trip_the_stop():
    """No F_d, the next target jumps from 3 cm above a stiff (1e5 N/m) board to 4 cm inside it: the reference
    runs into the board at ≈ v_max. Unbounded (the default), the stiff free axis pushes K·Δx on top of the
    impact and trips the 75 N stop (≈ 114 N); with |K(x − x_d)| ≤ spring_force_max = 40 N the force settles
    below that bound, at it under fixed K_max. A smooth free-space descent (7 cm/s) is the same either way."""
    jump = _approach_and_press(-0.04, 0.0)
    jump[:, 2] = -0.04  # reached by the chunk's first action
    cfg = VGACCConfig(spring_force_max=40.0)
    rows, out = _moving_surface_run(cfg, [(0.0, jump)], lambda t: 0.0, 2.0, ke=1e5)
    t, f, z, _ = rows.T
    assert not out.protective_stop and f.max() < cfg.stop_force
    assert f[t > 1.0].max() <= cfg.spring_force_max + 0.5
    stiff, out_stiff = _moving_surface_run(
        VGACCConfig(mode="fixed_high", spring_force_max=40.0), [(0.0, jump)], lambda t: 0.0, 2.0, ke=1e5
    )
    assert not out_stiff.protective_stop and abs(stiff[-1, 1] - cfg.spring_force_max) < 0.5
    unbounded, out_off = _moving_surface_run(VGACCConfig(), [(0.0, jump)], lambda t: 0.0, 2.0, ke=1e5)
    assert out_off.protective_stop and unbounded[:, 1].max() > cfg.stop_force
    smooth = [(0.0, _approach_and_press(-0.04, 0.0))]
    free, _ = _moving_surface_run(cfg, smooth, lambda t: -0.5, 1.5)
    free_off, _ = _moving_surface_run(VGACCConfig(), smooth, lambda t: -0.5, 1.5)
    np.testing.assert_allclose(free[:, 2], free_off[:, 2], atol=1e-4)
    with pytest.raises(ValueError, match="spring_force_max"):
        VGACCConfig(spring_force_max=0.0)


def test_seek_moves_a_demand_that_finds_nothing_on_to_a_surface_6cm_lower_at_the_seek_speed():
    """PB-OOD / WB-OOD: the target is 6 cm above the real surface, beyond K⁻¹F_d (20 N at K_min = 400 N/m:
    5 cm). Without the seek the demand hangs in free air; with it the reference goes on down (never faster
    than the guarded approach), lands and tracks the force, and the bound holds it within ft_max_excursion."""
    fz, z_target = 20.0, 0.06
    frozen, _ = _surface_run(VGACCConfig(), 5e4, z_target, fz, seconds=5.0)
    assert frozen.max() == 0.0  # never touches
    cfg = VGACCConfig(seek_speed=0.03)
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(z_target, fz), 0.0, 0.1)
    z, zs, forces = float(P0[2]), [], []
    for k in range(int(6.0 / cfg.dt)):
        f = 5e4 * max(0.0, -z)
        out = c.step(k * cfg.dt, np.array([0.0, 0.0, f, 0.0, 0.0, 0.0]))
        z = float(out.pos[2])
        zs.append(z)
        forces.append(f)
    forces, zs = np.array(forces), np.array(zs)
    assert not out.protective_stop
    touch = int(np.argmax(forces > 1.0))
    assert touch > 0 and abs(forces[-500:].mean() - fz) / fz < 0.02  # landed, tracks the demand
    assert forces.max() < 2.0 * fz  # the landing's impact at 3 cm/s (≈ v·√(k_e·M) = 16 N) on top of F_d
    # on the way down the reference never outruns the guarded approach (5 cm/s)
    speed = -np.diff(zs[:touch]) / cfg.dt
    assert speed.max() <= 1.05 * cfg.approach_speed
    # the bound: a demand with no surface at all stops ft_max_excursion past K⁻¹F_d
    c.reset(0.0, P0, Q0, 0.05)
    c.set_chunk(_approach_and_press(z_target, fz), 0.0, 0.1)
    for k in range(int(8.0 / cfg.dt)):
        out = c.step(k * cfg.dt, np.zeros(6))
    k_z = out.stiffness[2]
    assert out.pos[2] == pytest.approx(z_target - fz / k_z - cfg.ft_max_excursion, abs=0.005)
    with pytest.raises(ValueError, match="seek_speed"):
        VGACCConfig(seek_speed=0.1)  # faster than the guarded approach's 5 cm/s
    with pytest.raises(ValueError, match="seek_speed"):
        VGACCConfig(seek_speed=-0.01)


def test_lerobot_eval_reaches_the_seek_through_env_seek_speed():
    from lerobot_ccvla_sim.env import CCVLASimEnv
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    cfg = CCVLASimEnvConfig(task="pb_ood", seek_speed=0.03)
    assert cfg.gym_kwargs["seek_speed"] == 0.03
    env = CCVLASimEnv(**{k: v for k, v in cfg.gym_kwargs.items() if k not in ("render_mode",)})
    try:
        assert env.session.config.controller.seek_speed == 0.03
    finally:
        env.close()
    assert CCVLASimEnvConfig(task="pb_ood").gym_kwargs["seek_speed"] is None  # off by default
    with pytest.raises(ValueError, match="seek_speed"):
        CCVLASimEnvConfig(task="pb_ood", seek_speed=0.2)
