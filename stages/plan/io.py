"""Reading and writing plan artifacts: the MCAP (records + foxglove channels) and the CSV.

MCAP topics (log times: activity time, instances back to back, in integer nanoseconds):

* ``/plan/activity`` (one JSON record): planner, kind, grasp, policy, counts.
* ``/plan/instance`` (one JSON record per instance): :meth:`InstancePlan.to_dict` - status,
  failure, every leg (joint path, status, failure record, errors, iterations, time, Mode 2
  episodes) and the timed trajectory (t, q, qd, qdd, gripper events).
* ``/plan/failure`` (one JSON record per failure).
* ``/plan/tf`` (foxglove FrameTransforms ``world -> panda_link0`` and every link of the URDF,
  ``panda_link0 -> panda_link1 -> ... -> panda_hand -> panda_hand_tcp`` and the fingers) and
  ``/plan/joint_states`` (foxglove JointStates), every ``stride``-th trajectory sample.
* The robot for Foxglove (:func:`stages.common.scene.write_robot_description`): the URDF with
  its meshes embedded (attachment ``panda.urdf`` and ``/robot_description``) and the link
  meshes on ``/robot/model`` (a SceneUpdate in the link frames), so the 3D panel draws the
  arm moving with ``/plan/tf``.

The CSV (one row per trajectory sample, instances back to back on one clock) has the columns
``t_s, q1..q7, qd1..qd7, gripper, instance``: ``gripper`` is 1 while closed; a controller
replays it at the sample period (the robot is at rest where instances meet; the base pose of
each instance is in the MCAP).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.common.scene import ns as _ns
from stages.common.task import task_kind
from stages.plan.model import ActivityPlan, InstancePlan

TOPIC_ACTIVITY = "/plan/activity"
TOPIC_INSTANCE = "/plan/instance"
TOPIC_FAILURE = "/plan/failure"
TOPIC_TF = "/plan/tf"
TOPIC_JOINTS = "/plan/joint_states"
CSV_COLUMNS = (
    ["t_s"] + [f"q{i}" for i in range(1, 8)] + [f"qd{i}" for i in range(1, 8)]
    + ["gripper", "instance"]
)


def instance_offsets_s(plan: ActivityPlan) -> list[float]:
    """Start time [s] of each instance on the activity clock (failed ones take no time)."""
    out = []
    t = 0.0
    for p in plan.instances:
        out.append(t)
        if p.trajectory is not None:
            t += p.trajectory.duration_s
    return out


def write_plan_mcap(path: str | Path, plan: ActivityPlan, meta: dict, joint_names,
                    stride: int = 5) -> None:
    """Write the plan MCAP.

    Args:
        path: output path (the temporary path from ``UnitIO.out``).
        plan: the activity plan.
        meta: the ``pipeline`` metadata record (``io.meta``).
        joint_names: the 7 arm joint names.
        stride: write every ``stride``-th trajectory sample to the foxglove channels.
    """
    from stages.common import scene
    from stages.common.scene import SceneWriter

    offsets = instance_offsets_s(plan)
    # fingers: open, or closed on the object's width while a brick is held
    closed = min(0.04, max(0.0, task_kind(plan.kind).closed_finger_m(plan.object_size_m, 0.04)))
    with SceneWriter(path, meta=meta) as w:
        w.json(TOPIC_ACTIVITY, plan.header_dict(), 0, "plan.Activity")
        scene.write_robot_description(w)
        for p, t0 in zip(plan.instances, offsets, strict=True):
            rec = p.to_dict()
            for leg in rec["legs"]:  # wall-clock time: a measurement, kept out of the bytes
                leg.pop("time_s", None)
                leg.pop("check_time_s", None)
            w.json(TOPIC_INSTANCE, rec, _ns(t0), "plan.Instance")
            if p.failure is not None:
                w.json(TOPIC_FAILURE, p.failure.to_dict(), _ns(t0), "plan.Failure")
            tr = p.trajectory
            if tr is None:
                continue
            idx = np.unique(np.r_[np.arange(0, len(tr.t_s), stride), len(tr.t_s) - 1])
            tn = [_ns(t0 + float(tr.t_s[k])) for k in idx]
            fingers = np.where(tr.gripper_state()[idx, None] > 0, closed, 0.04)
            tfs = scene.robot_tf_messages(tn, np.c_[tr.q[idx], fingers, fingers],
                                          p.T_world_base)
            for k, t, msg in zip(idx, tn, tfs, strict=True):
                w.message(TOPIC_TF, "FrameTransformsChannel", msg, t)
                w.joint_states(TOPIC_JOINTS, t, list(joint_names), tr.q[k].tolist())


def write_timing(path: str | Path, plan: ActivityPlan) -> None:
    """Planning wall-clock times (a leaf file, never a cache input; see docs/DECISIONS.md)."""
    import json

    data = {
        "activity": plan.activity, "planner": plan.planner,
        "instance_time_s": {str(p.index): round(sum(g.time_s for g in p.legs), 6)
                            for p in plan.instances},
        "legs": {str(p.index): {g.name: round(g.time_s, 6) for g in p.legs}
                 for p in plan.instances},
        "collision_check_s": {str(p.index): {g.name: round(g.check_time_s, 6)
                                             for g in p.legs if np.isfinite(g.check_time_s)}
                              for p in plan.instances},
        "collision_check_configs": {str(p.index): {g.name: g.check_configs for g in p.legs}
                                    for p in plan.instances},
        "collision_check_total_s": round(sum(
            g.check_time_s for p in plan.instances for g in p.legs
            if np.isfinite(g.check_time_s)), 6),
    }
    Path(path).write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def read_plan(path: str | Path) -> ActivityPlan:
    """The :class:`ActivityPlan` stored in a plan MCAP.

    Raises:
        pipeline.errors.InputError: missing or damaged file, or no plan records in it.
    """
    from pipeline.artifacts import McapReader
    from pipeline.errors import InputError

    r = McapReader(path)
    head = r.one_json(TOPIC_ACTIVITY)
    recs = r.json(TOPIC_INSTANCE)
    try:
        instances = [InstancePlan.from_dict(d) for _t, d in recs]
        plan = ActivityPlan(
            head["activity"], head["planner"], head["kind"],
            _size3(head["object_size_m"]),
            np.asarray(head["T_obj_tcp"], dtype=float), head["failure_policy"], instances,
            {int(k): str(v) for k, v in head.get("repairs", {}).items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, TOPIC_INSTANCE, f"malformed plan record: {exc}") from None
    if len(instances) != int(head["n_instances"]):
        raise InputError(path, TOPIC_INSTANCE,
                         f"{len(instances)} instance records, header says {head['n_instances']}")
    return plan


def _size3(v) -> tuple[float, float, float]:
    x, y, z = (float(a) for a in v)
    return (x, y, z)


def csv_table(plan: ActivityPlan) -> np.ndarray:
    """(K, 17) rows ``t_s, q1..q7, qd1..qd7, gripper, instance`` of the whole activity."""
    rows: list[np.ndarray] = []
    t_off = 0.0
    for p in plan.instances:
        tr = p.trajectory
        if tr is None:
            continue
        first = 1 if rows else 0  # instances meet at rest: drop the repeated sample
        g = tr.gripper_state()
        rows.append(np.c_[t_off + tr.t_s[first:], tr.q[first:], tr.qd[first:], g[first:],
                          np.full(len(tr.t_s) - first, p.index)])
        t_off += tr.duration_s
    return np.concatenate(rows) if rows else np.zeros((0, len(CSV_COLUMNS)))


def write_csv(path: str | Path, plan: ActivityPlan) -> int:
    """Write :func:`csv_table` with a header; returns the number of rows."""
    table = csv_table(plan)
    fmt = ["%.4f"] + ["%.9f"] * 14 + ["%d", "%d"]
    np.savetxt(path, table, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt=fmt)
    return len(table)
