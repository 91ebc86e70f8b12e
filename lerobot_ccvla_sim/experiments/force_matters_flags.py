"""Flags of :mod:`.force_matters` and :mod:`.reproduce`: per-family values, parsed and checked."""

from __future__ import annotations

import argparse

from lerobot_ccvla_sim.experiments.recipe import (
    FAMILIES,
    VALIDATED_CHUNK_BLEND,
    VALIDATED_END_ON_SUCCESS,
    VALIDATED_MASK_UNFORESEEN_DROP,
    VALIDATED_N_ACTION_STEPS,
    VALIDATED_REPLAN_ON_DROP,
    Recipe,
)


def parse_smoothing(text: str) -> dict[str, int]:
    """``--eval-chunk-smoothing``: one odd window for all families (``7``) or family=window pairs (0: off)."""
    out = parse_noise_scales(text)
    bad = {k: v for k, v in out.items() if v != 0 and not (v == int(v) and int(v) % 2 == 1 and v >= 3)}
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: windows must be 0 (off) or odd integers >= 3, got {bad}")
    return {k: int(v) for k, v in out.items()}


def parse_n_action_steps(text: str) -> dict[str, int]:
    """``--eval-n-action-steps``: one count for all families (``1``) or family=count pairs (``pb=1,pi=2``)."""
    out = parse_noise_scales(text)
    bad = {k: v for k, v in out.items() if not (v == int(v) and v >= 1)}
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: actions per inference must be integers >= 1, got {bad}")
    return {k: int(v) for k, v in out.items()}


def add_n_action_steps_flag(ap: argparse.ArgumentParser) -> None:
    """``--eval-n-action-steps`` (family → ``--policy.n_action_steps`` of its evaluations), shared with
    ``reproduce``."""
    validated = ",".join(f"{k}={v}" for k, v in VALIDATED_N_ACTION_STEPS.items()) or "none"
    ap.add_argument(
        "--eval-n-action-steps",
        type=parse_n_action_steps,
        default=None,
        help="lerobot-eval --policy.n_action_steps (actions run per inference, <= the chunk): one count or "
        f"family=count pairs (families not given: the validated {validated}, others the recipe's); choose "
        "it on validation seeds like the noise scale",
    )


def parse_chunk_blend(text: str) -> dict[str, int]:
    """``--eval-chunk-blend``: one count for all families (``5``) or family=count pairs (0: off)."""
    out = parse_noise_scales(text)
    bad = {k: v for k, v in out.items() if not (v == int(v) and v >= 0)}
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: blend lengths must be integers >= 0, got {bad}")
    return {k: int(v) for k, v in out.items()}


def add_chunk_blend_flag(ap: argparse.ArgumentParser) -> None:
    """``--eval-chunk-blend`` (family → ``--policy.chunk_blend`` of its evaluations), shared with
    ``reproduce``."""
    validated = ",".join(f"{k}={v}" for k, v in VALIDATED_CHUNK_BLEND.items()) or "none"
    ap.add_argument(
        "--eval-chunk-blend",
        type=parse_chunk_blend,
        default=None,
        help="lerobot-eval --policy.chunk_blend (actions over which a replan's chunk is cross-faded with the "
        f"previous plan, 0 = off): one count or family=count pairs (families not given: the validated "
        f"{validated}, others off); choose it on validation seeds like the noise scale",
    )


def parse_replan_on_drop(text: str) -> dict[str, float]:
    """``--eval-replan-on-drop``: one force (N) for all families (``4``) or family=N pairs (0: off)."""
    return parse_noise_scales(text)  # the same form: numbers >= 0, one for all families or family=value pairs


def parse_seek(text: str) -> dict[str, float]:
    """``--eval-seek``: one speed (m/s) for all families (``0.03``) or family=speed pairs (0: off), each
    checked by VG-ACC's own rule (no faster than its guarded approach)."""
    from lerobot_ccvla.control.vgacc_config import VGACCConfig

    out = parse_noise_scales(text)
    for fam, v in out.items():
        try:
            VGACCConfig(seek_speed=v or None)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{text!r}: {fam}={v:g}: {e}") from None
    return out


def add_replan_on_drop_flag(ap: argparse.ArgumentParser) -> None:
    """``--eval-replan-on-drop`` (family → ``--policy.replan_on_drop_n``), shared with ``reproduce``."""
    validated = ",".join(f"{k}={v:g}" for k, v in VALIDATED_REPLAN_ON_DROP.items()) or "none"
    ap.add_argument(
        "--eval-replan-on-drop",
        type=parse_replan_on_drop,
        default=None,
        metavar="N",
        help="lerobot-eval --policy.replan_on_drop_n for the methods that see the wrench (replan at once "
        "when the measured force falls N newtons below its 1 s peak; 0 = off): one force or family=N pairs "
        f"(families not given: the validated {validated}, others off); needs a checkpoint trained since the "
        "ccvla_wrench_events step",
    )


def check_n_action_steps(
    ap: argparse.ArgumentParser,
    n_action_steps: dict[str, int],
    r: Recipe,
    chunk_blend: dict[str, int] | None = None,
) -> None:
    """Refuse (``ap.error``) evaluation ``n_action_steps`` longer than the recipe's chunk, and a chunk blend
    longer than what the previous chunk still plans (chunk − actions per inference), before anything runs."""
    too_long = {k: v for k, v in n_action_steps.items() if v > r.chunk_size}
    if too_long:
        ap.error(f"--eval-n-action-steps {too_long} exceeds the chunk ({r.chunk_size} actions)")
    for fam, m in (chunk_blend or {}).items():
        room = r.chunk_size - n_action_steps.get(fam, r.n_action_steps)
        if m > room:
            ap.error(
                f"--eval-chunk-blend {fam}={m} exceeds chunk - actions per inference = {room}: the previous "
                "chunk plans no further"
            )


def parse_noise_scales(text: str) -> dict[str, float]:
    """``--eval-noise-scale``: one number for all families (``0``) or family=scale pairs (``wb=0,pb=1``)."""
    items = [v.strip() for v in text.split(",") if v.strip()]
    out: dict[str, float] = {}
    try:
        if len(items) == 1 and "=" not in items[0]:
            out = dict.fromkeys(FAMILIES, float(items[0]))
        else:
            for item in items:
                fam, _, val = item.partition("=")
                if fam not in FAMILIES:
                    raise argparse.ArgumentTypeError(
                        f"{item!r}: unknown family {fam!r}, pick from {', '.join(FAMILIES)}"
                    )
                out[fam] = float(val)
    except ValueError as e:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a number or family=number pairs ({e})"
        ) from None
    bad = {k: v for k, v in out.items() if not v >= 0.0}
    if bad or not out:
        raise argparse.ArgumentTypeError(f"{text!r}: scales must be numbers >= 0, got {bad or 'none'}")
    return out


def add_end_on_success_flag(ap: argparse.ArgumentParser) -> None:
    """``--end-on-success [FAMILIES]`` (-> ``Recipe.end_on_success``), shared with ``reproduce``."""
    ap.add_argument(
        "--end-on-success",
        type=parse_families,
        nargs="?",
        const=tuple(FAMILIES),
        default=VALIDATED_END_ON_SUCCESS,
        help="these families' demonstrations (comma list; bare flag: all; none: no family) end on the frame "
        "the task succeeds, where lerobot-eval's env terminates (ccvla-generate-demos --end-on-success); "
        f"default: {','.join(VALIDATED_END_ON_SUCCESS)}, chosen on validation seeds",
    )


def add_mask_unforeseen_drop_flag(ap: argparse.ArgumentParser) -> None:
    """``--mask-unforeseen-drop`` (family → ``--policy.mask_unforeseen_drop_n`` of its trainings), shared with
    ``reproduce``."""
    validated = ",".join(f"{k}={v:g}" for k, v in VALIDATED_MASK_UNFORESEEN_DROP.items()) or "none"
    ap.add_argument(
        "--mask-unforeseen-drop",
        type=parse_noise_scales,  # the same form: one number >= 0 for all families, or family=value pairs
        default=None,
        metavar="N",
        help="--policy.mask_unforeseen_drop_n of the trainings of the variants that see the wrench: chunk "
        "targets after a force drop of more than N newtons per frame that the observation does not show yet "
        f"are masked; one force or family=N pairs, 0 = off (families not given: the validated {validated})",
    )


def parse_experts(text: str) -> dict[str, str]:
    """``--expert``: comma-separated family=module:Class pairs (``pb=lerobot_ccvla_sim.experts.x:Class``)."""
    out: dict[str, str] = {}
    for item in (v.strip() for v in text.split(",") if v.strip()):
        fam, _, spec = item.partition("=")
        if fam not in FAMILIES or ":" not in spec:
            raise argparse.ArgumentTypeError(
                f"{item!r}: expected family=module:Class with a family from {', '.join(FAMILIES)}"
            )
        out[fam] = spec
    if not out:
        raise argparse.ArgumentTypeError(f"{text!r}: no family=module:Class pair")
    return out


def parse_families(text: str) -> tuple[str, ...]:
    """A comma list of family ids (``pb,wb``), ``all`` or ``none``."""
    if text.strip() == "all":
        return tuple(FAMILIES)
    if text.strip() == "none":
        return ()
    return tuple(csv_choices(tuple(FAMILIES))(text))


def csv_choices(choices: tuple[str, ...] | dict) -> callable:
    """An argparse type: comma-separated values, each one of ``choices``."""

    def parse(text: str) -> list[str]:
        vals = [v.strip() for v in text.split(",") if v.strip()]
        bad = [v for v in vals if v not in choices]
        if bad or not vals:
            raise argparse.ArgumentTypeError(f"{bad or text!r}: pick from {', '.join(choices)}")
        return vals

    return parse
