"""The paper's Table II analogue on WB-base, plus the cost of the 500 Hz loop as ratios to ``mj_step``.

    python -m lerobot_ccvla_sim.benchmarks.wb_controller [--seeds 5] [--plot outputs/wb_profiles.png]

The same scripted wiping trajectory is executed by each controller mode: "no VG-ACC" (pure position tracking),
fixed K_low = 400, fixed K_high = 2500, variable K (the default: directional law + force tracking along F_d),
the paper's law as printed, and two measurements behind the design choice (variable K without the force
term, and with a lower K_min = 100 N/m along F_d instead of it). Columns: the desired contact pose on the
demonstrated height ("on demo") and misplaced by ±5 / ±10 / ±20 mm along the board normal (+ = above the
board; the whole trajectory below the first approach waypoint moves with it), then desired forces of 20 N and
60 N on demo (40 N elsewhere).

Table 1, force error (%) while the force is demanded: mean over every 100 Hz sample of the wiping window
(the trajectory commands its full F_d,z: the hold and the strokes) of |F_z − F_d| / F_d, in contact or not
(a lost contact counts as 100 %). This is the controller's own tracking error.
Table 2, the lateral path error (mm): mean distance in the board plane between the TCP and the commanded
target over the same window.
Table 3, the task's episode metric (DESIGN.md §4, :class:`~lerobot_ccvla_sim.tasks.wipe_board.WipeBoardTask`):
every in-contact sample after the press is established, the approach included, so it also charges the
trajectory's own force profile (e.g. a target 20 mm into the board collides during the approach, before any
force is demanded).
Table 4, cost: one full loop tick (VG-ACC + IK + servo + physics + F/T + task) and one VG-ACC step, each as a
ratio to ``mj_step`` on the same contact state, all measured interleaved in one run (absolute times vary ≈ 2×
between machines and loads; the ratios do not), plus the real-time factor with and without cameras.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from dataclasses import replace

import mujoco
import numpy as np
from tqdm import tqdm

from lerobot_ccvla.control import VGACC
from lerobot_ccvla_sim.experts.base import run_episode
from lerobot_ccvla_sim.experts.wipe import WipeExpert
from lerobot_ccvla_sim.session import SessionConfig, SimSession
from lerobot_ccvla_sim.tasks.wipe_board import DESIRED_FORCE_N, WipeBoardTask

MODES = {
    "no VG-ACC": dict(mode="position"),
    "fixed K_low": dict(mode="fixed_low"),
    "fixed K_high": dict(mode="fixed_high"),
    "variable K": dict(mode="variable"),
    "variable K (paper law)": dict(mode="variable", stiffness_law="paper"),
    "variable K (no force term)": dict(mode="variable", force_tracking="off"),
    "variable K (K_min 100, no force term)": dict(mode="variable", force_tracking="off", k_min=100.0),
}
MAIN_MODES = ("no VG-ACC", "fixed K_low", "fixed K_high", "variable K", "variable K (paper law)")
# (column label, misplacement along the normal in mm, desired force in N)
COLUMNS = (
    ("on demo", 0.0, 40.0),
    ("-5 mm", -5.0, 40.0),
    ("+5 mm", 5.0, 40.0),
    ("-10 mm", -10.0, 40.0),
    ("+10 mm", 10.0, 40.0),
    ("-20 mm", -20.0, 40.0),
    ("+20 mm", 20.0, 40.0),
    ("20 N", 0.0, 20.0),
    ("60 N", 0.0, 60.0),
)


def demanded_window(session: SimSession, expert: WipeExpert) -> np.ndarray:
    """Boolean mask over the 100 Hz profile samples where the plan commands its full F_d,z."""
    t = np.array(session.profiles["t"])
    if not len(t) or not expert.waypoints:
        return np.zeros(len(t), dtype=bool)
    f_full = max(w.wrench[2] for w in expert.waypoints)
    f_plan = np.array([expert.target_at(float(ti))[9] for ti in t])
    return f_plan >= f_full - 1e-9


def windowed_errors(session: SimSession, expert: WipeExpert, f_d: float) -> tuple[float, float]:
    """(force error %, lateral error mm) over the demanded window; (100, nan) if the window is empty."""
    mask = demanded_window(session, expert)
    if not mask.any():
        return 100.0, float("nan")
    p = session.profiles
    fz = np.array(p["wrench"])[mask, 2]
    force = float(100.0 * np.mean(np.abs(fz - f_d) / f_d))
    tcp = np.array(p["tcp"])[mask, :2]
    target = np.array(p["target"])[mask, :2]
    return force, float(1e3 * np.mean(np.linalg.norm(tcp - target, axis=1)))


def run_cell(
    sessions: dict[float, SimSession], ctrl_kwargs: dict, misplace_mm: float, f_d: float, seeds: list[int]
) -> dict[str, float]:
    """Mean metrics of one (mode, column) cell over ``seeds``."""
    session = sessions[f_d]
    session.controller = VGACC(replace(session.config.controller, **ctrl_kwargs))
    rows = []
    for seed in seeds:
        expert = WipeExpert(misplace_z=misplace_mm * 1e-3)
        m = run_episode(session, expert, np.random.default_rng(seed))
        m["window_force_error"], m["lateral_error_mm"] = windowed_errors(session, expert, f_d)
        ep = m["force_tracking_error"]
        m["episode_force_error"] = 100.0 if not np.isfinite(ep) else ep  # never in contact = 100 %
        rows.append(m)
    keys = (
        "window_force_error",
        "lateral_error_mm",
        "episode_force_error",
        "wiped_fraction",
        "success",
        "protective_stop",
        "max_filtered_force",
    )
    return {k: float(np.nanmean([r[k] for r in rows])) for k in keys}


def loop_cost_ratios(session: SimSession, windows: int = 15, ticks: int = 50) -> dict[str, float]:
    """Interleaved timing on one wiping contact state (mid-stroke): median µs per full loop tick, per
    ``mj_step`` on a copy of the same state, and per VG-ACC step on a copy of the controller fed the same
    wrench stream; returns the medians and the two ratios."""
    session.controller = VGACC(session.config.controller)
    session.reset(np.random.default_rng(0))
    expert = WipeExpert()
    expert.reset(session, np.random.default_rng(0))
    steps = int(5.0 * session.config.fps)  # into the first stroke
    for _ in range(steps):
        session.apply_action(expert.act(session))
    m = session.sim.model
    tick_us, mj_us, ctrl_us = [], [], []
    for _ in range(windows):
        d_copy = mujoco.MjData(m)
        mujoco.mj_copyData(d_copy, m, session.sim.data)
        ctrl = copy.deepcopy(session.controller)
        t_start = session.sim.time
        action = expert.act(session)
        t0 = time.perf_counter()
        session.apply_action(action)
        tick_us.append((time.perf_counter() - t0) / round(1.0 / (session.config.fps * session.dt)) * 1e6)
        t0 = time.perf_counter()
        for _ in range(ticks):
            mujoco.mj_step(m, d_copy)
        mj_us.append((time.perf_counter() - t0) / ticks * 1e6)
        w = session.sim.wrench().tolist()
        ctrl.set_chunk(action[None, :], t_start, 1.0 / session.config.fps)
        dt = session.dt
        t0 = time.perf_counter()
        for k in range(ticks):
            ctrl.advance(t_start + (k + 1) * dt, w)
        ctrl_us.append((time.perf_counter() - t0) / ticks * 1e6)
    tick, mj, ctrl = statistics.median(tick_us), statistics.median(mj_us), statistics.median(ctrl_us)
    return {
        "tick_us": tick,
        "mj_step_us": mj,
        "vgacc_us": ctrl,
        "tick_ratio": tick / mj,
        "vgacc_ratio": ctrl / mj,
    }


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
        expert.reset(session, session.operator_rng)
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


def plot_profiles(session: SimSession, path: str, misplace_mm: float = 20.0) -> None:
    """F_z and K_z over time for fixed K_low, fixed K_high and variable K, target ``misplace_mm`` above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name in ("fixed K_low", "fixed K_high", "variable K", "variable K (paper law)"):
        session.controller = VGACC(replace(session.config.controller, **MODES[name]))
        run_episode(session, WipeExpert(misplace_z=misplace_mm * 1e-3), np.random.default_rng(0))
        p = session.profiles
        t = np.array(p["t"])
        axes[0].plot(t, np.array(p["wrench"])[:, 2], label=name, lw=1)
        axes[1].plot(t, np.array(p["stiffness"])[:, 2], label=f"{name} K_z", lw=1)
    axes[0].axhline(DESIRED_FORCE_N, color="k", ls="--", lw=0.8, label="F_demo = 40 N")
    axes[0].set_ylabel("F_ext,z (N)")
    axes[1].set_ylabel("K_z (N/m)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"WB-base, desired pose {misplace_mm:+.0f} mm off the board (+ = above)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"profiles plot: {path}")


def _table(
    title: str, rows: dict[str, dict[str, float]], fmt: str, columns: tuple, best_low: bool = True
) -> str:
    labels = [c[0] for c in columns]
    lines = [f"\n{title}", "| mode | " + " | ".join(labels) + " |", "|" + "---|" * (len(labels) + 1)]
    for name, cols in rows.items():
        lines.append(f"| {name} | " + " | ".join(format(cols[c], fmt) for c in labels) + " |")
    if best_low and rows:
        main = [n for n in MAIN_MODES if n in rows]
        if main:
            best = [min(main, key=lambda n, c=c: rows[n][c]) for c in labels]
            lines.append("| lowest of the paper's modes | " + " | ".join(best) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5, help="episodes per cell (scene seeds 0..n-1)")
    ap.add_argument("--task", default="wb_base", help="wb_base or wb_ood")
    ap.add_argument(
        "--modes", default=";".join(MODES), help="semicolon-separated subset of: " + "; ".join(MODES)
    )
    ap.add_argument(
        "--columns", default=";".join(c[0] for c in COLUMNS), help="semicolon-separated subset of the columns"
    )
    ap.add_argument("--plot", default=None, help="write force/stiffness profiles (PNG) to this path")
    ap.add_argument("--no-timing", action="store_true", help="skip the cost / RTF table")
    args = ap.parse_args(argv)
    variant = {"wb_base": "base", "wb_ood": "ood"}.get(args.task)
    if variant is None:
        raise SystemExit(f"--task must be wb_base or wb_ood, got {args.task!r}")
    modes = [m.strip() for m in args.modes.split(";") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise SystemExit(f"unknown modes {unknown}; choose from {list(MODES)}")
    wanted = {c.strip() for c in args.columns.split(";")}
    columns = tuple(c for c in COLUMNS if c[0] in wanted)
    cfg = SessionConfig(render=False, log_profiles=True)
    sessions = {f: SimSession(WipeBoardTask(variant, desired_force=f), cfg) for f in {c[2] for c in columns}}
    seeds = list(range(args.seeds))
    tables: dict[str, dict[str, dict[str, float]]] = {}
    cells = [(n, c) for n in modes for c in columns]
    for name, (label, mm, f_d) in tqdm(cells, desc="WB cells"):
        r = run_cell(sessions, MODES[name], mm, f_d, seeds)
        for key, v in r.items():
            tables.setdefault(key, {}).setdefault(name, {})[label] = v
    n = len(seeds)
    print(
        _table(
            f"Force error while demanded (%) on {args.task}, {n} seeds per cell (pose misplaced along the "
            "board normal, + = above)",
            tables["window_force_error"],
            ".2f",
            columns,
        )
    )
    print(_table("Lateral path error (mm, same window)", tables["lateral_error_mm"], ".2f", columns))
    ep = tables["episode_force_error"]
    print(_table("Episode force-tracking error (%, the task's metric)", ep, ".2f", columns))
    print(_table("Protective-stop rate", tables["protective_stop"], ".2f", columns, best_low=False))
    ok = tables["success"]
    print(_table("Success rate (>= 90 % of the ink cleared, no stop)", ok, ".2f", columns, best_low=False))
    for s in sessions.values():
        s.close()
    if not args.no_timing:
        session = SimSession(WipeBoardTask(variant), SessionConfig(render=False))
        r = loop_cost_ratios(session)
        print("\nCost of the 500 Hz loop on one wiping contact state (medians of 15 interleaved windows)")
        print("| measurement | µs | ratio to mj_step |\n|---|---|---|")
        print(f"| mj_step | {r['mj_step_us']:.1f} | 1.0 |")
        print(f"| VG-ACC step (trajectory + admittance + stiffness + safety) | {r['vgacc_us']:.1f} | "
              f"{r['vgacc_ratio']:.2f} |")  # fmt: skip
        print(f"| full loop tick (VG-ACC + IK + servo + physics + F/T + task) | {r['tick_us']:.1f} | "
              f"{r['tick_ratio']:.2f} |")  # fmt: skip
        rtf_plain = real_time_factor(session, 0.0)
        session.close()
        render_session = SimSession(WipeBoardTask(variant), SessionConfig(render=True))
        rtf_cam = real_time_factor(render_session, 10.0)
        render_session.close()
        print(f"| real-time factor, no rendering | RTF {rtf_plain:.1f} | |")
        print(f"| real-time factor, two 96x96 cameras at 10 Hz | RTF {rtf_cam:.1f} | |")
    if args.plot:
        session = SimSession(WipeBoardTask(variant), cfg)
        plot_profiles(session, args.plot)
        session.close()


if __name__ == "__main__":
    main()
