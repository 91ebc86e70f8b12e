"""The gym env that lerobot-eval runs: gymnasium's checker, determinism, schema, lerobot's env path."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lerobot_ccvla_sim
from lerobot_ccvla import schema
from lerobot_ccvla_sim.tasks import available_tasks

TASKS = available_tasks()


def _make(task: str, **kw) -> gym.Env:
    return gym.make(f"{lerobot_ccvla_sim.GYM_NAMESPACE}/{task}", **kw)


@pytest.mark.parametrize("task", TASKS)
def test_check_env_passes(task, tmp_path):
    env = _make(task, metrics_path=str(tmp_path / "m.jsonl"))
    try:
        check_env(env.unwrapped, skip_render_check=False)
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_seeded_reset_is_deterministic_and_matches_schema(task, tmp_path):
    env = _make(task, metrics_path=str(tmp_path / "m.jsonl"))
    try:
        runs = []
        for _ in range(2):
            obs, info = env.reset(seed=123)
            traj = [obs["agent_pos"].copy()]
            hold = env.unwrapped.session.hold_action()
            for _ in range(3):
                obs, *_ = env.step(hold)
                traj.append(obs["agent_pos"].copy())
            runs.append((np.stack(traj), obs["pixels"]["front"].copy()))
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        np.testing.assert_array_equal(runs[0][1], runs[1][1])
        other, _ = env.reset(seed=124)
        assert not np.array_equal(other["agent_pos"], runs[0][0][0]), (
            "different seeds must give different scenes"
        )
        # Observation keys, shapes and dtypes = the dataset schema.
        assert set(obs) == {"pixels", "agent_pos"}
        assert set(obs["pixels"]) == set(schema.CAMERA_NAMES)
        for img in obs["pixels"].values():
            assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert obs["agent_pos"].dtype == np.float32
        assert obs["agent_pos"].shape == (len(schema.state_names(schema.DEFAULT_HISTORY_LEN)),)
        assert env.unwrapped.state_names == list(schema.state_names(schema.DEFAULT_HISTORY_LEN))
        assert isinstance(env.unwrapped.task_description, str) and env.unwrapped.task_description
        assert "is_success" in info
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_doing_nothing_or_acting_randomly_never_succeeds(task, tmp_path):
    path = tmp_path / "metrics.jsonl"
    env = _make(task, metrics_path=str(path))
    rng = np.random.default_rng(0)
    try:
        for policy in ("hold", "random"):
            env.reset(seed=7)
            hold = env.unwrapped.session.hold_action()
            steps = env.get_wrapper_attr("_max_episode_steps")
            for _ in range(steps):
                a = hold.copy()
                if policy == "random":  # random motion around the start pose, random gripper and wrench
                    a[:3] += rng.uniform(-0.05, 0.05, 3)
                    a[3:6] += rng.uniform(-0.1, 0.1, 3)
                    a[6] = rng.uniform(0.0, schema.GRIPPER_MAX_WIDTH)
                    a[7:10] = rng.uniform(-20, 20, 3)
                _, _, terminated, truncated, info = env.step(a)
                assert not info["is_success"], f"{policy} policy reached success on {task}"
                if terminated or truncated:
                    break
    finally:
        env.close()
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(rows) == 2 and all(r["success"] == 0.0 for r in rows)
    assert {"peak_force", "max_filtered_force", "protective_stop", "episode_steps"} <= set(rows[0])


def test_lerobot_make_env_and_preprocess_observation(tmp_path):
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    cfg = CCVLASimEnvConfig(task="WB-base", metrics_path=str(tmp_path / "m.jsonl"))
    assert cfg.task == "wb_base" and cfg.gym_id == "lerobot_ccvla_sim/wb_base"
    envs = make_env(cfg, n_envs=1)
    vec = envs["ccvla_sim"][0]
    try:
        obs, _ = vec.reset(seed=[0])
        batch = preprocess_observation(obs)
        assert batch["observation.images.front"].shape == (1, 3, 96, 96)
        assert batch["observation.images.wrist"].shape == (1, 3, 96, 96)
        assert batch["observation.state"].shape == (1, 73)
        assert float(batch["observation.images.front"].max()) <= 1.0
    finally:
        vec.close()


def test_unknown_task_name_is_a_clear_error():
    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    with pytest.raises(ValueError, match="Unknown CC-VLA task 'wipe_table'.*wb_base"):
        CCVLASimEnvConfig(task="wipe_table")


def test_bad_action_shape_is_a_clear_error(tmp_path):
    env = _make("wb_base", metrics_path=str(tmp_path / "m.jsonl"))
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(13,\)"):
            env.unwrapped.step(np.zeros(7))
    finally:
        env.close()


def test_async_vector_env_runs_the_plugin_in_worker_processes(tmp_path):
    """lerobot-eval's default for batch_size > 1: AsyncVectorEnv (forkserver) workers re-import the plugin."""
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    cfg = CCVLASimEnvConfig(task="pb_base", image_size=32, metrics_path=str(tmp_path / "m.jsonl"))
    vec = make_env(cfg, n_envs=2, use_async_envs=True)["ccvla_sim"][0]
    try:
        assert type(vec).__name__ == "AsyncVectorEnv"
        obs, info = vec.reset(seed=[0, 1])
        assert obs["agent_pos"].shape == (2, 73)
        assert not np.array_equal(obs["agent_pos"][0], obs["agent_pos"][1])  # two seeded scenes
        hold = obs["agent_pos"][:, :13].copy()
        hold[:, 7:] = 0.0  # keep the pose and gripper, no feed-forward wrench
        obs, reward, terminated, truncated, info = vec.step(hold)
        batch = preprocess_observation(obs)
        assert batch["observation.images.front"].shape == (2, 3, 32, 32)
        assert not terminated.any() and not info["is_success"].any()
        assert list(vec.call("task_description"))[0].startswith("press")
        # lerobot-eval probes get_attr("task"): a missing attribute would shut the workers down
        assert list(vec.get_attr("task")) == ["pb_base", "pb_base"]
        vec.step(hold)  # both workers still answer
    finally:
        vec.close()


def _append_rows(path: str, n_rows: int, width: int) -> None:
    from lerobot_ccvla_sim.metrics_log import EpisodeMetricsLog

    log = EpisodeMetricsLog(path, "wb_base")
    for k in range(n_rows):
        log.write({"blob": f"{k}:" + "x" * width}, seed=k)


def test_metrics_rows_of_concurrent_writers_stay_whole(tmp_path):
    """Several processes appending long rows to one metrics file: every line is one whole row."""
    import multiprocessing

    from lerobot_ccvla_sim.metrics_log import read_metrics

    path = str(tmp_path / "m.jsonl")
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_append_rows, args=(path, 40, 70_000)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert all(p.exitcode == 0 for p in procs)
    rows = read_metrics(path)
    assert len(rows) == 160
    for pid in {p.pid for p in procs}:
        mine = [r for r in rows if r["pid"] == pid]
        assert [r["episode"] for r in mine] == list(range(40)) == [r["seed"] for r in mine]
        assert all(r["blob"] == f"{r['episode']}:" + "x" * 70_000 for r in mine)


def test_trace_path_writes_each_episodes_100hz_force_profile(tmp_path):
    """``--env.trace_path``: one JSONL line per finished episode with the filtered measured and the demanded
    z force at 100 Hz (what the Fig. 7 plot draws); the samples are the session's own filtered profile."""
    from lerobot_ccvla_sim.experts import make_expert

    trace = tmp_path / "trace.jsonl"
    env = _make("pb_base", metrics_path=str(tmp_path / "m.jsonl"), trace_path=str(trace))
    try:
        inner = env.unwrapped
        env.reset(seed=1000)
        expert = make_expert("pb_base")
        expert.reset(inner.session, inner.session.operator_rng)
        steps = 0
        while not expert.done and steps < 120:
            _, _, terminated, _, _ = env.step(expert.act(inner.session).astype(np.float32))
            steps += 1
            if terminated:
                break
        logged = np.array([w[2] for w in inner.session.profiles["wrench_filtered"]])
        logged_tcp = np.array(inner.session.profiles["tcp"])
        env.reset(seed=1001)  # the first episode ends here (logged at reset when it did not terminate)
        env.step(inner.session.hold_action())
    finally:
        env.close()  # ends the second one
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    assert [r["seed"] for r in rows] == [1000, 1001]
    first = rows[0]
    assert len(first["t"]) == len(first["fz"]) == len(first["fz_d"]) == len(logged) == steps * 10
    np.testing.assert_allclose(np.diff(first["t"]), 0.01, atol=0.006)
    np.testing.assert_allclose(first["fz"], logged, atol=0.051)
    tcp = np.array(first["tcp"])
    assert tcp.shape == (steps * 10, 3)
    np.testing.assert_allclose(tcp, logged_tcp, atol=0.00006)
    assert tcp[:, 2].max() - tcp[:, 2].min() > 0.02  # the tool went down to the cap and back
    assert max(abs(f) for f in first["fz"]) > 10.0  # the press shows
    assert first["protective_stop"] is False
    assert len(rows[1]["fz"]) == 10


def test_env_vgacc_overrides_reach_the_controller_through_the_cli_and_bad_ones_are_refused():
    import draccus

    from lerobot_ccvla_sim.env_config import CCVLASimEnvConfig

    cfg = draccus.parse(
        CCVLASimEnvConfig,
        args=["--task=pb_base", "--vgacc={f_demand_on: 10, f_contact_on: 45, mass: [6, 6, 6]}"],
    )
    assert cfg.gym_kwargs["vgacc"] == {"f_demand_on": 10, "f_contact_on": 45, "mass": [6, 6, 6]}
    env = _make("pb_base", **{k: v for k, v in cfg.gym_kwargs.items() if k != "render_mode"})
    try:
        ctl = env.unwrapped.session.config.controller
        assert (ctl.f_demand_on, ctl.f_contact_on, ctl.mass) == (10, 45, (6, 6, 6))
        assert ctl.f_demand_off == 2.0  # untouched fields keep their defaults
    finally:
        env.close()
    assert CCVLASimEnvConfig(task="pb_base").controller_config().f_demand_on == 5.0  # none by default
    with pytest.raises(ValueError, match=r"unknown VG-ACC field\(s\) \['f_demand'\]"):
        CCVLASimEnvConfig(task="pb_base", vgacc={"f_demand": 10})
    with pytest.raises(ValueError, match=r"\['mode'\] set twice"):
        CCVLASimEnvConfig(task="pb_base", vgacc={"mode": "position"})
    with pytest.raises(ValueError, match=r"\['seek_speed'\] set twice"):
        CCVLASimEnvConfig(task="pb_base", seek_speed=0.03, vgacc={"seek_speed": 0.02})
    with pytest.raises(ValueError, match="k_min"):
        CCVLASimEnvConfig(task="pb_base", vgacc={"k_min": -1})
    # a dedicated flag left off leaves its field to the overrides
    seek = CCVLASimEnvConfig(task="pb_base", vgacc={"seek_speed": 0.02}).controller_config().seek_speed
    assert seek == 0.02
