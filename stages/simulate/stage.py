"""The simulate stage shell: plan + instances -> ``outputs/simulate/<activity>/<planner>.mcap``.

One unit per activity and planner (``<activity>/<planner>``). It reads the instances MCAP
(``stages.common.activity.read_instances``) and the plan MCAP (``stages.plan.io.read_plan``),
turns every successfully planned instance into a :class:`PlannedMotion` (plain arrays) and
every other one into a "not attempted" reason, runs :func:`simulate_activity` (one PyBullet
DIRECT world per unit, started and closed here), and writes the MCAP and the ``.rrd``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.common.task import task_kind
from stages.simulate.params import Params

OUT_DIR = "outputs/simulate"
INSTANCES_DIR = "outputs/instances"
PLAN_DIR = "outputs/plan"


def plan_to_motions(plan: Any, unreachable: Mapping[int, str] | None = None
                    ) -> tuple[dict[int, Any], dict[int, str]]:
    """Split an ``ActivityPlan`` into motions to execute and reasons for the rest.

    Args:
        plan: ``stages.plan.model.ActivityPlan`` (duck-typed: ``instances`` with ``index``,
            ``status``, ``trajectory``, ``failure``).
        unreachable: the instances stage's ``(index -> reason)`` for unreachable instances.

    Returns:
        ``(motions, not_planned)``: index -> :class:`PlannedMotion`, index -> reason.
    """
    from stages.simulate.activity import PlannedMotion

    motions: dict[int, Any] = {}
    reasons: dict[int, str] = dict(unreachable or {})
    stopped_at: int | None = None
    for p in plan.instances:
        i = int(p.index)
        traj = p.trajectory
        if p.status == "success" and traj is not None:
            motions[i] = PlannedMotion(i, traj.t_s, traj.q, traj.qd,
                                       tuple((float(t), str(a)) for t, a in traj.gripper))
            reasons.pop(i, None)
            continue
        if p.failure is not None:
            f = p.failure
            reasons[i] = f"plan failed in leg {f.leg!r} ({f.kind}): {f.message}"
            stopped_at = i if stopped_at is None else stopped_at
        elif i not in reasons:
            reasons[i] = (f"not planned (the planner stopped at instance {stopped_at})"
                          if stopped_at is not None else f"not planned ({p.status})")
    return motions, reasons


class SimulateStage(Stage):
    """Executes every planned activity in PyBullet and judges each placement."""

    name = "simulate"
    params_cls = Params
    upstream = ("instances", "plan")

    def focus_layout(self, root: Path, activity: str, planner: str
                     ) -> tuple[object | None, float | None]:
        """The simulate view of ``activity/planner`` (its last time is not needed: a
        simulation goes on after a failed placement)."""
        from stages.common.activity import scene_points
        from stages.simulate.io import blueprint

        return blueprint(planner, scene_points(root, activity)), None

    def units(self, project: Project, params: Params) -> list[Unit]:
        units = []
        for act in project.activities:
            name = str(act["name"])
            for planner in act.get("planners", ()):
                spec: dict[str, Any] = {"activity": name, "planner": str(planner)}
                if act.get("perturb"):  # a robustness copy: its frictions (params.perturbed)
                    spec["perturb"] = dict(act["perturb"])
                units.append(Unit(
                    unit_id=f"{name}/{planner}",
                    deps=(f"{INSTANCES_DIR}/{name}.mcap", f"{PLAN_DIR}/{name}/{planner}.mcap"),
                    outs=(f"{OUT_DIR}/{name}/{planner}.mcap", f"{OUT_DIR}/{name}/{planner}.rrd"),
                    spec=spec, recording_id=name))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        from pipeline.errors import InputError
        from stages.common import grasp
        from stages.common.activity import read_instances
        from stages.plan.io import read_plan
        from stages.simulate.activity import simulate_activity
        from stages.simulate.execute import check_trajectory
        from stages.simulate.io import log_rerun, moved_masks, write_simulate_mcap
        from stages.simulate.params import perturbed

        name, planner = unit.spec["activity"], unit.spec["planner"]
        params = perturbed(params, unit.spec.get("perturb"))
        acts = read_instances(io.dep(f"{INSTANCES_DIR}/{name}.mcap"))
        plan_path = io.dep(f"{PLAN_DIR}/{name}/{planner}.mcap")
        plan = read_plan(plan_path)
        motions, reasons = plan_to_motions(plan, dict(acts.unreachable))
        known = {int(i.index) for i in acts.instances}
        for i, m in motions.items():
            if i not in known:
                raise InputError(plan_path, f"instance {i}",
                                 f"planned instance not in {INSTANCES_DIR}/{name}.mcap")
            try:
                check_trajectory(m.t_s, m.q, m.qd, m.gripper)
            except ValueError as exc:
                raise InputError(plan_path, f"instance {i} trajectory", str(exc)) from None
        with io.progress(len(acts.instances), "placements simulated") as bar:
            def on_result(r: Any) -> None:
                if r.t_end_s is not None:
                    bar.note(f"sim {r.t_end_s:.1f} s")
                bar.advance()
                if r.status == "failure":
                    io.log.warning("instance %d failed at %.2f s: %s", r.index, r.t_event_s,
                                   r.reason)
                elif r.status == "not_attempted":
                    io.log.info("instance %d not attempted: %s", r.index, r.reason)

            T_tcp_pad = (grasp.pad_in_tcp(plan.T_obj_tcp, plan.object_size_m)
                         if task_kind(acts.kind).hold == "vacuum" else None)
            # build in the plan's order (a plan repair may have changed the instances')
            rank = {int(p.index): k for k, p in enumerate(plan.instances)}
            order = sorted(acts.instances, key=lambda i: rank.get(int(i.index), len(rank)))
            run = simulate_activity(acts.kind, order, acts.static_boxes, motions,
                                    reasons, params, on_result=on_result, T_tcp_pad=T_tcp_pad,
                                    base_poses=list(acts.base_poses))
        T_world_base0 = acts.instances[0].T_world_base if acts.instances else None
        moved = moved_masks(run)  # the samples both files publish, computed once
        write_simulate_mcap(io.out(f"{OUT_DIR}/{name}/{planner}.mcap"), run, planner, io.meta,
                            dataclasses.asdict(params), T_world_base0, moved)
        log_rerun(io.out(f"{OUT_DIR}/{name}/{planner}.rrd"), unit.recording_id, planner, run,
                  T_world_base0, moved)
        counts = {s: sum(r.status == s for r in run.results)
                  for s in ("success", "failure", "not_attempted")}
        return {"kind": run.kind, "placements": len(run.results), **counts,
                "sim_time_s": round(run.sim_time_s, 3),
                # wall-clock: the runner moves "stats" to the manifest's stats (not compared)
                "stats": {"real_time_factor": round(run.sim_time_s / run.wall_time_s, 2)
                          if run.wall_time_s > 0 else None}}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        from stages.simulate.io import read_results

        if path.suffix != ".mcap":
            return None
        rows = []
        for r in read_results(path):
            m = r.metrics
            rows.append({
                "index": r.index, "status": r.status,
                "pos err [mm]": f"{m['pos_err_m'] * 1e3:.2f}" if "pos_err_m" in m else "",
                "yaw err [deg]": (f"{math.degrees(m['yaw_err_rad']):.2f}"
                                  if "yaw_err_rad" in m else ""),
                "reason": r.reason,
            })
        return {"placements": rows}
