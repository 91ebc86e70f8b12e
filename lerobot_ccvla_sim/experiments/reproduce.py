"""The paper's comparisons in simulation, one command: Fig. 6, Tables I–II, Fig. 7 and the ablations.

::

    python -m lerobot_ccvla_sim.experiments.reproduce --work-dir outputs/reproduce        # PB: CC-VLA vs π0
    python -m lerobot_ccvla_sim.experiments.reproduce --work-dir outputs/full --full      # every method, task
    python -m lerobot_ccvla_sim.experiments.reproduce --work-dir outputs/quick --quick    # a smoke run
    python -m lerobot_ccvla_sim.experiments.reproduce --work-dir outputs/full --full --dry-run   # plan, cost

Every step is one of the project's or lerobot's CLIs, run one after another by :mod:`.pipeline` (resumable:
a finished step is skipped, an interrupted one restarts from nothing): ``ccvla-generate-demos`` (the paper's
demo counts, hidden physics, seeds from 0), ``lerobot-train`` with the same budget (steps × batch) for every
method, ``lerobot-eval`` per method and condition (seeds from ``--seed`` ≥ 1000, hidden physics). Then
:mod:`.report` writes ``results.json``, ``results.md`` (Fig. 6, Table I, Table II, ablations), ``fig6.png``
and ``fig7.png`` into the work dir.

The baselines as the paper defines them (:data:`METHODS`; the README's table prints :func:`methods_table`):
the pose-predicting baselines run in position control (``--env.controller_mode=position``, the paper's "wo
VG-ACC"); CC-VLA runs under VG-ACC. The paper does not say whether a baseline's chunk could also run through
VG-ACC, so the other reading is an extra row (``<method>+vgacc``, the same checkpoint under VG-ACC).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from lerobot_ccvla_sim.experiments import report
from lerobot_ccvla_sim.experiments.force_matters import (
    demo_step,
    eval_step,
    pretrained,
    schedule_args,
    train_step,
)
from lerobot_ccvla_sim.experiments.force_matters_flags import (
    add_chunk_blend_flag,
    add_end_on_success_flag,
    add_mask_unforeseen_drop_flag,
    add_n_action_steps_flag,
    add_replan_on_drop_flag,
    check_n_action_steps,
    csv_choices,
    parse_noise_scales,
    parse_smoothing,
)
from lerobot_ccvla_sim.experiments.pipeline import (
    Step,
    StepFailed,
    children_cpu_s,
    console_script,
    describe,
    run_steps,
    spent,
)
from lerobot_ccvla_sim.experiments.recipe import (
    FAMILIES,
    VALIDATED_MASK_UNFORESEEN_DROP,
    Recipe,
    sampling_with_defaults,
)


@dataclass(frozen=True)
class Training:
    """One trained checkpoint per task family: a ccvla variant (two-stage or not), lerobot's diffusion or the
    sized π0.5."""

    variant: str | None  # --policy.variant of a ccvla training; None: another policy type (``policy``)
    two_stage: bool = False  # stage I, then stage II initialised from it (the paper's schedule)
    policy: str = "ccvla"  # --policy.type family: "ccvla", "diffusion" (DP) or "ccvla_pi05" (π0.5)


TRAININGS: dict[str, Training] = {
    "ccvla": Training("ccvla", two_stage=True),
    "pi0": Training("pi0"),
    "pi05": Training(None, policy="ccvla_pi05"),
    "pi0_force": Training("pi0_force_state"),
    "forcevla": Training("forcevla"),
    "dp": Training(None, policy="diffusion"),
    "ccvla_single_stage": Training("ccvla_single_stage"),
    "ccvla_no_history": Training("ccvla_no_history", two_stage=True),
}


@dataclass(frozen=True)
class Method:
    """A row of the comparison: a trained checkpoint, executed by a controller mode."""

    label: str  # as printed in the tables
    training: str  # key of TRAININGS
    controller: str  # --env.controller_mode at evaluation: "position" (no VG-ACC) or "variable" (VG-ACC)
    sees: str
    predicts: str


METHODS: dict[str, Method] = {
    "dp": Method(
        "DP",
        "dp",
        "position",
        "2 cameras, pose + gripper + wrench + 1 s wrench history (state)",
        "pose + gripper + wrench chunk",
    ),
    "pi0": Method(
        "π0", "pi0", "position", "2 cameras, task text, pose + gripper", "pose + gripper + wrench chunk"
    ),
    "pi05": Method(
        "π0.5",
        "pi05",
        "position",
        "2 cameras, task text + pose + gripper as 256-bin tokens in the prompt (lerobot's pi05, sized)",
        "pose + gripper + wrench chunk",
    ),
    "pi0_force": Method(
        "π0 with force",
        "pi0_force",
        "position",
        "π0's + the current wrench in the state",
        "pose + gripper + wrench chunk",
    ),
    "forcevla": Method(
        "ForceVLA",
        "forcevla",
        "position",
        "π0's + a current-wrench token fused with the VLM output tokens by a sparse MoE (FVLMoE; one stage)",
        "pose + gripper + wrench chunk",
    ),
    "ccvla": Method(
        "CC-VLA",
        "ccvla",
        "variable",
        "π0's + current wrench + 1 s wrench history → sparse-MoE residual (two stages)",
        "pose + gripper + wrench chunk",
    ),
    # the other reading of the baselines: the same checkpoints, chunks executed through VG-ACC
    "pi0+vgacc": Method("π0 + VG-ACC", "pi0", "variable", "as π0", "pose + gripper + wrench chunk"),
    "pi05+vgacc": Method("π0.5 + VG-ACC", "pi05", "variable", "as π0.5", "pose + gripper + wrench chunk"),
    "pi0_force+vgacc": Method(
        "π0 with force + VG-ACC", "pi0_force", "variable", "as π0 with force", "pose + gripper + wrench chunk"
    ),
    "forcevla+vgacc": Method(
        "ForceVLA + VG-ACC", "forcevla", "variable", "as ForceVLA", "pose + gripper + wrench chunk"
    ),
    "dp+vgacc": Method("DP + VG-ACC", "dp", "variable", "as DP", "pose + gripper + wrench chunk"),
}
FIG6_METHODS = ("dp", "pi0", "pi05", "pi0_force", "forcevla", "ccvla")
EXTRA_METHODS = ("pi0+vgacc", "pi05+vgacc", "pi0_force+vgacc", "forcevla+vgacc", "dp+vgacc")
DEFAULT_METHODS = ("pi0", "pi0+vgacc", "ccvla")
# the paper's ablations (training, evaluated conditions): multi-stage vs single-stage on PB-base and
# PI-base, the history encoder on PI-pro
ABLATIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "ccvla_single_stage": ("ccvla_single_stage", ("pb_base", "pi_base")),
    "ccvla_no_history": ("ccvla_no_history", ("pi_pro",)),
}
# Table II: the trained CC-VLA's chunks on WB-base under each controller (cell label, --env.controller_mode)
TABLE2 = (("no VG-ACC", "position"), ("K_low", "fixed_low"), ("K_high", "fixed_high"), ("K_vari", "variable"))
TABLE2_CONDITION = "wb_base"

# lerobot's diffusion at a CPU size (28 M parameters, ResNet-18 from scratch: nothing is downloaded); its own
# optimiser defaults (AdamW 1e-4, cosine, 500 warm-up steps)
DP_ARGS = (
    "--policy.type=diffusion",
    "--policy.device=cpu",
    "--policy.pretrained_backbone_weights=null",
    "--policy.horizon=16",
    "--policy.n_action_steps=8",
    "--policy.drop_n_last_frames=7",
    "--policy.down_dims=[64,128,256]",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.num_train_timesteps=100",
    "--policy.num_inference_steps=10",
    "--policy.crop_shape=[84,84]",
    "--policy.push_to_hub=false",
)
DP_S_PER_STEP = 1.2  # measured: 3000 steps in ≈ 60 min on two cores
PI05_S_PER_STEP = 0.37  # measured: tiny π0.5 (a prompt of ≈ 130 ByT5 tokens), B = 8, two cores


def pi05_args(steps: int, r: Recipe) -> list[str]:
    """``--policy.*`` flags of the sized π0.5 under recipe ``r`` (the ccvla types' size, schedule, chunk)."""
    return ["--policy.type=ccvla_pi05", *schedule_args(steps, r), "--policy.push_to_hub=false"]


def methods_table() -> str:
    """Markdown: each method's input, output and how its actions run (the README's baseline table)."""
    lines = ["| method | sees | predicts | executed by |", "|---|---|---|---|"]
    for key, m in METHODS.items():
        how = (
            "position control (no VG-ACC): the chunk's poses and gripper, its wrench ignored"
            if m.controller == "position"
            else "VG-ACC (variable K, the chunk's wrench as F_d)"
        )
        lines.append(f"| {m.label} (`{key}`) | {m.sees} | {m.predicts} | {how} |")
    return "\n".join(lines)


@dataclass
class Plan:
    """What one run trains and evaluates."""

    families: list[str]
    methods: list[str]
    ablations: bool
    table2: bool
    episodes: int
    seed: int
    demos: dict[str, int]  # family → demonstrations
    episode_length: int | None = None  # --env.episode_length (None: the task's)
    noise_scales: dict[str, float] | None = None  # family → --policy.inference_noise_scale (π0 family)
    smoothing: dict[str, int] | None = None  # family → --policy.chunk_smoothing (π0 family)
    n_action_steps: dict[str, int] | None = None  # family → --policy.n_action_steps at evaluation (π0 family)
    chunk_blend: dict[str, int] | None = None  # family → --policy.chunk_blend at evaluation (π0 family)
    replan_on_drop: dict[str, float] | None = None  # family → --policy.replan_on_drop_n (ccvla, force seen)


def _trainings(work: Path, fam_id: str, name: str, r: Recipe) -> tuple[list[Step], Path]:
    t = TRAININGS[name]
    budget = r.stage1_steps + r.stage2_steps
    if t.variant is None:
        if t.policy == "diffusion":
            args, s_per_step = list(DP_ARGS), DP_S_PER_STEP
        else:
            args, s_per_step = pi05_args(budget, r), PI05_S_PER_STEP
        step = train_step(work, fam_id, name, "", 1, budget, r, None, policy_args=args, s_per_step=s_per_step)
        return [step], pretrained(step)
    if t.two_stage:
        s1 = train_step(work, fam_id, f"{name}_stage1", t.variant, 1, r.stage1_steps, r, None)
        s2 = train_step(work, fam_id, f"{name}_stage2", t.variant, 2, r.stage2_steps, r, pretrained(s1))
        return [s1, s2], pretrained(s2)
    step = train_step(work, fam_id, name, t.variant, 1, budget, r, None)
    return [step], pretrained(step)


def build_plan(work: Path, plan: Plan, r: Recipe) -> list[Step]:
    """Every step, family by family: demonstrations, the trainings its cells need, then the evaluations."""
    steps: list[Step] = []
    for fam_id in plan.families:
        fam = replace(FAMILIES[fam_id], demos=plan.demos[fam_id])
        steps.append(demo_step(work, fam_id, fam, r))
        cells: list[tuple[str, str, str, str]] = []  # (cell label, training, controller, condition)
        for key in plan.methods:
            m = METHODS[key]
            cells += [(key, m.training, m.controller, c) for c in fam.eval_conditions]
        if plan.ablations:
            for key, (training, conditions) in ABLATIONS.items():
                cells += [(key, training, "variable", c) for c in conditions if c in fam.eval_conditions]
        if plan.table2 and TABLE2_CONDITION in fam.eval_conditions:
            for _, mode in TABLE2:
                if mode != "variable" or "ccvla" not in plan.methods:  # else it is the ccvla cell itself
                    cells.append((f"ccvla@{mode}", "ccvla", mode, TABLE2_CONDITION))
        policies: dict[str, Path] = {}
        for training in dict.fromkeys(c[1] for c in cells):
            train_steps, policies[training] = _trainings(work, fam_id, training, r)
            steps += train_steps
        for label, training, controller, condition in cells:
            # the π0 family (ccvla types, π0.5) shares the sampling flags; DP samples its own way
            ccvla_type = TRAININGS[training].policy in ("ccvla", "ccvla_pi05")
            # replanning on a force drop reads the wrench: only the ccvla variants that see it
            sees_force = TRAININGS[training].policy == "ccvla" and TRAININGS[training].variant != "pi0"
            steps.append(
                eval_step(
                    work,
                    fam_id,
                    label,
                    condition,
                    policies[training],
                    plan.episodes,
                    plan.seed,
                    r,
                    (plan.noise_scales or {}).get(fam_id) if ccvla_type else None,
                    ((plan.smoothing or {}).get(fam_id) or None) if ccvla_type else None,
                    label=label,
                    controller_mode=controller,
                    trace=condition.startswith("wb_"),
                    episode_length=plan.episode_length,
                    n_action_steps=(plan.n_action_steps or {}).get(fam_id) if ccvla_type else None,
                    chunk_blend=((plan.chunk_blend or {}).get(fam_id) or None) if ccvla_type else None,
                    replan_on_drop=((plan.replan_on_drop or {}).get(fam_id) or None) if sees_force else None,
                )
            )
    return steps


QUICK = dict(demos=2, steps=(6, 4), episodes=1, episode_length=30)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work-dir", type=Path, required=True, help="datasets, checkpoints, evaluations, report")
    ap.add_argument(
        "--full",
        action="store_true",
        help="every family, method (+ the VG-ACC readings), ablation and Table II (several hours)",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help=f"a smoke run of the same plan: {QUICK['demos']} demos, {sum(QUICK['steps'])} training steps, "
        f"{QUICK['episodes']} episode of ≤ {QUICK['episode_length']} steps per cell",
    )
    ap.add_argument(
        "--families", type=csv_choices(tuple(FAMILIES)), default=None, help="pb,pi,ow,wb (default: pb)"
    )
    ap.add_argument(
        "--methods",
        type=csv_choices(METHODS),
        default=None,
        help=f"rows of the comparison (default: {','.join(DEFAULT_METHODS)}; --full: {','.join(METHODS)})",
    )
    ap.add_argument("--ablations", action=argparse.BooleanOptionalAction, default=None, help="(--full: on)")
    ap.add_argument("--table2", action=argparse.BooleanOptionalAction, default=None, help="(--full: on)")
    ap.add_argument("--episodes", type=int, default=None, help="evaluation episodes per cell (default 50)")
    ap.add_argument("--seed", type=int, default=1000, help="lerobot-eval --seed (>= 1000)")
    d = Recipe()
    ap.add_argument("--model-size", choices=("tiny", "cpu"), default=d.model_size, help="ccvla-type preset")
    ap.add_argument(
        "--stage1-steps", type=int, default=None, help=f"stage I steps (default {d.stage1_steps})"
    )
    ap.add_argument(
        "--stage2-steps", type=int, default=None, help=f"stage II steps (default {d.stage2_steps})"
    )
    add_end_on_success_flag(ap)
    add_mask_unforeseen_drop_flag(ap)
    validated = "as force_matters' (validated per-family defaults)"
    ap.add_argument("--eval-noise-scale", type=parse_noise_scales, default=None, help=validated)
    ap.add_argument("--eval-chunk-smoothing", type=parse_smoothing, default=None, help=validated)
    add_n_action_steps_flag(ap)
    add_chunk_blend_flag(ap)
    add_replan_on_drop_flag(ap)
    ap.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="steps run at once, each after the steps it reads (default: 2 with --quick, whose steps are "
        "mostly process start-up; else 1: full-size trainings on two cores slow each other down ~7x)",
    )
    ap.add_argument("--dry-run", action="store_true", help="print the plan and its planned time, then exit")
    ap.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    return ap


def resolve(args: argparse.Namespace) -> tuple[Plan, Recipe]:
    """The plan and recipe of the parsed flags (``--full``/``--quick`` fill what was not given)."""
    full, quick = args.full, args.quick
    families = args.families or (list(FAMILIES) if full or quick else ["pb"])
    methods = args.methods or (
        list(METHODS) if full else list(FIG6_METHODS) if quick else list(DEFAULT_METHODS)
    )
    on = full or quick
    s1, s2 = QUICK["steps"] if quick else (Recipe.stage1_steps, Recipe.stage2_steps)
    r = Recipe(
        model_size=args.model_size,
        stage1_steps=args.stage1_steps or s1,
        stage2_steps=args.stage2_steps or s2,
        warmup_steps=min(Recipe.warmup_steps, max(1, (args.stage1_steps or s1) // 4)),
        end_on_success=args.end_on_success,
        mask_unforeseen_drop={**VALIDATED_MASK_UNFORESEEN_DROP, **(args.mask_unforeseen_drop or {})},
    )
    plan = Plan(
        families=families,
        methods=methods,
        ablations=on if args.ablations is None else args.ablations,
        table2=on if args.table2 is None else args.table2,
        episodes=args.episodes or (QUICK["episodes"] if quick else 50),
        seed=args.seed,
        demos={k: QUICK["demos"] if quick else FAMILIES[k].demos for k in families},
        episode_length=QUICK["episode_length"] if quick else None,
    )
    sampling = sampling_with_defaults(
        args.eval_noise_scale, args.eval_chunk_smoothing, args.eval_n_action_steps, args.eval_chunk_blend,
        args.eval_replan_on_drop,
    )  # fmt: skip
    plan.noise_scales, plan.smoothing, plan.n_action_steps, plan.chunk_blend, plan.replan_on_drop = sampling
    return plan, r


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.full and args.quick:
        ap.error("--full and --quick exclude each other")
    if args.seed < 1000:
        ap.error(f"--seed {args.seed} overlaps the demonstration seeds [0, 1000): use >= 1000")
    if args.jobs is not None and args.jobs < 1:
        ap.error(f"--jobs {args.jobs} must be >= 1")
    plan, recipe = resolve(args)
    check_n_action_steps(ap, plan.n_action_steps, recipe, plan.chunk_blend)
    work = args.work_dir.resolve()
    steps = build_plan(work, plan, recipe)
    planned = sum(s.estimate_s for s in steps)
    if args.dry_run:
        print(describe(steps))
        return 0
    if shutil.which(console_script("lerobot-train")) is None:
        print("lerobot-train is not on PATH: activate the project's virtualenv", file=sys.stderr)
        return 2
    t0, cpu0 = time.perf_counter(), children_cpu_s()
    rc = 0
    try:
        jobs = args.jobs if args.jobs is not None else (2 if args.quick else 1)
        run_steps(steps, work / "logs", progress=args.progress, jobs=jobs)
    except StepFailed as e:
        print(e, file=sys.stderr)
        rc = 1
    finally:
        cost = {
            "planned_wall_s": planned,  # every step of the plan, on the reference machine
            **spent(steps),  # what the finished steps took, over every call that ran them
            "wall_s": time.perf_counter() - t0,  # this call
            "cpu_s": children_cpu_s() - cpu0,
        }
        out = report.write_report(work, plan_summary(plan, recipe), cost)
        print(out["markdown"])
        print(f"report: {work / 'results.md'}, {work / 'results.json'}, figures {', '.join(out['figures'])}")
    return rc


def plan_summary(plan: Plan, r: Recipe) -> dict:
    """What ran, for results.json: the plan, the recipe and each row's definition."""
    return {
        "families": plan.families,
        "methods": {k: vars(METHODS[k]) for k in plan.methods},
        "ablations": {k: list(v[1]) for k, v in ABLATIONS.items()} if plan.ablations else {},
        "table2": dict(TABLE2) if plan.table2 else {},
        "episodes": plan.episodes,
        "seed": plan.seed,
        "demos": plan.demos,
        "episode_length": plan.episode_length,
        "recipe": vars(r),
        "dp_args": list(DP_ARGS),
    }


if __name__ == "__main__":
    raise SystemExit(main())
