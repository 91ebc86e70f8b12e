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
