"""Fault injection through the real entry points (issue 13): F/T sensor faults and policy faults through
``SimSession``, the gym env and the lerobot robot, and VG-ACC's stability under servo lag, stiff contact,
noise and random chunks (hypothesis, plain-numpy contact model).

Every case asserts what /tmp/fault_table.md reports: the controller holds or backs off and never commands a
jump (the reference moves at most v_max·dt and w_max·dt per tick), it reports the fault by class, and no
NaN/Inf nor an implausible reading reaches an observation that would go to a dataset or a policy (the
session records the last good reading instead, and counts it: no observation is dropped).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from lerobot_ccvla import schema
from lerobot_ccvla.control import VGACC, VGACCConfig, action_rotvec_to_quat
from lerobot_ccvla_sim.ft_sensor import FTFault
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose, sim_workspace
from lerobot_ccvla_sim.tasks import make_task

CFG = VGACCConfig()
DT = CFG.dt
F_LIMIT, T_LIMIT = CFG.sensor_fault_limits  # 750 N, 75 N·m
SENSOR_CLASSES = ("nonfinite_wrench", "implausible_wrench", "stale_wrench")


# ------------------------------------------------------------------------------------------- helpers
class Spy:
    """Records what VG-ACC commands every tick of the real 500 Hz loop (wraps the controller's ``advance``),
    plus the ground-truth pad force of the WB scene."""

    def __init__(self, session: SimSession) -> None:
        self.session = session
        self.ctrl = session.controller
        self._advance = self.ctrl.advance
        self.ctrl.advance = self
        self.t, self.pos, self.quat, self.speed, self.omega = [], [], [], [], []
        self.fault, self.wrench_d, self.stop, self.force = [], [], [], []

    def __call__(self, t, w, age=0.0):
        out = self._advance(t, w, age)
        o = self.ctrl.output()
        self.t.append(t)
        self.pos.append(o.pos.copy())
        self.quat.append(o.quat.copy())
        self.speed.append(float(np.linalg.norm(o.twist[:3])))
        self.omega.append(float(np.linalg.norm(o.twist[3:])))
        self.fault.append(o.fault)
        self.wrench_d.append(o.wrench_d.copy())
        self.stop.append(o.protective_stop)
        task = self.session.task
        self.force.append(
            task.pad_normal_force(self.session.sim) if hasattr(task, "pad_normal_force") else 0.0
        )
        return out

    def close(self) -> None:
        del self.ctrl.advance

    def classes(self) -> set[str]:
        return {f.split(":", 1)[0] for f in self.fault if f}


def assert_no_jump(spy: Spy, cfg: VGACCConfig = CFG) -> None:
    """The commanded reference never moves more than the limiter allows in one tick."""
    p = np.array(spy.pos)
    q = np.array(spy.quat)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() <= cfg.v_max * cfg.dt + 1e-12, steps.max()
    dots = np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0)
    assert (2.0 * np.arccos(dots)).max() <= cfg.w_max * cfg.dt + 1e-7
    assert max(spy.speed) <= cfg.v_max + 1e-9 and max(spy.omega) <= cfg.w_max + 1e-9
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))


def assert_clean_observation(state: np.ndarray, history_len: int = schema.DEFAULT_HISTORY_LEN) -> None:
    """What goes to a dataset or a policy: finite, and no recorded wrench beyond the plausibility limit."""
    assert state.dtype == np.float32 and np.all(np.isfinite(state)), state
    wrenches = state[7:].reshape(1 + history_len, 6)  # current filtered wrench, then the history
    assert np.all(np.linalg.norm(wrenches[:, :3], axis=1) <= F_LIMIT)
    assert np.all(np.linalg.norm(wrenches[:, 3:], axis=1) <= T_LIMIT)


def press_action(s: SimSession, fz: float = 40.0) -> np.ndarray:
    """Target 5 mm into the WB board face right below the start pose, pressing with ``fz`` (VG-ACC's force
    tracking holds ``fz`` within ~1 s)."""
    p = s.task.privileged_state()
    pos, quat = s.sim.tcp_pose()
    target = np.array([pos[0], pos[1], p["board_top_z"] + p["face_offset"] - 0.005])
    return action_from_pose(target, quat, s.sim.gripper_width(), np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0]))


@pytest.fixture(scope="module")
def wb():
    s = SimSession(make_task("wb_base"), SessionConfig(render=False))
    yield s
    s.close()


def _pressing(s: SimSession, seed: int = 0, settle_steps: int = 20) -> np.ndarray:
    s.reset(np.random.default_rng(seed))
    a = press_action(s)
    for _ in range(settle_steps):
        s.apply_action(a)
    if settle_steps:
        assert 38.0 < s.task.pad_normal_force(s.sim) < 42.0  # pressing with 40 N before the fault
    assert s.fault is None and not s.fault_counts
    return a


# ------------------------------------------------------------------------------------- A. sensor faults
# id: (FTFault fields, fault class the controller must report (None: none), outcome)
SENSOR_CASES = {
    "nan_all_axes_50ms": (dict(kind="nan", duration_s=0.05), "nonfinite_wrench", "held"),
    "nan_ty_10ms": (dict(kind="nan", duration_s=0.01, axes=(4,)), "nonfinite_wrench", "held"),
    "inf_fz_20ms": (dict(kind="inf", duration_s=0.02, axes=(2,)), "nonfinite_wrench", "held"),
    "spike_1000N_fz_2_samples": (dict(kind="spike", duration_s=0.004), "implausible_wrench", "held"),
    "spike_800N_fx_50ms": (dict(kind="spike", duration_s=0.05, offset=(800, 0, 0, 0, 0, 0)),
                           "implausible_wrench", "held"),
    "spike_200Nm_tz_50ms": (dict(kind="spike", duration_s=0.05, offset=(0, 0, 0, 0, 0, 200)),
                            "implausible_wrench", "held"),
    "freeze_100ms": (dict(kind="freeze", duration_s=0.1), "stale_wrench", "held"),
    "freeze_1s": (dict(kind="freeze", duration_s=1.0), "stale_wrench", "held"),
    "freeze_16ms_within_timeout": (dict(kind="freeze", duration_s=0.016), None, "continued"),
    "noise_10N_100ms": (dict(kind="noise", duration_s=0.1, std=10.0), None, "continued"),
    # the filtered |F| crosses 75 N within a few ticks, before the noise monitor's 20 ms average: the stop
    # reason is the reported fault, the monitor's "ft_noise" ticks are counted
    "noise_50N_100ms": (dict(kind="noise", duration_s=0.1, std=50.0), "protective_stop", "backed off"),
    "noise_300N_100ms": (dict(kind="noise", duration_s=0.1, std=300.0), "protective_stop", "backed off"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(SENSOR_CASES))
def test_sensor_fault_through_the_session_holds_or_backs_off_and_records_no_bad_value(wb, case):
    fault, expected, outcome = SENSOR_CASES[case]
    a = _pressing(wb)
    t0 = wb.sim.time + 0.051  # mid-tick: the window holds exactly duration/dt sensor updates
    wb.inject_ft_fault(start_s=t0, **fault)
    t1 = t0 + fault["duration_s"]
    spy = Spy(wb)
    states = []
    try:
        for _ in range(15):  # 1.5 s: the fault, then the recovery (or the back-off)
            wb.apply_action(a)
            states.append(wb.state_vector())
    finally:
        spy.close()
    assert len(states) == 15  # data lost: none (one observation per step)
    for state in states:
        assert_clean_observation(state)
    assert_no_jump(spy)
    t = np.array(spy.t)
    force = np.array(spy.force)
    window = (t > t0) & (t <= t1 + DT)  # ticks whose F/T reading came from inside the fault window
    n_window = int(round(fault["duration_s"] / DT))
    bad = np.array([bool(f) and f.split(":", 1)[0] in SENSOR_CLASSES for f in spy.fault])
    counts = wb.fault_counts
    if expected is None:
        assert not spy.classes() and wb.fault is None and not counts
    else:
        assert expected in spy.classes()
        assert wb.fault is not None and wb.fault.split(":", 1)[0] in spy.classes()
    if expected in ("nonfinite_wrench", "implausible_wrench"):
        # every bad reading of the window was discarded and the record took the last good one instead
        assert counts[expected] == n_window and counts["sanitised_samples"] == n_window
        assert bad.sum() == n_window and np.all(window[bad])
    if expected == "stale_wrench":
        timeout_ticks = int(round(CFG.sensor_timeout_s / DT))
        assert counts["stale_wrench"] == n_window - timeout_ticks and "sanitised_samples" not in counts
        first = int(np.flatnonzero(bad)[0])
        assert CFG.sensor_timeout_s < t[first] - t0 <= CFG.sensor_timeout_s + 2 * DT  # stale after > 20 ms
    pos = np.array(spy.pos)
    for i in np.flatnonzero(bad):  # the reference is held exactly on every bad reading
        np.testing.assert_array_equal(pos[i], pos[i - 1])
    if outcome == "backed off":
        assert wb.protective_stop and "protective_stop" in spy.classes() and counts["ft_noise"] > 0
        assert force[-100:].max() < 1.0  # off the board
        moved = np.linalg.norm(pos[-1] - pos[int(np.flatnonzero(spy.stop)[0])])
        assert moved <= CFG.stop_backoff_m + 1e-6
        assert not np.any(spy.wrench_d[-1])
    else:
        assert not wb.protective_stop
        # the contact is kept and stays below the stop during the fault; afterwards 40 N again, no fault
        assert 25.0 < force[window].min() and force[window].max() < 60.0
        assert abs(force[-50:].mean() - 40.0) < 2.0
        assert spy.fault[-1] is None
        assert spy.wrench_d[-1][2] == pytest.approx(40.0)


def test_fault_plan_changes_nothing_before_its_window(wb):
    """A fault planned for later (and the guard on clean readings) leaves the trajectory bit-identical."""
    runs = []
    for plan in (False, True):
        a = _pressing(wb, seed=3, settle_steps=0)
        if plan:
            wb.inject_ft_fault("nan", 10.0, 0.1)
            wb.inject_ft_fault("noise", 9.0, 0.5, std=100.0)
        states = []
        for _ in range(20):
            wb.apply_action(a)
            states.append(wb.state_vector())
        runs.append((np.array(states), wb.last_output.pos.copy(), wb.fault, dict(wb.fault_counts)))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2:] == runs[1][2:] == (None, {})


def test_sensor_faults_through_the_gym_env_are_in_info_and_never_in_observations():
    from lerobot_ccvla_sim.env import CCVLASimEnv

    env = CCVLASimEnv("wb_base", render_mode=None)
    env.session.config.render = False
    try:
        plan = [
            dict(kind="nan", start_s=1.25, duration_s=0.05),
            FTFault("spike", 1.55, 0.02, offset=(0.0, 0.0, -5000.0, 0.0, 0.0, 0.0)),
            dict(kind="freeze", start_s=1.85, duration_s=0.1),
        ]
        obs, info = env.reset(seed=1000, options={"ft_faults": plan})
        assert info["fault"] is None
        a = press_action(env.session)
        faults = []
        for _ in range(25):
            obs, _, terminated, truncated, info = env.step(a)
            assert_clean_observation(obs["agent_pos"])
            faults.append(info["fault"])
            assert not terminated
        kinds = [f.split(":", 1)[0] for f in faults if f]
        order = list(dict.fromkeys(kinds))
        assert order == ["nonfinite_wrench", "implausible_wrench", "stale_wrench"], order
        m = env.episode_metrics()
        assert m["faults.nonfinite_wrench"] == 25 and m["faults.implausible_wrench"] == 10
        assert m["faults.stale_wrench"] == 40 and m["faults.sanitised_samples"] == 35
        assert m["protective_stop"] == 0.0 and m["peak_force"] < 75.0  # the spike is not a peak force
        # a new episode starts clean; the plan was for one episode only
        obs, info = env.reset(seed=1001)
        for _ in range(25):
            obs, _, _, _, info = env.step(a)
        assert info["fault"] is None and not env.session.fault_counts
    finally:
        env.close()


def test_sensor_faults_through_the_robot_and_the_shared_teleop(caplog):
    """lerobot-record's path: the robot's observation and the shared teleop's action (the demonstration label
    lerobot-record writes as the dataset action) stay finite; the robot logs each fault class once."""
    from lerobot_ccvla_sim.robot import CCVLAUR5eSim, CCVLAUR5eSimConfig
    from lerobot_ccvla_sim.teleop import CCVLASharedTeleop, CCVLASharedTeleopConfig

    robot = CCVLAUR5eSim(CCVLAUR5eSimConfig(task="wb_base", image_size=16, episode_signal="none"))
    robot.connect()
    teleop = CCVLASharedTeleop(CCVLASharedTeleopConfig())
    teleop.connect()
    try:
        s = robot.session
        s.inject_ft_fault("nan", 0.5, 0.3)
        s.inject_ft_fault("spike", 1.0, 0.2, offset=(0.0, 0.0, 900.0, 0.0, 0.0, 0.0))
        s.inject_ft_fault("freeze", 1.5, 0.3)
        s.inject_ft_fault("noise", 2.0, 0.3, std=20.0)
        with caplog.at_level(logging.WARNING, logger="lerobot_ccvla_sim.robot"):
            for _ in range(30):
                obs = robot.get_observation()
                state = np.array([obs[n] for n in robot.state_names], dtype=np.float32)
                assert_clean_observation(state)
                action = teleop.get_action()
                assert np.all(np.isfinite(list(action.values())))
                robot.send_action(action)
        logged = [r.getMessage() for r in caplog.records if "FAULT" in r.getMessage()]
        kinds = [m.split("s: ", 1)[1].split(":", 1)[0] for m in logged]
        assert kinds == ["nonfinite_wrench", "implausible_wrench", "stale_wrench"], logged
        assert robot.fault is not None and not robot.protective_stop
        assert s.fault_counts["sanitised_samples"] == 150 + 100
    finally:
        teleop.disconnect()
        robot.disconnect()


def test_ft_fault_config_is_validated():
    with pytest.raises(ValueError, match=r"kind='glitch' not in"):
        FTFault("glitch", 0.0, 0.1)
    with pytest.raises(ValueError, match="duration_s"):
        FTFault("nan", 0.0, 0.0)
    with pytest.raises(ValueError, match="axes"):
        FTFault("nan", 0.0, 0.1, axes=(6,))
    with pytest.raises(ValueError, match="start_s"):
        SessionConfig(ft_faults=(dict(kind="nan", start_s=-1.0, duration_s=0.1),))


# ------------------------------------------------------------------------------------- B. policy faults
@pytest.fixture()
def env():
    from lerobot_ccvla_sim.env import CCVLASimEnv

    e = CCVLASimEnv("pb_base", render_mode=None)
    e.session.config.render = False
    e.reset(seed=1000)
    yield e
    e.close()


@pytest.mark.parametrize("where", ["pose", "gripper", "wrench", "all"])
def test_nan_action_through_the_env_is_rejected_and_the_target_held(env, where):
    s = env.session
    hold = s.hold_action()
    for _ in range(3):
        env.step(hold)
    target = s.last_output.target_pos.copy()
    bad = hold.copy()
    idx = {"pose": [2], "gripper": [6], "wrench": [9], "all": list(range(13))}[where]
    bad[idx] = np.nan if where != "wrench" else np.inf
    spy = Spy(s)
    try:
        obs, _, terminated, _, info = env.step(bad)
        for _ in range(3):
            obs, _, terminated, _, info = env.step(bad)
    finally:
        spy.close()
    assert info["fault"].startswith("nonfinite_action") and s.fault_counts["nonfinite_action"] == 4
    assert_clean_observation(obs["agent_pos"])
    assert_no_jump(spy)
    np.testing.assert_allclose(spy.pos[-1], spy.pos[0], atol=1e-4)  # held where it was
    np.testing.assert_array_equal(s.last_output.target_pos, target)
    assert not np.any(s.last_output.wrench_d) and not terminated
    obs, *_ = env.step(hold)  # a good action is taken again
    assert s.controller.traj.end_time == pytest.approx(s.sim.time, abs=DT)


@pytest.mark.parametrize(
    "target", [(1.0, 0.13, 0.2), (0.5, -1.0, 0.2), (0.5, 0.13, -0.5), (0.5, 0.13, 1.5), (-1.0, 1.0, 1.5)]
)
def test_out_of_workspace_action_is_clamped_into_the_box_and_reported(env, target):
    s = env.session
    lo, hi = (np.array(b) for b in sim_workspace(s.sim.config.table_top_z))
    a = s.hold_action()
    a[:3] = target
    assert env.action_space.contains(a.astype(np.float32))  # a legal action, outside the reachable box
    spy = Spy(s)
    try:
        for _ in range(20):
            obs, _, terminated, _, info = env.step(a)
            assert_clean_observation(obs["agent_pos"])
            if terminated:  # pressing into the table / housing trips the stop: that is a back-off
                break
    finally:
        spy.close()
    assert info["fault"] is not None
    assert "workspace" in spy.classes() and s.fault_counts["workspace"] >= 1
    tgt = s.controller.traj._hold[0:3]  # the plan's final target
    assert np.all(np.asarray(tgt) >= lo - 1e-12) and np.all(np.asarray(tgt) <= hi + 1e-12)
    np.testing.assert_allclose(tgt, np.clip(target, lo, hi), atol=1e-12)
    assert_no_jump(spy)


def test_jumpy_actions_and_chunks_are_rate_limited(env):
    """Consecutive actions 30 cm and 1.5 rad apart every 0.1 s (3 m/s, 15 rad/s asked): the reference moves at
    v_max / w_max at most; then a 10-row chunk that zig-zags ±10 cm every 20 ms through the controller."""
    s = env.session
    base = s.hold_action()
    spy = Spy(s)
    try:
        for k in range(12):
            a = base.copy()
            a[1] += 0.15 * (1 if k % 2 else -1)
            a[5] += 0.75 * (1 if k % 2 else -1)
            env.step(a)
        chunk = np.repeat(s.hold_action()[None, :], 10, axis=0)
        chunk[::2, 0] += 0.1
        chunk[1::2, 0] -= 0.1
        assert s.controller.set_chunk(chunk, s.sim.time, 0.02)
        s.run_for(0.4)
    finally:
        spy.close()
    assert_no_jump(spy)
    assert max(spy.speed) > 0.9 * CFG.v_max  # it was asked for far more: the limit was what held it
    assert not spy.classes() - {"protective_stop"}  # rate limiting is normal operation, not a fault
    assert_clean_observation(s.state_vector())


def test_policy_that_stops_sending_chunks_holds_the_pose_and_ramps_the_push_to_zero(wb):
    a = _pressing(wb)
    wb.apply_action(a)
    t_end = wb.controller.traj.end_time
    f_before = wb.task.pad_normal_force(wb.sim)
    spy = Spy(wb)
    try:
        wb.run_for(2.0)  # the sim runs on; no new chunk arrives
    finally:
        spy.close()
    timeout, ramp = 0.5, CFG.chunk_ramp_s
    assert wb.controller.config.chunk_timeout_s == timeout  # SessionConfig's default
    t = np.array(spy.t)
    fz = np.array([w[2] for w in spy.wrench_d])
    first = int(np.flatnonzero([bool(f) for f in spy.fault])[0])
    assert (
        spy.fault[first].startswith("chunk_exhausted")
        and "ramps linearly to zero over 0.5 s" in spy.fault[first]
    )
    assert t[first] - t_end == pytest.approx(timeout, abs=DT + 1e-9)
    assert np.all(fz[:first] == pytest.approx(40.0))  # held as before until the timeout
    assert np.all(np.diff(fz[first:]) <= 1e-12)  # then only down, linearly
    done = t >= t[first] + ramp
    assert np.all(fz[done] == 0.0) and np.all(fz[~done] > 0.0)
    assert_no_jump(spy)
    p = np.array(spy.pos)
    assert np.linalg.norm(p - p[first], axis=1).max() < 0.01  # the pose is held (no retreat, no plunge)
    assert not wb.protective_stop and wb.fault_counts == {"chunk_exhausted": 1}
    assert np.array(spy.force)[-50:].max() < 0.5 * f_before  # the push is withdrawn
    assert_clean_observation(wb.state_vector())
    wb.apply_action(a)  # a new chunk takes over again
    assert wb.last_output.fault is None


@pytest.mark.parametrize("fps", [10, 7])
def test_clean_episode_reports_no_fault_and_never_times_out(fps):
    """lerobot-eval's loop (one action per step) never reaches the chunk timeout or any other fault."""
    from lerobot_ccvla_sim.env import CCVLASimEnv
    from lerobot_ccvla_sim.experts import make_expert

    env = CCVLASimEnv("pb_base", render_mode=None, fps=fps, ft_noise_std=0.5)
    env.session.config.render = False
    try:
        env.reset(seed=1000)
        expert = make_expert("pb_base")
        expert.reset(env.session, env.session.operator_rng)
        for _ in range(60):
            obs, _, terminated, _, info = env.step(expert.act(env.session))
            assert info["fault"] is None
            if terminated:
                break
        assert not env.session.fault_counts
        assert not any(k.startswith("faults.") for k in env.episode_metrics())
    finally:
        env.close()


# ------------------------------------------------------------------------- C. stability (numpy model)
Q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
P0 = (0.4, 0.1, 0.02)


FORCE_BOUND = 400.0  # N


def plant_run(cfg: VGACCConfig, ke: float, lag: int, chunks, noise: float = 0.0, hold_s: float = 4.0, seed=0):
    """VG-ACC against a board at z = 0 of stiffness ``ke`` (N/m), the robot following the reference
    ``lag`` ticks late (servo lag, on top of the one-tick sensor delay), with F/T noise of ``noise`` N.
    ``chunks``: list of (dt, rows) with rows (z, fz) sent back to back; the last target is then held for
    ``hold_s``. Returns (per-tick array of contact force, reference z, reference speed, stop; the last
    controller output)."""
    c = VGACC(cfg)
    c.reset(0.0, P0, Q0, 0.05)
    rng = np.random.default_rng(seed)
    plan, t = [], 0.0
    for dt, rows in chunks:
        a = np.zeros((len(rows), 13))
        a[:, 0:2] = P0[:2]
        a[:, 6] = 0.05
        a[:, 2] = [r[0] for r in rows]
        a[:, 9] = [r[1] for r in rows]
        plan.append((t, a, dt))
        t += dt * len(rows)
    n = int((t + hold_s) / cfg.dt)
    zs = [P0[2]] * (lag + 1)
    out = np.zeros((n, 4))
    j = 0
    for k in range(n):
        tk = k * cfg.dt
        while j < len(plan) and plan[j][0] <= tk + 1e-12:
            c.set_chunk(plan[j][1], plan[j][0], plan[j][2])
            j += 1
        f = ke * max(0.0, -zs[-1 - lag])
        p, _, v, _, _ = c.advance(tk, [0.0, 0.0, f + noise * rng.standard_normal(), 0.0, 0.0, 0.0])
        zs.append(p[2])
        out[k] = (f, p[2], math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), c.stop.tripped)
    return out, c.output()


def check_stable(run, cfg: VGACCConfig, fz_last: float, noise: float) -> None:
    """Bounded reference speed and step, bounded contact force, and no limit cycle: in the last 1 s of the
    final hold the force is settled or still decaying (its swing below 0.7× that of the second before), or
    the stop latched and the controller backed off and holds (never pushing harder than at the trip)."""
    out, last_out = run
    force, z, speed, stop = out.T
    assert np.all(np.isfinite(out))
    assert speed.max() <= cfg.v_max + 1e-9
    assert np.abs(np.diff(z)).max() <= cfg.v_max * cfg.dt + 1e-12
    assert force.max() < FORCE_BOUND, force.max()  # raw peaks; the filtered force trips the stop at 75 N
    last = force[-250:]
    if stop[-1]:
        trip = int(np.argmax(stop))
        assert last.max() <= force[trip] + 1e-6 and last.max() < cfg.stop_force
        assert np.ptp(last) < 1e-6 and not np.any(last_out.wrench_d)
    else:  # settled (within noise), or still converging: the late swing clearly below the earlier one
        early, late = np.ptp(force[-1000:-500]), np.ptp(force[-500:])
        assert late < max(2.0, 0.05 * fz_last) + 8.0 * noise or late < 0.7 * early, (early, late)


rows = st.tuples(st.floats(-0.015, 0.02), st.floats(0.0, 60.0))
chunk_seqs = st.lists(
    st.tuples(st.sampled_from([0.05, 0.1, 0.2, 0.5]), st.lists(rows, min_size=1, max_size=4)),
    min_size=1,
    max_size=4,
)
MODES = st.sampled_from([("variable", "directional"), ("variable", "paper"), ("fixed_low", "directional"),
                         ("fixed_high", "directional")])  # fmt: skip
# derandomize: CI must be reproducible (random draws are for exploring: a random CI run found the bounce
# limit cycle pinned below, since fixed in VG-ACC's contact damping)
settle = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


def _with_final_demand(chunks, fz: float):
    """``chunks`` with the demand of its last action (the one held at the end) set to ``fz``."""
    dt, last = chunks[-1]
    return [*chunks[:-1], (dt, [*last[:-1], (last[-1][0], fz)])]


def _stability_case(mode_law, ke, lag, chunks, final_fz, noise, **cfg):
    mode, law = mode_law
    c = VGACCConfig(mode=mode, stiffness_law=law, **cfg)
    check_stable(plant_run(c, ke, lag, _with_final_demand(chunks, final_fz), noise), c, final_fz, noise)


FINAL_FZ = st.one_of(st.just(0.0), st.floats(5.0, 60.0))


@settle
@given(
    mode_law=MODES, ke=st.floats(1e3, 1e5), lag=st.integers(0, 3), chunks=chunk_seqs, noise=st.floats(0, 2)
)
def test_force_and_reference_speed_stay_bounded_over_the_whole_domain(mode_law, ke, lag, chunks, noise):
    """Servo lag 0-3 ticks, contacts 1e3-1e5 N/m, F/T noise, random chunk sequences, every mode: the reference
    speed and step stay within the limits, the contact force below FORCE_BOUND, nothing diverges."""
    mode, law = mode_law
    cfg = VGACCConfig(mode=mode, stiffness_law=law)
    out, _ = plant_run(cfg, ke, lag, chunks, noise)
    force, z, speed, _ = out.T
    assert np.all(np.isfinite(out)) and speed.max() <= cfg.v_max + 1e-9
    assert np.abs(np.diff(z)).max() <= cfg.v_max * cfg.dt + 1e-12
    assert force.max() < FORCE_BOUND and force[-500:].max() < cfg.stop_force  # the end: below the stop


@settle
@given(mode_law=MODES, ke=st.floats(1e3, 3e4), lag=st.integers(0, 3), chunks=chunk_seqs, final_fz=FINAL_FZ,
       noise=st.floats(0.0, 1.0))  # fmt: skip
def test_no_limit_cycle_up_to_3_ticks_of_lag_on_contacts_up_to_3e4(
    mode_law, ke, lag, chunks, final_fz, noise
):
    _stability_case(mode_law, ke, lag, chunks, final_fz, noise)


BOUNCE = dict(mode_law=("variable", "directional"), ke=68922.0, lag=3, chunks=[(0.05, [(0.0, 0.0)])],
              final_fz=5.0, noise=0.0)  # fmt: skip


@settle
@example(**BOUNCE)
@given(mode_law=MODES, ke=st.floats(3e4, 1e5), lag=st.integers(0, 3), chunks=chunk_seqs, final_fz=FINAL_FZ,
       noise=st.floats(0.0, 1.0))  # fmt: skip
def test_no_limit_cycle_up_to_3_ticks_of_lag_on_contacts_up_to_1e5(
    mode_law, ke, lag, chunks, final_fz, noise
):
    _stability_case(mode_law, ke, lag, chunks, final_fz, noise)


@settle
@given(mode_law=MODES, ke=st.floats(1e3, 1e5), lag=st.integers(0, 3), chunks=chunk_seqs, final_fz=FINAL_FZ,
       noise=st.floats(0.0, 1.0))  # fmt: skip
def test_d_min_600_has_no_limit_cycle_up_to_3_ticks_of_lag_on_1e5(mode_law, ke, lag, chunks, final_fz, noise):
    """A fixed damping floor of 600 N·s/m (default 100) is stable too (it costs the sim's WB tracking)."""
    _stability_case(mode_law, ke, lag, chunks, final_fz, noise, d_min=600.0)


def test_the_bounce_limit_cycle_needs_the_stronger_contact_damping():
    """The counterexample a random CI run drew: a 5 N demand at the surface of a 6.9e4 N/m contact with
    3 ticks of lag. The contact bounces; with the earlier floor (ζ_c 0.6, K_e estimated only above 2 N) it
    sustained itself at ≈ 10 N peak to peak. The defaults (ζ_c 1.3, 1 N gate, absolute damping along the
    demand) settle it."""
    _stability_case(**BOUNCE)
    with pytest.raises(AssertionError):
        _stability_case(**BOUNCE, contact_damping_ratio=0.6, contact_force_gate=2.0)


@pytest.mark.parametrize("lag", [2, 3])
def test_default_config_is_stable_with_2_3_ticks_of_lag_on_1e5(lag):
    """2-3 ticks of servo lag against a 1e5 N/m contact at a 20 N demand: without the contact-stiffness
    damping floor (``contact_damping_ratio=0``) the default limit-cycles (0-43 N at ~40 Hz, below 75 N)."""
    cfg = VGACCConfig()
    check_stable(plant_run(cfg, 1e5, lag, [(1.0, [(0.0, 20.0)])]), cfg, 20.0, 0.0)
    off = VGACCConfig(contact_damping_ratio=0.0)
    with pytest.raises(AssertionError):
        check_stable(plant_run(off, 1e5, lag, [(1.0, [(0.0, 20.0)])]), off, 20.0, 0.0)


@pytest.mark.parametrize("z_target", [-0.0137, -0.02])
def test_directional_law_holds_an_unexpected_contact_soft_instead_of_relay_cycling(z_target):
    """A free axis (no demand) pushed into a contact whose force lies between f_contact_off at K_min and
    f_contact_on at K_max (here 6-33 N): releasing on the force at K_min alone switched K_max <-> K_min
    forever (~1.2 s period); the release test on the force at K_max keeps it soft and settled."""
    cfg = VGACCConfig()
    check_stable(plant_run(cfg, 3e4, 0, [(0.05, [(z_target, 0.0)])], hold_s=6.0), cfg, 0.0, 0.0)
    # ... and it is released (stiff again) once the target leaves the contact
    out, last = plant_run(cfg, 3e4, 0, [(0.05, [(z_target, 0.0)]), (2.0, [(0.01, 0.0)])], hold_s=3.0)
    assert out[-1, 0] == 0.0 and last.stiffness[2] == pytest.approx(cfg.k_max)


@settings(max_examples=30, deadline=None)
@given(m=st.floats(0.01, 4.99), zeta=st.one_of(st.floats(0.01, 0.99), st.floats(10.01, 100.0)))
def test_config_rejects_unstable_mass_and_damping_ratio(m, zeta):
    with pytest.raises(ValueError, match="below 5.0 kg was unstable"):
        VGACCConfig(mass=(5.0, m, 5.0))
    with pytest.raises(ValueError, match=r"zeta=.* must be in \[1.0, 10.0\]"):
        VGACCConfig(zeta=zeta)
    VGACCConfig(mass=(5.0 + m, 5.0, 5.0), zeta=1.0 + (zeta % 9.0))


def test_fault_config_is_validated():
    with pytest.raises(ValueError, match="sensor_timeout_s"):
        VGACCConfig(sensor_timeout_s=0.0)
    with pytest.raises(ValueError, match="chunk_timeout_s"):
        VGACCConfig(chunk_timeout_s=-1.0)
    with pytest.raises(ValueError, match="workspace"):
        VGACCConfig(workspace=((0.0, 0.0, 0.0), (1.0, -1.0, 1.0)))
    with pytest.raises(ValueError, match="sensor_fault_force"):
        VGACCConfig(sensor_fault_force=float("nan"))
    assert VGACCConfig().sensor_fault_limits == (750.0, 75.0)
    assert VGACCConfig(stop_torque=5.0, sensor_fault_force=300.0).sensor_fault_limits == (300.0, 50.0)
    assert SessionConfig().controller_config().workspace == sim_workspace(0.0)
    assert SessionConfig(workspace=None, chunk_timeout_s=None).controller_config() == VGACCConfig()
