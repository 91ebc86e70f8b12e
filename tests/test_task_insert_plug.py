"""PI task (plug insertion) and its force-searching expert, on real MuJoCo through the VG-ACC session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_ccvla.control.rotations import action_rotvec_to_quat  # noqa: E402
from lerobot_ccvla_sim.experts.base import run_episode  # noqa: E402
from lerobot_ccvla_sim.experts.insert_plug import InsertPlugExpert  # noqa: E402
from lerobot_ccvla_sim.session import SessionConfig, SimSession, action_from_pose  # noqa: E402
from lerobot_ccvla_sim.tasks.base import canonical_task_id, make_task  # noqa: E402
from lerobot_ccvla_sim.tasks.insert_plug import (  # noqa: E402
    CLEARANCE,
    INSERT_HALF,
    MAX_CONTACTS,
    SUCCESS_DEPTH,
    TIP_OFFSET,
    InsertPlugTask,
    face_boxes,
    hole_layout,
)


@pytest.fixture(scope="module")
def base() -> SimSession:
    s = SimSession(InsertPlugTask("base"), SessionConfig(render=False))
    yield s
    s.close()


@pytest.fixture(scope="module")
def pro() -> SimSession:
    s = SimSession(InsertPlugTask("pro"), SessionConfig(render=False))
    yield s
    s.close()


def _straight_descent(s: SimSession, offset: np.ndarray, seconds: float, fd: float = 8.0) -> int:
    """Move above the TRUE hole centre + ``offset`` (m), then descend straight with F_d,z = ``fd``; no search.

    Returns the largest ``d.ncon`` seen after any policy step."""
    p = s.task.privileged_state()
    quat = action_rotvec_to_quat(np.array([0.0, 0.0, p["socket_yaw"]]))
    xy = p["socket_pos"][:2] + offset
    above = np.array([*xy, p["socket_pos"][2] + TIP_OFFSET + 0.01])
    start = s.sim.tcp_pose()[0]
    grip = s.sim.gripper_width()
    for k in range(20):
        a = (k + 1) / 20
        s.apply_action(action_from_pose(start + a * a * (3 - 2 * a) * (above - start), quat, grip))
    ncon = 0
    for k in range(int(seconds * 10)):
        z = max(above[2] - 0.0015 * (k + 1), above[2] - 0.03)
        s.apply_action(action_from_pose(np.array([*xy, z]), quat, grip, np.array([0, 0, fd, 0, 0, 0.0])))
        ncon = max(ncon, s.sim.data.ncon)
    return ncon


def test_registered_ids_and_variants() -> None:
    assert canonical_task_id("PI-base") == canonical_task_id("pi") == "pi_base"
    assert canonical_task_id("PI-pro") == "pi_pro"
    assert make_task("pi_pro").variant == "pro"
    assert make_task("pi_base").info.family == "pi"
    with pytest.raises(ValueError):
        InsertPlugTask("ood")


def test_face_boxes_cover_everything_but_the_holes() -> None:
    holes = hole_layout()
    boxes = face_boxes(INSERT_HALF, holes)
    xs = np.linspace(-INSERT_HALF[0] + 1e-4, INSERT_HALF[0] - 1e-4, 157)
    ys = np.linspace(-INSERT_HALF[1] + 1e-4, INSERT_HALF[1] - 1e-4, 143)
    for x in xs:
        for y in ys:
            covered = sum(abs(x - bx) < hx and abs(y - by) < hy for bx, by, hx, hy in boxes)
            in_hole = any(abs(x - hx) < h and abs(y - hy) < h for hx, hy, h in holes)
            assert covered == (0 if in_hole else 1), (x, y, covered, in_hole)


def test_compiled_clearance_equals_documented(base: SimSession) -> None:
    base.reset(np.random.default_rng(3))
    m, d = base.sim.model, base.sim.data
    rot = d.xmat[m.body("pi_socket").id].reshape(3, 3)
    holes = base.task.privileged_state()["hole_positions"]
    gid = np.zeros(1, dtype=np.int32)
    for i, entrance in enumerate(holes):
        r_pin = float(m.geom_size[m.geom(f"pi_pin_{i}").id, 0])
        probe = entrance - 0.01 * rot[:, 2]  # 10 mm down the hole axis
        for direction in (rot[:, 0], -rot[:, 0], rot[:, 1], -rot[:, 1]):
            dist = mujoco.mj_ray(m, d, probe, direction, None, 1, -1, gid)
            assert m.geom(int(gid[0])).name.startswith("pi_face_")
            assert dist - r_pin == pytest.approx(CLEARANCE, abs=1e-7)


def test_zero_offset_straight_descent_inserts_with_bounded_contacts(base: SimSession) -> None:
    base.reset(np.random.default_rng(0))
    assert not base.task.is_success()
    ncon = _straight_descent(base, np.zeros(2), seconds=3.5)
    m = base.metrics()
    assert m["success"] == 1.0 and m["inserted"] == 1.0
    assert m["insertion_depth"] >= SUCCESS_DEPTH
    assert m["max_lateral_error"] <= CLEARANCE + 0.0005
    assert ncon <= MAX_CONTACTS and m["max_contacts"] <= MAX_CONTACTS  # per policy step and per 500 Hz tick
    assert m["max_contacts"] >= 3  # the pins really touched the socket
    assert m["protective_stop"] == 0.0


def test_holding_never_inserts(base: SimSession) -> None:
    base.reset(np.random.default_rng(1))
    for _ in range(30):
        base.apply_action(base.hold_action())
    m = base.metrics()
    assert m["success"] == 0.0 and m["inserted"] == 0.0 and m["insertion_depth"] == 0.0


def test_offset_without_search_fails_but_the_expert_search_succeeds(base: SimSession) -> None:
    err = np.array([0.003, -0.001])
    blind = InsertPlugExpert(hole_error=err, search=False)
    m = run_episode(base, blind, np.random.default_rng(5), max_steps=90)
    assert m["success"] == 0.0 and m["insertion_depth"] < 0.003
    for seed, e in ((5, err), (6, np.array([-0.002, 0.0025]))):
        expert = InsertPlugExpert(hole_error=e)
        m = run_episode(base, expert, np.random.default_rng(seed))
        assert m["success"] == 1.0, (seed, m, expert.phase)
        assert m["protective_stop"] == 0.0 and m["max_contacts"] <= MAX_CONTACTS
        assert expert.spiral_r > 0.0015  # it had to search
        k_search = np.array([row["stiffness"] for row in expert.log if row["phase"] == "search"])
        assert k_search[:, :2].min() >= 1500.0  # search needs a stiff lateral axis


def _socket_pixels(s: SimSession, renderer: mujoco.Renderer, camera: str) -> int:
    renderer.update_scene(s.sim.data, camera=camera)
    seg = renderer.render()
    ids = np.array(sorted(s.task.socket_geom_ids()))
    return int(((seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], ids)).sum())


def test_wrist_view_pro_hides_the_socket_base_shows_it(base: SimSession, pro: SimSession) -> None:
    for s, visible in ((base, True), (pro, False)):
        r = mujoco.Renderer(s.sim.model, 96, 96)
        r.enable_segmentation_rendering()
        try:
            for seed in range(4):
                s.reset(np.random.default_rng(seed))
                n = _socket_pixels(s, r, "wrist")
                assert (n >= 20) if visible else (n == 0), (s.task.variant, seed, n)
                assert _socket_pixels(s, r, "front") > 0  # the check can see the socket at all
        finally:
            r.close()


def test_pro_starts_close_to_the_socket(base: SimSession, pro: SimSession) -> None:
    for s, lo, hi in ((pro, 0.02, 0.045), (base, 0.08, 0.15)):
        for seed in range(3):
            s.reset(np.random.default_rng(seed))
            p = s.task.privileged_state()
            dist = np.linalg.norm(p["pin_tips"] - p["hole_positions"], axis=1).min()
            assert lo <= dist <= hi, (s.task.variant, seed, dist)


def test_seeded_reset_is_deterministic(pro: SimSession) -> None:
    def snapshot(seed: int) -> np.ndarray:
        pro.reset(np.random.default_rng(seed))
        p = pro.task.privileged_state()
        return np.concatenate([p["socket_pos"], [p["socket_yaw"]], pro.sim.arm_q(), pro.sim.tcp_pose()[0]])

    a, b, c = snapshot(7), snapshot(7), snapshot(8)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def test_hopping_search_is_memoryless_hops_in_the_disc_and_finds_the_hidden_holes() -> None:
    from lerobot_ccvla_sim.experts.insert_plug import HOP_MAX, HOP_S, SPIRAL_MAX_R, HoppingInsertPlugExpert

    s = SimSession(InsertPlugTask("base", physics_variation="hidden"), SessionConfig(render=False))
    try:
        for seed in (2, 3):
            spiral = InsertPlugExpert()
            s.reset(np.random.default_rng(seed))
            spiral.reset(s, s.operator_rng)
            expert = HoppingInsertPlugExpert()
            s.reset(np.random.default_rng(seed))
            expert.reset(s, s.operator_rng)
            np.testing.assert_array_equal(expert.above, spiral.above)  # the spiral expert's approach
            targets = []
            for _ in range(s.task.info.max_steps):
                s.apply_action(expert.act(s))
                if expert.log[-1]["phase"] == "search":
                    targets.append(expert._target[:2].copy())
                if s.protective_stop or (expert.done and s.task.is_success()):
                    break
            assert s.task.is_success() and not s.protective_stop, (seed, expert.phase)
            xy = np.array(targets) - expert.contact_xy
            assert len(xy) >= 2 * round(HOP_S * s.config.fps)  # it had to search (the hidden offset)
            assert np.linalg.norm(xy, axis=1).max() <= SPIRAL_MAX_R + 1e-9
            steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
            per_hop = round(HOP_S * s.config.fps)
            hops = steps[: len(steps) // per_hop * per_hop].reshape(-1, per_hop)
            # straight lines at constant speed within a hop, the speed changes from hop to hop
            np.testing.assert_allclose(hops[:, 1:], hops[:, :1].repeat(per_hop - 1, axis=1), atol=1e-9)
            assert hops[:, 0].max() * per_hop <= HOP_MAX + 1e-9 and np.ptp(hops[:, 0]) > 1e-4
    finally:
        s.close()
