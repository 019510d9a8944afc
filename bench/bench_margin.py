"""Where brick yaw error comes from: the yaw budget of every placement of planned activities.

Run (after ``pipeline run plan --suite S``, which writes the instances and plan MCAPs):
``python bench/bench_margin.py ACTIVITY/PLANNER ... [--set key=value] [--verbose]``.

Each activity is simulated with the stage's own ``simulate_activity`` (``[stages.simulate]``
of ``pipeline.toml``, ``--set`` overrides a key; the plan is the one on disk).

Printed per placement: the yaw error and its budget (``stages.simulate.metrics.yaw_budget``:
grasp, slip, tracking, release, in degrees, signed) and the slip in the fingers; then over
all placements: median / p95 / max of |yaw error| and the median |part| of each part, so
the dominant part shows.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PARTS = ("yaw_grasp_rad", "yaw_slip_rad", "yaw_tracking_rad", "yaw_release_rad")


def _sim_params(over: dict):
    from stages.simulate.params import Params

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    kw = dict(cfg["stages"]["simulate"])
    kw.update(over)
    return Params(**kw)


def stretched(m, factor: float):
    """A planned motion slowed uniformly by ``factor`` (t -> factor t, qd -> qd / factor)."""
    from stages.simulate.activity import PlannedMotion

    if factor == 1.0:
        return m
    return PlannedMotion(m.index, m.t_s * factor, m.q, None if m.qd is None else m.qd / factor,
                         tuple((t * factor, a) for t, a in m.gripper))


def retimed(plan, plan_over: dict):
    """The plan with every successful instance re-timed under ``[stages.plan]`` + overrides
    (the joint paths are the plan's own: only ``timed_trajectory`` runs again)."""
    import dataclasses

    from pipeline.config import build_params
    from stages.common.robot import load_panda
    from stages.plan.params import Params as PlanParams
    from stages.plan.planner import timed_trajectory

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    params = build_params(PlanParams, {**cfg["stages"]["plan"], **plan_over}, "[stages.plan]")
    panda = load_panda()
    out = [dataclasses.replace(ip, trajectory=timed_trajectory(ip.legs, panda, params))
           if ip.status == "success" and ip.trajectory is not None else ip
           for ip in plan.instances]
    return dataclasses.replace(plan, instances=out)


def run_one(root: Path, unit: str, params, first: int = 0, slow: float = 1.0,
            plan_over: dict | None = None) -> list[dict]:
    """Simulate one ``activity/planner`` from its MCAPs under ``root``; brick records.

    ``first`` > 0 simulates only the first placements; ``slow`` stretches every motion."""
    from stages.common.activity import read_instances
    from stages.plan.io import read_plan
    from stages.simulate.activity import simulate_activity
    from stages.simulate.stage import plan_to_motions

    name, planner = unit.split("/")
    acts = read_instances(root / "outputs" / "instances" / f"{name}.mcap")
    plan = read_plan(root / "outputs" / "plan" / name / f"{planner}.mcap")
    if plan_over:
        plan = retimed(plan, plan_over)
    motions, reasons = plan_to_motions(plan, dict(acts.unreachable))
    motions = {i: stretched(m, slow) for i, m in motions.items() if not first or i < first}
    insts = acts.instances  # all of them: the pile's lower layers hold up the top bricks
    reasons = {**reasons, **{i.index: "not simulated (--first)" for i in insts
                             if i.index not in motions}}
    t0 = time.perf_counter()
    run = simulate_activity(acts.kind, insts, acts.static_boxes, motions, reasons, params)
    rows = []
    for r in run.results:
        if r.status == "not_attempted" or r.kind != "brick":
            continue
        m = r.metrics
        rows.append({"unit": unit, "index": r.index, "status": r.status, "reason": r.reason,
                     "yaw_err_deg": m["yaw_err_deg"], "pos_err_mm": m["pos_err_m"] * 1e3,
                     "slip_mm": m["slip_pos_m"] * 1e3,
                     "slip_deg": math.degrees(m["slip_rot_rad"]),
                     **{k: math.degrees(m[k]) for k in PARTS}})
    print(f"# {unit}: {len(rows)} placements simulated in {time.perf_counter() - t0:.0f} s")
    return rows


def summary(rows: list[dict]) -> str:
    """Median / p95 / max of |yaw|, the median |part| of each part, slip, successes."""
    if not rows:
        return "no placements"
    yaw = np.array([r["yaw_err_deg"] for r in rows])
    parts = {k: np.nanmedian(np.abs([r[k] for r in rows])) for k in PARTS}
    slip = np.array([r["slip_mm"] for r in rows])
    slip_deg = np.array([r["slip_deg"] for r in rows])
    ok = sum(r["status"] == "success" for r in rows)
    return (f"n={len(rows)} success={ok} |yaw| median {np.median(yaw):.3f} p95 "
            f"{np.percentile(yaw, 95):.3f} max {yaw.max():.3f} deg; median |part| "
            + " ".join(f"{k[4:-4]}={v:.3f}" for k, v in parts.items())
            + f" deg; slip median {np.median(slip):.2f} max {slip.max():.2f} mm, "
            f"{np.median(slip_deg):.2f} / {slip_deg.max():.2f} deg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("units", nargs="+", help="ACTIVITY/PLANNER with plan outputs under --root")
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [stages.simulate] parameter (TOML value), repeatable")
    ap.add_argument("--verbose", action="store_true", help="one line per placement")
    ap.add_argument("--plan-set", action="append", default=[], metavar="KEY=VALUE",
                    help="re-time the plan with this [stages.plan] override (TOML value)")
    ap.add_argument("--first", type=int, default=0, help="only the first N placements")
    ap.add_argument("--slow", type=float, default=1.0,
                    help="stretch every planned motion by this factor (diagnosis)")
    args = ap.parse_args()
    params = _sim_params(tomllib.loads("\n".join(args.set)))
    if args.set or args.plan_set:
        print(f"# overrides: {args.set} plan: {args.plan_set}")
    everything = []
    for unit in args.units:
        rows = run_one(args.root, unit, params, args.first, args.slow,
                       tomllib.loads("\n".join(args.plan_set)))
        if args.verbose:
            for r in rows:
                print(f"  {r['index']:3d} {r['status']:8s} yaw {r['yaw_err_deg']:5.2f} = grasp "
                      f"{r['yaw_grasp_rad']:+.2f} slip {r['yaw_slip_rad']:+.2f} track "
                      f"{r['yaw_tracking_rad']:+.2f} release {r['yaw_release_rad']:+.2f}; "
                      f"slip {r['slip_mm']:.2f} mm {r['slip_deg']:.2f} deg {r['reason'][:60]}")
        print(f"  {unit}: {summary(rows)}")
        everything += rows
    print(f"ALL: {summary(everything)}")


if __name__ == "__main__":
    main()
