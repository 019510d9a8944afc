"""Benchmark our ScLERP planners on the C++ peer's 400 goals (../shared/bench, see its README).

Setup as the peer's: Panda from example-robot-data, tool panda_hand_tcp, fingers locked, start
q0 from start.csv, stop at 5e-4 m and 5e-3 chordal, beta 0.5, tau 0.1, 10000 iterations,
step /10 at a limit, joint-limit failure at max|dq| <= 1e-4. Each goal is planned once as a
warm-up and then ``--repeats`` times; the median time is the goal's time (as the peer did).

The first lines of the output are the two figures the planner kernel is held to: the median
time per step of successful ``sclerp_sew`` plans and its success on the fk_random goals.

Run:  python bench/bench_planner.py [--bench-dir ../shared/bench] [--repeats 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from stages.common.robot import load_panda
from stages.plan.params import RmrcParams
from stages.plan.rmrc import STATUS_NAMES, RmrcPlanner

PEER_POS_TOL_M = 5e-4
PEER_ROT_TOL_CHORDAL = 5e-3


def load_goals(bench_dir: Path) -> tuple[np.ndarray, pd.DataFrame, np.ndarray]:
    """(q0 (7,), goals table, T_base_goal (N, 4, 4)) from the peer's files."""
    start = pd.read_csv(bench_dir / "start.csv")
    q0 = start[[f"q{i}" for i in range(1, 8)]].to_numpy(float)[0]
    goals = pd.read_csv(bench_dir / "goals.csv")
    T = goals[[f"T{r}{c}" for r in range(4) for c in range(4)]].to_numpy(float).reshape(-1, 4, 4)
    return q0, goals, T


def run(planner: RmrcPlanner, q0: np.ndarray, T_goals: np.ndarray, repeats: int) -> pd.DataFrame:
    """Plan every goal; one row per goal with status, steps, median time, errors."""
    rows = []
    for k, T in enumerate(T_goals):
        T = np.ascontiguousarray(T)
        out = planner.run_kernel(q0, T)  # warm-up
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = planner.run_kernel(q0, T)
            times.append(time.perf_counter() - t0)
        status, n_rows, it, n_ep, mask, pe, re = out
        t_us = float(np.median(times)) * 1e6
        rows.append(dict(goal=k, status=STATUS_NAMES[int(status)], steps=int(it),
                         episodes=int(n_ep), time_us=t_us, us_per_step=t_us / max(int(it), 1),
                         pos_err=float(pe), rot_err=float(re)))
    return pd.DataFrame(rows)


def wrapper_overhead_us(planner: RmrcPlanner, q0: np.ndarray, T: np.ndarray, n: int = 200) -> float:
    """Median time [us] of RmrcPlanner.plan minus the bare kernel call on one goal."""
    a, b = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        planner.plan(q0, T)
        a.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        planner.run_kernel(q0, T)
        b.append(time.perf_counter() - t0)
    return (float(np.median(a)) - float(np.median(b))) * 1e6


#: Loop bodies timed by :func:`step_breakdown_us` (each compiled into its own loop).
_PARTS = {
    "fk (7 joints + tool)": "K.fk_frames(q, pl, ax, tl, Tj, Tc); acc += Tc[0, 3]",
    "spatial jacobian": "K.jacobian_spatial(Tj, ax, J); acc += J[0, 0]",
    "log6 of the remaining motion": "acc += K.log6_rel(Tc, Tj[3], xi)",
    "twist + pinv (6x6 Cholesky)":
        "K.adjoint_apply(Tc, xi, V, 0.1); K.pinv_apply(J, V, dq, 1e-12); acc += dq[0]",
    "twist + damped solve (small step)":
        "K.adjoint_apply(Tc, xi, V, 0.1); ok, sg = K.damped_solve(J, V, dq, 0.1, 0.02, 0.05, "
        "1e-12, M, L, y, u, 3); acc += dq[0]",
    "screw pose + off-screw check":
        "acc += K.off_screw(Tc, w.e0, 1e-9 * _, w.T_start, w.xi0, m1, w.xi_s, w.E6, w.T_s)",
    "SEW angle + J_psi (Mode 2 only)": "psi, Jp, ok = K.sew_at(Tj, e_t, e_r, False); acc += psi",
}


def step_breakdown_us(planner: RmrcPlanner, q0: np.ndarray, n: int = 20000) -> dict[str, float]:
    """Per-call cost [us] of the kernel's pieces, each timed in a compiled loop."""
    import numba

    from stages.common import sew
    from stages.plan import kernels as K

    pl, ax, tl = planner._chain
    m1 = planner.mode1
    out = {}
    for label, body in _PARTS.items():
        src = (
            "def f(q, pl, ax, tl, n, e_t, e_r, m1):\n"
            "    Tj = np.empty((7, 4, 4)); Tc = np.empty((4, 4)); J = np.empty((6, 7))\n"
            "    xi = np.zeros(6); V = np.empty(6); dq = np.empty(7); acc = 0.0\n"
            "    M = np.empty((6, 6)); L = np.empty((6, 6)); y = np.empty(6)\n"
            "    u = np.full(6, 6 ** -0.5)\n"
            "    w = K.make_work(7)\n"
            "    K.fk_frames(q, pl, ax, tl, Tj, w.T_start)\n"
            "    w.xi0[:] = 0.1\n"
            "    w.e0[:] = 0.001\n"
            "    K.fk_frames(q, pl, ax, tl, Tj, Tc)\n"
            "    K.jacobian_spatial(Tj, ax, J)\n"
            "    for _ in range(n):\n"
            f"        {body}\n"
            "    return acc\n"
        )
        ns = {"np": np, "K": K}
        exec(src, ns)
        f = numba.njit(ns["f"])
        f(q0, pl, ax, tl, 10, sew.E_T, sew.E_R, m1)
        best = np.inf
        for _ in range(7):  # the least of 7 runs: other load on the machine only adds time
            t0 = time.perf_counter()
            f(q0, pl, ax, tl, n, sew.E_T, sew.E_R, m1)
            best = min(best, time.perf_counter() - t0)
        out[label] = best / n * 1e6
    return out


def summary(df: pd.DataFrame, sets: pd.Series) -> list[dict]:
    out = []
    for s in ("fk_random", "translation"):
        d = df[sets.to_numpy() == s]
        ok = d[d.status == "success"]
        out.append(dict(
            set=s, success=f"{len(ok)} / {len(d)} ({100 * len(ok) / len(d):.1f}%)",
            median_us=ok.time_us.median(), p90_us=ok.time_us.quantile(0.9),
            steps_median=ok.steps.median(),
            us_per_step=float((ok.time_us / ok.steps.clip(lower=1)).median()),
            failures={k: int(v) for k, v in d[d.status != "success"].status.value_counts().items()},
        ))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench-dir", type=Path, default=None,
                    help="the peer's goals (default: the nearest shared/bench above the repo)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--csv-out", type=Path, default=None, help="write per-goal results here")
    args = ap.parse_args()
    if args.bench_dir is None:
        here = Path(__file__).resolve().parents[1]
        found = [d / "shared" / "bench" for d in here.parents if (d / "shared" / "bench").is_dir()]
        if not found:
            raise SystemExit(f"no shared/bench above {here}; pass --bench-dir")
        args.bench_dir = found[0]

    panda = load_panda()
    q0, goals, T_goals = load_goals(args.bench_dir)
    base = RmrcParams.kinlib(pos_tol_m=PEER_POS_TOL_M, rot_tol_chordal=PEER_ROT_TOL_CHORDAL)
    t0 = time.perf_counter()
    planners = {
        "sclerp_sew": RmrcPlanner(panda, dataclasses.replace(base, use_sew=True)),
        "sclerp": RmrcPlanner(panda, dataclasses.replace(base, use_sew=False)),
        # for information: the plan stage's step (follow the leg's screw, 1 cm / 0.03 rad caps)
        "sclerp_sew_stage": RmrcPlanner(panda, RmrcParams(
            pos_tol_m=PEER_POS_TOL_M, rot_tol_chordal=PEER_ROT_TOL_CHORDAL, use_sew=True)),
        "sclerp_stage": RmrcPlanner(panda, RmrcParams(
            pos_tol_m=PEER_POS_TOL_M, rot_tol_chordal=PEER_ROT_TOL_CHORDAL, use_sew=False)),
    }
    planners["sclerp"].run_kernel(q0, np.ascontiguousarray(T_goals[0]))
    print(f"kernel load/compile: {time.perf_counter() - t0:.2f} s")

    table = []
    all_rows = []
    for name, pl in planners.items():
        df = run(pl, q0, T_goals, args.repeats)
        df.insert(0, "planner", name)
        all_rows.append(df)
        for r in summary(df, goals["set"]):
            table.append(dict(who=f"ours {name}", **r))
    for peer in ("default", "nullspace"):
        pr = pd.read_csv(args.bench_dir / f"peer_results_{peer}.csv")
        pr = pr.rename(columns={"time_us": "time_us", "steps": "steps"})
        pr["status"] = np.where(pr.status == 0, "success",
                                np.where(pr.status == 1, "iteration_cap", "joint_limit"))
        for r in summary(pr, pr["set"]):
            table.append(dict(who=f"peer {peer}", **r))
    sew_fk = next(r for r in table if r["who"] == "ours sclerp_sew" and r["set"] == "fk_random")
    sew_rows = all_rows[0]
    ok = sew_rows[sew_rows.status == "success"]
    print(f"\nsclerp_sew: median time per step of successful plans "
          f"{float((ok.time_us / ok.steps.clip(lower=1)).median()):.3f} us; "
          f"fk_random success {sew_fk['success']}")
    print()
    print(f"{'planner':22s} {'set':12s} {'success':22s} {'median us':>10s} {'p90 us':>9s} "
          f"{'steps med':>9s} {'us/step':>8s}  failures")
    for r in table:
        print(f"{r['who']:22s} {r['set']:12s} {r['success']:22s} {r['median_us']:10.1f} "
              f"{r['p90_us']:9.1f} {r['steps_median']:9.0f} {r['us_per_step']:8.2f}  "
              f"{r['failures']}")
    both = pd.concat(all_rows)
    for name in ("sclerp_sew", "sclerp_sew_stage"):
        r = both[both.planner == name]
        ok = r[r.status == "success"]
        by_set = {k: int(v) for k, v in ok.groupby(goals["set"].to_numpy()[ok.goal]).size().items()}
        print(f"\n{name}: Mode 2 used on {int((r.episodes > 0).sum())} goals "
              f"({int((ok.episodes > 0).sum())} of them successful), "
              f"{int(r.episodes.sum())} episodes in all; successes by set: "
              f"{by_set}")
    sew_all = both[both.planner == "sclerp_sew"]
    fails = sew_all[sew_all.status != "success"]
    wins = sew_all[sew_all.status == "success"]
    print(f"time spent in failed sclerp_sew plans: {fails.time_us.sum() / 1e3:.1f} ms "
          f"(median {fails.time_us.median():.0f} us), in successful ones: "
          f"{wins.time_us.sum() / 1e3:.1f} ms")
    print("\nwhere the time of one Mode 1 step goes (compiled, us per call, least of 7 runs):")
    for k, v in step_breakdown_us(planners["sclerp"], q0).items():
        print(f"  {k:26s} {v:7.3f}")
    T_tr = np.ascontiguousarray(T_goals[200])
    print(f"  Python wrapper (RmrcPlanner.plan - kernel): "
          f"{wrapper_overhead_us(planners['sclerp'], q0, T_tr):.1f} us per plan")
    if args.csv_out:
        both.to_csv(args.csv_out, index=False)


if __name__ == "__main__":
    main()
