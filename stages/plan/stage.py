"""The plan stage shell: activity x planner -> ``outputs/plan/<activity>/<planner>.{mcap,csv,rrd}``.

One unit per (activity, planner) of the selected suite, reading the segmentation of the
activity's recording and the activity's instances. The core
(:func:`stages.plan.planner.plan_activity`) plans every instance; this shell transfers the
guiding poses to each instance, writes the MCAP and CSV (:mod:`stages.plan.io`) and the
Rerun recording (recording id = the activity; entities under ``/<planner>/plan/...``):

* ``robot_tf/<joint>`` + ``robot_base``: the Panda (Rerun's URDF loader; its meshes under
  ``/<planner>/panda_plan``) moving through every planned configuration on the
  ``plan_step`` timeline (failed legs included, up to where they stopped);
* ``tool_path/<index>``: the tool path of each instance (world frame);
* ``goals`` / ``sources``: the objects' goal and pick-up poses;
* ``margin/joint<k>``: each joint's distance to its nearest limit [rad];
* ``sew_psi``: the SEW angle [rad]; ``mode``: 1 (RMRC) or 2 (SEW self-motion);
* ``events``: Mode 2 episodes and failures as text events.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.plan.params import FAILURE_POLICIES, PLANNERS, Params

OUT_DIR = "outputs/plan"
TIMELINE = "plan_step"


def unit_outs(activity: str, planner: str) -> tuple[str, str, str, str]:
    base = f"{OUT_DIR}/{activity}/{planner}"
    return (f"{base}.mcap", f"{base}.csv", f"{base}.rrd", f"{base}.timing.json")


def build_tasks(segmentation, acts) -> list:
    """One :class:`~stages.plan.planner.PlanTask` per instance (bad poses become NaN tasks)."""
    from stages.plan.planner import PlanTask
    from stages.segment.transfer import transfer

    tasks = []
    for inst in acts.instances:
        try:
            G = transfer(segmentation.groups, {"O1": inst.T_world_O1,
                                               "O2": inst.T_world_O2}).T_world_G
        except (KeyError, ValueError):
            G = np.full((1, 4, 4), np.nan)  # plan_instance records it as invalid_pose
        tasks.append(PlanTask(inst.index, np.asarray(inst.T_world_base),
                              np.asarray(inst.T_world_O1), np.asarray(inst.T_world_O2), G))
    return tasks


def grasp_for(kind: str, object_size_m, segmentation, params: Params) -> np.ndarray:
    """The grasp ``T_obj_tcp``; for tiles the pad sits near the demonstration's trailing edge."""
    from stages.common import grasp
    from stages.segment.transfer import transfer

    if kind != "tile":
        return grasp.T_obj_tcp(kind, object_size_m)
    edge = params.tile_trailing_edge
    if edge == "auto":
        demo = transfer(segmentation.groups, segmentation.T_world_objects).T_world_G
        edge = grasp.trailing_edge_of(demo, object_size_m) if len(demo) else "-y"
    return grasp.T_obj_tcp("tile", object_size_m, trailing_edge=edge)


class PlanStage(Stage):
    """Segmentation + instances -> joint plans (sclerp_sew / sclerp), timed, per activity."""

    name = "plan"
    params_cls = Params
    code = ("stages.plan", "stages.common", "stages.segment.transfer")
    upstream = ("segment", "instances")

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
        from stages.common.robot import load_panda
        from stages.instances.io import read_instances
        from stages.plan.io import write_csv, write_plan_mcap, write_timing
        from stages.plan.planner import plan_activity
        from stages.plan.rmrc import RmrcPlanner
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
        with io.progress(len(tasks), f"plan {unit.unit_id}") as prog:
            skip = {i: (v.leg, v.reason) for i, v in acts.infeasible().items()}
            plan = plan_activity(panda, spec["activity"], spec["planner"], acts.kind, size,
                                 T_obj_tcp, tasks, params, progress=prog, infeasible=skip)
        for f in plan.failures():
            io.log.warning("instance %d, leg %s: %s: %s", f.instance, f.leg, f.kind, f.message)
        mcap, csv, rrd, timing = unit_outs(spec["activity"], spec["planner"])
        fk = RmrcPlanner(panda, params.rmrc).tool_poses
        write_plan_mcap(io.out(mcap), plan, io.meta, fk, panda.joint_names,
                        stride=params.mcap_stride)
        rows = write_csv(io.out(csv), plan)
        write_timing(io.out(timing), plan)
        log_rerun(io.out(rrd), unit.recording_id, plan, acts, panda, params)
        return {"instances": len(plan.instances), "success": plan.n_success,
                "before_first_failure": plan.n_before_first_failure,
                "failures": [f"{f.instance}:{f.leg}:{f.kind}" for f in plan.failures()],
                "csv_rows": rows,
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


#: Robot name in the URDF given to Rerun: its meshes go to ``/<planner>/panda_plan/...`` (the
#: simulate stage uses ``panda_sim``), so the two stages' robots do not collide when merged.
RERUN_ROBOT_NAME = "panda_plan"


def _rerun_urdf() -> Path:
    """The Panda URDF (absolute mesh paths) with its robot renamed :data:`RERUN_ROBOT_NAME`."""
    from stages.common import panda_assets

    return panda_assets.urdf_copy(RERUN_ROBOT_NAME)


def log_rerun(path: str | Path, recording_id: str, plan, acts, panda, params: Params) -> None:
    """Write the plan's ``.rrd`` (see the module docstring)."""
    import rerun as rr
    import rerun.urdf as ru

    from pipeline.artifacts import open_rrd
    from stages.common import se3
    from stages.plan.rmrc import RmrcPlanner

    planner = plan.planner
    root = f"/{planner}/plan"
    frame_prefix = f"{planner}/plan/"
    kin = RmrcPlanner(panda, params.rmrc)

    # every planned configuration, instance after instance, on one plan_step counter
    Q_parts, base_parts, mode_parts, events = [], [], [], []
    step = 0
    for p in plan.instances:
        for g in p.legs:
            if len(g.q) == 0:
                continue
            Q_parts.append(g.q)
            base_parts.append(np.repeat(p.T_world_base[None], len(g.q), axis=0))
            mode = g.mode if len(g.mode) == len(g.q) else np.ones(len(g.q), dtype=np.int8)
            mode_parts.append(mode)
            for a, b in g.episodes:
                events.append((step + int(a), rr.TextLogLevel.INFO,
                               f"instance {p.index} {g.name}: Mode 2 (SEW self-motion) rows "
                               f"{int(a)}-{int(b)}"))
            if g.failure is not None:
                f = g.failure
                events.append((step + len(g.q) - 1, rr.TextLogLevel.ERROR,
                               f"instance {f.instance} {f.leg}: {f.kind} {list(f.joints)}: "
                               f"{f.message}"))
            step += len(g.q)
    with open_rrd(path, recording_id) as rec:
        rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        tree = ru.UrdfTree.from_file_path(
            _rerun_urdf(), entity_path_prefix=planner, frame_prefix=frame_prefix,
            static_transform_entity_path=f"{root}/robot_tf_static")
        tree.log_urdf_to_recording(rec)
        for name, Ts, rgba in (("goals", [i.T_world_O2 for i in acts.instances], (0, 160, 0)),
                               ("sources", [i.T_world_O1 for i in acts.instances],
                                (160, 120, 40))):
            if Ts:
                T = np.stack(Ts)
                rec.log(f"{root}/{name}", rr.Boxes3D(
                    centers=T[:, :3, 3],
                    half_sizes=[np.asarray(i.object_size_m) / 2 for i in acts.instances],
                    quaternions=[rr.Quaternion(xyzw=q) for q in se3.quat_xyzw_from_R(T[:, :3, :3])],
                    colors=[rgba] * len(T),
                    labels=[f"{name[:-1]} {i.index}" for i in acts.instances]), static=True)
        if not Q_parts:
            return
        Q = np.concatenate(Q_parts)
        B = np.concatenate(base_parts)
        mode = np.concatenate(mode_parts)
        steps = rr.TimeColumn(TIMELINE, sequence=np.arange(len(Q)))
        rec.send_columns(f"{root}/robot_base", indexes=[steps], columns=rr.Transform3D.columns(
            translation=B[:, :3, 3], quaternion=se3.quat_xyzw_from_R(B[:, :3, :3]),
            parent_frame=["tf#/"] * len(Q), child_frame=[f"{frame_prefix}panda_link0"] * len(Q)))
        joints = {j.name: j for j in tree.joints()}
        for c, name in enumerate(panda.joint_names):
            rec.send_columns(f"{root}/robot_tf/{name}", indexes=[steps],
                             columns=joints[name].compute_transform_columns(Q[:, c].tolist(),
                                                                            clamp=False))
        margin = np.minimum(Q - panda.lower, panda.upper - Q)
        for c in range(Q.shape[1]):
            rec.send_columns(f"{root}/margin/joint{c + 1}", indexes=[steps],
                             columns=rr.Scalars.columns(scalars=margin[:, c]))
        rec.send_columns(f"{root}/sew_psi", indexes=[steps],
                         columns=rr.Scalars.columns(scalars=kin.sew_angles(Q)))
        rec.send_columns(f"{root}/mode", indexes=[steps],
                         columns=rr.Scalars.columns(scalars=mode.astype(float)))
        T_tcp = kin.tool_poses(Q)
        T_world_tcp = B @ T_tcp
        k = 0
        for p in plan.instances:
            n = sum(len(g.q) for g in p.legs)
            if n:
                rec.log(f"{root}/tool_path/{p.index}", rr.LineStrips3D(
                    [T_world_tcp[k:k + n, :3, 3]], radii=[0.002],
                    colors=[(40, 120, 255) if p.status == "success" else (230, 60, 60)]),
                    static=True)
            k += n
        for s, level, text in sorted(events, key=lambda e: e[0]):
            rec.set_time(TIMELINE, sequence=s)
            rec.log(f"{root}/events", rr.TextLog(text, level=level))
