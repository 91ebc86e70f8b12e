"""WB task through the real sim + VG-ACC: 40 N hold, wiping success, force-dependent wear, protective stop."""

import numpy as np
import pytest

from lerobot_ccvla.control import VGACCConfig
from lerobot_ccvla_sim.experts.base import run_episode
from lerobot_ccvla_sim.experts.wipe import PRESS_DEPTH, WipeExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import make_task
from lerobot_ccvla_sim.tasks.wipe_board import BOARD_TOP_Z


def _session(task: str = "wb_base", **ctrl) -> SimSession:
    return SimSession(
        make_task(task), SessionConfig(render=False, log_profiles=True, controller=VGACCConfig(**ctrl))
    )


@pytest.fixture(scope="module")
def wb():
    s = _session()
    yield s
    s.close()


def _press_in_place(s: SimSession, seconds: float, fz: float, depth: float = PRESS_DEPTH) -> list[float]:
    """Touch down above the ink centre and hold a desired fz; returns the measured fz per policy step."""
    p = s.task.privileged_state()
    a = s.hold_action()
    a[:2] = p["ink_center"]
    a[2] = p["board_top_z"] + p["face_offset"] + 0.01
    a[3:6] = 0.0
    for _ in range(15):
        s.apply_action(a)
    a[2] = p["board_top_z"] + p["face_offset"] - depth
    a[9] = fz
    out = []
    for _ in range(int(seconds * s.config.fps)):
        s.apply_action(a)
        out.append(float(s.current_wrench()[2]))
    return out


def test_40N_hold_stays_within_3_percent_after_settling(wb):
    wb.reset(np.random.default_rng(0))
    fz = np.array(_press_in_place(wb, 4.0, 40.0))
    settled = fz[15:]  # after 1.5 s
    err = np.mean(np.abs(settled - 40.0)) / 40.0
    assert err < 0.03, f"mean hold error {100 * err:.2f}% (fz {settled.mean():.2f} N)"
    # The sensor reading agrees with the ground-truth pad–board contact force.
    assert abs(wb.task.pad_normal_force(wb.sim) - wb.current_wrench()[2]) < 2.0


def test_expert_wipes_wb_base_and_ood():
    for task, seeds in (("wb_base", (0, 1)), ("wb_ood", (2,))):
        s = _session(task)
        try:
            for seed in seeds:
                m = run_episode(s, WipeExpert(), np.random.default_rng(seed))
                assert m["success"] == 1.0, (task, seed, m)
                assert m["protective_stop"] == 0.0
                assert m["wiped_fraction"] >= 0.9
                assert m["force_tracking_error"] < 10.0, m
        finally:
            s.close()


def test_wear_depends_on_normal_force(wb):
    weak = run_episode(wb, WipeExpert(force=10.0, noise=False), np.random.default_rng(3))
    strong = run_episode(wb, WipeExpert(force=40.0, noise=False), np.random.default_rng(3))
    assert weak["success"] == 0.0 and strong["success"] == 1.0
    assert weak["ink_removed"] < strong["ink_removed"] - 0.2, (weak, strong)


def test_no_contact_gives_no_force_metric_and_no_wear(wb):
    wb.reset(np.random.default_rng(4))
    ink0 = wb.task.ink.copy()
    for _ in range(20):
        wb.apply_action(wb.hold_action())
    assert np.isnan(wb.task.force_tracking_error())
    np.testing.assert_array_equal(wb.task.ink, ink0)


def test_force_metric_counts_a_later_under_press(wb):
    # press at 40 N, lift off, then press again at only 20 N: the second press never reaches 90 % of 40 N, and
    # every one of its in-contact samples must count (it used to be dropped once an earlier press existed)
    wb.reset(np.random.default_rng(6))
    _press_in_place(wb, 2.0, 40.0)
    first = wb.task.force_tracking_error()
    assert first < 5.0
    a = wb.hold_action()
    a[2] += 0.03
    a[9] = 0.0
    for _ in range(10):
        wb.apply_action(a)
    assert wb.task.pad_normal_force(wb.sim) == 0.0  # lifted off: the first press has ended
    second = _press_in_place(wb, 2.0, 20.0)
    assert max(second) < 0.9 * 40.0
    both = wb.task.force_tracking_error()
    # the 2 s of 20 N (≈ 50 % error) now weigh about as much as the 2 s at 40 N
    assert both > 15.0


def test_protective_stop_fires_on_over_force_push_and_stays_latched():
    s = _session(mode="fixed_high")
    try:
        s.reset(np.random.default_rng(5))
        # Target 5 cm into the board with a 60 N feed-forward: K_high·Δx + F_d far above 75 N.
        fz = _press_in_place(s, 3.0, 60.0, depth=0.05)
        assert s.protective_stop, f"max filtered force {s.max_filtered_force:.1f} N"
        assert s.max_filtered_force > 75.0
        held = s.tcp_pose_vector()
        a = s.hold_action()
        a[2] += 0.1  # any new command is ignored while stopped
        for _ in range(5):
            s.apply_action(a)
            assert s.protective_stop
        now = s.tcp_pose_vector()
        # backing off along the contact normal (up, by at most the 1 cm back-off) or holding once backed off,
        # never toward the new command (10 cm up)
        assert -1e-9 <= now[2] - held[2] <= 0.012
        np.testing.assert_allclose(now[:2], held[:2], atol=0.002)
        assert s.task.pad_normal_force(s.sim) < 10.0  # off the board
        assert s.metrics()["protective_stop"] == 1.0 and s.metrics()["success"] == 0.0
        assert s.peak_force > 75.0 and max(fz) < 10.0  # tripped between samples, then off the board
        s.reset(np.random.default_rng(5))
        assert not s.protective_stop
    finally:
        s.close()


def test_ood_board_is_6cm_lower():
    assert BOARD_TOP_Z["base"] - BOARD_TOP_Z["ood"] == pytest.approx(0.06)
    s = _session("wb_ood")
    try:
        s.reset(np.random.default_rng(0))
        import mujoco

        gid = mujoco.mj_name2id(s.sim.model, mujoco.mjtObj.mjOBJ_GEOM, "wb_board")
        top = s.sim.data.geom_xpos[gid][2] + s.sim.model.geom_size[gid][2]
        assert top == pytest.approx(BOARD_TOP_Z["ood"], abs=1e-6)
    finally:
        s.close()
