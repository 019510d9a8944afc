"""What the planner takes from the upstream stages' outputs: one task per instance with its
guiding poses, the grasp and the activity's fixed scene.

A core module (no files): the plan stage's shell (:mod:`stages.plan.stage`) and the instances
stage's feasibility analysis (:mod:`stages.instances.feasibility`) both build the planner's
inputs here, so the instances stage depends on the plan stage's core and not on its shell
(which reads the instances stage's outputs).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.task import task_kind
from stages.plan.params import Params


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

    if task_kind(kind).hold != "vacuum":
        return grasp.T_obj_tcp(kind, object_size_m)
    edge = params.tile_trailing_edge
    if edge == "auto":
        demo = transfer(segmentation.groups, segmentation.T_world_objects).T_world_G
        edge = grasp.trailing_edge_of(demo, object_size_m) if len(demo) else "-y"
    return grasp.T_obj_tcp(kind, object_size_m, trailing_edge=edge)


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
            if task_kind(acts.kind).hold == "vacuum" else ())
    return Scene(static, tool, carried, sources_travel=bool(carried))
