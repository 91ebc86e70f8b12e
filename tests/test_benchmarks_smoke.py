"""Every benchmark and experiment entry point runs at its smallest size and prints its table.

These are smoke tests: they check that the scripts run end to end on today's code and print the table a
user reads (headers and one row per configuration), not the numbers, which belong to the benchmarks
themselves (absolute times vary ≈ 2× between machines and loads).
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest


def test_control_benchmark(capsys):
    from lerobot_ccvla.control import benchmark

    benchmark.main(["--quick"])
    out = capsys.readouterr().out
    assert "VG-ACC timing" in out and "median" in out and out.count("\n") > 4


def test_policy_benchmark(capsys):
    from lerobot_ccvla.policies.ccvla import benchmark

    benchmark.main(["--repeats", "2", "--chunk", "4"])
    out = capsys.readouterr().out
    assert "parameters" in out and "paper" in out and "tiny" in out and "train" in out


def test_wb_controller_benchmark(capsys, tmp_path):
    from lerobot_ccvla_sim.benchmarks import wb_controller

    plot = tmp_path / "profiles.png"
    wb_controller.main(
        ["--seeds", "1", "--modes", "variable K", "--columns", "on demo", "--no-timing", "--plot", str(plot)]
    )
    out = capsys.readouterr().out
    assert "Force error while demanded" in out and "variable K" in out
    assert plot.exists() and plot.stat().st_size > 1000


def test_experts_benchmark(capsys):
    from lerobot_ccvla_sim.benchmarks import experts

    experts.main(["--episodes", "1", "--tasks", "pb_base"])
    out = capsys.readouterr().out
    assert "| condition | success |" in out and "| pb_base |" in out
    firm = "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert"
    experts.main(["--episodes", "1", "--tasks", "pb_base", "--expert", firm])
    out = capsys.readouterr().out
    assert f"expert {firm}" in out and "| pb_base | 100 % |" in out
    with pytest.raises(SystemExit):
        experts.main(["--episodes", "1", "--tasks", "pb_base", "--expert", "numpy:ndarray"])
    assert "not a lerobot_ccvla_sim.experts.base.Expert" in capsys.readouterr().err


def test_blind_baseline_benchmark(capsys):
    from lerobot_ccvla_sim.benchmarks import blind_baseline

    blind_baseline.main(["--episodes", "2", "--tasks", "pb_base", "--variations", "hidden"])
    out = capsys.readouterr().out
    assert "blind" in out.lower() and "pb_base" in out


@pytest.mark.timeout(300)
def test_recording_benchmark(capsys):
    from lerobot_ccvla_sim.benchmarks import recording

    recording.main(["--task", "pb_base", "--episodes", "1", "--max-ticks", "10", "--image-size", "32"])
    out = capsys.readouterr().out
    assert "sim s / wall s" in out and "+dataset" in out


@pytest.mark.timeout(600)
def test_training_benchmark_runs_the_real_lerobot_train(capsys, tmp_path):
    from lerobot_ccvla_sim.benchmarks import training
    from lerobot_ccvla_sim.generate_demos import GenerateConfig, generate

    root = tmp_path / "pb2"
    # spawn: this test process may have rendered with EGL already (earlier tests), and fork would then hang
    cfg = GenerateConfig("pb_base", 2, root, "local/pb2", workers=1, image_size=32, start_method="spawn")
    cfg.progress = False
    generate(cfg)
    rc = training.main(
        ["--root", str(root), "--steps", "6", "--log-freq", "2", "--num-workers", "0", "--threads", "1"]
        + ["--repeats", "2", "--chunk", "4"]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "s/step" in out and "ratio" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:2] == ["1", "0"]]
    assert len(rows) == 1 and float(rows[0][2]) > 0  # threads 1, workers 0: a measured step time


def test_step_log_parser_reads_lerobots_lines():
    from lerobot_ccvla_sim.benchmarks.training import parse_step_times

    log = (
        "Training:  5%|  | 10/200\rINFO 2026-12-16 ot_train.py:641 step:20 smpl:160 ep:2 epch:0.22 "
        "loss:2.071 grdn:10.3 lr:2.2e-05 updt_s:0.124 data_s:0.142 smp/s:30\n"
        "INFO step:1K smpl:8K updt_s:0.1 data_s:0.05\n"
    )
    assert parse_step_times(log) == [(20, 0.124, 0.142), (1, 0.1, 0.05)]


def test_force_matters_dry_run_prints_the_plan(capsys, tmp_path):
    from lerobot_ccvla_sim.experiments import force_matters

    assert force_matters.main(["--work-dir", str(tmp_path), "--families", "pb", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "demos/pb" in out and "train/pb/ccvla_stage2" in out
    assert "eval/pi0-noise1-smooth7/pb_ood" in out  # the validated PB sampling is the default
    assert "left to run" in out
