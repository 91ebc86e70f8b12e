"""The one-command reproduction (Fig. 6, Tables I–II, Fig. 7, ablations): the plan and a reduced run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from lerobot_ccvla_sim.experiments import reproduce


def _plan(argv: list[str], tmp_path):
    args = reproduce.build_parser().parse_args(["--work-dir", str(tmp_path), *argv])
    plan, recipe = reproduce.resolve(args)
    return reproduce.build_plan(tmp_path, plan, recipe), plan, recipe


def _flag(step, name: str) -> str | None:
    hits = [a.split("=", 1)[1] for a in step.cmd if a.startswith(f"--{name}=")]
    return hits[-1] if hits else None


def test_full_plan_defines_baselines_as_the_paper_and_matches_budgets(tmp_path):
    steps, plan, r = _plan(["--full"], tmp_path)
    by = {s.name: s for s in steps}
    budget = r.stage1_steps + r.stage2_steps
    # every family, every method and the VG-ACC readings on every condition
    for c in ("pb_base", "pb_ood", "pi_base", "pi_pro", "ow_base", "wb_base", "wb_ood"):
        for m in reproduce.METHODS:
            assert f"eval/{m}/{c}" in by
    # the pose baselines run in position control; CC-VLA and the "+vgacc" readings under VG-ACC
    for m, mode in (
        ("dp", "position"),
        ("pi0", "position"),
        ("pi05", "position"),
        ("pi0_force", "position"),
        ("forcevla", "position"),
        ("ccvla", "variable"),
        ("pi0+vgacc", "variable"),
        ("pi05+vgacc", "variable"),
    ):
        assert _flag(by[f"eval/{m}/pb_base"], "env.controller_mode") == mode
    # the same checkpoint behind π0 and π0 + VG-ACC
    assert _flag(by["eval/pi0/pb_base"], "policy.path") == _flag(by["eval/pi0+vgacc/pb_base"], "policy.path")
    # matched budgets: steps × batch equal for every method
    for name in ("pi0", "pi05", "pi0_force", "forcevla", "dp", "ccvla_single_stage"):
        s = by[f"train/pb/{name}"]
        assert int(_flag(s, "steps")) * int(_flag(s, "batch_size")) == budget * r.batch_size, name
    two = [by["train/pi/ccvla_no_history_stage1"], by["train/pi/ccvla_no_history_stage2"]]
    assert sum(int(_flag(s, "steps")) for s in two) == budget
    assert _flag(two[1], "policy.init_from") == str(two[0].out_dir / "checkpoints/last/pretrained_model")
    assert _flag(by["train/pb/dp"], "policy.type") == "diffusion"
    assert _flag(by["train/pb/pi05"], "policy.type") == "ccvla_pi05"
    assert _flag(by["train/pb/pi05"], "policy.model_size") == r.model_size  # the size every method has
    assert _flag(by["train/pb/forcevla"], "policy.variant") == "forcevla"
    # ablations where the paper has them, Table II on WB-base, force profiles for every WB cell
    assert "eval/ccvla_single_stage/pb_base" in by and "eval/ccvla_single_stage/pi_base" in by
    assert "eval/ccvla_no_history/pi_pro" in by and "eval/ccvla_no_history/pi_base" not in by
    for mode in ("position", "fixed_low", "fixed_high"):
        assert _flag(by[f"eval/ccvla@{mode}/wb_base"], "env.controller_mode") == mode
    assert all(_flag(s, "env.trace_path") for n, s in by.items() if n.startswith("eval/") and "/wb_" in n)
    assert all(
        int(_flag(s, "seed")) >= 1000 and _flag(s, "eval.n_episodes") == "50"
        for n, s in by.items()
        if n.startswith("eval/")
    )
    # DP gets no ccvla sampling flags; π0.5 shares them
    argv = ["--families", "pb", "--methods", "dp,pi05,ccvla", "--eval-noise-scale", "pb=0.5"]
    steps, *_ = _plan(argv, tmp_path)
    by = {s.name: s for s in steps}
    assert _flag(by["eval/dp/pb_base"], "policy.inference_noise_scale") is None
    assert _flag(by["eval/pi05/pb_base"], "policy.inference_noise_scale") == "0.5"
    assert _flag(by["eval/ccvla/pb_base"], "policy.inference_noise_scale") == "0.5"


def test_validated_sampling_and_demo_ending_are_the_defaults_and_flags_override_them_per_family(tmp_path):
    from lerobot_ccvla_sim.experiments import force_matters as fm

    steps, plan, r = _plan(["--families", "pb,wb", "--methods", "dp,ccvla"], tmp_path)
    by = {s.name: s for s in steps}
    for fam, cond in (("pb", "pb_base"), ("wb", "wb_base")):
        step = by[f"eval/ccvla/{cond}"]
        assert float(_flag(step, "policy.inference_noise_scale")) == fm.VALIDATED_NOISE_SCALES[fam]
        assert int(_flag(step, "policy.chunk_smoothing")) == fm.VALIDATED_SMOOTHING[fam]
        blend = _flag(step, "policy.chunk_blend")
        assert (None if blend is None else int(blend)) == fm.VALIDATED_CHUNK_BLEND.get(fam)
        assert _flag(by[f"eval/dp/{cond}"], "policy.inference_noise_scale") is None  # DP: no π0 sampling
        drop = fm.VALIDATED_REPLAN_ON_DROP.get(fam)
        assert _flag(step, "policy.replan_on_drop_n") == (None if drop is None else f"{drop:g}")
        mask = fm.VALIDATED_MASK_UNFORESEEN_DROP.get(fam)
        for stage in ("stage1", "stage2"):
            got = _flag(by[f"train/{fam}/ccvla_{stage}"], "policy.mask_unforeseen_drop_n")
            assert got == (None if mask is None else f"{mask:g}")
        assert _flag(by[f"eval/dp/{cond}"], "policy.replan_on_drop_n") is None
    assert r.end_on_success == fm.VALIDATED_END_ON_SUCCESS == ("wb",)
    assert "--end-on-success" in by["demos/wb"].cmd and "--end-on-success" not in by["demos/pb"].cmd
    # a flag replaces the validated value of the families it names only; "none" turns demo ending off
    argv = ["--families", "pb,wb", "--methods", "ccvla", "--eval-noise-scale", "wb=1"]
    steps, *_ = _plan([*argv, "--eval-chunk-smoothing", "pb=0", "--end-on-success", "none"], tmp_path)
    by = {s.name: s for s in steps}
    assert _flag(by["eval/ccvla/wb_base"], "policy.inference_noise_scale") == "1.0"
    assert _flag(by["eval/ccvla/pb_base"], "policy.inference_noise_scale") == "1.0"  # pb's validated 1
    assert _flag(by["eval/ccvla/pb_base"], "policy.chunk_smoothing") is None
    assert not any("--end-on-success" in s.cmd for s in steps)
    # force_matters resolves the same defaults
    args = ["--work-dir", str(tmp_path / "fm"), "--families", "ow", "--methods", "ccvla", "--dry-run"]
    assert fm.main(args) == 0


def test_default_plan_is_one_task_ccvla_against_pi0(tmp_path):
    steps, plan, _ = _plan([], tmp_path)
    assert plan.families == ["pb"] and set(plan.methods) == {"pi0", "pi0+vgacc", "ccvla"}
    assert not plan.ablations and not plan.table2
    assert sum(s.estimate_s for s in steps) < 3600


def test_methods_table_names_what_each_sees_and_how_it_runs():
    table = reproduce.methods_table()
    for m in reproduce.METHODS.values():
        assert m.label in table
    assert table.count("position control") == 5 and table.count("VG-ACC (variable K") == 6


@pytest.mark.timeout(900)
def test_quick_reproduction_runs_end_to_end_through_the_clis(tmp_path):
    """A reduced ``--quick`` run: WB demonstrations, DP, π0.5 and two-stage CC-VLA through lerobot-train, each
    cell through lerobot-eval, then results.json, results.md, Fig. 6 and Fig. 7; a second call skips all."""
    work = tmp_path / "rq"
    cmd = [
        sys.executable,
        "-m",
        "lerobot_ccvla_sim.experiments.reproduce",
        "--work-dir",
        str(work),
        "--quick",
        "--families",
        "wb",
        "--methods",
        "dp,pi05,ccvla",
        "--no-ablations",
        "--no-progress",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    data = json.loads((work / "results.json").read_text())
    cells = {(c["method"], c["condition"]) for c in data["cells"]}
    assert cells == {
        ("dp", "wb_base"),
        ("dp", "wb_ood"),
        ("pi05", "wb_base"),
        ("pi05", "wb_ood"),
        ("ccvla", "wb_base"),
        ("ccvla", "wb_ood"),
        ("ccvla@position", "wb_base"),
        ("ccvla@fixed_low", "wb_base"),
        ("ccvla@fixed_high", "wb_base"),
    }
    assert all(c["episodes"] == 1 for c in data["cells"])
    cost = data["cost"]
    assert cost["cpu_s"] > 0 and cost["wall_s"] > 0 and cost["steps_cpu_s"] > 0
    # the steps are the call, two at a time (--quick runs --jobs 2): their summed wall time lies between the
    # call's and twice it, and well above it when independent trainings and evaluations overlapped
    assert 1.2 * cost["wall_s"] < cost["steps_wall_s"] < 2.1 * cost["wall_s"]
    md = (work / "results.md").read_text()
    for title in ("Fig. 6 analogue", "Table I analogue", "Table II analogue"):
        assert title in md
    assert (work / "fig6.png").stat().st_size > 1000 and (work / "fig7.png").stat().st_size > 1000
    trace = [json.loads(line) for line in (work / "eval/ccvla/wb_base/trace.jsonl").read_text().splitlines()]
    assert trace and len(trace[0]["fz"]) == len(trace[0]["t"]) > 100
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0 and "ran 0 steps" in again.stdout
    resumed = json.loads((work / "results.json").read_text())["cost"]
    assert resumed["steps_wall_s"] == pytest.approx(cost["steps_wall_s"])  # a resumed run keeps the cost
