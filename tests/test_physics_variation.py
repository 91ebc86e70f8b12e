"""Hidden per-episode physics (``physics_variation="hidden"``): invisible, seeded, and decisive.

* Render test: the same seed gives the same visible scene under "none" and "hidden"; the 96² images of the two
  (which differ only in the hidden parameters) must match (mean |Δ| ≤ 0.02 grey levels, at most 2 pixels whose
  largest channel difference exceeds 24 levels; measured: identical), while a 2 mm shift of a visible object
  (positive control) changes at least 5 such pixels, so the comparison does resolve millimetres.
* The hidden parameters vary with the seed within the documented ranges, are reproducible for a fixed seed,
  and are nominal under "none".
* On one seeded hidden scene per family (PB, PI, WB) the force expert succeeds while the blind baseline
  (average-decision replay, position control; :mod:`lerobot_ccvla_sim.experts.blind`) fails, although the same
  blind succeeds on that seed's nominal scene. (This test calibrates the blind on nominal demonstrations, so
  its control case is certain; the benchmark calibrates it on demonstrations of the hidden physics.)
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig  # noqa: E402
from lerobot_ccvla_sim.experts import make_expert, run_episode  # noqa: E402
from lerobot_ccvla_sim.experts.blind import (  # noqa: E402
    blind_session_config,
    make_blind_expert,
    run_demo,
)
from lerobot_ccvla_sim.metrics_log import summarize  # noqa: E402
from lerobot_ccvla_sim.robot import CCVLAUR5eSimConfig  # noqa: E402
from lerobot_ccvla_sim.session import SessionConfig, SimSession  # noqa: E402
from lerobot_ccvla_sim.tasks import insert_plug as pi  # noqa: E402
from lerobot_ccvla_sim.tasks import make_task  # noqa: E402
from lerobot_ccvla_sim.tasks import open_window as ow  # noqa: E402
from lerobot_ccvla_sim.tasks import push_button as pb  # noqa: E402
from lerobot_ccvla_sim.tasks import wipe_board as wb  # noqa: E402

TASKS = ("pb_base", "pi_base", "wb_base", "ow_base")
# documented ranges: hidden parameter -> (low, high) in SI units
RANGES = {
    "pb_base": {"latch_depth": pb.HIDDEN_LATCH_DEPTH, "latch_force": pb.HIDDEN_LATCH_FORCE},
    "pi_base": {"socket_offset": pi.HIDDEN_OFFSET_RANGE},
    "wb_base": {
        "board_height_offset": wb.HIDDEN_BOARD_HEIGHT,
        "contact_softness": wb.HIDDEN_CONTACT_SOFTNESS,
    },
    "ow_base": {"hinge_friction": ow.HIDDEN_FRICTIONLOSS},
}
NOMINAL = {
    "pb_base": {"latch_depth": pb.LATCH_DEPTH, "latch_force": pb.PRELOAD_N + pb.SPRING_K * pb.LATCH_DEPTH},
    "pi_base": {"socket_offset": 0.0},
    "wb_base": {"board_height_offset": 0.0, "contact_softness": 1.0},
    "ow_base": {"hinge_friction": ow.HINGE_FRICTIONLOSS},
}
VISIBLE_BODY = {"pb_base": "pb_housing", "pi_base": "pi_socket", "wb_base": "wb_ink", "ow_base": "ow_frame"}


@pytest.fixture(scope="module")
def sessions():
    out = {(t, v): SimSession(make_task(t, v), SessionConfig()) for t in TASKS for v in ("none", "hidden")}
    yield out
    for s in out.values():
        s.close()


def _edge_flips(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
    return float(diff.mean()), int((diff > 24).sum())


@pytest.mark.parametrize("task_id", TASKS)
def test_hidden_parameters_are_invisible_at_96px(sessions, task_id):
    none, hidden = sessions[(task_id, "none")], sessions[(task_id, "hidden")]
    assert hidden.sim.config.image_size == 96
    for seed in (0, 11):  # WB: the board surface 2.2 mm below / 2.3 mm above the visible board
        none.reset(np.random.default_rng(seed))
        hidden.reset(np.random.default_rng(seed))
        assert hidden.task.hidden_parameters() != none.task.hidden_parameters()  # really different physics
        np.testing.assert_allclose(hidden.sim.arm_q(), none.sim.arm_q(), atol=1e-9)  # same visible start
        img_none, img_hidden = none.observation()["pixels"], hidden.observation()["pixels"]
        for cam in ("front", "wrist"):
            mean, flips = _edge_flips(img_none[cam], img_hidden[cam])
            assert mean <= 0.02 and flips <= 2, (task_id, seed, cam, mean, flips)
    # positive control: a 2 mm shift of a visible object is resolved by the same comparison
    m, d = hidden.sim.model, hidden.sim.data
    bid = m.body(VISIBLE_BODY[task_id]).id
    m.body_pos[bid][0] += 0.002
    mujoco.mj_forward(m, d)
    shifted = hidden.observation()["pixels"]
    m.body_pos[bid][0] -= 0.002
    mujoco.mj_forward(m, d)
    flips = sum(_edge_flips(shifted[c], img_hidden[c])[1] for c in ("front", "wrist"))
    assert flips >= 5, (task_id, flips)


@pytest.mark.parametrize("task_id", TASKS)
def test_hidden_parameters_are_seeded_and_span_the_documented_ranges(sessions, task_id):
    hidden, none = sessions[(task_id, "hidden")], sessions[(task_id, "none")]

    def draw(s: SimSession, seed: int) -> dict[str, float]:
        s.reset(np.random.default_rng(seed))
        return s.task.hidden_parameters()

    assert draw(hidden, 7) == draw(hidden, 7)  # reproducible for a fixed seed
    draws = [draw(hidden, seed) for seed in range(16)]
    for key, (lo, hi) in RANGES[task_id].items():
        vals = np.array([p[key] for p in draws])
        assert np.all((vals >= lo) & (vals <= hi)), (key, vals)
        assert vals.max() - vals.min() >= 0.5 * (hi - lo), (key, vals)  # varies with the seed
    for seed in (0, 5):  # "none" keeps today's nominal physics
        p = draw(none, seed)
        for key, value in NOMINAL[task_id].items():
            assert p[key] == pytest.approx(value), (key, p)


# seeds whose hidden scene defeats the average replay (PB: a deep latch, 8.7 mm; PI: 3.4 mm socket offset;
# WB: the board surface 2.2 mm below the visible board)
BLIND_CASES = {"pb_base": 2, "pi_base": 0, "wb_base": 0}


@pytest.mark.parametrize("task_id", sorted(BLIND_CASES))
def test_blind_baseline_fails_where_the_force_expert_succeeds(sessions, task_id):
    """The blind replays the average of two force-expert demonstrations of the *nominal* physics (so that
    it provably works there: the control), then meets the hidden physics of the same seed."""
    seed = BLIND_CASES[task_id]
    none, hidden = sessions[(task_id, "none")], sessions[(task_id, "hidden")]
    demos = [run_demo(none, make_expert(task_id), np.random.default_rng(100 + k))[1] for k in range(2)]
    averages = summarize(demos)
    m = run_episode(hidden, make_expert(task_id), np.random.default_rng(seed))
    assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (task_id, m)
    for variation, should_succeed in (("hidden", False), ("none", True)):
        s = SimSession(make_task(task_id, variation), blind_session_config())
        try:
            assert s.controller.config.mode == "position"
            m = run_episode(s, make_blind_expert(task_id, averages), np.random.default_rng(seed))
            assert m["success"] == float(should_succeed), (task_id, variation, averages, m)
        finally:
            s.close()


def test_configs_and_registry_accept_physics_variation():
    assert make_task("PB-OOD", "hidden").hidden and not make_task("pb_ood").hidden
    assert make_task("wb_base", physics_variation="hidden", desired_force=30.0).physics_variation == "hidden"
    env_cfg = CCVLASimEnvConfig(task="pi_pro", physics_variation="hidden")
    assert env_cfg.gym_kwargs["physics_variation"] == "hidden"
    assert CCVLASimEnvConfig().physics_variation == "none"
    assert CCVLAUR5eSimConfig(task="ow_base", physics_variation="hidden").physics_variation == "hidden"
    assert CCVLAUR5eSimConfig().physics_variation == "none"
    for bad in (
        lambda: make_task("pb_base", "random"),
        lambda: CCVLASimEnvConfig(physics_variation="Hidden"),
        lambda: CCVLAUR5eSimConfig(physics_variation="on"),
    ):
        with pytest.raises(ValueError, match="physics_variation"):
            bad()
