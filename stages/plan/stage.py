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


def scene_for(acts, T_obj_tcp: np.ndarray, size) -> Any:
    """The activity's fixed scene for the collision checks: every static box of the
    instances stage (frame flanges and webs, stations, supports) and, for tiles, the pad rod
    from the TCP to the pad face (:func:`stages.common.collision.tile_tool_parts`)."""
    from stages.common import grasp
    from stages.common.collision import Body, tile_tool_parts
    from stages.plan.planner import Scene

    def body(b: Any) -> Body:
        return Body(f"{b.role} {b.id}", np.asarray(b.T_world_box, dtype=float),
                    tuple(float(x) for x in b.size_m))

    static = tuple(body(b) for b in acts.static_boxes if b.stop < 0)
    # boxes that travel with the base (tile stations on the mobile base): only at their stop
    carried = tuple((np.asarray(acts.base_poses[b.stop], dtype=float), body(b))
                    for b in acts.static_boxes if b.stop >= 0)
    tool = (tuple(tile_tool_parts(grasp.pad_in_tcp(T_obj_tcp, size)))
            if acts.kind == "tile" else ())
    return Scene(static, tool, carried, sources_travel=bool(carried))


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
        from stages.instances.io import scene_points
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
        from stages.common.robot import load_panda
        from stages.instances.io import read_instances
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


def blueprint(planner: str, scene_points_m: Any = None) -> object:
    """The plan view: the 3D scene large on the left; joint margins, SEW angle / mode and the
    events stacked on the right; the ``plan_step`` timeline."""
    import rerun.blueprint as rrb

    from stages.common.scene import eye_on, view_background

    root = f"/{planner}/plan"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name=f"plan {planner}", origin="/", background=view_background(),
                              eye_controls=eye_on(scene_points_m) if scene_points_m is not None
                              else None,
                              contents=[f"/{planner}/**", f"- {root}/margin/**",
                                        f"- {root}/sew_psi", f"- {root}/mode"]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="joint margin [rad]", origin=f"{root}/margin"),
                rrb.TimeSeriesView(name="SEW angle [rad] and mode", contents=[
                    f"{root}/sew_psi", f"{root}/mode"]),
                rrb.TextLogView(name="events", origin=f"{root}/events"),
                row_shares=[2, 1, 1]),
            column_shares=[3, 1]),
        rrb.TimePanel(timeline=TIMELINE), collapse_panels=True)


def log_rerun(path: str | Path, recording_id: str, plan, acts, panda, params: Params) -> None:
    """Write the plan's ``.rrd`` (see the module docstring).

    The scene (static boxes, goals, sources) and the robot at its first base are logged even
    when nothing was planned; on ``plan_step`` only the current instance's tool path is drawn,
    and the carried object (plus the vacuum pad rod for tiles) rides on the tool.
    """
    import rerun as rr

    from pipeline.artifacts import open_rrd
    from stages.common import grasp, scene, se3
    from stages.plan.rmrc import RmrcPlanner

    planner = plan.planner
    root = f"/{planner}/plan"
    kin = RmrcPlanner(panda, params.rmrc)
    kind = acts.kind
    T_tcp_obj = se3.inv(np.asarray(plan.T_obj_tcp))

    # every planned configuration, instance after instance, on one plan_step counter
    Q_parts, base_parts, mode_parts, events = [], [], [], []
    spans = []  # (instance, first step, n steps, status)
    carry = []  # (first step, end step) while the object is held (guide legs)
    step = 0
    for p in plan.instances:
        first = step
        for g in p.legs:
            if len(g.q) == 0:
                continue
            Q_parts.append(g.q)
            base_parts.append(np.repeat(p.T_world_base[None], len(g.q), axis=0))
            mode = g.mode if len(g.mode) == len(g.q) else np.ones(len(g.q), dtype=np.int8)
            mode_parts.append(mode)
            if g.name.startswith("guide"):
                if carry and carry[-1][1] == step:
                    carry[-1] = (carry[-1][0], step + len(g.q))
                else:
                    carry.append((step, step + len(g.q)))
            for a, b in g.episodes:
                events.append((step + int(a), rr.TextLogLevel.INFO,
                               f"instance {p.index} {g.name}: Mode 2 (SEW self-motion) rows "
                               f"{int(a)}-{int(b)}"))
            if g.failure is not None:
                f = g.failure
                events.append((step + len(g.q) - 1, rr.TextLogLevel.ERROR,
                               f"{planner}: instance {f.instance} {f.leg}: {f.kind} "
                               f"{list(f.joints)}: {f.message}"))
            step += len(g.q)
        spans.append((p.index, first, step - first, p.status))
        if p.failure is not None and step == first:  # failed before moving: still say so
            f = p.failure
            events.append((first, rr.TextLogLevel.ERROR,
                           f"{planner}: instance {f.instance} {f.leg}: {f.kind}: {f.message}"))
    # the camera frames the scene and the arm's reach above each base
    pts = [np.asarray(T)[:3, 3] + dz for i in acts.instances
           for T, dz in ((i.T_world_O1, 0.0), (i.T_world_O2, 0.0), (i.T_world_base, 0.0),
                         (i.T_world_base, np.array([0.0, 0.0, 0.9])))]
    with open_rrd(path, recording_id, blueprint=blueprint(planner, pts or None)) as rec:
        rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        robot = scene.RerunRobot(rec, planner, "plan")
        if acts.static_boxes:
            rec.log(f"{root}/scene", scene.rr_scene_boxes(acts.static_boxes, scene.ROLE_RGBA),
                    static=True)
        for name, Ts, rgba in (("goals", [i.T_world_O2 for i in acts.instances],
                                scene.GOAL_RGBA[kind]),
                               ("sources", [i.T_world_O1 for i in acts.instances],
                                scene.SOURCE_RGBA[kind])):
            if Ts:
                rec.log(f"{root}/{name}", scene.rr_boxes(
                    np.stack(Ts), [i.object_size_m for i in acts.instances], rgba,
                    labels=[f"{name[:-1]} {i.index}" for i in acts.instances],
                    solid=name == "sources"), static=True)
        # the robot where it starts, whether or not anything was planned
        rec.set_time(TIMELINE, sequence=0)
        T_b0 = (np.asarray(acts.instances[0].T_world_base) if acts.instances else np.eye(4))
        q0 = Q_parts[0][0] if Q_parts else panda.q_neutral
        robot.pose(T_b0, q0, panda.joint_names)
        size = np.asarray(plan.object_size_m, dtype=float)
        if kind == "tile":  # the vacuum tool: a rod from the flange's TCP to the pad
            T_tcp_pad = grasp.pad_in_tcp(plan.T_obj_tcp, plan.object_size_m)
            rec.log(f"{root}/tcp/pad_rod", rr.LineStrips3D(
                [[[0.0, 0.0, 0.0], T_tcp_pad[:3, 3].tolist()]], radii=[0.006],
                colors=[(90, 90, 100)]), static=True)
            rec.log(f"{root}/tcp/pad", rr.Ellipsoids3D(
                centers=[T_tcp_pad[:3, 3]], half_sizes=[[0.02, 0.02, 0.004]],
                colors=[(40, 40, 40)], fill_mode="solid"), static=True)
        if not Q_parts:
            rec.set_time(TIMELINE, sequence=0)
            for _s, level, text in events:
                rec.log(f"{root}/events", rr.TextLog(text, level=level))
            return
        Q = np.concatenate(Q_parts)
        B = np.concatenate(base_parts)
        mode = np.concatenate(mode_parts)
        steps = rr.TimeColumn(TIMELINE, sequence=np.arange(len(Q)))
        robot.send([steps], B, Q, panda.joint_names)
        margin = np.minimum(Q - panda.lower, panda.upper - Q)
        for c in range(Q.shape[1]):
            rec.send_columns(f"{root}/margin/joint{c + 1}", indexes=[steps],
                             columns=rr.Scalars.columns(scalars=margin[:, c]))
        rec.send_columns(f"{root}/sew_psi", indexes=[steps],
                         columns=rr.Scalars.columns(scalars=kin.sew_angles(Q)))
        rec.send_columns(f"{root}/mode", indexes=[steps],
                         columns=rr.Scalars.columns(scalars=mode.astype(float)))
        T_world_tcp = B @ kin.tool_poses(Q)
        rec.send_columns(f"{root}/tcp", indexes=[steps], columns=rr.Transform3D.columns(
            translation=T_world_tcp[:, :3, 3],
            quaternion=se3.quat_xyzw_from_R(T_world_tcp[:, :3, :3])))
        # only the current instance's tool path: each replaces the one before
        for index, first, n, status in spans:
            rec.set_time(TIMELINE, sequence=first)
            if n:
                rec.log(f"{root}/tool_path", rr.LineStrips3D(
                    [T_world_tcp[first:first + n, :3, 3]], radii=[0.002],
                    colors=[(40, 120, 255) if status == "success" else (230, 60, 60)],
                    labels=[f"instance {index} ({status})"], show_labels=False))
            else:
                rec.log(f"{root}/tool_path", rr.Clear(recursive=False))
        # the carried object rides on the tool between grasp and release
        for a, b in carry:
            rec.set_time(TIMELINE, sequence=a)
            rec.log(f"{root}/tcp/carried", scene.rr_boxes(
                T_tcp_obj[None], size[None], scene.OBJECT_RGBA[kind], solid=True))
            rec.set_time(TIMELINE, sequence=b)
            rec.log(f"{root}/tcp/carried", rr.Clear(recursive=False))
        for s, level, text in sorted(events, key=lambda e: e[0]):
            rec.set_time(TIMELINE, sequence=s)
            rec.log(f"{root}/events", rr.TextLog(text, level=level))
        rec.reset_time()
