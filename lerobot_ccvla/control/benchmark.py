"""Micro-benchmark of VG-ACC: median µs per control step, whole and per part, plus a numpy wiping surrogate.

Run ``python -m lerobot_ccvla.control.benchmark`` (``--wipe`` adds the surrogate table, ``--quick`` for a
short run). The timing table is what a 500 Hz loop pays in Python on this CPU; the wiping table is a pure
numpy stand-in for the sim benchmark (ideal servo, board = 1e5 N/m spring, Coulomb friction μ = 0.3,
F_d,z = 40 N, 10 cm stroke in 2 s, target misplaced along the normal) — a sanity check of the modes, not
the paper's numbers.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from .rotations import action_rotvec_to_quat
from .vgacc import VGACC, VGACCConfig


def _chunk(t0: float, n: int = 10, dt: float = 0.1, fz: float = 40.0) -> np.ndarray:
    a = np.zeros((n, 13))
    a[:, 0] = 0.4 + 0.01 * np.arange(1, n + 1) + t0 * 0.01
    a[:, 1] = 0.1
    a[:, 2] = 0.001 * np.sin(np.arange(n))
    a[:, 3] = 0.02 * np.cos(np.arange(n))
    a[:, 6] = 0.05
    a[:, 9] = fz
    return a


def _median_us(fn, n: int, repeats: int) -> tuple[float, float]:
    """(median, min) over ``repeats`` batches of the mean µs per call in a batch of ``n`` calls."""
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        per.append((time.perf_counter_ns() - t0) / n / 1e3)
    return statistics.median(per), min(per)


def timing_table(n: int = 2000, repeats: int = 7) -> list[tuple[str, tuple[float, float]]]:
    """(median, min) µs per call of the full step (each mode) and of its parts (variable mode)."""
    rows = []
    q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    wr = rng.normal(0.0, 5.0, (256, 6))
    wr[:, 2] += 40.0
    for mode in ("variable", "fixed_low", "position"):
        c = VGACC(VGACCConfig(mode=mode))
        c.reset(0.0, [0.4, 0.1, 0.0], q0, 0.05)
        c.set_chunk(_chunk(0.0), 0.0, 0.1)
        state = {"k": 0}

        def step(c=c, state=state):
            k = state["k"]
            state["k"] = k + 1
            c.step((k % 450) * 0.002, wr[k & 255])

        rows.append((f"VGACC.step ({mode}, worst case: limiter clipping)", _median_us(step, n, repeats)))

    # The realistic case: one action streamed per 0.1 s (as the sim session does), time moving forward, a
    # contact-like wrench (40 N ± 0.5 N); the rows above wrap time back every 0.9 s, so the reference limiter
    # clips most of the time (a worst case).
    wr_contact = rng.normal(0.0, 0.5, (256, 6))
    wr_contact[:, 2] += 40.0
    for mode in ("variable", "fixed_low"):
        c = VGACC(VGACCConfig(mode=mode))
        c.reset(0.0, [0.4, 0.1, 0.0], q0, 0.05)
        state = {"k": 0}

        def streamed(c=c, state=state):
            k = state["k"]
            state["k"] = k + 1
            t = k * 0.002
            if k % 50 == 0:
                c.set_chunk(_chunk(t, 1), t, 0.1)
            c.step(t + 0.002, wr_contact[k & 255])

        rows.append(
            (f"VGACC.step ({mode}, streamed actions, contact wrench)", _median_us(streamed, n, repeats))
        )

    c = VGACC(VGACCConfig(mode="variable"))
    c.reset(0.0, [0.4, 0.1, 0.0], q0, 0.05)
    c.set_chunk(_chunk(0.0), 0.0, 0.1)
    tr, adm, law, ramp, filt = c.traj, c.admittance, c.law, c.ramp, c.wrench_filter
    s = tr._sample(0.0123)
    w = wr[0].tolist()
    K = [1000.0, 2500.0, 400.0, 100.0, 100.0, 100.0]
    F = [1.0, -2.0, 3.0, 0.1, 0.0, -0.1]
    xd, qd, vd, wd = s[0:3], s[3:7], s[14:17], s[20:23]
    adm_nolim = type(adm)(0.002)
    adm_nolim.reset([0.4, 0.1, 0.0], q0)
    rows.append(
        ("  trajectory sample (min-jerk + SLERP)", _median_us(lambda: tr._sample(0.0123), n, repeats))
    )
    rows.append(
        (
            "  stiffness law update (directional, 3 axes)",
            _median_us(lambda: law.update(F, s[8:11]), n, repeats),
        )
    )
    rows.append(
        (
            "  admittance step (6 axes, no limiter)",
            _median_us(lambda: adm_nolim._step(xd, vd, qd, wd, K, F), n, repeats),
        )
    )
    rows.append(
        (
            "  admittance step + reference limiter",
            _median_us(lambda: adm._step(xd, vd, qd, wd, K, F), n, repeats),
        )
    )
    rows.append(
        ("  wrench LPF + protective-stop check", _median_us(lambda: c.stop.check(filt.step(w)), n, repeats))
    )
    rows.append(("  feed-forward ramp", _median_us(lambda: ramp.step(s[8:14]), n, repeats)))
    wa = wr[0]
    rows.append(("  wrench ndarray -> floats (tolist)", _median_us(lambda: wa.tolist(), n, repeats)))
    buf = tuple(range(44))
    rows.append(
        ("  output buffer np.array(44 floats)", _median_us(lambda: np.array(buf, dtype=float), n, repeats))
    )
    n_chunk = max(20, n // 50)
    rows.append(
        (
            "set_chunk (40 actions, once per inference)",
            _median_us(lambda: c.set_chunk(_chunk(0.0, 40), 0.0, 0.1), n_chunk, repeats),
        )
    )
    return rows


def wipe_surrogate(
    mode: str, law: str = "directional", dz: float = 0.0, ke: float = 1e5, mu: float = 0.3
) -> dict:
    """Run the numpy wiping surrogate; returns normal-force MAE (%) and lateral path error (mm)."""
    cfg = VGACCConfig(mode=mode, stiffness_law=law)
    c = VGACC(cfg)
    dt = cfg.dt
    q0 = action_rotvec_to_quat([0.0, 0.0, 0.0])
    p = np.array([0.4, 0.1, 0.003])
    c.reset(0.0, p, q0, 0.05)
    fps, t_press, t_wipe, t_end = 10, 1.0, 2.0, 0.5
    n1, n2, n3 = int(t_press * fps), int(t_wipe * fps), int(t_end * fps)
    acts = [[0.4, 0.1, 0.003 + (dz - 0.003) * (i + 1) / n1] for i in range(n1)]
    for i in range(n2):
        s = (i + 1) / n2
        acts.append([0.4 + 0.1 * (10 * s**3 - 15 * s**4 + 6 * s**5), 0.1, dz])
    acts += [[0.5, 0.1, dz]] * n3
    A = np.zeros((len(acts), 13))
    A[:, :3] = acts
    A[:, 6] = 0.05
    A[:, 9] = 40.0
    steps = int(len(acts) / fps / dt)
    fn_log, lat_log, t_log = [], [], []
    vx = 0.0
    for k in range(steps):
        t = k * dt
        if k % int(round(1.0 / fps / dt)) == 0:  # one action per policy period, as send_action streams them
            j = int(round(t * fps))
            c.set_chunk(A[j : j + 1], t, 1.0 / fps)
        fn = ke * max(0.0, -p[2])
        o = c.step(t, np.array([-mu * fn * np.tanh(vx / 0.002), 0.0, fn, 0.0, 0.0, 0.0]))
        p = o.pos
        vx = o.twist[0]
        fn_log.append(fn)
        lat_log.append(float(np.hypot(*(o.pos[:2] - o.target_pos[:2]))))
        t_log.append(t)
        if o.protective_stop:
            return {"mae": float("nan"), "lat_mean": float("nan"), "lat_max": float("nan"), "stop": True}
    fn_a, lat_a, t_a = np.array(fn_log), np.array(lat_log), np.array(t_log)
    win = (t_a > t_press) & (t_a < t_press + t_wipe)
    return {
        "mae": float(np.mean(np.abs(fn_a[win] - 40.0)) / 40.0 * 100.0),
        "lat_mean": float(lat_a[win].mean() * 1e3),
        "lat_max": float(lat_a[win].max() * 1e3),
        "stop": False,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer iterations")
    ap.add_argument("--wipe", action="store_true", help="also run the numpy wiping surrogate")
    args = ap.parse_args(argv)
    n, rep = (300, 3) if args.quick else (2000, 7)
    print(f"VG-ACC timing (µs per call: median and min over {rep} batches of {n} calls; min ≈ an idle CPU)")
    print(f"{'part':64s} {'median':>8s} {'min':>8s}")
    for name, (med, best) in timing_table(n, rep):
        print(f"{name:64s} {med:8.2f} {best:8.2f}")
    if args.wipe:
        offs = (0.0, -0.005, 0.005, -0.010, 0.010)
        print("\nWiping surrogate: normal-force MAE % | mean/max lateral error mm (dz: x_d offset on normal)")
        print(f"{'mode':24s}" + "".join(f"{f'dz={d * 1e3:+.0f} mm':>24s}" for d in offs))
        combos = [
            ("fixed_low", "directional"),
            ("fixed_high", "directional"),
            ("variable", "directional"),
            ("variable", "paper"),
            ("variable", "paper_ema"),
            ("position", "directional"),
        ]
        for mode, law in combos:
            cells = []
            for dz in offs:
                r = wipe_surrogate(mode, law, dz)
                cells.append(
                    "STOP" if r["stop"] else f"{r['mae']:5.1f} | {r['lat_mean']:4.1f}/{r['lat_max']:4.1f}"
                )
            label = mode if mode != "variable" else f"variable:{law}"
            print(f"{label:24s}" + "".join(f"{c:>24s}" for c in cells))


if __name__ == "__main__":
    main()
