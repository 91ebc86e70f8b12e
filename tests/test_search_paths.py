"""The insertion-search summary of traces and demonstrations (``experiments.search_paths``)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from lerobot_ccvla import schema
from lerobot_ccvla_sim.experiments import search_paths


def _episode(rate_hz: float, radius_m: float, insert: bool) -> tuple[np.ndarray, np.ndarray]:
    """A 5 cm descent over 1 s, a 4 s circle of ``radius_m`` on the face (one turn), then an insertion."""
    dt = 1.0 / rate_hz
    t = np.arange(0.0, 6.0, dt)
    xyz = np.zeros((len(t), 3))
    xyz[:, 2] = np.clip(0.05 - 0.05 * t, 0.0, None)
    on_face = (t >= 1.0) & (t < 5.0)
    phase = 2 * np.pi * (t[on_face] - 1.0) / 4.0
    xyz[on_face, 0] = radius_m * np.sin(phase)
    xyz[on_face, 1] = radius_m * (1 - np.cos(phase))
    if insert:
        xyz[t >= 5.0, 2] = -0.01
    return t, xyz


def test_a_circle_on_the_face_gives_its_duration_speed_and_excursion():
    t, xyz = _episode(100.0, 0.002, insert=True)
    found = search_paths.find_search(t, xyz)
    assert found is not None
    assert found.landing_s == pytest.approx(1.0, abs=0.02)
    assert found.duration_s == pytest.approx(4.0, abs=0.05)  # ends at the insertion, not the episode's end
    assert found.speed_mm_s == pytest.approx(2 * np.pi * 2.0 / 4.0, rel=0.05)  # one 2 mm turn in 4 s
    assert found.excursion_mm == pytest.approx(4.0, abs=0.05)  # the far side of the circle
    t, xyz = _episode(10.0, 0.002, insert=False)  # 10 Hz states, no insertion: searched to the end
    found = search_paths.find_search(t, xyz)
    assert found is not None and found.duration_s == pytest.approx(4.9, abs=0.11)


def test_no_landing_and_bad_shapes():
    t = np.arange(0.0, 2.0, 0.01)
    assert search_paths.find_search(t, np.zeros((len(t), 3))) is None  # never came down
    with pytest.raises(ValueError, match=r"xyz \(N, 3\)"):
        search_paths.find_search(t, np.zeros((len(t), 2)))


def test_the_cli_summarises_traces_and_a_dataset_and_plots(tmp_path, capsys):
    rows, metrics = [], []
    for seed, radius in ((6000, 0.002), (6001, 0.006)):
        t, xyz = _episode(100.0, radius, insert=seed == 6000)
        rows.append({"task": "pi_base", "seed": seed, "t": t.tolist(), "tcp": xyz.tolist()})
        metrics.append({"success": float(seed == 6000)})
    trace, mpath = tmp_path / "trace.jsonl", tmp_path / "metrics.jsonl"
    trace.write_text("".join(json.dumps(r) + "\n" for r in rows))
    mpath.write_text("".join(json.dumps(r) + "\n" for r in metrics))
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    names = schema.state_names(10)
    info = {"features": {"observation.state": {"names": names}}}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    frames = []
    for ep in range(3):
        t, xyz = _episode(10.0, 0.001 * (ep + 1), insert=True)
        state = np.zeros((len(t), len(names)))
        state[:, [names.index(n) for n in schema.POSE_NAMES[:3]]] = xyz
        frames.append(pd.DataFrame({"episode_index": ep, "timestamp": t, "observation.state": list(state)}))
    pd.concat(frames).to_parquet(root / "data" / "chunk-000" / "file-000.parquet")
    png = tmp_path / "search.png"
    assert search_paths.main(["--trace", str(trace), "--metrics", str(mpath), "--dataset", str(root),
                              "--plot", str(png)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "| 0 | 6000 | 1 | 1.0 | 4.0 |" in out and "| 1 | 6001 | 0 |" in out
    demos = next(line for line in out.splitlines() if line.startswith("demonstrations"))
    assert "3 searches" in demos and "excursion 4.0 [" in demos  # the median of 2, 4 and 6 mm
    assert png.stat().st_size > 0
    old = tmp_path / "old.jsonl"
    old.write_text(json.dumps({"t": [0.0], "fz": [0.0]}) + "\n")
    with pytest.raises(ValueError, match="predates them"):
        search_paths.main(["--trace", str(old)])
    short = tmp_path / "short.jsonl"
    short.write_text(json.dumps({"success": 1.0}) + "\n")
    with pytest.raises(SystemExit):  # one metrics row for two traced episodes
        search_paths.main(["--trace", str(trace), "--metrics", str(short)])
