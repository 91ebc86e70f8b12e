"""The experiment runner (resume, clean restart), the result table and the force-matters plan."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pytest

from lerobot_ccvla_sim.experiments import force_matters, results
from lerobot_ccvla_sim.experiments.pipeline import DONE_MARKER, Step, StepFailed, run_steps


def _writer(out: Path, text: str, fail: bool = False) -> list[str]:
    code = f"import pathlib; p = pathlib.Path({str(out)!r}); p.mkdir(parents=True, exist_ok=True); "
    code += f"(p / 'partial').write_text('x'); (p / 'result.txt').write_text({text!r})"
    if fail:
        code += "; raise SystemExit(3)"
    return [sys.executable, "-c", code]


def test_runner_skips_finished_steps_and_restarts_failed_ones_cleanly(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    steps = [Step("a", _writer(a, "A"), a, 1.0), Step("b", _writer(b, "B", fail=True), b, 1.0)]
    with pytest.raises(StepFailed, match=r"step b failed \(rc 3\)"):
        run_steps(steps, tmp_path / "logs", progress=False)
    assert (a / DONE_MARKER).exists() and not (b / DONE_MARKER).exists()
    assert "$ " in (tmp_path / "logs" / "b.log").read_text()

    (a / "result.txt").write_text("kept")  # a finished step is not run again
    (b / "stale").write_text("from the interrupted run")
    steps[1] = Step("b", _writer(b, "B"), b, 1.0)
    walls = run_steps(steps, tmp_path / "logs", progress=False)
    assert list(walls) == ["b"]
    assert (a / "result.txt").read_text() == "kept"
    assert (b / "result.txt").read_text() == "B" and not (b / "stale").exists()
    assert json.loads((b / DONE_MARKER).read_text())["cmd"] == steps[1].cmd


def test_a_step_finished_by_another_command_is_stale_and_runs_again(tmp_path):
    """The same cell evaluated on other seeds must not pass the old cell's result off as its own."""
    from lerobot_ccvla_sim.experiments.pipeline import describe

    a = tmp_path / "a"
    first = Step("a", [*_writer(a, "seed 5000"), "--seed=5000"], a, 1.0)
    run_steps([first], tmp_path / "logs", progress=False)
    again = Step("a", [*_writer(a, "seed 5000"), "--seed=5000"], a, 1.0)
    moved = Step("a", ["/other/venv/python", *again.cmd[1:]], a, 1.0)
    assert again.is_done() and moved.is_done()  # the same command (the executable's path aside): skipped
    other = Step("a", [*_writer(a, "seed 1000"), "--seed=1000"], a, 1.0)
    assert not other.is_done() and other.stale() and " stale " in describe([other])
    assert list(run_steps([other], tmp_path / "logs", progress=False)) == ["a"]
    assert (a / "result.txt").read_text() == "seed 1000" and other.is_done()


def _timed(out: Path, reads: Path | None = None, sleep: float = 0.0) -> list[str]:
    """A step that (after ``sleep`` s) copies ``reads``/result.txt into ``out``, logging its start and end."""
    code = "import pathlib, time, json; t0 = time.time(); "
    code += f"time.sleep({sleep}); o = pathlib.Path({str(out)!r}); o.mkdir(parents=True, exist_ok=True); "
    src = "'root'" if reads is None else f"pathlib.Path({str(reads)!r}).joinpath('result.txt').read_text()"
    code += f"(o / 'result.txt').write_text({src} + '>' + o.name); "
    code += "(o / 'times.json').write_text(json.dumps([t0, time.time()]))"
    return [sys.executable, "-c", code]


def test_parallel_runner_starts_a_step_only_after_the_steps_it_reads(tmp_path):
    from lerobot_ccvla_sim.experiments.pipeline import depends_on

    d, a, b, c = (tmp_path / n for n in ("data", "a", "b", "c"))
    steps = [
        Step("data", _timed(d, sleep=0.5), d, 1.0),
        Step("a", [*_timed(a, d, sleep=1.0), f"--dataset.root={d}"], a, 1.0),
        Step("b", [*_timed(b, d, sleep=1.0), f"--dataset.root={d}"], b, 1.0),
        Step("c", [*_timed(c, a), f"--policy.path={a}/checkpoints/last"], c, 1.0),
    ]
    assert [x.name for x in depends_on(steps[3], steps[:3])] == ["a"]
    assert depends_on(steps[1], steps[:1]) == steps[:1] and depends_on(steps[0], []) == []
    assert (
        depends_on(Step("x", ["--root=/tmp/data2"], tmp_path, 1.0), [Step("y", [], Path("/tmp/data"), 1)])
        == []
    )
    walls = run_steps(steps, tmp_path / "logs", progress=False, jobs=2)
    assert set(walls) == {"data", "a", "b", "c"}
    assert (c / "result.txt").read_text() == "root>data>a>c"
    t = {x.name: json.loads((x.out_dir / "times.json").read_text()) for x in steps}
    assert t["a"][0] >= t["data"][1] and t["b"][0] >= t["data"][1] and t["c"][0] >= t["a"][1]
    assert t["a"][0] < t["b"][1] and t["b"][0] < t["a"][1]  # a and b ran at the same time
    for x in steps:
        assert json.loads(x.marker.read_text())["cpu_s"] > 0.0

    e, f = tmp_path / "e", tmp_path / "f"  # a failure: what depends on it never starts, the rest finish
    more = [
        Step("e", _writer(e, "E", fail=True), e, 1.0),
        Step("f", [*_timed(f, e), f"--dataset.root={e}"], f, 1.0),
    ]
    with pytest.raises(StepFailed, match="step e failed"):
        run_steps(steps + more, tmp_path / "logs", progress=False, jobs=2)
    assert not f.exists()
    with pytest.raises(ValueError, match="jobs"):
        run_steps(steps, tmp_path / "logs", progress=False, jobs=0)


def test_wilson_interval_matches_the_closed_form():
    lo, hi = results.wilson(25, 50)
    assert lo == pytest.approx(0.3664, abs=1e-4) and hi == pytest.approx(0.6336, abs=1e-4)
    lo, hi = results.wilson(0, 50)
    assert lo == 0.0 and hi == pytest.approx(0.0713, abs=1e-4)
    lo, hi = results.wilson(50, 50)
    assert hi == 1.0 and lo == pytest.approx(0.9287, abs=1e-4)


def _cell_dir(root: Path, method: str, cond: str, rows: list[dict], pc: float | None) -> Path:
    d = root / "eval" / method / cond
    d.mkdir(parents=True)
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    seeds = {r["seed"] for r in rows if r.get("seed") is not None}
    if pc is not None:
        (d / "eval_info.json").write_text(
            json.dumps({"overall": {"n_episodes": len(seeds), "pc_success": pc}})
        )
    return d


def test_result_table_counts_success_stops_and_force_error(tmp_path):
    rows = [
        {"seed": s, "success": 1.0, "protective_stop": 0.0, "force_tracking_error": 4.0} for s in (1, 2, 3)
    ]
    rows += [{"seed": 4, "success": 0.0, "protective_stop": 1.0, "force_tracking_error": 10.0}]
    rows += [{"seed": None, "success": 0.0, "protective_stop": 1.0}]  # a vector env's autoreset episode
    rows += [{"seed": 2, "success": 0.0, "protective_stop": 1.0}]  # a repeated seed
    _cell_dir(tmp_path, "ccvla", "wb_base", rows, pc=75.0)
    _cell_dir(tmp_path, "pi0", "pb_base", [{"seed": s, "success": 0.0} for s in (7, 8)], pc=0.0)
    cells = results.discover(tmp_path)
    wb = next(c for c in cells if c.condition == "wb_base")
    assert (wb.episodes, wb.successes, wb.stops) == (4, 3, 1)
    assert wb.force_error_pct == pytest.approx(5.5)
    table = results.format_table(cells)
    assert "| ccvla |" in table and "75 [" in table and "stop 25" in table and "F err 5.5 %" in table
    assert "| pi0 |" in table and "0 [0–" in table


def test_result_table_refuses_metrics_that_disagree_with_lerobot_eval(tmp_path):
    _cell_dir(
        tmp_path, "pi0", "pb_base", [{"seed": 1, "success": 1.0}, {"seed": 2, "success": 0.0}], pc=100.0
    )
    with pytest.raises(ValueError, match="pc_success is 100"):
        results.discover(tmp_path)


def test_force_matters_plan_matches_budgets_and_keeps_eval_seeds_apart(tmp_path):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    steps = force_matters.build_plan(tmp_path, ["pb", "pi"], list(force_matters.METHODS), r, 50, 1000)
    names = [s.name for s in steps]
    assert names[0] == "demos/pb" and "demos/pi" in names
    budgets: dict[str, int] = {}
    for s in steps:
        if s.name.startswith("train/pb/"):
            method = "ccvla" if "ccvla" in s.name else s.name.rsplit("/", 1)[1]
            steps_arg = next(a for a in s.cmd if a.startswith("--steps="))
            budgets[method] = budgets.get(method, 0) + int(steps_arg.split("=")[1])
    assert budgets == {"ccvla": 400, "pi0": 400, "pi0_force": 400}
    stage2 = next(s for s in steps if s.name == "train/pb/ccvla_stage2")
    assert any(a.startswith("--policy.init_from=") and "ccvla_stage1" in a for a in stage2.cmd)
    evals = [s for s in steps if s.name.startswith("eval/")]
    assert {s.name for s in evals} >= {"eval/ccvla/pb_ood", "eval/pi0/pi_pro", "eval/pi0_force/pb_base"}
    for s in evals:
        assert "--seed=1000" in s.cmd and "--env.physics_variation=hidden" in s.cmd
        assert names.index(s.name) > names.index(f"demos/{s.name.split('/')[2][:2]}")
    demo = next(s for s in steps if s.name == "demos/pi")
    assert "--num-episodes=100" in demo.cmd and "--task=pi_base" in demo.cmd
    assert "--end-on-success" not in demo.cmd
    r_eos = force_matters.Recipe(stage1_steps=300, stage2_steps=100, end_on_success=("wb",))
    plan_eos = force_matters.build_plan(tmp_path, ["pb", "wb"], ["pi0"], r_eos, 50, 1000)
    demos = [s for s in plan_eos if s.name.startswith("demos/")]
    assert [s.cmd.count("--end-on-success") for s in demos] == [0, 1]  # per family, as chosen on validation
    firm = "lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert"
    experts = force_matters.parse_experts(f"pb={firm}")
    r_firm = force_matters.Recipe(stage1_steps=300, stage2_steps=100, experts=experts)
    plan_firm = force_matters.build_plan(tmp_path, ["pb", "wb"], ["pi0"], r_firm, 50, 1000)
    demos = [s for s in plan_firm if s.name.startswith("demos/")]
    assert [[a for a in s.cmd if a.startswith("--expert")] for s in demos] == [[f"--expert={firm}"], []]
    for bad in ("xx=a:B", "pb=NoColon", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            force_matters.parse_experts(bad)
    assert force_matters.parse_families("all") == tuple(force_matters.FAMILIES)
    assert force_matters.parse_families("wb,pi") == ("wb", "pi")
    with pytest.raises(argparse.ArgumentTypeError):
        force_matters.parse_families("wb,xx")


def test_force_matters_refuses_demo_seeds_for_evaluation(tmp_path, capsys):
    with pytest.raises(SystemExit):
        force_matters.main(["--work-dir", str(tmp_path), "--seed", "10", "--dry-run"])
    assert "overlaps the demonstration seeds" in capsys.readouterr().err


def test_routing_ablation_pairs_each_frame_under_both_instructions_and_scores_routing(tmp_path):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from policy_data import tiny_policy, write_dataset

    from lerobot_ccvla import schema
    from lerobot_ccvla_sim.experiments import routing_ablation as ra

    src = write_dataset(tmp_path / "src", n_episodes=3, n_frames=6, image_size=32)
    n = ra.build_instruction_dataset(src, tmp_path / "val", range(1, 3), "local/val")
    ds = LeRobotDataset("local/val", root=tmp_path / "val", video_backend="pyav")
    srcds = LeRobotDataset("local/src", root=src, video_backend="pyav")
    assert n == 2 * 2 * 6 and ds.meta.total_episodes == 4 and ds.meta.total_frames == n
    z = schema.POSE_NAMES.index("tcp.z")
    for pair in (0, 1):
        own, hover, orig = ds[pair * 12 + 2], ds[pair * 12 + 6 + 2], srcds[(pair + 1) * 6 + 2]
        assert own["task"] == orig["task"] and hover["task"] == ra.HOVER_TASK
        for key in (schema.STATE_KEY, "observation.images.front"):  # the same observation under both
            torch.testing.assert_close(own[key], hover[key], atol=2 / 255, rtol=0)
        torch.testing.assert_close(own[schema.ACTION_KEY], orig[schema.ACTION_KEY])
        want = hover[schema.STATE_KEY][schema.POSE_SLICE].clone()
        want[z] += ra.HOVER_LIFT_M
        torch.testing.assert_close(hover[schema.ACTION_KEY][schema.POSE_SLICE], want)
        assert hover[schema.ACTION_KEY][schema.WRENCH_SLICE].abs().max() == 0

    policy, pre, post = tiny_policy(10, image_size=16, chunk=4, stage=2)
    ckpt = tmp_path / "ckpt"
    for part in (policy, pre, post):
        part.save_pretrained(ckpt)
    s = ra.score(ckpt, tmp_path / "val", tmp_path / "score.json", batch_size=4)
    assert set(s["loss"]) == {orig["task"], ra.HOVER_TASK} and s["n_frames"][ra.HOVER_TASK] == 12
    assert 0.0 <= s["topk_differs_between_instructions"] <= 1.0
    assert (tmp_path / "score.json").exists()


def test_latency_plan_runs_ccvla_rollout_on_eval_seeds_and_tables_it_against_lerobot_eval(tmp_path):
    import argparse

    from lerobot_ccvla_sim.experiments import latency

    args = argparse.Namespace(
        work_dir=tmp_path, policy_path="ckpt", task="wb_base", physics_variation="hidden", history_len=10,
        history_period_s=0.1, episodes=4, seed=1000, eval_metrics=str(tmp_path / "eval.jsonl"),
        tcp_history=False,
    )  # fmt: skip
    step = latency.rollout_step(args, 0.3)
    assert step.name == "delay_300ms" and "--extra_delay_s=0.3" in step.cmd and "--seed=1000" in step.cmd
    assert "--robot.physics_variation=hidden" in step.cmd and "--episodes=4" in step.cmd
    assert "--robot.tcp_history=true" not in step.cmd
    with_tcp = argparse.Namespace(**{**vars(args), "tcp_history": True})
    assert "--robot.tcp_history=true" in latency.rollout_step(with_tcp, 0.3).cmd
    # lerobot-eval rows: seeds 1000-1005 (two beyond the rollout's four) plus an autoreset row (seed None)
    ev = [
        {"seed": 1000 + i, "success": i % 2, "protective_stop": 0, "force_tracking_error": 10.0}
        for i in range(6)
    ]
    ev.append({"seed": None, "success": 1})
    (tmp_path / "eval.jsonl").write_text("\n".join(json.dumps(r) for r in ev))
    out = tmp_path / "delay_300ms"
    out.mkdir()
    rows = [{"seed": 1000 + i, "success": i == 0, "protective_stop": i == 3, "force_tracking_error": 20.0,
             "latency_s_median": 0.35 + 0.01 * i, "starved_steps": 2} for i in range(4)]  # fmt: skip
    (out / "rollout.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    text = latency.table(args, [0.0, 0.3])
    lines = [x for x in text.splitlines() if x.startswith("| ")][1:]  # below the header
    same, allseeds, rollout = lines  # no 0 ms row: that step has not run
    assert same.startswith("| lerobot-eval (step-locked), same seeds | 50 [") and same.endswith("| 4 |")
    assert "all 6 seeds" in allseeds and allseeds.endswith("| 6 |")
    assert (
        rollout.startswith("| ccvla-rollout, +300 ms | 25 [")
        and "| 25 % | 20.0 % | 370 ms | 2.0 | 4 |" in rollout
    )


def test_force_matters_eval_noise_scale_per_family_names_its_own_cells(tmp_path):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    scales = force_matters.parse_noise_scales("wb=0,pb=0.5")
    assert scales == {"wb": 0.0, "pb": 0.5}
    steps = force_matters.build_plan(tmp_path, ["pb", "wb", "ow"], ["ccvla"], r, 50, 1000, None, scales)
    evals = {s.name: s for s in steps if s.name.startswith("eval/")}
    assert set(evals) == {
        "eval/ccvla-noise0.5/pb_base", "eval/ccvla-noise0.5/pb_ood", "eval/ccvla-noise0/wb_base",
        "eval/ccvla-noise0/wb_ood", "eval/ccvla/ow_base",
    }  # fmt: skip
    assert "--policy.inference_noise_scale=0.0" in evals["eval/ccvla-noise0/wb_ood"].cmd
    assert not any("inference_noise_scale" in a for a in evals["eval/ccvla/ow_base"].cmd)
    assert evals["eval/ccvla-noise0/wb_base"].out_dir == tmp_path / "eval" / "ccvla-noise0" / "wb_base"
    assert force_matters.parse_noise_scales("0") == dict.fromkeys(force_matters.FAMILIES, 0.0)
    for bad, msg in (("xx=1", "unknown family 'xx'"), ("pb=-1", ">= 0"), ("pb=abc", "number"), (",", ">= 0")):
        with pytest.raises(argparse.ArgumentTypeError, match=msg):
            force_matters.parse_noise_scales(bad)


def test_force_matters_eval_chunk_smoothing_names_its_cells_and_passes_the_flag(tmp_path):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    smooth = force_matters.parse_smoothing("pi=7,wb=0")
    steps = force_matters.build_plan(tmp_path, ["pi", "wb"], ["pi0"], r, 50, 1000, None, {"pi": 0.5}, smooth)
    evals = {s.name: s for s in steps if s.name.startswith("eval/")}
    assert set(evals) == {"eval/pi0-noise0.5-smooth7/pi_base", "eval/pi0-noise0.5-smooth7/pi_pro",
                          "eval/pi0/wb_base", "eval/pi0/wb_ood"}  # fmt: skip
    cmd = evals["eval/pi0-noise0.5-smooth7/pi_pro"].cmd
    assert "--policy.chunk_smoothing=7" in cmd and "--policy.inference_noise_scale=0.5" in cmd
    assert not any("chunk_smoothing" in a for a in evals["eval/pi0/wb_base"].cmd)
    assert force_matters.parse_smoothing("9") == dict.fromkeys(force_matters.FAMILIES, 9.0)
    for bad in ("pi=4", "pi=1", "2.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="odd integers >= 3"):
            force_matters.parse_smoothing(bad)


def test_force_matters_eval_n_action_steps_names_its_cells_and_passes_the_flag(tmp_path, capsys):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    replan = force_matters.parse_n_action_steps("pb=1")
    steps = force_matters.build_plan(
        tmp_path, ["pb", "wb"], ["ccvla"], r, 50, 1000, None, {"pb": 0.0}, {}, replan
    )
    evals = {s.name: s for s in steps if s.name.startswith("eval/")}
    assert set(evals) == {"eval/ccvla-noise0-replan1/pb_base", "eval/ccvla-noise0-replan1/pb_ood",
                          "eval/ccvla/wb_base", "eval/ccvla/wb_ood"}  # fmt: skip
    assert "--policy.n_action_steps=1" in evals["eval/ccvla-noise0-replan1/pb_ood"].cmd
    assert not any("n_action_steps" in a for a in evals["eval/ccvla/wb_base"].cmd)
    assert results.base_method("ccvla-noise0-replan1") == "ccvla"
    assert results.base_method("pi05-replan2") == "pi05"
    assert force_matters.parse_n_action_steps("2") == dict.fromkeys(force_matters.FAMILIES, 2)
    for bad in ("pb=0", "pb=1.5", "xx=1"):
        with pytest.raises(argparse.ArgumentTypeError):
            force_matters.parse_n_action_steps(bad)
    # more actions per inference than the chunk holds is refused before anything runs
    with pytest.raises(SystemExit):
        force_matters.main(["--work-dir", str(tmp_path), "--eval-n-action-steps", "pb=30", "--dry-run"])
    assert "exceeds the chunk (20 actions)" in capsys.readouterr().err
    from lerobot_ccvla_sim.experiments import reproduce

    with pytest.raises(SystemExit):
        reproduce.main(["--work-dir", str(tmp_path), "--eval-n-action-steps", "pb=30", "--dry-run"])
    assert "exceeds the chunk (20 actions)" in capsys.readouterr().err


def test_result_table_merges_work_dirs_and_per_family_sampling(tmp_path, capsys):
    pb, pi = tmp_path / "pb", tmp_path / "pi"
    _cell_dir(pb, "ccvla-noise1-smooth7", "pb_base", [{"seed": s, "success": 1.0} for s in (1, 2)], pc=100.0)
    _cell_dir(pb, "ccvla", "pb_base", [{"seed": s, "success": 0.0} for s in (1, 2)], pc=0.0)
    _cell_dir(
        pi, "ccvla-noise0.5", "pi_base", [{"seed": 1, "success": 1.0}, {"seed": 2, "success": 0.0}], pc=50.0
    )
    argv = [
        str(pb),
        str(pi),
        "--method",
        "ccvla-noise1-smooth7",
        "--method",
        "ccvla-noise0.5",
        "--merge-sampling",
    ]
    assert results.main(argv) == 0
    table = capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith("| ccvla")]
    assert len(rows) == 1 and "100 [" in rows[0] and "50 [" in rows[0] and "75.0 (2/6)" in rows[0]
    # without picking labels, the default-sampling PB cell collides with the smoothed one
    assert results.main([str(pb), str(pi), "--merge-sampling"]) == 2
    assert "several cells for [('ccvla', 'pb_base')]" in capsys.readouterr().out


def test_force_matters_eval_chunk_blend_names_its_cells_passes_the_flag_and_refuses_a_blend_too_long(
    tmp_path, capsys
):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    blend = force_matters.parse_chunk_blend("ow=5,wb=0")
    steps = force_matters.build_plan(
        tmp_path, ["ow", "wb"], ["pi0"], r, 50, 1000, None, {"ow": 0.0}, {}, {}, blend
    )
    evals = {s.name: s for s in steps if s.name.startswith("eval/")}
    assert set(evals) == {"eval/pi0-noise0-blend5/ow_base", "eval/pi0/wb_base", "eval/pi0/wb_ood"}
    assert "--policy.chunk_blend=5" in evals["eval/pi0-noise0-blend5/ow_base"].cmd
    assert not any("chunk_blend" in a for a in evals["eval/pi0/wb_base"].cmd)
    assert results.base_method("ccvla-noise0-smooth7-blend5") == "ccvla"
    for bad in ("ow=-1", "ow=1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match=">= 0"):
            force_matters.parse_chunk_blend(bad)
    # the previous chunk plans chunk - n_action_steps = 20 - 5 steps ahead; a longer blend is refused
    with pytest.raises(SystemExit):
        force_matters.main(["--work-dir", str(tmp_path), "--eval-chunk-blend", "pb=16", "--dry-run"])
    assert "exceeds chunk - actions per inference = 15" in capsys.readouterr().err
    from lerobot_ccvla_sim.experiments import reproduce

    with pytest.raises(SystemExit):
        reproduce.main(
            ["--work-dir", str(tmp_path), "--eval-n-action-steps", "pb=10", "--eval-chunk-blend", "pb=11",
             "--dry-run"]
        )  # fmt: skip
    assert "exceeds chunk - actions per inference = 10" in capsys.readouterr().err
    assert force_matters.main(["--work-dir", str(tmp_path), "--eval-chunk-blend", "pb=15", "--dry-run"]) == 0
    assert "eval/ccvla-noise1-smooth7-blend15-drop4/pb_base" in capsys.readouterr().out  # PB's validated drop


def test_force_matters_mask_unforeseen_drop_reaches_the_force_seeing_trainings_only(tmp_path):
    def train_cmds(r: force_matters.Recipe) -> dict[str, list[str]]:
        steps = force_matters.build_plan(tmp_path, ["pb"], ["ccvla", "pi0"], r, 50, 1000, ["pb_base"])
        return {s.name: s.cmd for s in steps if s.name.startswith("train/")}

    on = train_cmds(force_matters.Recipe(mask_unforeseen_drop={"pb": 4.0}))
    flag = "--policy.mask_unforeseen_drop_n=4"
    assert flag in on["train/pb/ccvla_stage1"] and flag in on["train/pb/ccvla_stage2"]
    assert not any("mask_unforeseen" in a for a in on["train/pb/pi0"])  # π0 cannot see the drop
    off = train_cmds(force_matters.Recipe())
    assert not any("mask_unforeseen" in a for cmd in off.values() for a in cmd)  # old done markers stay valid


def test_force_matters_eval_replan_on_drop_goes_to_the_force_seeing_methods_and_names_their_cells(tmp_path):
    r = force_matters.Recipe(stage1_steps=300, stage2_steps=100)
    drop = force_matters.parse_replan_on_drop("pb=4")
    steps = force_matters.build_plan(
        tmp_path, ["pb"], ["ccvla", "pi0", "pi0_force"], r, 50, 1000, ["pb_base"], replan_on_drop=drop
    )
    evals = {s.name: s.cmd for s in steps if s.name.startswith("eval/")}
    assert set(evals) == {"eval/ccvla-drop4/pb_base", "eval/pi0_force-drop4/pb_base", "eval/pi0/pb_base"}
    assert "--policy.replan_on_drop_n=4" in evals["eval/ccvla-drop4/pb_base"]
    assert not any("replan_on_drop" in a for a in evals["eval/pi0/pb_base"])  # π0 must not act on force
    assert results.base_method("ccvla-noise1-smooth7-drop4") == "ccvla"
    assert force_matters.parse_replan_on_drop("2.5") == dict.fromkeys(force_matters.FAMILIES, 2.5)
    with pytest.raises(argparse.ArgumentTypeError, match=">= 0"):
        force_matters.parse_replan_on_drop("pb=-1")


def _train_cmds(work: Path, r: force_matters.Recipe, fam: str, conditions: list[str]) -> dict[str, list[str]]:
    """The ``lerobot-train`` commands of the plan of every method of ``fam``, by step name."""
    steps = force_matters.build_plan(work, [fam], list(force_matters.METHODS), r, 50, 1000, conditions)
    return {s.name: s.cmd for s in steps if s.name.startswith("train/")}


def test_force_matters_ema_decay_reaches_every_training_and_is_off_by_default(tmp_path):
    on = _train_cmds(tmp_path, force_matters.Recipe(ema_decay=0.999), "pb", ["pb_base"])
    assert len(on) == 4 and all("--policy.ema_decay=0.999" in cmd for cmd in on.values())  # matched recipes
    off = _train_cmds(tmp_path, force_matters.Recipe(), "pb", ["pb_base"])
    assert not any(a.startswith("--policy.ema_decay") for cmd in off.values() for a in cmd)


def test_force_matters_image_resolution_reaches_every_training_and_parses_as_lerobot_train_reads_it(tmp_path):
    import draccus

    from lerobot_ccvla.policies.ccvla.configuration_ccvla import CCVLAConfig

    on = _train_cmds(tmp_path, force_matters.Recipe(image_resolution=96), "pi", ["pi_base"])
    assert len(on) == 4 and all("--policy.image_resolution=[96,96]" in cmd for cmd in on.values())
    off = _train_cmds(tmp_path, force_matters.Recipe(), "pi", ["pi_base"])
    assert not any(a.startswith("--policy.image_resolution") for cmd in off.values() for a in cmd)
    # the flag as lerobot-train's draccus parses it reaches the tiny preset's config
    cfg = draccus.parse(CCVLAConfig, args=["--model_size=tiny", "--image_resolution=[96,96]", "--device=cpu"])
    assert tuple(cfg.image_resolution) == (96, 96)
    default = draccus.parse(CCVLAConfig, args=["--model_size=tiny", "--device=cpu"])
    assert tuple(default.image_resolution) == (64, 64)
    with pytest.raises(SystemExit):  # argparse's error: a resolution no vision tower can patch
        force_matters.main(["--work-dir", str(tmp_path), "--image-resolution", "0", "--dry-run"])
    # the rule is the policy config's own, so lerobot-train refuses it the same way
    with pytest.raises(ValueError, match="smaller than one 8 px patch"):
        CCVLAConfig(model_size="tiny", image_resolution=(4, 4), device="cpu")


def test_force_matters_height_augment_reaches_every_training_and_is_off_by_default(tmp_path):
    conditions = ["pb_base", "pb_ood"]
    on = _train_cmds(tmp_path, force_matters.Recipe(height_augment_m=0.07), "pb", conditions)
    assert len(on) == 4 and all("--policy.height_augment_m=0.07" in cmd for cmd in on.values())
    off = _train_cmds(tmp_path, force_matters.Recipe(), "pb", conditions)
    assert not any(a.startswith("--policy.height_augment_m") for cmd in off.values() for a in cmd)


def test_force_matters_force_scale_augment_reaches_the_wrench_seeing_trainings_of_its_family_only(tmp_path):
    def train_cmds(r: force_matters.Recipe, fams: list[str]) -> dict[str, list[str]]:
        methods = list(force_matters.METHODS)
        steps = force_matters.build_plan(tmp_path, fams, methods, r, 50, 1000, None)
        return {s.name: s.cmd for s in steps if s.name.startswith("train/")}

    on = train_cmds(force_matters.Recipe(force_scale_augment={"pb": 0.3}), ["pb", "wb"])
    flagged = {n for n, cmd in on.items() if "--policy.force_scale_augment=0.3" in cmd}
    pb = {n for n in on if n.startswith("train/pb/")}
    assert flagged == pb - {"train/pb/pi0"} and len(flagged) == 3, flagged  # π0 does not see the wrench
    assert not any(n.startswith("train/wb/") for n in flagged)  # another family: off
    off = train_cmds(force_matters.Recipe(), ["pb"])
    assert not any(a.startswith("--policy.force_scale_augment") for cmd in off.values() for a in cmd)


def test_force_matters_commanded_wrench_label_reaches_its_familys_demonstrations_only(tmp_path):
    def demo_cmds(r: force_matters.Recipe) -> dict[str, list[str]]:
        steps = force_matters.build_plan(tmp_path, ["pb", "wb"], ["ccvla"], r, 50, 1000, None)
        return {s.name: s.cmd for s in steps if s.name.startswith("demos/")}

    on = demo_cmds(force_matters.Recipe(commanded_wrench_label=("pb",)))
    assert "--wrench-label=commanded" in on["demos/pb"] and "--wrench-label=commanded" not in on["demos/wb"]
    off = demo_cmds(force_matters.Recipe())
    assert not any(a.startswith("--wrench-label") for cmd in off.values() for a in cmd)


def test_force_matters_breakthrough_guard_reaches_every_evaluation_of_its_family_and_names_the_cell(tmp_path):
    methods = list(force_matters.METHODS)
    steps = force_matters.build_plan(
        tmp_path, ["pb", "wb"], methods, force_matters.Recipe(), 50, 1000, ["pb_base", "wb_base"],
        breakthrough={"pb": 8.0},
    )  # fmt: skip
    evals = {s.name: s.cmd for s in steps if s.name.startswith("eval/")}
    pb = {n: c for n, c in evals.items() if n.endswith("/pb_base")}
    assert len(pb) == 3 and all("--env.breakthrough_drop_n=8" in c for c in pb.values())  # π0 too
    assert all("-bt8/" in n for n in pb)
    assert not any("breakthrough" in a for n, c in evals.items() if n.endswith("/wb_base") for a in c)
    assert results.base_method("ccvla-noise1-smooth7-drop4-bt8") == "ccvla"
    assert force_matters.main(["--work-dir", str(tmp_path), "--families", "pb", "--conditions", "pb_base",
                               "--eval-breakthrough", "pb=8", "--dry-run"]) == 0  # fmt: skip


def test_force_matters_seek_reaches_every_evaluation_of_its_family_names_the_cell_and_refuses_a_fast_one(
    tmp_path, capsys
):
    methods = list(force_matters.METHODS)
    steps = force_matters.build_plan(
        tmp_path, ["pb", "wb"], methods, force_matters.Recipe(), 50, 1000, ["pb_ood", "wb_ood"],
        seek={"pb": 0.03},
    )  # fmt: skip
    evals = {s.name: s.cmd for s in steps if s.name.startswith("eval/")}
    pb = {n: c for n, c in evals.items() if n.endswith("/pb_ood")}
    assert len(pb) == 3 and all("--env.seek_speed=0.03" in c for c in pb.values())  # π0 too
    assert all("-seek0.03/" in n for n in pb)
    assert not any(a.startswith("--env.seek") for n, c in evals.items() if n.endswith("/wb_ood") for a in c)
    assert results.base_method("ccvla-noise1-smooth7-drop4-seek0.03") == "ccvla"
    assert results.base_method("pi0-seek0.03") == "pi0"
    assert force_matters.main(["--work-dir", str(tmp_path), "--families", "pb", "--conditions", "pb_ood",
                               "--eval-seek", "pb=0.03", "--dry-run"]) == 0  # fmt: skip
    with pytest.raises(SystemExit):
        force_matters.main(["--work-dir", str(tmp_path), "--eval-seek", "pb=0.2", "--dry-run"])
    assert "seek_speed" in capsys.readouterr().err  # faster than the guarded approach: VG-ACC's own rule
