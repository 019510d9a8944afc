"""Benchmark of the simulate stage: speed vs real time, peak memory for a 36-brick wall.

Run: ``python bench/bench_simulate.py`` (add ``--quick`` to skip the 36-brick wall;
``--set maximal_coordinates=true`` etc. overrides ``[stages.simulate]`` parameters, to
measure an option).

Inputs are real: the task instances come from the instances stage core (layouts of
``pipeline.toml``), the trajectories from the plan stage core
(``stages.plan.planner.plan_activity``, planner ``sclerp_sew``) with a simple lift-carry-lower
guide (the bench has no demonstration), and the simulation is the stage's own
``simulate_activity`` + ``write_simulate_mcap``.

Figures printed:
  * one brick placement: simulated time / wall time and / CPU time (targets: >= 20x); the
    machine's load average is printed too, and the cost of a bare Panda tick as a reference
    (the same tick costs ~3x more on a machine busy with other jobs).
  * 36-brick wall: successes, sim time, real-time factor, peak RSS of the process (< 1 GB).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stages.common import se3  # noqa: E402
from stages.common.grasp import T_obj_tcp  # noqa: E402
from stages.common.robot import load_panda  # noqa: E402
from stages.simulate.params import Params  # noqa: E402

#: The simulation parameters of every run here (defaults, or ``--set`` overrides).
PARAMS = Params()


def _instances(layout: str, base: dict | None):
    from stages.instances.params import Params as InstancesParams
    from stages.instances.stage import build_from_tables

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    names = {f.name for f in dataclasses.fields(InstancesParams)}
    kw = {k: tuple(v) if isinstance(v, list) else v
          for k, v in cfg["stages"]["instances"].items() if k in names}
    return build_from_tables(layout, layout, cfg["layouts"][layout], base, InstancesParams(**kw))


def _plan(acts, lift_m: float = 0.12):
    from stages.plan.params import Params as PlanParams
    from stages.plan.planner import PlanTask, plan_activity

    up = se3.trans(0.0, 0.0, lift_m)
    tasks = [PlanTask(i.index, i.T_world_base, i.T_world_O1, i.T_world_O2,
                      np.stack([i.T_world_O1, up @ i.T_world_O1, up @ i.T_world_O2,
                                i.T_world_O2])) for i in acts.instances]
    size = acts.instances[0].object_size_m
    return plan_activity(load_panda(), "bench", "sclerp_sew", acts.kind, size,
                         T_obj_tcp(acts.kind, size), tasks, PlanParams())


def _bare_tick_us(n: int = 2000) -> float:
    """CPU cost of one tick of a bare Panda under position control (reference)."""
    from stages.simulate.model import WorldSpec
    from stages.simulate.world import SimWorld

    panda = load_panda()
    with SimWorld(WorldSpec((), (), np.eye(4), panda.q_neutral), PARAMS) as w:
        pb = w.pb
        t0 = time.process_time()
        for _ in range(n):
            pb.setJointMotorControlArray(w.robot, w.arm_joints, pb.POSITION_CONTROL,
                                         targetPositions=panda.q_neutral.tolist(),
                                         forces=w.effort_limits.tolist(), physicsClientId=w.cid)
            w.step()
        return (time.process_time() - t0) / n * 1e6


def one_brick() -> None:
    from stages.simulate.activity import simulate_activity
    from stages.simulate.stage import plan_to_motions

    acts = _instances("wall_long_36", None)
    # the first brick of the long wall alone in the world, its pile slot moved to the ground
    first = acts.instances[0]
    T_world_O1 = first.T_world_O1.copy()
    T_world_O1[2, 3] = first.object_size_m[2] / 2.0
    inst = type(first)(first.index, first.i, first.j, first.k, T_world_O1, first.T_world_O2,
                       first.T_world_base, first.object_size_m, first.source)
    acts1 = dataclasses.replace(acts, instances=[inst], static_boxes=[])
    plan = _plan(acts1)
    motions, reasons = plan_to_motions(plan, {})
    best = None
    for _ in range(3):
        run = simulate_activity("brick", [inst], [], motions, reasons, PARAMS)
        tr = run.traces[inst.index][0]
        cand = (run.sim_time_s / tr.wall_time_s, run.sim_time_s / tr.cpu_time_s, run, tr)
        best = cand if best is None or cand[1] > best[1] else best
    rtf_wall, rtf_cpu, run, tr = best
    r = run.results[0]
    print("== one brick placement (wall_long_36 brick 0 alone, from the ground, sclerp_sew)")
    print(f"   result: {r.status} pos_err={r.metrics['pos_err_m'] * 1e3:.2f} mm "
          f"yaw_err={r.metrics['yaw_err_deg']:.2f} deg slip={r.metrics['slip_pos_m'] * 1e3:.2f} mm")
    print(f"   sim time {run.sim_time_s:.2f} s in {tr.n_steps} ticks of "
          f"{PARAMS.dt_s * 1e3:.3f} ms")
    print(f"   wall {tr.wall_time_s:.3f} s -> {rtf_wall:.1f}x real time (wall clock)")
    print(f"   cpu  {tr.cpu_time_s:.3f} s -> {rtf_cpu:.1f}x real time (process CPU)  "
          f"[target >= 20x]")


def wall_36() -> None:
    from stages.simulate.activity import simulate_activity
    from stages.simulate.io import log_rerun, write_simulate_mcap
    from stages.simulate.stage import plan_to_motions

    t0 = time.perf_counter()
    acts = _instances("wall_long_36", {"policy": "every_k", "k": 3, "line_yaw_deg": 90.0,
                                       "step_m": 0.3108})
    plan = _plan(acts)
    t_plan = time.perf_counter() - t0
    motions, reasons = plan_to_motions(plan, dict(acts.unreachable))
    t1, c1 = time.perf_counter(), time.process_time()
    run = simulate_activity(acts.kind, acts.instances, acts.static_boxes, motions, reasons,
                            PARAMS)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "wall36.mcap"
        t2 = time.perf_counter()
        write_simulate_mcap(p, run, "sclerp_sew", {"stage": "simulate"},
                            dataclasses.asdict(PARAMS))
        t_mcap, size_mb = time.perf_counter() - t2, p.stat().st_size / 1e6
        rrd = Path(d) / "wall36.rrd"
        t3 = time.perf_counter()
        log_rerun(rrd, "wall_long_36", "sclerp_sew", run)
        t_rrd, rrd_mb = time.perf_counter() - t3, rrd.stat().st_size / 1e6
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    n_ok = sum(r.status == "success" for r in run.results)
    print("== 36-brick wall (wall_long_36, base every 3 bricks, planner sclerp_sew)")
    print(f"   planned {plan.n_success}/36 in {t_plan:.1f} s; simulated {n_ok}/36 successes")
    for r in run.results:
        if r.status != "success":
            print(f"     instance {r.index}: {r.status}: {r.reason}")
    att = [r.metrics for r in run.results if r.status != "not_attempted" and r.metrics]
    if att:  # the grasp must hold by friction: slip in the fingers and placement errors
        slip = np.array([m["slip_pos_m"] for m in att]) * 1e3
        slip_deg = np.degrees([m["slip_rot_rad"] for m in att])
        pos = np.array([m["pos_err_m"] for m in att]) * 1e3
        yaw = np.array([m["yaw_err_deg"] for m in att])
        print(f"   slip in the grasp: median {np.median(slip):.2f} mm / max {slip.max():.2f} mm, "
              f"median {np.median(slip_deg):.2f} deg / max {slip_deg.max():.2f} deg; "
              f"pos err median {np.median(pos):.2f} / max {pos.max():.2f} mm; yaw err median "
              f"{np.median(yaw):.2f} / max {yaw.max():.2f} deg")
    print(f"   sim time {run.sim_time_s:.1f} s, wall {wall:.1f} s ({run.sim_time_s / wall:.1f}x), "
          f"cpu {cpu:.1f} s ({run.sim_time_s / cpu:.1f}x)")
    print(f"   MCAP {size_mb:.1f} MB written in {t_mcap:.2f} s; .rrd {rrd_mb:.1f} MB in "
          f"{t_rrd:.2f} s")
    print(f"   peak RSS {peak_mb:.0f} MB  [target < 1024 MB]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 36-brick wall")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [stages.simulate] parameter (TOML value), repeatable")
    args = ap.parse_args()
    global PARAMS
    over = tomllib.loads("\n".join(args.set))
    if over:
        PARAMS = dataclasses.replace(PARAMS, **over)
        print(f"parameters overridden: {over}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus; bare Panda tick "
          f"{_bare_tick_us():.0f} us CPU (reference)")
    one_brick()
    if not args.quick:
        wall_36()
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
