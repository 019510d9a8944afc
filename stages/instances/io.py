"""Artifacts of the instances stage: the MCAP (read back by plan and simulate) and the .rrd.

MCAP topics (log time = instance index in seconds, so Foxglove's timeline steps per object):

* ``/instances`` - one JSON record per instance: index, i, j, k, ``T_world_O1``,
  ``T_world_O2``, ``T_world_base`` (4x4 nested lists), ``object_size_m``, ``source``,
  ``unreachable`` (reason or null) and, for reading at a glance, xyz + yaw of O1', O2'.
* ``/activity_instances`` - one JSON message holding everything
  :func:`stages.common.activity.read_instances` needs (the :class:`ActivityInstances`
  fields, the layout and base tables; record and reader in :mod:`stages.common.activity`).
* ``/scene/goals`` - ``foxglove.SceneUpdate``: the goal bricks / tiles (translucent).
* ``/scene/sources`` - the objects at their sources (pile bricks, tile stations) at t = 0;
  when the sources travel with the base (a carried station), at each instance the objects
  still waiting at the current stop, the others deleted by id.
* ``/scene/static`` - the static boxes (ceiling frame, pallets, rails, plinths) at t = 0; a
  tile station that travels with the base (``Box.stop``) of an activity with several stops
  is added when its stop's first instance begins and deleted when the next stop's does.
* ``/base`` - ``foxglove.PoseInFrame`` of the base at each stop (log time = first instance).

The .rrd shows the same on an ``instance`` timeline that adds one goal object at a time and
takes it off the pile; the base pose moves with it, and a station that travels with the base
is drawn on ``world/instances/stations/stop<k>`` only while its stop is the current one.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stages.common import scene, se3
from stages.common.activity import (
    INSTANCE_SCHEMA,
    SCHEMA_ALL,
    TOPIC_ALL,
    ActivityInstances,
    instance_record,
    to_dict,
)
from stages.common.task import task_kind

TOPIC_INSTANCES = "/instances"
TOPIC_GOALS = "/scene/goals"
TOPIC_SOURCES = "/scene/sources"
TOPIC_STATIC = "/scene/static"
TOPIC_BASE = "/base"
SCHEMA_INSTANCE = "construction_pipeline.TaskInstance"
#: Rerun timeline.
TIMELINE = "instance"
NS_PER_INSTANCE = 1_000_000_000

STATIC_RGBA = {"frame_runner": (0.6, 0.6, 0.65, 1.0), "frame_tee": (0.7, 0.7, 0.75, 1.0),
               "pile": (0.45, 0.35, 0.25, 1.0), "tile_stack": (0.3, 0.3, 0.35, 1.0),
               "table": (0.5, 0.45, 0.4, 1.0), "ground": (0.4, 0.4, 0.4, 1.0)}


def write_instances_mcap(path: Path, acts: ActivityInstances, extra: Mapping[str, Any],
                         meta: Mapping[str, Any] | None) -> None:
    """Write the instances MCAP (topics in the module docstring).

    Args:
        path: destination (the temporary path from ``UnitIO.out``).
        acts: the instances.
        extra: JSON-able context stored in the all-in-one message (layout and base tables).
        meta: the ``pipeline`` metadata record.
    """
    from stages.common.scene import SceneWriter

    reasons = dict(acts.unreachable)
    verdicts = {v.index: v for v in acts.verdicts}
    with SceneWriter(path, meta=meta) as w:
        w.metadata("instances", {"kind": acts.kind, "layout": acts.layout,
                                 "count": str(len(acts.instances)),
                                 "unreachable": str(len(acts.unreachable)),
                                 "infeasible": str(len(acts.infeasible())),
                                 "base_stops": str(len(acts.base_poses))})
        w.json(TOPIC_ALL, {**to_dict(acts), "extra": dict(extra)}, 0, SCHEMA_ALL)
        cs = carried(acts)
        w.boxes(TOPIC_STATIC, 0, "world", scene.box_records(cs.fixed, STATIC_RGBA))
        scene.write_carried(w, TOPIC_STATIC, "world", cs, STATIC_RGBA,
                            lambda index: index * NS_PER_INSTANCE)
        _write_sources(w, acts)
        seen: set[bytes] = set()
        for inst in acts.instances:
            t = inst.index * NS_PER_INSTANCE
            w.json(TOPIC_INSTANCES, instance_record(inst, reasons.get(inst.index),
                                                    verdicts.get(inst.index)), t,
                   SCHEMA_INSTANCE, INSTANCE_SCHEMA)
            key = np.round(np.asarray(inst.T_world_base), 9).tobytes()
            if key not in seen:
                seen.add(key)
                w.pose(TOPIC_BASE, t, "world", inst.T_world_base)
        last = max(len(acts.instances) - 1, 0) * NS_PER_INSTANCE
        w.boxes(TOPIC_GOALS, last, "world", [
            {"id": f"goal_{i.index}", "T": i.T_world_O2, "size_m": i.object_size_m,
             "rgba": task_kind(acts.kind).look.layout_goal_rgba} for i in acts.instances])


def _write_sources(w: Any, acts: ActivityInstances) -> None:
    """``/scene/sources``: every object at its source at t = 0; when the sources travel with
    the base (a carried station), at each instance the objects still waiting at the current
    stop (:func:`stages.common.scene.waiting_at_sources`), the others deleted by id."""
    rgba = task_kind(acts.kind).look.layout_source_rgba

    def rec(i: Any) -> dict[str, Any]:
        return {"id": f"source_{i.index}", "T": i.T_world_O1, "size_m": i.object_size_m,
                "rgba": rgba}
    if not scene.sources_travel(acts.static_boxes):
        w.boxes(TOPIC_SOURCES, 0, "world", [rec(i) for i in acts.instances])
        return
    insts = acts.instances
    shown: list[int] = []
    for k, waiting in enumerate(scene.waiting_at_sources([i.T_world_base for i in insts],
                                                         True)):
        w.boxes(TOPIC_SOURCES, insts[k].index * NS_PER_INSTANCE, "world",
                [rec(insts[j]) for j in waiting if j not in shown],
                [f"source_{insts[j].index}" for j in shown if j not in waiting])
        shown = waiting


def carried(acts: ActivityInstances) -> scene.CarriedScene:
    """The static boxes by when they stand in the instances view: a station that travels
    with the base appears at the first instance of its stop and goes at the next stop's."""
    return scene.carried_scene(acts.static_boxes, acts.base_poses,
                               [(i.index, i.T_world_base) for i in acts.instances])


def _rr_boxes(rr: Any, T: np.ndarray, size: np.ndarray, rgba: tuple[float, ...]) -> Any:
    q = se3.quat_xyzw_from_R(T[:, :3, :3])
    color = [int(round(255 * c)) for c in rgba]
    return rr.Boxes3D(centers=T[:, :3, 3], half_sizes=np.asarray(size) / 2.0,
                      quaternions=[rr.Quaternion(xyzw=v) for v in q], colors=[color],
                      fill_mode="solid")


def log_rerun(path: Path, recording_id: str, acts: ActivityInstances) -> None:
    """Write the .rrd: static scene, goals added one per ``instance`` step, pile, base."""
    import rerun as rr
    import rerun.blueprint as rrb

    from pipeline.artifacts import open_rrd
    from stages.common.scene import scene_view

    n = len(acts.instances)
    look = task_kind(acts.kind).look
    bp = rrb.Blueprint(
        rrb.Horizontal(
            scene_view(f"instances {recording_id}", origin="/world"),
            rrb.TextLogView(name="instances", origin="/world/instances/log"),
            column_shares=[3, 1]),
        rrb.TimePanel(timeline=TIMELINE), collapse_panels=True)
    with open_rrd(path, recording_id, blueprint=bp) as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        cs = carried(acts)
        for role in sorted({b.role for b in cs.fixed}):
            bs = [b for b in cs.fixed if b.role == role]
            rec.log(f"world/instances/static/{role}",
                    _rr_boxes(rr, np.stack([b.T_world_box for b in bs]),
                              np.asarray([b.size_m for b in bs]), STATIC_RGBA.get(role, (.5,) * 4)),
                    static=True)
        if n == 0:
            return
        T_O1 = np.stack([i.T_world_O1 for i in acts.instances])
        T_O2 = np.stack([i.T_world_O2 for i in acts.instances])
        size = np.asarray([i.object_size_m for i in acts.instances])
        reasons = dict(acts.unreachable)
        for idx, v in acts.infeasible().items():
            reasons.setdefault(idx, v.reason)
        bad = acts.infeasible()
        if bad:  # every goal declared infeasible, in red, with its reason as the label
            idx = sorted(bad)
            rec.log("world/instances/infeasible", rr.Boxes3D(
                centers=T_O2[idx, :3, 3], half_sizes=size[idx] / 2.0 + 0.002,
                quaternions=[rr.Quaternion(xyzw=v)
                             for v in se3.quat_xyzw_from_R(T_O2[idx, :3, :3])],
                colors=[(255, 0, 0)], labels=[bad[i].reason for i in idx]), static=True)
        if acts.site:  # what was placed automatically (piles / stacks)
            rec.log("world/instances/site", rr.Points3D(
                [[r.get("x", 0.0), r.get("y", 0.0), r.get("z", 0.0)] for r in acts.site],
                radii=0.03, colors=[(255, 200, 0)],
                labels=[r.get("label") or f"{r.get('id')} (auto): {r.get('bricks')} bricks, "
                        f"{r.get('layers')} layers, carry {r.get('carry_axis_clear_m')} m off "
                        "the base axis" for r in acts.site]), static=True)
        rec.log("world/instances/base_stops", rr.Points3D(
            np.asarray(acts.base_poses)[:, :3, 3], radii=0.02, colors=[(40, 120, 255)],
            labels=[f"stop {s}" for s in range(len(acts.base_poses))], show_labels=False),
            static=True)
        scene.rr_log_carried(rec, "world/instances/stations", cs, STATIC_RGBA,
                             lambda index: rec.set_time(TIMELINE, sequence=index))
        last_base: bytes | None = None
        waiting = scene.waiting_at_sources([i.T_world_base for i in acts.instances],
                                           scene.sources_travel(acts.static_boxes))
        for inst in acts.instances:
            rec.set_time(TIMELINE, sequence=inst.index)
            rgba = look.layout_goal_rgba if inst.index not in reasons else (1.0, 0.0, 0.0, 0.6)
            rec.log(f"world/instances/goals/{inst.index:05d}",
                    _rr_boxes(rr, T_O2[inst.index][None], size[[inst.index]], rgba))
            rest = np.asarray(waiting[inst.index], dtype=int)
            rec.log("world/instances/sources",
                    _rr_boxes(rr, T_O1[rest], size[rest], look.layout_source_rgba))
            key = np.asarray(inst.T_world_base).round(9).tobytes()
            if key != last_base:
                last_base = key
                T_b = np.asarray(inst.T_world_base)
                rec.log("world/instances/base", rr.Transform3D(
                    translation=T_b[:3, 3], quaternion=rr.Quaternion(
                        xyzw=se3.quat_xyzw_from_R(T_b[:3, :3]))))
                rec.log("world/instances/base/axes", rr.Arrows3D(
                    vectors=np.eye(3) * 0.15, colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]))
            rec.log("world/instances/log", rr.TextLog(
                f"instance {inst.index} (i={inst.i}, j={inst.j}, k={inst.k}) from "
                f"{inst.source}" + (f": INFEASIBLE {reasons[inst.index]}"
                                    if inst.index in reasons else ""),
                level=rr.TextLogLevel.ERROR if inst.index in reasons else rr.TextLogLevel.INFO))
