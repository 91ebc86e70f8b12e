"""Takeover recording (HG-DAgger-style): the PB expert continues from any state, and
``ccvla-generate-demos --takeover-policy`` lets a real ``lerobot-train`` checkpoint drive each episode until
the scripted operator takes over, then records the rest as a demonstration with the same features.

Real MuJoCo, the real VG-ACC and shared teleop, the session's small CC-VLA checkpoint (``trained_ccvla``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_generate_demos import _generate, _load

from lerobot_ccvla_sim.experts.push_button import PushButtonExpert
from lerobot_ccvla_sim.generate_demos import GenerateConfig, GenerationError, generate
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.takeover import TakeoverConfig, check_takeover_task, takeover_tick
from lerobot_ccvla_sim.tasks.push_button import PushButtonTask


@pytest.fixture(scope="module")
def session():
    s = SimSession(PushButtonTask("base", physics_variation="hidden"), SessionConfig())
    yield s
    s.close()


def _drive(session: SimSession, expert: PushButtonExpert, until) -> int:
    """Step ``expert`` until ``until(expert, session)`` holds; returns the steps taken."""
    for step in range(session.task.info.max_steps):
        if until(expert, session):
            return step
        session.apply_action(expert.act(session))
    raise AssertionError("the condition never held")


def _finish(session: SimSession, expert: PushButtonExpert) -> dict:
    for _ in range(session.task.info.max_steps):
        if expert.done and session.task.is_success() or session.protective_stop:
            break
        session.apply_action(expert.act(session))
    return session.metrics()


def test_the_expert_starts_every_episode_with_its_approach(session):
    for seed in range(12):
        session.reset(np.random.default_rng(seed))
        e = PushButtonExpert()
        e.reset(session, session.operator_rng)
        assert e.entry == "approach" and e.phase == "approach"


@pytest.mark.parametrize(
    ("handover", "entry"),
    [
        (lambda e, s: e.phase == "descend" and e._t_phase > 0.3, "descend"),
        (lambda e, s: e.phase == "press" and s.current_wrench()[2] > 10.0 and not s.task.latched, "press"),
        (lambda e, s: s.task.latched, "release"),
    ],
    ids=["above_the_cap", "pressing", "latched"],
)
def test_a_fresh_expert_takes_over_mid_episode_and_finishes_the_task(session, handover, entry):
    for seed in (3, 4):
        session.reset(np.random.default_rng(seed))
        first = PushButtonExpert()
        first.reset(session, session.operator_rng)
        _drive(session, first, handover)
        pos_before = session.sim.tcp_pose()[0].copy()
        second = PushButtonExpert()
        second.reset(session, np.random.default_rng(100 + seed))
        assert second.entry == entry
        a = second.act(session)
        # no jump: the first target after the handover stays within a few mm of where the tool is (pressing
        # targets sit below the cap by design, at most the latch depth + 1.5 mm)
        assert np.linalg.norm(a[:3] - pos_before) < 0.013
        if entry == "press":  # the press resumes at the present load instead of restarting the seat
            assert a[9] >= min(session.current_wrench()[2], 45.0) - 2.0
        if entry == "release":
            assert a[9] == 0.0
        session.apply_action(a)
        m = _finish(session, second)
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (seed, entry, m)


def test_takeover_time_is_reproducible_and_inside_the_window():
    ticks = [takeover_tick(0, k, (0.5, 12.0), 10) for k in range(200)]
    assert ticks == [takeover_tick(0, k, (0.5, 12.0), 10) for k in range(200)]
    assert min(ticks) >= 5 and max(ticks) <= 120 and len(set(ticks)) > 50
    assert ticks != [takeover_tick(1, k, (0.5, 12.0), 10) for k in range(200)]


def test_bad_takeover_settings_name_the_fix(tmp_path, trained_ccvla):
    def gen(task: str = "pb_base", **kw) -> None:
        tk = TakeoverConfig(policy_path=str(kw.pop("path", trained_ccvla)), **kw)
        cfg = GenerateConfig(task=task, num_episodes=1, root=tmp_path / "d", repo_id="local/x", takeover=tk)
        generate(cfg)

    with pytest.raises(GenerationError, match="model.safetensors"):
        gen(path=tmp_path)
    with pytest.raises(GenerationError, match="takeover-window-s"):
        gen(window_s=(3.0, 1.0))
    with pytest.raises(GenerationError, match="takeover-force-n"):
        gen(force_n=0.0)
    assert not (tmp_path / "d").exists()


def test_every_task_family_can_take_over_and_a_plan_only_expert_is_refused(monkeypatch):
    from lerobot_ccvla_sim import experts

    for task in ("pb_base", "pb_ood", "pi_base", "pi_pro", "ow_base", "wb_base", "wb_ood"):
        assert check_takeover_task(task) is None, task
    monkeypatch.setitem(experts.EXPERT_CLASSES, "zz", ("lerobot_ccvla_sim.experts.base", "WaypointExpert"))
    reason = check_takeover_task("zz_base")
    assert "cannot take over" in reason and "['ow', 'pb', 'pi', 'wb']" in reason


def test_takeover_episodes_extend_a_demo_dataset_with_the_same_features(tmp_path, trained_ccvla):
    root = tmp_path / "data"
    proc = _generate(tmp_path, root, "--num-episodes", "1", "--workers", "1", "--max-episode-s", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = _generate(
        tmp_path, root, "--num-episodes", "2", "--workers", "1", "--max-episode-s", "3", "--resume",
        "--takeover-policy", str(trained_ccvla), "--takeover-window-s", "0.4", "0.8",
        "--takeover-noise-scale", "1", "--takeover-chunk-smoothing", "3",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "takeover after" in proc.stdout and "why {'time': 2}" in proc.stdout, proc.stdout
    ds, states, actions = _load(root)
    assert ds.num_episodes == 3 and ds.fps == 10
    gen = json.loads((Path(root) / "meta" / "ccvla_generation.json").read_text())
    eps = gen["episodes"]
    assert [e["episode_index"] for e in eps] == [0, 1, 2]  # new scenes after the demo's
    assert eps[0]["takeover_tick"] is None
    for e in eps[1:]:
        assert e["takeover_tick"] == takeover_tick(0, e["episode_index"], (0.4, 0.8), 10)
        assert e["takeover_reason"] == "time" and 4 <= e["takeover_tick"] <= 8
    assert gen["takeover"]["policy_path"] == str(trained_ccvla) and gen["takeover"]["chunk_smoothing"] == 3
    for k in (1, 2):  # the recording starts where the policy left the arm, not at the start pose
        assert len(states[k]) == eps[k]["frames"] and np.all(np.isfinite(states[k]))
        assert not np.allclose(states[k][0, :6], states[0][0, :6], atol=1e-4)
        assert actions[k].shape[1] == 13


@pytest.fixture(scope="module")
def wb_session():
    from lerobot_ccvla_sim.tasks.wipe_board import WipeBoardTask

    s = SimSession(WipeBoardTask("base", physics_variation="hidden"), SessionConfig())
    yield s
    s.close()


def test_the_wipe_expert_keeps_its_demonstration_plan_at_the_start(wb_session):
    from lerobot_ccvla_sim.experts.wipe import N_STROKES, WipeExpert

    for seed in range(4):
        wb_session.reset(np.random.default_rng(seed))
        e = WipeExpert()
        e.reset(wb_session, wb_session.operator_rng)
        assert e.entry == "approach" and len(e.waypoints) == 4 + N_STROKES + 2
        xs = [w.pos[0] for w in e.waypoints[4 : 4 + N_STROKES]]
        assert xs[0] > e.waypoints[0].pos[0] and xs[1] < xs[0] and xs[2] > xs[1]  # x0 → x1 → x0 → x1


@pytest.mark.parametrize(
    ("handover", "entry"),
    [
        (lambda e, s: e._t > 2.0 and s.current_wrench()[2] < 1.0 and not s.task.is_success(), "descend"),
        (lambda e, s: e._t > 5.0 and s.current_wrench()[2] > 20.0 and not s.task.is_success(), "wipe"),
        (lambda e, s: s.task.is_success() and s.current_wrench()[2] > 20.0, "lift"),
    ],
    ids=["above_the_board", "mid_stroke", "board_clear"],
)
def test_a_fresh_wipe_expert_takes_over_mid_episode_and_finishes(wb_session, handover, entry):
    from lerobot_ccvla_sim.experts.wipe import WipeExpert

    s = wb_session
    for seed in (5, 6):
        s.reset(np.random.default_rng(seed))
        first = WipeExpert()
        first.reset(s, s.operator_rng)
        _drive(s, first, handover)
        pos_before, fz_before = s.sim.tcp_pose()[0].copy(), float(s.current_wrench()[2])
        second = WipeExpert()
        second.reset(s, np.random.default_rng(200 + seed))
        assert second.entry == entry
        a = second.act(s)
        assert np.linalg.norm(a[:3] - pos_before) < 0.01  # no jump in the target
        if entry == "wipe":  # the feed-forward continues near the present force instead of restarting at 0
            assert a[9] >= min(fz_before, 40.0) - 5.0
        s.apply_action(a)
        m = _finish(s, second)
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (seed, entry, m)


@pytest.fixture(scope="module", params=["base", "pro"])
def pi_session(request):
    from lerobot_ccvla_sim.tasks.insert_plug import InsertPlugTask

    s = SimSession(InsertPlugTask(request.param, physics_variation="hidden"), SessionConfig())
    yield s
    s.close()


def test_the_insertion_expert_starts_every_episode_with_its_approach(pi_session):
    from lerobot_ccvla_sim.experts.insert_plug import InsertPlugExpert

    for seed in range(12):
        pi_session.reset(np.random.default_rng(seed))
        e = InsertPlugExpert()
        e.reset(pi_session, pi_session.operator_rng)
        assert e.entry == "approach" and e.phase == "approach"


@pytest.mark.parametrize(
    ("handover", "entry"),
    [
        (lambda e, s: e.phase == "descend" and e._t > 0.2, "descend"),
        (lambda e, s: e.phase == "search" and e._t > 1.0, "settle"),
        (lambda e, s: e.phase == "push" and s.task.pin_depths().min() > 0.003, "push"),
    ],
    ids=["above_the_socket", "searching", "pushing"],
)
def test_a_fresh_insertion_expert_takes_over_mid_episode_and_finishes(pi_session, handover, entry):
    from lerobot_ccvla_sim.experts.insert_plug import InsertPlugExpert

    s = pi_session
    for seed in (7, 8):
        s.reset(np.random.default_rng(seed))
        first = InsertPlugExpert()
        first.reset(s, s.operator_rng)
        _drive(s, first, handover)
        pos_before = s.sim.tcp_pose()[0].copy()
        second = InsertPlugExpert()
        second.reset(s, np.random.default_rng(300 + seed))
        assert second.entry == entry
        a = second.act(s)
        assert np.linalg.norm(a[:3] - pos_before) < 0.005  # continues from where the plug is
        s.apply_action(a)
        m = _finish(s, second)
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (seed, entry, m)


def test_end_on_success_stops_the_episode_on_the_success_frame(tmp_path):
    full, short = tmp_path / "full", tmp_path / "short"
    for root, extra in ((full, ()), (short, ("--end-on-success",))):
        proc = _generate(tmp_path, root, "--num-episodes", "1", "--workers", "1", *extra)
        assert proc.returncode == 0, proc.stderr[-3000:]
    meta = [json.loads((r / "meta" / "ccvla_generation.json").read_text()) for r in (full, short)]
    (f,), (s,) = meta[0]["episodes"], meta[1]["episodes"]
    assert f["success"] and s["success"] and f["operator_done"] and not s["operator_done"]
    # the same scene and operator: the short episode is the full one cut at its first success frame
    assert s["frames"] < f["frames"] - 3
    _, states_f, actions_f = _load(full)
    _, states_s, actions_s = _load(short)
    n = s["frames"]
    np.testing.assert_allclose(states_s[0], states_f[0][:n], atol=1e-5)
    np.testing.assert_allclose(actions_s[0], actions_f[0][:n], atol=1e-5)
    assert meta[1]["end_on_success"] is True and meta[0]["end_on_success"] is False


@pytest.fixture(scope="module")
def ow_session():
    from lerobot_ccvla_sim.tasks.open_window import OpenWindowTask

    s = SimSession(OpenWindowTask("base", physics_variation="hidden"), SessionConfig())
    yield s
    s.close()


def test_the_window_expert_starts_every_episode_with_its_approach(ow_session):
    from lerobot_ccvla_sim.experts.open_window import OpenWindowExpert

    for seed in range(6):
        ow_session.reset(np.random.default_rng(seed))
        e = OpenWindowExpert()
        e.reset(ow_session, ow_session.operator_rng)
        assert e.entry == "approach" and [g.name for g in e._segments][:4] == [
            "approach",
            "descend",
            "close",
            "settle",
        ]


def _angle_deg(s: SimSession) -> float:
    return float(np.degrees(s.task.window_angle(s.sim)))


@pytest.mark.parametrize(
    ("handover", "entry"),
    [
        (lambda e, s: e.segment == "pull" and _angle_deg(s) > 10.0, "settle"),
        (lambda e, s: e.segment == "release", "hold"),
        (lambda e, s: e.segment == "move_over", "rise"),
        (lambda e, s: e.segment == "push" and _angle_deg(s) > 60.0, "rise"),
    ],
    ids=["pulling", "at_the_handle_after_ow1", "over_the_sash", "pushing"],
)
def test_a_fresh_window_expert_takes_over_mid_episode_and_finishes(ow_session, handover, entry):
    from lerobot_ccvla_sim.experts.open_window import OpenWindowExpert

    s = ow_session
    for seed in (9, 10):
        s.reset(np.random.default_rng(seed))
        first = OpenWindowExpert()
        first.reset(s, s.operator_rng)
        _drive(s, first, handover)
        pos_before = s.sim.tcp_pose()[0].copy()
        second = OpenWindowExpert()
        second.reset(s, np.random.default_rng(400 + seed))
        assert second.entry == entry
        a = second.act(s)
        assert np.linalg.norm(a[:3] - pos_before) < 0.02
        s.apply_action(a)
        m = _finish(s, second)
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (seed, entry, m)
