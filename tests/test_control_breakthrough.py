"""The breakthrough guard: a pushed contact that gives way while the reference moves into it holds VG-ACC's
reference until the next chunk (``VGACCConfig.breakthrough_drop_n``, ``--env.breakthrough_drop_n``)."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_ccvla.control import VGACC, VGACCConfig
from lerobot_ccvla.control.breakthrough import BreakthroughDetector
from lerobot_ccvla.control.rotations import action_rotvec_to_quat
from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose
from lerobot_ccvla_sim.tasks.push_button import PushButtonTask

DT = 0.002
DOWN = (0.0, 0.0, -0.05)  # m/s: into a contact whose force on the tool points up (+z)
UP = (0.0, 0.0, 0.05)


def _feed(det: BreakthroughDetector, forces, v) -> list[float | None]:
    return [det.update((0.0, 0.0, f), v) for f in forces]


def test_fires_on_a_sudden_drop_while_moving_into_the_contact_only():
    det = BreakthroughDetector(DT, drop_n=8.0, window_s=0.05)
    out = _feed(det, [20.0] * 30 + [3.0], DOWN)
    assert out[:-1] == [None] * 30 and out[-1] == pytest.approx(17.0)
    det.reset()
    assert _feed(det, [20.0] * 30 + [3.0], UP)[-1] is None  # lifting off: the force falls, nothing gave way
    det.reset()
    assert _feed(det, [20.0] * 30 + [3.0], (0.0, 0.0, -0.001))[-1] is None  # below min_speed (5 mm/s)
    det.reset()
    assert _feed(det, [20.0] * 30 + [13.0], DOWN)[-1] is None  # a 7 N dip is not a breakthrough at 8 N
    det.reset()
    slow = np.linspace(20.0, 3.0, 200)  # the same 17 N over 0.4 s: never 8 N within the 50 ms window
    assert all(x is None for x in _feed(det, slow, DOWN))
    det.reset()
    assert _feed(det, [20.0, float("nan"), 3.0], DOWN)[1] is None  # a bad sample is skipped, not a drop
    sideways = BreakthroughDetector(DT, drop_n=8.0)  # the direction is the force's at the window maximum
    assert sideways.update((20.0, 0.0, 0.0), (0.0, 0.0, -0.05)) is None
    assert sideways.update((2.0, 0.0, 0.0), (0.0, 0.0, -0.05)) is None  # moving across it, not into it
    assert sideways.update((1.0, 0.0, 0.0), (-0.05, 0.0, 0.0)) == pytest.approx(19.0)


def test_bad_parameters_are_refused():
    for kw in ({"drop_n": 0.0}, {"drop_n": float("nan")}, {"window_s": 0.0}, {"min_speed": -1.0}):
        with pytest.raises(ValueError, match="BreakthroughDetector"):
            BreakthroughDetector(DT, **{"drop_n": 8.0, **kw})
    with pytest.raises(ValueError, match="breakthrough_drop_n"):
        VGACCConfig(breakthrough_drop_n=-1.0)
    with pytest.raises(ValueError, match="breakthrough_window_s"):
        VGACCConfig(breakthrough_drop_n=8.0, breakthrough_window_s=0.0)
    with pytest.raises(ValueError, match="breakthrough_drop_n"):
        CCVLASimEnvConfig(task="pb_base", breakthrough_drop_n=float("inf"))
    assert CCVLASimEnvConfig(task="pb_base", breakthrough_drop_n=8.0).gym_kwargs["breakthrough_drop_n"] == 8.0


def _pressing_controller(guard: float | None) -> VGACC:
    """VG-ACC whose pose target lies 2 cm below where a 20 N contact holds the tool (a press driven by the
    pose, no force demand)."""
    c = VGACC(VGACCConfig(breakthrough_drop_n=guard))
    quat = (1.0, 0.0, 0.0, 0.0)
    c.reset(0.0, (0.4, 0.0, 0.2), quat, 0.0)
    a = np.zeros((1, 13))
    a[0, :3] = (0.4, 0.0, 0.18)
    c.set_chunk(a, 0.0, 0.1)
    return c


def test_vgacc_holds_the_reference_from_the_breakthrough_to_the_next_chunk():
    z = {}
    for guard in (None, 8.0):
        c = _pressing_controller(guard)
        t = 0.0
        for _ in range(50):  # in contact: the surface pushes back with 20 N, the reference creeps down
            t += DT
            c.step(t, (0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
        z0 = c.output().pos[2]
        for _ in range(25):  # the surface gives way: 1 N left
            t += DT
            out = c.step(t, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        z[guard] = z0 - out.pos[2]
        if guard is None:
            assert c.fault_counts.get("breakthrough") is None
            continue
        assert c.fault_counts["breakthrough"] == 1 and "breakthrough" in (c.fault or "")
        assert np.allclose(out.twist[:3], 0.0) and out.wrench_d[2] == 0.0
        held = out.pos.copy()
        t += DT
        assert np.allclose(c.step(t, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)).pos, held)  # still held
        a = np.zeros((1, 13))
        a[0, :3] = (0.4, 0.0, 0.19)
        assert c.set_chunk(a, t, 0.1)  # the planner's next chunk releases the hold
        for _ in range(20):
            t += DT
            out = c.step(t, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        assert not np.allclose(out.pos, held)
    assert z[None] > 2e-3 and z[8.0] < 0.2 * z[None], z  # m travelled into the gap in 50 ms: guard off vs on


def _position_driven_press(guard: float | None) -> dict:
    """A PB press driven by the pose alone (F_d = 0): down at ≈ 9 cm/s to 1.5 cm below the cap's top."""
    down = action_rotvec_to_quat(np.zeros(3))
    s = SimSession(
        PushButtonTask("base"), SessionConfig(render=False, controller=VGACCConfig(breakthrough_drop_n=guard))
    )
    try:
        s.reset(np.random.default_rng(3))
        p = s.task.privileged_state()
        xy, z_touch = p["housing_pos"][:2], p["cap_top_z"] + p["pad_tip"]
        start, hover = s.sim.tcp_pose()[0], np.array([*xy, z_touch + 0.02])

        def go(pos) -> None:
            s.apply_action(action_from_pose(np.asarray(pos, float), down, 0.0, np.zeros(6)))

        for k in range(15):
            go(start + (k + 1) / 15 * (hover - start))
        for k in range(4):
            go([*xy, z_touch + 0.02 - 0.035 * (k + 1) / 4])
        for _ in range(10):
            go([*xy, z_touch - 0.015])
        return {**s.metrics(), "breakthroughs": s.controller.fault_counts.get("breakthrough", 0)}
    finally:
        s.close()


def test_a_position_driven_press_meets_the_catch_softly_with_the_guard():
    """MuJoCo PB button: without the guard the tool runs through the click into the stiff catch (peak ≈ 60 N);
    with it the reference stops at the click and the peak stays at the latch force."""
    off, on = _position_driven_press(None), _position_driven_press(8.0)
    assert off["latched"] == on["latched"] == 1.0
    assert off["breakthroughs"] == 0 and on["breakthroughs"] >= 1
    assert on["protective_stop"] == 0.0
    assert on["peak_force"] < 30.0 and on["peak_force"] < 0.6 * off["peak_force"], (on, off)
