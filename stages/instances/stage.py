"""The instances stage shell: activity -> ``outputs/instances/<activity>.mcap`` + ``.rrd``.

One unit per activity of the selected suite. The unit's spec holds the activity's layout
table and base table (so editing a layout re-runs exactly the activities that use it); the
core (:func:`stages.instances.core.build_instances`) checks the layout before anything is
written, and the runner only renames outputs into place when ``run`` returns.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.common.task import task_kind
from stages.instances.params import Params, parse_base, parse_layout

OUT_DIR = "outputs/instances"


def carry_direction(segmentation: Any) -> Any:
    """The demonstrated carry direction in the pick object's frame: O2 seen from O1 (xy)."""
    import numpy as np

    from stages.common import se3

    T = segmentation.T_world_objects
    return (se3.inv(np.asarray(T["O1"])) @ np.asarray(T["O2"]))[:2, 3]


def carry_path(segmentation: Any) -> Any:
    """``(T_world_O1, T_world_O2) -> (N, 4, 4)``: the object's poses along the
    demonstration's carry transferred to that pick and goal (the pile's pick order,
    :func:`stages.instances.sources.clear_pick_slots`)."""
    from stages.segment.transfer import carried_poses, transfer

    def path(T_world_O1: Any, T_world_O2: Any) -> Any:
        G = transfer(segmentation.groups, {"O1": T_world_O1, "O2": T_world_O2}).T_world_G
        return carried_poses(G, T_world_O2)

    return path


def joint_margin_rad(plan_table: Mapping[str, Any] | None = None) -> float:
    """The joint margin reachability is judged with: the planner's inner bound eps_in,
    ``[stages.plan.rmrc] eps_in_rad`` (``plan_table``: the ``[stages.plan]`` table; None: the
    defaults), the project's one joint-margin parameter."""
    from pipeline.config import build_params
    from stages.plan.params import Params as PlanParams

    return float(build_params(PlanParams, plan_table, "[stages.plan]").rmrc.eps_in_rad)


#: Random IK restarts per reach query when ``auto`` searches the plane.
PLANE_IK_RESTARTS = 4


#: Screening poses along the demonstrated motion near the goal closer than this to one
#: already kept (in position and in rotation) are left out [m], [rad].
GOAL_POSE_SPACING_M = 0.05
GOAL_POSE_SPACING_RAD = 0.3


def goal_tool_poses(segmentation: Any, kind: str, object_size_m: Any,
                    plan_table: Mapping[str, Any] | None = None) -> Any:
    """(K, 4, 4) the tool poses, in the goal object's frame, along the demonstration's
    guiding poses attached to the goal (O2), with the plan stage's grasp (``plan_table``:
    ``[stages.plan]``): what ``auto`` base stops of a ceiling must reach besides the seated
    tile (the tilted passage through the grid)."""
    import numpy as np

    from pipeline.config import build_params
    from stages.plan.inputs import grasp_for
    from stages.plan.params import Params as PlanParams

    pp = build_params(PlanParams, plan_table, "[stages.plan]")
    T_obj_tcp = grasp_for(kind, object_size_m, segmentation, pp)
    G = [np.asarray(g.T_obj_G, dtype=float) for g in segmentation.groups if g.object_id == "O2"]
    if not G:
        return np.zeros((0, 4, 4))
    from stages.common import se3

    kept: list[Any] = []
    for T in np.einsum("nij,jk->nik", np.concatenate(G), T_obj_tcp):
        # poses this close to one kept already add little but IK time to the screening
        if all(np.linalg.norm(T[:3, 3] - K[:3, 3]) >= GOAL_POSE_SPACING_M
               or se3.angle_distance(T, K) >= GOAL_POSE_SPACING_RAD for K in kept):
            kept.append(T)
    return np.stack(kept)


def build_from_tables(activity: str, layout_name: str, layout: Mapping[str, Any],
                      base: Mapping[str, Any] | None, params: Params, *,
                      carry_dir_obj: Any = None, margin_rad: float | None = None,
                      finger_m: float | None = None, T_goal_tcp: Any = None,
                      path: Any = None) -> Any:
    """Parse the tables and build the activity's instances (the robot is loaded for ``auto``,
    its reach judged with ``margin_rad``, default :func:`joint_margin_rad` of the defaults,
    at the grasp at each goal and at ``T_goal_tcp``, tool poses in the goal's frame;
    automatic piles leave room for fingers open by ``finger_m``, default the hand's; a
    pile's pick order keeps the carry ``path`` clear of its bricks, :func:`carry_path`)."""
    from stages.instances.base import panda_reach
    from stages.instances.core import build_instances

    spec = parse_layout(layout_name, layout, params)
    base_spec = parse_base(activity, base)
    reach = None
    if base_spec.policy == "auto":
        from stages.common.robot import load_panda

        # the plane grid has ~10x the line's candidates: screen them with fewer random IK
        # restarts (a false "no" only drops a candidate; the feasibility analysis decides)
        restarts = (params.ik_restarts if base_spec.search == "line"
                    else min(params.ik_restarts, PLANE_IK_RESTARTS))
        margin = joint_margin_rad() if margin_rad is None else margin_rad
        reach = panda_reach(load_panda(), margin, restarts)
    base_box = None
    if base_spec.policy == "auto":
        from stages.common.collision import base_link_box

        base_box = base_link_box()
    return build_instances(spec, base_spec, params, reach, carry_dir_obj,
                           finger_open_m=finger_m, T_goal_tcp=T_goal_tcp, base_box=base_box,
                           carry_path=path)


def _assess(acts: Any, seg: Any, spec: Mapping[str, Any], params: Params, io: UnitIO) -> Any:
    """Run the feasibility analysis (:mod:`stages.instances.feasibility`) on ``acts``."""
    from pipeline.config import build_params
    from stages.common.robot import load_panda
    from stages.instances.feasibility import FeasibilityOptions, assess_instances
    from stages.plan.params import Params as PlanParams

    plan_params = build_params(PlanParams, spec.get("plan_params") or {}, "[stages.plan]")
    options = FeasibilityOptions(symmetry=params.symmetry,
                                 prefer_margin_gain_rad=params.symmetry_margin_gain_rad,
                                 support_centre_margin_m=params.support_centre_margin_m)
    gap_h = float(spec["layout"].get("gap_h_m", 0.0))
    layout = parse_layout(spec["layout_name"], spec["layout"], params)
    panda = load_panda()
    if task_kind(acts.kind).in_frame and layout.stack.auto and acts.instances:
        from stages.instances.feasibility import subset_evaluator
        from stages.instances.stations import StationSearch, place_stations

        # the search screens many stations: without pick restarts (8 more plans per refused
        # carry), so it takes a station whose carries plan from the nearest configuration
        screen = dataclasses.replace(plan_params, pick_restarts=0)
        acts = place_stations(acts, layout.stack, StationSearch(), params.overlap_tol_m,
                              subset_evaluator(panda, seg, screen, options))
        for rec in acts.site:
            if rec.get("what") == "station":
                io.log.info("%s: station placed automatically: %s", spec["activity"],
                            rec["label"])
    with io.progress(len(acts.instances), "instances checked") as prog:
        return assess_instances(panda, acts, seg, plan_params, options, gap_h,
                                params.support_min_overlap_m, params.support_tol_m, prog)


class InstancesStage(Stage):
    """Construction layouts -> task instances (O1', O2', base pose) per activity."""

    name = "instances"
    params_cls = Params
    # the feasibility analysis runs the plan stage's planner (stages.plan) on the transferred
    # guiding poses (stages.segment): the code hash follows those imports by itself
    upstream = ("segment",)

    def validate(self, project: Project, params: Params) -> None:
        """Parse every ``[layouts.*]`` table and the selected suite's base tables (unknown or
        mistyped keys fail here, before the runner touches anything)."""
        for name, table in project.config.get("layouts", {}).items():
            parse_layout(name, table, params)
        for act in project.activities:
            parse_base(str(act["name"]), act.get("base"))

    def units(self, project: Project, params: Params) -> list[Unit]:
        layouts = project.config.get("layouts", {})
        plan_table = dict(project.config.get("stages", {}).get("plan", {}))
        margin = joint_margin_rad(plan_table)
        units = []
        for act in project.activities:
            name = str(act["name"])
            spec: dict[str, Any] = {"activity": name, "layout_name": act["layout"],
                                    "layout": dict(layouts.get(act["layout"], {})),
                                    "base": dict(act.get("base", {})),
                                    "joint_margin_rad": margin}
            deps: tuple[str, ...] = ()
            if params.feasibility:
                deps = (f"outputs/segment/{act['recording']}.mcap",)
                spec["plan_params"] = plan_table
            if act.get("perturb"):  # a robustness copy (stages/instances/perturb.py)
                spec["perturb"] = dict(act["perturb"])
            units.append(Unit(
                unit_id=name, deps=deps,
                outs=(f"{OUT_DIR}/{name}.mcap", f"{OUT_DIR}/{name}.rrd"),
                spec=spec, recording_id=name))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        from stages.instances.feasibility import summary_lines
        from stages.instances.io import log_rerun, write_instances_mcap

        spec = unit.spec
        seg = None
        if params.feasibility:
            from stages.segment.io import read_segmentation

            seg = read_segmentation(io.dep(unit.deps[0]))
        layout = parse_layout(spec["layout_name"], spec["layout"], params)
        near = None
        if (seg is not None and task_kind(layout.kind).in_frame
                and spec["base"].get("policy") == "auto"):
            # ceilings: base stops must reach the whole passage through the grid
            near = goal_tool_poses(seg, layout.kind, layout.object_size_m,
                                   spec.get("plan_params"))
        acts = build_from_tables(spec["activity"], spec["layout_name"], spec["layout"],
                                 spec["base"], params,
                                 carry_dir_obj=None if seg is None else carry_direction(seg),
                                 margin_rad=spec["joint_margin_rad"], T_goal_tcp=near,
                                 path=None if seg is None else carry_path(seg))
        for w in acts.warnings:
            io.log.warning("%s: %s", spec["activity"], w)
        for rec in acts.site:
            if not (params.feasibility and rec.get("what") == "station"):  # chosen below
                io.log.info("%s: placed automatically: %s", spec["activity"], rec)
        if spec.get("perturb"):
            from stages.instances.perturb import perturb_instances

            acts = perturb_instances(acts, spec["perturb"])
        for idx, reason in acts.unreachable:
            io.log.warning("instance %d unreachable: %s", idx, reason)
        if params.feasibility:
            acts = _assess(acts, seg, spec, params, io)
            for line in summary_lines(acts):
                (io.log.warning if line.startswith("  ") else io.log.info)(
                    "%s: %s", spec["activity"], line.strip())
        name = spec["activity"]
        write_instances_mcap(io.out(f"{OUT_DIR}/{name}.mcap"), acts,
                             {"layout": spec["layout"], "base": spec["base"]}, io.meta)
        log_rerun(io.out(f"{OUT_DIR}/{name}.rrd"), unit.recording_id, acts)
        return {"kind": acts.kind, "instances": len(acts.instances),
                "unreachable": len(acts.unreachable), "base_stops": len(acts.base_poses),
                **({"infeasible": len(acts.infeasible())} if params.feasibility else {}),
                "static_boxes": len(acts.static_boxes)}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        from pipeline.artifacts import McapReader
        from stages.instances.io import TOPIC_INSTANCES

        if path.suffix != ".mcap":
            return None
        rows = []
        for _t, r in McapReader(path).json(TOPIC_INSTANCES):
            o1, o2 = r["O1_xyz_yaw_deg"], r["O2_xyz_yaw_deg"]
            b = r["T_world_base"]
            rows.append({
                "index": r["index"], "i": r["i"], "j": r["j"], "k": r["k"],
                "O2 x,y,z [m]": ", ".join(f"{v:.3f}" for v in o2[:3]),
                "O2 yaw": f"{o2[3]:.1f}",
                "O1 x,y,z [m]": ", ".join(f"{v:.3f}" for v in o1[:3]),
                "base x,y": f"{b[0][3]:.3f}, {b[1][3]:.3f}",
                "source": r["source"], "unreachable": r["unreachable"] or "",
                "feasible": "" if r.get("feasible") is None else
                ("yes" if r["feasible"] else r.get("infeasible_reason") or "no"),
            })
        return {"instances": rows}
