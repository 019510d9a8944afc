"""The plan stage shell: activity x planner -> ``outputs/plan/<activity>/<planner>.{mcap,csv,rrd}``.

One unit per (activity, planner) of the selected suite, reading the segmentation of the
activity's recording and the activity's instances. The core
(:func:`stages.plan.planner.plan_activity`) plans every instance; this shell transfers the
guiding poses to each instance, writes the MCAP and CSV (:mod:`stages.plan.io`) and the
Rerun recording (recording id = the activity; entities under ``/<planner>/plan/...``):

* ``robot_tf/<joint>`` + ``robot_base``: the Panda (Rerun's URDF loader; its meshes under
  ``/<planner>/panda_plan``) moving through every planned configuration on the
  ``plan_step`` timeline (failed legs included, up to where they stopped);
* ``tool_path``: the tool path of the current instance (world frame; each instance's path
  replaces the one before on ``plan_step``);
* ``tcp`` (the tool pose) with ``tcp/carried`` (the object while held) and, for tiles,
  ``tcp/pad_rod`` / ``tcp/pad`` (the vacuum tool);
* ``scene``: the static boxes (ceiling frame, piles, stacks; labels on hover);
* ``goals`` / ``sources``: the objects' goal and pick-up poses;
* ``margin/joint<k>``: each joint's distance to its nearest limit [rad];
* ``sew_psi``: the SEW angle [rad]; ``mode``: 1 (RMRC) or 2 (SEW self-motion);
* ``events``: Mode 2 episodes and failures as text events.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.plan.inputs import build_tasks, grasp_for, scene_for
from stages.plan.io import blueprint, log_rerun
from stages.plan.params import FAILURE_POLICIES, PLANNERS, Params

#: What the planner takes from the upstream stages lives in :mod:`stages.plan.inputs` (the
#: instances stage's feasibility analysis uses it too); named here for existing callers.
__all__ = ["build_tasks", "grasp_for", "scene_for", "PlanStage"]

OUT_DIR = "outputs/plan"


def unit_outs(activity: str, planner: str) -> tuple[str, str, str, str]:
    base = f"{OUT_DIR}/{activity}/{planner}"
    return (f"{base}.mcap", f"{base}.csv", f"{base}.rrd", f"{base}.timing.json")


class PlanStage(Stage):
    """Segmentation + instances -> joint plans (sclerp_sew / sclerp), timed, per activity."""

    name = "plan"
    params_cls = Params
    upstream = ("segment", "instances")

    def viewer_env(self) -> dict[str, str]:
        """Where Rerun's URDF loader finds the Panda meshes the plan (and simulate) views log."""
        from stages.common.panda_assets import ros_package_path

        return {"ROS_PACKAGE_PATH": ros_package_path()}

    def focus_layout(self, root: Path, activity: str, planner: str
                     ) -> tuple[object | None, float | None]:
        """The plan view of ``activity/planner`` and its last ``plan_step`` (every planned row
        of every leg on one counter, as :func:`write_rerun` logs it; None when unreadable)."""
        from stages.common.activity import scene_points
        from stages.plan.io import read_plan

        layout = blueprint(planner, scene_points(root, activity))
        try:
            plan = read_plan(Path(root) / "outputs" / "plan" / activity / f"{planner}.mcap")
        except Exception:  # noqa: BLE001 - then the focus loops instead of following
            return layout, None
        return layout, float(sum(len(leg.q) for ip in plan.instances for leg in ip.legs) - 1)

    def units(self, project: Project, params: Params) -> list[Unit]:
        units = []
        for act in project.activities:
            name = str(act["name"])
            rec = str(act["recording"])
            for planner in act.get("planners", PLANNERS):
                if planner not in PLANNERS:
                    from pipeline.errors import ConfigError

                    raise ConfigError(f"activity {name}: planner {planner!r} not in {PLANNERS}")
                if act.get("failure_policy", "stop") not in FAILURE_POLICIES:
                    from pipeline.errors import ConfigError

                    raise ConfigError(f"activity {name}: failure_policy "
                                      f"{act['failure_policy']!r} not in {FAILURE_POLICIES}")
                units.append(Unit(
                    unit_id=f"{name}/{planner}",
                    deps=(f"outputs/segment/{rec}.mcap", f"outputs/instances/{name}.mcap"),
                    outs=unit_outs(name, planner),
                    spec={"activity": name, "planner": planner, "recording": rec,
                          **({"failure_policy": act["failure_policy"]}
                             if "failure_policy" in act else {})},
                    recording_id=name))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        from stages.common.activity import read_instances
        from stages.common.robot import load_panda
        from stages.plan.io import write_csv, write_plan_mcap, write_timing
        from stages.plan.planner import plan_activity
        from stages.segment.io import read_segmentation

        spec = unit.spec
        if spec.get("failure_policy"):
            import dataclasses

            params = dataclasses.replace(params, failure_policy=spec["failure_policy"])
        seg = read_segmentation(io.dep(unit.deps[0]))
        acts = read_instances(io.dep(unit.deps[1]))
        panda = load_panda()
        size = acts.instances[0].object_size_m if acts.instances else (0.1, 0.1, 0.1)
        T_obj_tcp = grasp_for(acts.kind, size, seg, params)
        tasks = build_tasks(seg, acts)
        scene = scene_for(acts, T_obj_tcp, size)
        with io.progress(len(tasks), "instances planned") as prog:
            skip = {i: (v.leg, v.reason) for i, v in acts.infeasible().items()}
            plan = plan_activity(panda, spec["activity"], spec["planner"], acts.kind, size,
                                 T_obj_tcp, tasks, params, progress=prog, scene=scene,
                                 infeasible=skip)
        for i, text in sorted(plan.repairs.items()):
            io.log.info("instance %d repaired: %s", i, text)
        for f in plan.failures():
            io.log.warning("instance %d, leg %s: %s: %s", f.instance, f.leg, f.kind, f.message)
        mcap, csv, rrd, timing = unit_outs(spec["activity"], spec["planner"])
        write_plan_mcap(io.out(mcap), plan, io.meta, panda.joint_names,
                        stride=params.mcap_stride)
        rows = write_csv(io.out(csv), plan)
        write_timing(io.out(timing), plan)
        log_rerun(io.out(rrd), unit.recording_id, plan, acts, panda, params)
        return {"instances": len(plan.instances), "success": plan.n_success,
                "before_first_failure": plan.n_before_first_failure,
                "failures": [f"{f.instance}:{f.leg}:{f.kind}" for f in plan.failures()],
                "csv_rows": rows,
                "repairs": {str(k): v for k, v in sorted(plan.repairs.items())},
                "collision_check_configs": sum(g.check_configs for p in plan.instances
                                               for g in p.legs),
                "transits_rrt": sum(1 for p in plan.instances for g in p.legs
                                    if g.method == "rrt_connect"),
                "duration_s": round(sum(p.trajectory.duration_s for p in plan.instances
                                        if p.trajectory is not None), 3)}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        if path.suffix != ".mcap":
            return None
        from stages.plan.io import read_plan

        plan = read_plan(path)
        rows = []
        for p in plan.instances:
            its = sum(g.iterations for g in p.legs)
            eps = sum(len(g.episodes) for g in p.legs)
            rows.append({"index": p.index, "status": p.status, "legs": len(p.legs),
                         "iterations": its, "mode2_episodes": eps,
                         "duration_s": "" if p.trajectory is None
                         else f"{p.trajectory.duration_s:.2f}",
                         "failure": "" if p.failure is None
                         else f"{p.failure.leg}: {p.failure.kind} {list(p.failure.joints)}"})
        return {"instances": rows}
