"""``experiments.action_error``: a checkpoint's targets against its demonstrations, frame by frame."""

from __future__ import annotations

import glob

import numpy as np
import pandas as pd
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla_sim.experiments import action_error


def test_future_actions_stop_at_the_episode_boundary():
    actions = np.arange(12, dtype=float).reshape(6, 2)
    episodes = np.array([0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(action_error.future_actions(actions, episodes, 1, 5), actions[1:3])
    np.testing.assert_array_equal(action_error.future_actions(actions, episodes, 3, 2), actions[3:5])
    names = list(schema.state_names(1))
    states = np.zeros((3, len(names)))
    states[:, names.index("wrench.fz")] = [0.0, 5.0, 2.0]
    np.testing.assert_array_equal(action_error.contact_frames(states, names, 3.0), [1])


def test_contact_phase_names_each_phase_of_a_press_from_force_now_history_and_labels_ahead():
    quiet, pressed = np.zeros(10), np.full(10, 12.0)
    phase = action_error.contact_phase
    assert phase(0.0, quiet, np.array([0.0, 0.0, 10.0]), 3.0) == "before touch"  # the press starts ahead
    assert phase(0.0, quiet, np.zeros(3), 3.0) is None  # free motion, nothing ahead
    assert phase(4.0, quiet, np.full(3, 10.0), 3.0) == "touch"  # felt now, the history still quiet
    assert phase(12.0, pressed, np.full(3, 16.0), 3.0) == "rising"
    assert phase(12.0, pressed, np.full(3, 12.5), 3.0) == "steady"
    assert phase(12.0, pressed, np.full(3, 9.0), 3.0) is None  # easing off: none of the phases
    clicked = np.array([5.0, 10.0, 20.0, 30.0, 28.0, 5.0, 3.0, 2.0, 2.0, 2.0])
    assert phase(2.0, clicked, np.zeros(3), 3.0) == "after drop"  # 28 N peak, 2 N now
    assert phase(0.5, np.full(10, 0.5), np.full(3, 10.0), 3.0) == "before touch"


def test_measure_on_a_trained_checkpoint_and_its_dataset(trained_ccvla, capsys):
    root = trained_ccvla.parents[3] / "data"
    result = action_error.measure(str(trained_ccvla), str(root), "local/ccvla_test", frames=4, horizon=3)
    assert len(result["frame"]) == 4 and np.isfinite(result["policy_mm"]).all()
    df = pd.concat([pd.read_parquet(f) for f in sorted(glob.glob(str(root / "data" / "*" / "*.parquet")))])
    states, actions = np.stack(df[schema.STATE_KEY].values), np.stack(df[schema.ACTION_KEY].values)
    episodes = df["episode_index"].to_numpy()
    for i, hold in zip(result["frame"], result["hold_mm"], strict=True):  # holding still, computed here
        demo = actions[i : i + 3][episodes[i : i + 3] == episodes[i]]
        assert states[i, schema.PROPRIO_NAMES.index("wrench.fz")] > 3.0  # the frame is in contact
        expected = 1000 * np.linalg.norm(states[i, :3] - demo[:, :3], axis=1).mean()
        assert hold == pytest.approx(expected, rel=1e-5)
    args = ["--policy", str(trained_ccvla), "--dataset", str(root), "--repo-id", "local/ccvla_test"]
    action_error.main([*args, "--frames", "2", "--horizon", "2"])
    out = capsys.readouterr().out
    assert "| the policy's |" in out and "| holding still |" in out
    with pytest.raises(ValueError, match="lower --contact-n"):
        action_error.measure(str(trained_ccvla), str(root), "local/ccvla_test", contact_n=1e6)


def test_measure_phases_compares_demonstrated_and_predicted_force_per_phase(trained_ccvla, capsys):
    root = trained_ccvla.parents[3] / "data"
    result = action_error.measure_phases(
        str(trained_ccvla), str(root), "local/ccvla_test", frames=2, horizon=3
    )
    assert result and set(result) <= set(action_error.PHASES)
    df = pd.concat([pd.read_parquet(f) for f in sorted(glob.glob(str(root / "data" / "*" / "*.parquet")))])
    actions = np.stack(df[schema.ACTION_KEY].values)
    episodes = df["episode_index"].to_numpy()
    fz = schema.ACTION_NAMES.index("wrench.fz")
    for r in result.values():
        assert 1 <= len(r["frame"]) <= 2 and int(r["available"]) >= len(r["frame"])
        assert np.isfinite(r["predicted"]).all()
        for i, demonstrated in zip(r["frame"], r["demonstrated"], strict=True):  # the labels, computed here
            demo = actions[i : i + 3][episodes[i : i + 3] == episodes[i]]
            assert demonstrated == pytest.approx(demo[:, fz].mean(), rel=1e-5)
    args = ["--policy", str(trained_ccvla), "--dataset", str(root), "--repo-id", "local/ccvla_test"]
    action_error.main([*args, "--frames", "1", "--horizon", "2", "--phases"])
    out = capsys.readouterr().out
    assert "| phase |" in out and any(f"| {p} |" in out for p in action_error.PHASES)
