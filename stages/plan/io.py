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
from typing import TYPE_CHECKING, Any

import numpy as np

from stages.common.scene import ns as _ns
from stages.common.task import task_kind

if TYPE_CHECKING:
    from stages.plan.params import Params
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


#: The plan recording's timeline (one step per planned configuration).
TIMELINE = "plan_step"


def blueprint(planner: str, scene_points_m: Any = None) -> object:
    """The plan view: the 3D scene large on the left; joint margins, SEW angle / mode and the
    events stacked on the right; the ``plan_step`` timeline."""
    import rerun.blueprint as rrb

    from stages.common.scene import scene_view

    root = f"/{planner}/plan"
    return rrb.Blueprint(
        rrb.Horizontal(
            scene_view(f"plan {planner}", scene_points_m, [
                f"/{planner}/**", f"- {root}/margin/**", f"- {root}/sew_psi", f"- {root}/mode"]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="joint margin [rad]", origin=f"{root}/margin"),
                rrb.TimeSeriesView(name="SEW angle [rad] and mode", contents=[
                    f"{root}/sew_psi", f"{root}/mode"]),
                rrb.TextLogView(name="events", origin=f"{root}/events"),
                row_shares=[2, 1, 1]),
            column_shares=[3, 1]),
        rrb.TimePanel(timeline=TIMELINE), collapse_panels=True)


def _log_waiting_sources(rec: Any, entity: str, plan: Any, acts: Any, spans: Any) -> None:
    """The objects still at their sources, at the first step of each planned instance: those
    picked later at the same stop (:func:`stages.common.scene.waiting_at_sources`)."""
    import rerun as rr

    from stages.common import scene

    by_index = {i.index: i for i in acts.instances}
    insts = [by_index[p.index] for p in plan.instances]
    look = task_kind(acts.kind).look
    waiting = scene.waiting_at_sources([p.T_world_base for p in plan.instances], True)
    for (_i, first, _n, _s), rest in zip(spans, waiting, strict=True):
        rec.set_time(TIMELINE, sequence=first)
        if not rest:
            rec.log(entity, rr.Clear(recursive=False))
            continue
        rec.log(entity, scene.rr_boxes(
            np.stack([insts[j].T_world_O1 for j in rest]),
            [insts[j].object_size_m for j in rest], look.source_rgba,
            labels=[f"source {insts[j].index}" for j in rest], solid=True))


def log_rerun(path: str | Path, recording_id: str, plan, acts, panda, params: Params) -> None:
    """Write the plan's ``.rrd`` (see the module docstring).

    The scene (static boxes, goals, sources) and the robot at its first base are logged even
    when nothing was planned; on ``plan_step`` only the current instance's tool path is drawn,
    and the carried object (plus the vacuum pad rod for tiles) rides on the tool. A station
    that travels with the base (``Box.stop``) is drawn on ``<planner>/plan/stations/stop<k>``
    only while the robot stands at its stop, as the planner's scene holds it
    (``Scene.static_at``); when the plan never leaves one stop, with the fixed boxes.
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
        # the robot where it starts, then at the first step of every instance that moves
        T_b0 = (np.asarray(acts.instances[0].T_world_base) if acts.instances else np.eye(4))
        cs = scene.carried_scene(acts.static_boxes, acts.base_poses, [(0, T_b0)] + [
            (first, p.T_world_base)
            for p, (_i, first, n, _s) in zip(plan.instances, spans, strict=True) if n])
        if cs.fixed:
            rec.log(f"{root}/scene", scene.rr_scene_boxes(cs.fixed, scene.ROLE_RGBA),
                    static=True)
        scene.rr_log_carried(rec, f"{root}/stations", cs, scene.ROLE_RGBA,
                             lambda step: rec.set_time(TIMELINE, sequence=step))
        travel = scene.sources_travel(acts.static_boxes)
        for name, Ts, rgba in (("goals", [i.T_world_O2 for i in acts.instances],
                                task_kind(kind).look.goal_rgba),
                               ("sources", [i.T_world_O1 for i in acts.instances],
                                task_kind(kind).look.source_rgba)):
            if Ts and not (travel and name == "sources"):
                rec.log(f"{root}/{name}", scene.rr_boxes(
                    np.stack(Ts), [i.object_size_m for i in acts.instances], rgba,
                    labels=[f"{name[:-1]} {i.index}" for i in acts.instances],
                    solid=name == "sources"), static=True)
        if travel:  # a carried station's objects are there only while the base is
            _log_waiting_sources(rec, f"{root}/sources", plan, acts, spans)
        # the robot where it starts, whether or not anything was planned
        rec.set_time(TIMELINE, sequence=0)
        q0 = Q_parts[0][0] if Q_parts else panda.q_neutral
        robot.pose(T_b0, q0, panda.joint_names)
        size = np.asarray(plan.object_size_m, dtype=float)
        # the vacuum tool: a rod from the flange's TCP to the pad
        if task_kind(kind).hold == "vacuum":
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
                T_tcp_obj[None], size[None], task_kind(kind).look.object_rgba, solid=True))
            rec.set_time(TIMELINE, sequence=b)
            rec.log(f"{root}/tcp/carried", rr.Clear(recursive=False))
        for s, level, text in sorted(events, key=lambda e: e[0]):
            rec.set_time(TIMELINE, sequence=s)
            rec.log(f"{root}/events", rr.TextLog(text, level=level))
        rec.reset_time()
