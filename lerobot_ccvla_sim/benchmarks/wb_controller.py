"""The paper's Table II analogue on WB-base, plus controller cost and the sim's real-time factor.

    python -m lerobot_ccvla_sim.benchmarks.wb_controller [--seeds 3] [--plot outputs/wb_profiles.png]

Table 1 — force-tracking error (%, DESIGN.md §4) for the same scripted expert trajectory executed by
"no VG-ACC" (pure position tracking), fixed K_low = 400, fixed K_high = 2500 and variable K (the default
``directional`` law and the paper's law as printed), with the desired contact pose on the demonstrated
height and misplaced by ±5 mm / ±10 mm along the board normal (+ = above the board). Table 2 — the lateral
path error (mm):
mean in-contact distance in the board plane between the TCP and the commanded (un-compliant) target.
Table 3 — cost of one VG-ACC step (trajectory layer + admittance + stiffness law + safety, no IK, no physics;
median µs over a recorded wiping episode) and the full 500 Hz loop's real-time factor on one core without
rendering and with two 96×96 cameras rendered at 10 Hz.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from lerobot_ccvla.control import VGACC
from lerobot_ccvla_sim.experts.base import run_episode
from lerobot_ccvla_sim.experts.wipe import WipeExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks import make_task

MODES = {
    "no VG-ACC": dict(mode="position"),
    "fixed K_low": dict(mode="fixed_low"),
    "fixed K_high": dict(mode="fixed_high"),
    "variable K": dict(mode="variable"),
    "variable K (paper law)": dict(mode="variable", stiffness_law="paper"),
}
MISPLACE_MM = (0.0, -5.0, 5.0, -10.0, 10.0)


def lateral_path_error_mm(session: SimSession) -> float:
    """Mean in-contact xy distance between the TCP and the commanded target (mm), from the 100 Hz profiles."""
    p = session.profiles
    if not p["t"]:
        return float("nan")
    w = np.array(p["wrench"])
    tcp = np.array(p["tcp"])
    target = np.array(p["target"])
    fd = np.array(p["wrench_d"])
    mask = (w[:, 2] > 5.0) & (fd[:, 2] > 0.9 * fd[:, 2].max())
    if not mask.any():
        return float("nan")
    return float(1e3 * np.mean(np.linalg.norm(tcp[mask, :2] - target[mask, :2], axis=1)))


def run_cell(
    session: SimSession, ctrl_kwargs: dict, misplace_mm: float, seeds: list[int]
) -> dict[str, float]:
    session.controller = VGACC(replace(session.config.controller, **ctrl_kwargs))
    rows = []
    for seed in seeds:
        m = run_episode(session, WipeExpert(misplace_z=misplace_mm * 1e-3), np.random.default_rng(seed))
        m["lateral_error_mm"] = lateral_path_error_mm(session)
        rows.append(m)
    keys = (
        "force_tracking_error",
        "lateral_error_mm",
        "wiped_fraction",
        "success",
        "protective_stop",
        "max_filtered_force",
    )
    return {k: float(np.nanmean([r[k] for r in rows])) for k in keys}


def controller_step_cost_us(session: SimSession, n_steps: int = 5000) -> dict[str, float]:
    """Median µs per VG-ACC step on a recorded wiping episode's wrench stream (no IK, no physics)."""
    session.controller = VGACC(session.config.controller)
    run_episode(session, WipeExpert(), np.random.default_rng(0))
    wrenches = np.array(session.profiles["wrench"])
    results = {}
    for name, kwargs in MODES.items():
        ctrl = VGACC(replace(session.config.controller, **kwargs))
        pos, quat = session.sim.tcp_pose()
        ctrl.reset(0.0, pos, quat, 0.05)
        chunk = np.tile(session.hold_action(), (10, 1))
        chunk[:, 9] = 40.0
        dt = session.dt
        times = np.empty(n_steps)
        t = 0.0
        for i in range(n_steps):
            if i % 50 == 0:
                chunk[:, 0] += 0.002
                ctrl.set_chunk(chunk, t, 0.1)
            w = wrenches[i % len(wrenches)]
            t0 = time.perf_counter()
            ctrl.step(t + dt, w)
            times[i] = time.perf_counter() - t0
            t += dt
        results[name] = float(np.median(times) * 1e6)
    return results


def real_time_factor(
    session: SimSession, render_hz: float, sim_seconds: float = 6.0, repeats: int = 3
) -> float:
    """Median over ``repeats`` wiping windows of sim seconds per wall second (one process, one core)."""
    session.controller = VGACC(session.config.controller)
    render_every = max(1, round(session.config.fps / render_hz)) if render_hz else 0
    rates = []
    for rep in range(repeats):
        session.reset(np.random.default_rng(rep))
        expert = WipeExpert()
        expert.reset(session, np.random.default_rng(rep))
        if render_every:
            session.sim.render()  # GL context and renderer creation are a one-off cost, not per-frame
        steps = int(sim_seconds * session.config.fps)
        t0 = time.perf_counter()
        for k in range(steps):
            session.apply_action(expert.act(session))
            if render_every and k % render_every == 0:
                session.task.sync_visuals(session.sim)
                session.sim.render()
        rates.append(sim_seconds / (time.perf_counter() - t0))
    return float(np.median(rates))


def plot_profiles(session: SimSession, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name in ("fixed K_low", "fixed K_high", "variable K"):
        session.controller = VGACC(replace(session.config.controller, **MODES[name]))
        run_episode(session, WipeExpert(misplace_z=-0.005), np.random.default_rng(0))
        p = session.profiles
        t = np.array(p["t"])
        axes[0].plot(t, np.array(p["wrench"])[:, 2], label=name)
        axes[1].plot(t, np.array(p["stiffness"])[:, 2], label=f"{name} K_z")
    axes[0].axhline(40.0, color="k", ls="--", lw=0.8, label="F_demo = 40 N")
    axes[0].set_ylabel("F_ext,z (N)")
    axes[1].set_ylabel("K_z (N/m)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=7)
    axes[0].set_title("WB-base, desired pose 5 mm into the board")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"profiles plot: {path}")


def _table(title: str, rows: dict[str, dict[float, float]], fmt: str) -> str:
    head = "| mode | " + " | ".join(f"{d:+.0f} mm" if d else "on demo" for d in MISPLACE_MM) + " |"
    lines = [f"\n{title}", head, "|" + "---|" * (len(MISPLACE_MM) + 1)]
    for name, cols in rows.items():
        lines.append(f"| {name} | " + " | ".join(format(cols[d], fmt) for d in MISPLACE_MM) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="episodes per cell (seeded 0..n-1)")
    ap.add_argument("--task", default="wb_base", help="wb_base or wb_ood")
    ap.add_argument("--plot", default=None, help="write force/stiffness profiles (PNG) to this path")
    args = ap.parse_args(argv)
    session = SimSession(make_task(args.task), SessionConfig(render=False, log_profiles=True))
    seeds = list(range(args.seeds))
    force, lateral, extra = {}, {}, {}
    cells = [(n, d) for n in MODES for d in MISPLACE_MM]
    for name, d in tqdm(cells, desc="WB cells"):
        r = run_cell(session, MODES[name], d, seeds)
        force.setdefault(name, {})[d] = r["force_tracking_error"]
        lateral.setdefault(name, {})[d] = r["lateral_error_mm"]
        extra.setdefault(name, {})[d] = (r["wiped_fraction"], r["success"], r["protective_stop"])
    print(
        _table(
            f"Force-tracking error (%) on {args.task}, {len(seeds)} seeds per cell (desired pose misplaced "
            "along the board normal, + = above)",
            force,
            ".2f",
        )
    )
    print(_table("Lateral path error (mm, in contact)", lateral, ".2f"))
    print("\nWiped fraction / success rate / protective-stop rate")
    for name, cols in extra.items():
        print(
            f"| {name} | "
            + " | ".join(f"{w:.2f}/{s:.2f}/{p:.2f}" for (w, s, p) in (cols[d] for d in MISPLACE_MM))
            + " |"
        )
    cost = controller_step_cost_us(session)
    print("\nVG-ACC step cost (trajectory + admittance + stiffness + safety; median µs)")
    for name, us in cost.items():
        print(f"| {name} | {us:.1f} |")
    rtf_plain = real_time_factor(session, 0.0)
    render_session = SimSession(make_task(args.task), SessionConfig(render=True))
    rtf_cam = real_time_factor(render_session, 10.0)
    render_session.close()
    print("\nFull 500 Hz loop (controller + IK + servo + physics + F/T + task), one core")
    print(f"| no rendering | RTF {rtf_plain:.1f} |")
    print(f"| two 96x96 cameras at 10 Hz | RTF {rtf_cam:.1f} |")
    if args.plot:
        plot_profiles(session, args.plot)
    session.close()


if __name__ == "__main__":
    main()
