"""Does force help? CC-VLA vs π0 vs π0 with force, trained on demonstrations, evaluated closed-loop.

::

    python -m lerobot_ccvla_sim.experiments.force_matters --work-dir outputs/force_matters          # all
    python -m lerobot_ccvla_sim.experiments.force_matters --work-dir outputs/fm --families pb --dry-run

Everything goes through the project's CLIs, one command at a time (:mod:`.pipeline`: resumable, a finished
step is skipped, an interrupted one restarts from nothing):

1. demonstrations with ``ccvla-generate-demos`` under hidden physics (``--physics-variation hidden``), seeds
   from 0, at the paper's counts: 50 per task, 100 for PI, at the demonstrated heights only (PB-base, PI-base,
   OW-base, WB-base), so PB-OOD, PI-pro and WB-OOD stay out of distribution;
2. per task family, with ``lerobot-train`` and the same budget (steps × batch) for every method:

   * ``ccvla``: stage I (``--policy.stage=1``, ``--stage1-steps``), then stage II initialised from it
     (``--stage2-steps``);
   * ``pi0``: no force in its input, ``--stage1-steps`` + ``--stage2-steps`` steps;
   * ``pi0_force``: the wrench in the state (``--policy.variant=pi0_force_state``), same steps;

3. ``lerobot-eval`` of every method on each condition of its family (``--episodes`` episodes, ``--seed``
   ≥ 1000 so no evaluation scene was a demonstration; hidden physics on), with its metrics JSONL;
4. the table of :mod:`.results` over what is finished.

The CPU recipe (tiny preset; learning rate, chunk, replanning and history settings) is the module's defaults:
recipe A of the README's Results section, the better of the two measured there.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from lerobot_ccvla.policies.ccvla.configuration_ccvla import has_history_encoder
from lerobot_ccvla.policies.ccvla.presets import resolve_preset_inputs
from lerobot_ccvla_sim.experiments.force_matters_flags import (  # noqa: F401 - also re-exported
    add_chunk_blend_flag,
    add_end_on_success_flag,
    add_mask_unforeseen_drop_flag,
    add_n_action_steps_flag,
    add_replan_on_drop_flag,
    check_n_action_steps,
    csv_choices,
    parse_chunk_blend,
    parse_experts,
    parse_families,
    parse_n_action_steps,
    parse_noise_scales,
    parse_replan_on_drop,
    parse_seek,
    parse_smoothing,
)
from lerobot_ccvla_sim.experiments.pipeline import Step, StepFailed, console_script, describe, run_steps
from lerobot_ccvla_sim.experiments.recipe import (  # noqa: F401 - also re-exported
    DEMO_S_PER_EPISODE,
    EVAL_S_PER_EPISODE,
    FAMILIES,
    METHODS,
    TRAIN_S_PER_STEP,
    VALIDATED_CHUNK_BLEND,
    VALIDATED_END_ON_SUCCESS,
    VALIDATED_MASK_UNFORESEEN_DROP,
    VALIDATED_N_ACTION_STEPS,
    VALIDATED_NOISE_SCALES,
    VALIDATED_REPLAN_ON_DROP,
    VALIDATED_SMOOTHING,
    Family,
    Recipe,
    sampling_with_defaults,
)
from lerobot_ccvla_sim.experiments.results import discover, format_table


def demo_step(work: Path, fam_id: str, fam: Family, r: Recipe) -> Step:
    root = work / "data" / fam_id
    return Step(
        name=f"demos/{fam_id}",
        cmd=[
            console_script("ccvla-generate-demos"),
            f"--task={fam.demo_task}",
            f"--num-episodes={fam.demos}",
            f"--root={root}",
            f"--repo-id=local/ccvla_{fam_id}",
            "--physics-variation=hidden",
            "--seed=0",
            f"--history-len={r.history_len}",
            f"--history-period-s={r.history_period_s}",
            "--overwrite",
            "--no-progress",
            *(["--end-on-success"] if fam_id in r.end_on_success else []),
            *(["--tcp-history"] if r.tcp_history else []),
            *([f"--expert={r.experts[fam_id]}"] if fam_id in r.experts else []),
            *(["--wrench-label=commanded"] if fam_id in r.commanded_wrench_label else []),
        ],
        out_dir=root,
        estimate_s=fam.demos * DEMO_S_PER_EPISODE[fam_id],
    )


def schedule_args(steps: int, r: Recipe) -> list[str]:
    """The ``--policy.*`` flags every π0-family training shares: size, device, schedule over ``steps``."""
    return [
        f"--policy.model_size={r.model_size}",
        *([f"--policy.image_resolution=[{px},{px}]"] if (px := r.image_resolution) else []),
        "--policy.device=cpu",
        f"--policy.optimizer_lr={r.lr}",
        f"--policy.scheduler_warmup_steps={r.warmup_steps}",
        f"--policy.scheduler_decay_steps={steps}",
        f"--policy.scheduler_decay_lr={r.decay_lr}",
        f"--policy.chunk_size={r.chunk_size}",
        f"--policy.n_action_steps={r.n_action_steps}",
    ]


def ccvla_policy_args(
    variant: str, stage: int, steps: int, r: Recipe, fam_id: str | None = None
) -> list[str]:
    """``--policy.*`` flags of a ``ccvla``-type training (any variant) of family ``fam_id``, recipe ``r``."""
    mask = r.mask_unforeseen_drop.get(fam_id, 0.0) if fam_id is not None else 0.0
    fscale = r.force_scale_augment.get(fam_id, 0.0) if fam_id is not None else 0.0
    return [
        "--policy.type=ccvla",
        f"--policy.variant={variant}",
        f"--policy.stage={stage}",
        *schedule_args(steps, r),
        f"--policy.history_len={r.history_len}",
        f"--policy.wrench_label_lead={r.wrench_label_lead}",
        f"--policy.relative_wrench={str(r.relative_wrench and variant != 'pi0').lower()}",
        # only when on, so the commands (and done markers) of runs without it stay as they were
        *([f"--policy.mask_unforeseen_drop_n={mask:g}"] if mask and variant != "pi0" else []),
        *(["--policy.tcp_history=true"] if r.tcp_history and has_history_encoder(variant) else []),
        *(["--policy.relative_position=true"] if r.relative_position else []),
        *([f"--policy.ema_decay={r.ema_decay:g}"] if r.ema_decay is not None else []),
        *([f"--policy.height_augment_m={r.height_augment_m:g}"] if r.height_augment_m else []),
        *([f"--policy.force_scale_augment={fscale:g}"] if fscale and variant != "pi0" else []),
    ]


def train_step(
    work: Path,
    fam_id: str,
    name: str,
    variant: str,
    stage: int,
    steps: int,
    r: Recipe,
    init: Path | None,
    policy_args: list[str] | None = None,
    s_per_step: float = TRAIN_S_PER_STEP,
) -> Step:
    """``lerobot-train`` of ``<work>/train/<fam_id>/<name>`` on the family's dataset; ``policy_args`` replaces
    the ccvla flags (another policy type, e.g. lerobot's ``diffusion``), ``s_per_step`` its planned time."""
    out = work / "train" / fam_id / name
    cmd = [
        console_script("lerobot-train"),
        *(ccvla_policy_args(variant, stage, steps, r, fam_id) if policy_args is None else policy_args),
        f"--dataset.repo_id=local/ccvla_{fam_id}",
        f"--dataset.root={work / 'data' / fam_id}",
        "--dataset.video_backend=pyav",
        f"--batch_size={r.batch_size}",
        f"--num_workers={r.num_workers}",
        f"--steps={steps}",
        "--log_freq=100",
        f"--save_freq={max(1, steps // 2)}",
        f"--output_dir={out}",
        "--wandb.enable=false",
    ]
    if init is not None:
        cmd.append(f"--policy.init_from={init}")
    # one torch thread + one loader worker = the two cores; with two threads, any other load on the machine
    # made OpenMP spin and steps 5x slower
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return Step(f"train/{fam_id}/{name}", cmd, out, steps * s_per_step + 30, env=env)


def pretrained(train: Step) -> Path:
    return Path(train.out_dir) / "checkpoints" / "last" / "pretrained_model"


def eval_step(
    work: Path,
    fam_id: str,
    method: str,
    condition: str,
    policy: Path,
    episodes: int,
    seed: int,
    r: Recipe,
    noise_scale: float | None = None,
    smoothing: int | None = None,
    *,
    label: str | None = None,
    controller_mode: str | None = None,
    trace: bool = False,
    episode_length: int | None = None,
    n_action_steps: int | None = None,
    chunk_blend: int | None = None,
    replan_on_drop: float | None = None,
    breakthrough: float | None = None,
    seek: float | None = None,
) -> Step:
    """``lerobot-eval`` of one cell. ``noise_scale`` (None: the policy's own, π0's std 1) is passed as
    ``--policy.inference_noise_scale`` and names the cell ``<method>-noise<scale>``, ``smoothing`` (None or 0:
    off) as ``--policy.chunk_smoothing`` with ``-smooth<window>`` in the name, so cells evaluated with
    different sampling settings never overwrite each other and appear as separate rows of the table;
    ``n_action_steps`` (None: the checkpoint's) as ``--policy.n_action_steps`` with ``-replan<n>``,
    ``chunk_blend`` (None or 0: off) as ``--policy.chunk_blend`` with ``-blend<m>``, ``replan_on_drop`` (None
    or 0: off) as ``--policy.replan_on_drop_n`` with ``-drop<N>``, ``breakthrough`` (None or 0: off) as
    VG-ACC's ``--env.breakthrough_drop_n`` with ``-bt<N>``, ``seek`` (None or 0: off) as VG-ACC's
    ``--env.seek_speed`` (m/s) with ``-seek<v>``.

    ``label`` names the cell instead; ``controller_mode`` is ``--env.controller_mode`` (None: VG-ACC's
    variable mode); ``trace`` also writes the episodes' force profiles (``--env.trace_path``, next to the
    metrics); ``episode_length`` caps the episodes (``--env.episode_length``, None: the task's)."""
    if label is None:
        label = method if noise_scale is None else f"{method}-noise{noise_scale:g}"
        label += f"-smooth{smoothing}" if smoothing else ""
        label += f"-replan{n_action_steps}" if n_action_steps else ""
        label += f"-blend{chunk_blend}" if chunk_blend else ""
        label += f"-drop{replan_on_drop:g}" if replan_on_drop else ""
        label += f"-bt{breakthrough:g}" if breakthrough else ""
        label += f"-seek{seek:g}" if seek else ""
    out = work / "eval" / label / condition
    noise = [] if noise_scale is None else [f"--policy.inference_noise_scale={noise_scale}"]
    noise += [f"--policy.chunk_smoothing={smoothing}"] if smoothing else []
    noise += [f"--policy.n_action_steps={n_action_steps}"] if n_action_steps else []
    noise += [f"--policy.chunk_blend={chunk_blend}"] if chunk_blend else []
    noise += [f"--policy.replan_on_drop_n={replan_on_drop:g}"] if replan_on_drop else []
    env = [f"--env.controller_mode={controller_mode}"] if controller_mode else []
    env += [f"--env.trace_path={out / 'trace.jsonl'}"] if trace else []
    env += [f"--env.episode_length={episode_length}"] if episode_length else []
    env += [f"--env.breakthrough_drop_n={breakthrough:g}"] if breakthrough else []
    env += [f"--env.seek_speed={seek:g}"] if seek else []
    return Step(
        name=f"eval/{label}/{condition}",
        cmd=[
            console_script("lerobot-eval"),
            f"--policy.path={policy}",
            "--policy.device=cpu",
            *noise,
            "--env.type=ccvla_sim",
            f"--env.task={condition}",
            "--env.physics_variation=hidden",
            f"--env.history_len={r.history_len}",
            f"--env.history_period_s={r.history_period_s}",
            *(["--env.tcp_history=true"] if r.tcp_history else []),
            f"--env.metrics_path={out / 'metrics.jsonl'}",
            *env,
            f"--eval.n_episodes={episodes}",
            f"--eval.batch_size={min(2, episodes)}",
            f"--seed={seed}",
            f"--output_dir={out}",
        ],
        out_dir=out,
        estimate_s=episodes * EVAL_S_PER_EPISODE[fam_id] + 40,
        # one torch thread: the policy shares the two cores with the env workers, and two threads each
        # made one tiny chunk cost 1 s instead of 30 ms (OpenMP spinning against the workers)
        env={"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
    )


def build_plan(
    work: Path,
    families: list[str],
    methods: list[str],
    r: Recipe,
    episodes: int,
    seed: int,
    conditions: list[str] | None = None,
    noise_scales: dict[str, float] | None = None,
    smoothing: dict[str, int] | None = None,
    n_action_steps: dict[str, int] | None = None,
    chunk_blend: dict[str, int] | None = None,
    replan_on_drop: dict[str, float] | None = None,
    breakthrough: dict[str, float] | None = None,
    seek: dict[str, float] | None = None,
) -> list[Step]:
    """Every step of the experiment, in the order it runs (each family: demos, trainings, evaluations).
    ``noise_scales``: family id → evaluation start-noise scale (families not in it: the policy's own);
    ``smoothing``: family id → ``--policy.chunk_smoothing`` window of its evaluations (not in it: off);
    ``n_action_steps``: family id → ``--policy.n_action_steps`` of its evaluations (not in it: the
    recipe's); ``chunk_blend``: family id → ``--policy.chunk_blend`` of its evaluations (not in it: off);
    ``replan_on_drop``: family id → ``--policy.replan_on_drop_n`` of the evaluations of the methods that see
    the wrench (not π0); ``breakthrough``: family id → VG-ACC's ``--env.breakthrough_drop_n`` of its
    evaluations, every method (the controller's, not the policy's); ``seek``: family id → VG-ACC's
    ``--env.seek_speed`` of its evaluations, every method."""
    noise_scales, smoothing, n_action_steps = noise_scales or {}, smoothing or {}, n_action_steps or {}
    chunk_blend, replan_on_drop, breakthrough = chunk_blend or {}, replan_on_drop or {}, breakthrough or {}
    seek = seek or {}
    steps: list[Step] = []
    budget = r.stage1_steps + r.stage2_steps
    for fam_id in families:
        fam = FAMILIES[fam_id]
        steps.append(demo_step(work, fam_id, fam, r))
        policies: dict[str, Path] = {}
        if "ccvla" in methods:
            s1 = train_step(work, fam_id, "ccvla_stage1", "ccvla", 1, r.stage1_steps, r, None)
            s2 = train_step(work, fam_id, "ccvla_stage2", "ccvla", 2, r.stage2_steps, r, pretrained(s1))
            steps += [s1, s2]
            policies["ccvla"] = pretrained(s2)
        for method, variant in (("pi0", "pi0"), ("pi0_force", "pi0_force_state")):
            if method in methods:
                t = train_step(work, fam_id, method, variant, 1, budget, r, None)
                steps.append(t)
                policies[method] = pretrained(t)
        for method, path in policies.items():
            for condition in fam.eval_conditions:
                if conditions is None or condition in conditions:
                    steps.append(
                        eval_step(
                            work,
                            fam_id,
                            method,
                            condition,
                            path,
                            episodes,
                            seed,
                            r,
                            noise_scales.get(fam_id),
                            smoothing.get(fam_id) or None,
                            n_action_steps=n_action_steps.get(fam_id),
                            chunk_blend=chunk_blend.get(fam_id) or None,
                            replan_on_drop=(replan_on_drop.get(fam_id) or None) if method != "pi0" else None,
                            breakthrough=breakthrough.get(fam_id) or None,
                            seek=seek.get(fam_id) or None,
                        )
                    )
    return steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work-dir", type=Path, required=True, help="datasets, checkpoints, evaluations, logs")
    ap.add_argument(
        "--families", type=csv_choices(tuple(FAMILIES)), default=list(FAMILIES), help="pb,pi,ow,wb"
    )
    ap.add_argument("--methods", type=csv_choices(METHODS), default=list(METHODS), help="ccvla,pi0,pi0_force")
    ap.add_argument("--episodes", type=int, default=50, help="evaluation episodes per condition")
    all_conditions = tuple(c for fam in FAMILIES.values() for c in fam.eval_conditions)
    ap.add_argument(
        "--conditions", type=csv_choices(all_conditions), default=None, help="evaluate only these conditions"
    )
    ap.add_argument("--seed", type=int, default=1000, help="lerobot-eval --seed (>= 1000)")
    d = Recipe()
    ap.add_argument(
        "--model-size",
        choices=("tiny", "cpu"),
        default=d.model_size,
        help="--policy.model_size of every method",
    )
    ap.add_argument(
        "--image-resolution",
        type=int,
        default=None,
        metavar="PX",
        help="--policy.image_resolution=[PX,PX] of every π0-family training (the size preset's vision tower "
        "on PX-pixel images: tiny's 8 px patches give a (PX/8)² grid); default: the preset's (tiny 64)",
    )
    ap.add_argument("--stage1-steps", type=int, default=d.stage1_steps, help="CC-VLA stage I steps")
    ap.add_argument("--stage2-steps", type=int, default=d.stage2_steps, help="CC-VLA stage II steps")
    ap.add_argument("--lr", type=float, default=d.lr, help="peak learning rate (cosine decay to --decay-lr)")
    ap.add_argument("--decay-lr", type=float, default=d.decay_lr, help="final learning rate")
    ap.add_argument("--chunk-size", type=int, default=d.chunk_size, help="actions predicted per inference")
    ap.add_argument("--n-action-steps", type=int, default=d.n_action_steps, help="actions run per inference")
    ap.add_argument("--history-len", type=int, default=d.history_len, help="wrench-history entries")
    ap.add_argument(
        "--history-period-s", type=float, default=d.history_period_s, help="one history block mean (s)"
    )
    ap.add_argument(
        "--tcp-history",
        action="store_true",
        help="record the TCP-position history with the demonstrations; CC-VLA's history encoder reads it "
        "beside the wrench (--policy.tcp_history), π0 does not",
    )
    ap.add_argument(
        "--relative-position",
        action="store_true",
        help="every method trains and predicts its chunk's TCP positions as offsets from the TCP position at "
        "the chunk's start (--policy.relative_position)",
    )
    ap.add_argument(
        "--wrench-label-lead",
        type=int,
        default=d.wrench_label_lead,
        help="frames the wrench targets lead the pose targets in training (--policy.wrench_label_lead)",
    )
    ap.add_argument(
        "--relative-wrench",
        action="store_true",
        help="--policy.relative_wrench for every variant that sees the wrench (π0 keeps absolute labels)",
    )
    add_end_on_success_flag(ap)
    add_mask_unforeseen_drop_flag(ap)
    ap.add_argument(
        "--ema-decay",
        type=float,
        default=None,
        help="every training keeps an EMA of its weights with this decay and saves it (--policy.ema_decay; "
        "openpi's pi0 uses 0.99); default off",
    )
    ap.add_argument(
        "--height-augment",
        type=float,
        default=0.0,
        metavar="M",
        help="every training shifts each sample's TCP heights (state and chunk) by one U[-M, M] draw "
        "(--policy.height_augment_m, metres), so the height must come from the images; default 0 = off",
    )
    ap.add_argument(
        "--commanded-wrench-label",
        type=parse_families,
        default=(),
        metavar="FAMILIES",
        help="these families' demonstrations record the scripted operator's demanded wrench as the label "
        "(ccvla-generate-demos --wrench-label=commanded) instead of the measured contact wrench; "
        "default none",
    )
    ap.add_argument(
        "--force-scale-augment",
        type=parse_noise_scales,  # one number >= 0 for every family, or family=value pairs
        default={},
        metavar="A",
        help="the trainings of the variants that see the wrench scale each sample's wrenches (state, "
        "history, chunk targets) by one U[1-A, 1+A] draw (--policy.force_scale_augment), so the force level "
        "is no cue of the release; one spread or family=A pairs; default off",
    )
    ap.add_argument(
        "--expert",
        type=parse_experts,
        default={},
        metavar="FAMILY=MODULE:CLASS",
        help="these families' demonstrations come from this scripted expert (ccvla-generate-demos --expert), "
        "e.g. pb=lerobot_ccvla_sim.experts.push_button:FirmPushButtonExpert; others: the family's default",
    )
    ap.add_argument(
        "--eval-noise-scale",
        type=parse_noise_scales,
        default=None,
        help="lerobot-eval start-noise std (--policy.inference_noise_scale): one number or family=number "
        "pairs, e.g. wb=0,pb=1 (families not given: the validated "
        + ",".join(f"{k}={v:g}" for k, v in VALIDATED_NOISE_SCALES.items())
        + "); choose it on validation seeds (--seed 5000)",
    )
    ap.add_argument(
        "--eval-chunk-smoothing",
        type=parse_smoothing,
        default=None,
        help="lerobot-eval --policy.chunk_smoothing window: one odd number or family=number pairs, e.g. "
        "pi=7, 0 = off (families not given: the validated "
        + ",".join(f"{k}={v}" for k, v in VALIDATED_SMOOTHING.items())
        + ", others off); choose it on validation seeds like the noise scale",
    )
    add_n_action_steps_flag(ap)
    add_chunk_blend_flag(ap)
    add_replan_on_drop_flag(ap)
    ap.add_argument(
        "--eval-breakthrough",
        type=parse_replan_on_drop,
        default=None,
        metavar="N",
        help="lerobot-eval --env.breakthrough_drop_n for every method: VG-ACC holds its reference when a "
        "pushed contact's force falls N newtons within 50 ms while moving into it (0 = off): one force or "
        "family=N pairs; default off",
    )
    ap.add_argument(
        "--eval-seek",
        type=parse_seek,
        default=None,
        metavar="V",
        help="lerobot-eval --env.seek_speed (m/s) for every method: a force the policy demands and does not "
        "feel moves VG-ACC's reference on toward the contact at V, at most 8 cm (0 = off): one speed or "
        "family=V pairs; default off",
    )
    ap.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    ap.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    args = ap.parse_args(argv)
    if args.seed < 1000:
        ap.error(f"--seed {args.seed} overlaps the demonstration seeds [0, 1000): use >= 1000")
    if (px := args.image_resolution) is not None:
        try:  # the policy config's own rule, before a plan of trainings starts
            resolve_preset_inputs(args.model_size, (px, px), None)
        except ValueError as e:
            ap.error(f"--image-resolution {px}: {e}")
    recipe = Recipe(
        model_size=args.model_size,
        image_resolution=args.image_resolution,
        lr=args.lr,
        decay_lr=args.decay_lr,
        chunk_size=args.chunk_size,
        n_action_steps=args.n_action_steps,
        stage1_steps=args.stage1_steps,
        stage2_steps=args.stage2_steps,
        history_len=args.history_len,
        history_period_s=args.history_period_s,
        tcp_history=args.tcp_history,
        relative_position=args.relative_position,
        wrench_label_lead=args.wrench_label_lead,
        relative_wrench=args.relative_wrench,
        mask_unforeseen_drop={**VALIDATED_MASK_UNFORESEEN_DROP, **(args.mask_unforeseen_drop or {})},
        end_on_success=args.end_on_success,
        experts=args.expert,
        ema_decay=args.ema_decay,
        height_augment_m=args.height_augment,
        force_scale_augment={k: v for k, v in args.force_scale_augment.items() if v},
        commanded_wrench_label=args.commanded_wrench_label,
    )
    work = args.work_dir.resolve()
    noise_scales, smoothing, n_action_steps, chunk_blend, replan_on_drop = sampling_with_defaults(
        args.eval_noise_scale, args.eval_chunk_smoothing, args.eval_n_action_steps, args.eval_chunk_blend,
        args.eval_replan_on_drop,
    )  # fmt: skip
    check_n_action_steps(ap, n_action_steps, recipe, chunk_blend)
    steps = build_plan(
        work, args.families, args.methods, recipe, args.episodes, args.seed, args.conditions, noise_scales,
        smoothing, n_action_steps, chunk_blend, replan_on_drop, args.eval_breakthrough, args.eval_seek,
    )  # fmt: skip
    if args.dry_run:
        print(describe(steps))
        return 0
    if shutil.which(console_script("lerobot-train")) is None:
        print("lerobot-train is not on PATH: activate the project's virtualenv", file=sys.stderr)
        return 2
    try:
        run_steps(steps, work / "logs", progress=args.progress)
    except StepFailed as e:
        print(e, file=sys.stderr)
        return 1
    finally:
        cells = discover(work)
        if cells:
            table = format_table(cells)
            (work / "results.md").write_text(table + "\n")
            print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
