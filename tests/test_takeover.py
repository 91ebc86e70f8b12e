"""Takeover recording (HG-DAgger-style): every task's scripted expert continues from any state, and
``ccvla-generate-demos --takeover-policy`` lets a real ``lerobot-train`` checkpoint drive each episode until
the scripted operator takes over, then records the rest as a demonstration with the same features; and
``--end-on-success`` cuts an episode at its success frame.

Real MuJoCo, the real VG-ACC and shared teleop, the session's small CC-VLA checkpoint (``trained_ccvla``).
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from test_generate_demos import _generate, _load

from lerobot_ccvla_sim.experts import EXPERT_CLASSES, Expert
from lerobot_ccvla_sim.generate_demos import GenerateConfig, GenerationError, generate
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.takeover import TakeoverConfig, check_takeover_task, takeover_tick
from lerobot_ccvla_sim.tasks import make_task

TASKS = ("pb_base", "pi_base", "pi_pro", "ow_base", "wb_base")


@pytest.fixture(scope="module")
def sessions():
    """One hidden-physics session per task, made on first use."""
    made: dict[str, SimSession] = {}

    def get(task: str) -> SimSession:
        if task not in made:
            made[task] = SimSession(make_task(task, physics_variation="hidden"), SessionConfig())
        return made[task]

    yield get
    for s in made.values():
        s.close()


def _expert(task: str) -> Expert:
    module, name = EXPERT_CLASSES[task.split("_")[0]]
    return getattr(importlib.import_module(module), name)()


def _drive(session: SimSession, expert: Expert, until) -> None:
    """Step ``expert`` until ``until(expert, session)`` holds."""
    for _ in range(session.task.info.max_steps):
        if until(expert, session):
            return
        session.apply_action(expert.act(session))
    raise AssertionError("the handover condition never held")


def _finish(session: SimSession, expert: Expert) -> dict:
    for _ in range(session.task.info.max_steps):
        if expert.done and session.task.is_success() or session.protective_stop:
            break
        session.apply_action(expert.act(session))
    return session.metrics()


def _deg(s: SimSession) -> float:
    return float(np.degrees(s.task.window_angle(s.sim)))


def _fz(s: SimSession) -> float:
    return float(s.current_wrench()[2])


@pytest.mark.parametrize("task", TASKS)
def test_every_expert_starts_an_episode_with_its_demonstration(sessions, task):
    s = sessions(task)
    for seed in range(8):
        s.reset(np.random.default_rng(seed))
        e = _expert(task)
        e.reset(s, s.operator_rng)
        assert e.entry == "approach", (seed, e.entry)
    if task == "wb_base":  # the demonstration's strokes: x0 → x1 → x0 → x1
        from lerobot_ccvla_sim.experts.wipe import N_STROKES

        assert len(e.waypoints) == 4 + N_STROKES + 2
        xs = [w.pos[0] for w in e.waypoints[4 : 4 + N_STROKES]]
        assert xs[0] > e.waypoints[0].pos[0] and xs[1] < xs[0] and xs[2] > xs[1]


# (task, when the first expert hands over, the second expert's entry, largest jump of its first target (m))
HANDOVERS = [
    ("pb_base", lambda e, s: e.phase == "descend" and e._t_phase > 0.3, "descend", 0.013),
    ("pb_base", lambda e, s: e.phase == "press" and _fz(s) > 10 and not s.task.latched, "press", 0.013),
    ("pb_base", lambda e, s: s.task.latched, "release", 0.013),
    ("wb_base", lambda e, s: e._t > 2.0 and _fz(s) < 1.0 and not s.task.is_success(), "descend", 0.01),
    ("wb_base", lambda e, s: e._t > 5.0 and _fz(s) > 20.0 and not s.task.is_success(), "wipe", 0.01),
    ("wb_base", lambda e, s: s.task.is_success() and _fz(s) > 20.0, "lift", 0.01),
    ("pi_base", lambda e, s: e.phase == "descend" and e._t > 0.2, "descend", 0.005),
    ("pi_pro", lambda e, s: e.phase == "search" and e._t > 1.0, "settle", 0.005),
    ("pi_base", lambda e, s: e.phase == "push" and s.task.pin_depths().min() > 0.003, "push", 0.005),
    ("ow_base", lambda e, s: e.segment == "pull" and _deg(s) > 10.0, "settle", 0.02),
    ("ow_base", lambda e, s: e.segment == "release", "hold", 0.02),
    ("ow_base", lambda e, s: e.segment == "move_over", "rise", 0.02),
    ("ow_base", lambda e, s: e.segment == "push" and _deg(s) > 60.0, "rise", 0.02),
]  # fmt: skip


@pytest.mark.parametrize(
    ("task", "handover", "entry", "jump"), HANDOVERS, ids=[f"{h[0]}-{h[2]}" for h in HANDOVERS]
)
def test_a_fresh_expert_takes_over_mid_episode_and_finishes_the_task(sessions, task, handover, entry, jump):
    s = sessions(task)
    for seed in (3, 4):
        s.reset(np.random.default_rng(seed))
        first = _expert(task)
        first.reset(s, s.operator_rng)
        _drive(s, first, handover)
        pos_before, fz_before = s.sim.tcp_pose()[0].copy(), float(s.current_wrench()[2])
        second = _expert(task)
        second.reset(s, np.random.default_rng(100 + seed))  # another operator: other aim and speed noise
        assert second.entry == entry
        a = second.act(s)
        assert np.linalg.norm(a[:3] - pos_before) < jump  # continues from where the tool is
        if entry in ("press", "wipe"):  # the feed-forward resumes near the present load, not from zero
            assert a[9] >= min(fz_before, 40.0) - 5.0
        if entry == "release":
            assert a[9] == 0.0
        if entry == "wipe":  # strokes on at once: 0.5 s on, the target has moved (a 0.8 s pause: 0 mm)
            probe = _expert(task)
            probe.reset(s, np.random.default_rng(100 + seed))
            targets = [probe.act(s)[:2] for _ in range(6)]  # the plan's next 0.6 s (the arm is not moved)
            assert np.linalg.norm(targets[5] - targets[0]) >= 0.004
        s.apply_action(a)
        m = _finish(s, second)
        assert m["success"] == 1.0 and m["protective_stop"] == 0.0, (seed, m)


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
