"""Artifacts of the simulate stage: the MCAP (read by report) and the Rerun ``.rrd``.

MCAP topics (log time = sim time in integer nanoseconds):

* ``/placement_results`` - one JSON record per task instance (:class:`PlacementResult`
  fields), logged at the placement's end; :func:`read_results` reads them back.
* ``/sim/placements`` - one JSON message per placement with its arrays: sample times, joint
  states (7 arm + 2 fingers), commanded joints, and the poses of the objects that moved.
* ``/sim/contacts`` - one JSON message per placement: its contact episodes.
* ``/sim/joint_states`` - ``foxglove.JointStates`` at ``record_hz`` (decimated).
* ``/sim/tf`` - ``foxglove.FrameTransforms`` per recorded sample: ``world -> panda_link0``
  (base), every link of the URDF (``panda_link0 -> ... -> panda_hand_tcp``, fingers) and
  ``world -> <object id>`` for every object that moved since its last message.
* the robot for Foxglove (:func:`stages.common.scene.write_robot_description`): URDF with
  embedded meshes (attachment ``panda.urdf``, ``/robot_description``) and the link meshes on
  ``/robot/model``, so the 3D panel draws the arm moving with ``/sim/tf``.
* ``/scene/objects`` (boxes in their own frames), ``/scene/goals`` (translucent goal ghosts),
  ``/scene/static`` (frame, pile supports): ``foxglove.SceneUpdate`` at t = 0; a tile
  station that travels with the base (``Box.stop``), when the run visits several stops, is
  added when the base reaches its stop and deleted when it leaves (the simulator parks it).
* metadata ``simulate``: kind, planner, sim / wall time, the physics parameters.

The ``.rrd`` uses the ``sim_time`` timeline and puts everything under ``/<planner>/sim``:
the robot (Rerun's URDF loader, joint transforms per sample), every object's pose, contact
points, goal ghosts, the stations that travel with the base on ``stations/stop<k>`` while
the base is at their stop, and one ``TextLog`` per placement (WARN for a failure, at the
moment it went wrong, so the viewer can jump to it).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from stages.common import se3
from stages.common.panda_assets import ARM_JOINTS, FINGER_JOINTS
from stages.common.scene import ns
from stages.common.task import task_kind
from stages.simulate.activity import ActivityRun
from stages.simulate.model import PlacementResult

TOPIC_RESULTS = "/placement_results"
TOPIC_PLACEMENTS = "/sim/placements"
TOPIC_CONTACTS = "/sim/contacts"
TOPIC_JOINTS = "/sim/joint_states"
TOPIC_TF = "/sim/tf"
TOPIC_OBJECTS = "/scene/objects"
TOPIC_GOALS = "/scene/goals"
TOPIC_STATIC = "/scene/static"
SCHEMA_RESULT = "construction_pipeline.PlacementResult"
SCHEMA_PLACEMENT = "construction_pipeline.SimPlacement"
SCHEMA_CONTACTS = "construction_pipeline.SimContacts"
WORLD_FRAME = "world"
BASE_FRAME = "panda_link0"
TIMELINE = "sim_time"
#: An object is re-published when it moved more than this since its last message [m, rad].
MOVE_EPS_M = 1e-5
MOVE_EPS_RAD = 1e-4
JOINT_NAMES = ARM_JOINTS + FINGER_JOINTS

RESULT_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "index": {"type": "integer"}, "kind": {"type": "string"},
        "object_id": {"type": "string"},
        "status": {"type": "string", "enum": ["success", "failure", "not_attempted"]},
        "reason": {"type": "string"}, "t_start_s": {"type": ["number", "null"]},
        "t_end_s": {"type": ["number", "null"]}, "t_event_s": {"type": ["number", "null"]},
        "metrics": {"type": "object"},
    },
    "required": ["index", "kind", "status", "reason", "metrics"],
}
STATIC_RGBA = (0.6, 0.6, 0.65, 1.0)


def _moved(T_from: np.ndarray, T_to: np.ndarray) -> np.ndarray:
    """Elementwise: ``T_to`` moved more than ``MOVE_EPS_M`` / ``MOVE_EPS_RAD`` from ``T_from``."""
    d = np.linalg.norm(T_to[..., :3, 3] - T_from[..., :3, 3], axis=-1)
    r = np.atleast_1d(se3.angle_distance(T_from, T_to))
    return (d > MOVE_EPS_M) | (r > MOVE_EPS_RAD)


def _moved_mask(T: np.ndarray) -> np.ndarray:
    """(K, n) True where an object moved since the last True sample (first sample True).

    The answer at sample k compares it with the object's last published sample. Where that is
    sample k - 1 (published there), it is the step from k - 1, computed for all samples at
    once; where the object was not published at k - 1 and sample k equals sample k - 1 bit
    for bit, it is the answer at k - 1 (False: same inputs); only the rest (an object creeping
    by less than the thresholds) is compared with its last published sample one by one.
    """
    K, n = T.shape[:2]
    out = np.zeros((K, n), dtype=bool)
    if K == 0:
        return out
    out[0] = True
    if K == 1:
        return out
    step = _moved(T[:-1], T[1:])  # (K - 1, n): against the previous sample
    same = np.all(T[1:] == T[:-1], axis=(-2, -1))  # bit for bit (NaN never equal)
    last = np.zeros(n, dtype=np.int64)  # the sample each object was last published at
    for k in range(1, K):
        prev = out[k - 1]
        m = step[k - 1] & prev
        creep = np.flatnonzero(~prev & ~same[k - 1])
        if len(creep):
            m[creep] = _moved(T[last[creep], creep], T[k, creep])
        out[k] = m
        last[m] = k
    return out


def moved_masks(run: ActivityRun) -> dict[tuple[int, int], np.ndarray]:
    """:func:`_moved_mask` of every trace, by (instance index, part): the MCAP and the
    ``.rrd`` publish the same samples; the stage computes them once for both."""
    return {(index, part): _moved_mask(tr.T_world_objs)
            for index, trs in run.traces.items() for part, tr in enumerate(trs)}


def write_simulate_mcap(path: str | Path, run: ActivityRun, planner: str,
                        meta: Mapping[str, Any], params: Mapping[str, Any],
                        T_world_base0: Any = None,
                        masks: Mapping[tuple[int, int], np.ndarray] | None = None) -> None:
    """Write the simulate MCAP (see the module docstring for the topics).

    Args:
        path: output path (the temporary path from ``UnitIO.out``).
        run: the simulated activity.
        planner: planner name (for metadata).
        meta: the runner's ``io.meta``.
        params: the stage parameters as a dict (metadata).
        T_world_base0: where the robot stands before the first placement (the first
            instance's base; None: the first placement's).
        masks: :func:`moved_masks` of ``run`` (None: computed here).
    """
    from stages.common import scene
    from stages.common.scene import SceneWriter

    masks = moved_masks(run) if masks is None else masks
    with SceneWriter(path, meta=meta) as w:
        scene.write_robot_description(w)
        n_ok = sum(r.status == "success" for r in run.results)
        w.metadata("simulate", {
            "kind": run.kind, "planner": planner, "placements": str(len(run.results)),
            "successes": str(n_ok), "sim_time_s": f"{run.sim_time_s:.6f}",
            "params": dict(params),
        })
        # static scene at t = 0; a station on the mobile base only while it stands at its stop
        cs = carried(run, T_world_base0)
        w.boxes(TOPIC_STATIC, 0, WORLD_FRAME, scene.box_records(cs.fixed, STATIC_RGBA))
        scene.write_carried(w, TOPIC_STATIC, WORLD_FRAME, cs, STATIC_RGBA, ns)
        w.boxes(TOPIC_GOALS, 0, WORLD_FRAME, [
            dict(id=f"goal_{oid}", T=run.goals[oid], size_m=run.object_sizes[oid],
                 rgba=task_kind(run.kind).look.goal_rgba) for oid in run.goals])
        for oid in run.goals:  # each box in its object's own frame (moved by /sim/tf)
            w.boxes(TOPIC_OBJECTS, 0, oid, [dict(id=oid, T=np.eye(4),
                                                 size_m=run.object_sizes[oid],
                                                 rgba=task_kind(run.kind).look.object_rgba)])
        for index in sorted(run.traces):
            base = run.base_poses.get(index, np.eye(4))
            for part, tr in enumerate(run.traces[index]):
                moved = masks[(index, part)]
                cols = [c for c in range(len(tr.object_ids)) if moved[1:, c].any()] \
                    if len(tr.t_s) > 1 else []
                w.json(TOPIC_PLACEMENTS, {
                    "index": index, "part": "hold" if part else "main",
                    "t_s": tr.t_s, "q": tr.q, "q_target": tr.q_target,
                    "joint_names": list(JOINT_NAMES), "T_world_base": base,
                    "object_ids": [tr.object_ids[c] for c in cols],
                    "T_world_objs": tr.T_world_objs[:, cols] if cols else [],
                    "grip_events": [[g.t_s, g.action, g.detail] for g in tr.grip_events],
                    "reset_jump_rad": tr.reset_jump_rad, "n_steps": tr.n_steps,
                }, ns(tr.t_s[0]) if len(tr.t_s) else 0, SCHEMA_PLACEMENT)
                w.json(TOPIC_CONTACTS, {
                    "index": index, "part": "hold" if part else "main",
                    "contacts": [c.to_dict() for c in tr.contacts],
                }, ns(tr.t_s[0]) if len(tr.t_s) else 0, SCHEMA_CONTACTS)
                tn = [ns(t) for t in tr.t_s]
                objs = [[(WORLD_FRAME, tr.object_ids[c], tr.T_world_objs[k, c])
                         for c in np.flatnonzero(moved[k])] for k in range(len(tn))]
                tfs = scene.robot_tf_messages(tn, tr.q, base, WORLD_FRAME, extra=objs) \
                    if len(tn) else []
                for k, (t, msg) in enumerate(zip(tn, tfs, strict=True)):
                    w.joint_states(TOPIC_JOINTS, t, JOINT_NAMES, tr.q[k].tolist())
                    w.message(TOPIC_TF, "FrameTransformsChannel", msg, t)
        for r in sorted(run.results, key=lambda r: (_t(r.t_end_s), r.index)):
            w.json(TOPIC_RESULTS, r.to_dict(), ns(_t(r.t_end_s)), SCHEMA_RESULT, RESULT_SCHEMA)


def carried(run: ActivityRun, T_world_base0: Any = None) -> Any:
    """The static boxes by when they stand in the simulated world (``stages.common.scene.
    carried_scene`` on ``sim_time``): the robot starts at ``T_world_base0`` (None: the first
    placement's base) and moves to each placement's base when that placement begins, as
    :func:`stages.simulate.activity.simulate_activity` mounts the stations."""
    from stages.common import scene

    starts = [(float(run.traces[i][0].t_s[0]), run.base_poses[i]) for i in sorted(run.traces)
              if run.traces[i] and len(run.traces[i][0].t_s) and i in run.base_poses]
    if T_world_base0 is None:
        T_world_base0 = starts[0][1] if starts else np.eye(4)
    return scene.carried_scene(run.static_boxes, run.stop_poses,
                               [(0.0, T_world_base0), *starts])


def _t(v: float) -> float:
    return 0.0 if v is None or not np.isfinite(v) else float(v)


def read_results(path: str | Path) -> list[PlacementResult]:
    """The placement records of a simulate MCAP, ordered by task instance index.

    Raises:
        InputError: the file is missing or damaged, or a record is malformed.
    """
    from pipeline.artifacts import McapReader

    out = []
    for k, (_t_ns, rec) in enumerate(McapReader(path).json(TOPIC_RESULTS)):
        try:
            out.append(PlacementResult.from_dict(rec))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"{TOPIC_RESULTS} message {k}",
                             f"malformed placement record ({exc})") from exc
    return sorted(out, key=lambda r: r.index)


# ------------------------------------------------------------------------------ Rerun
def blueprint(planner: str, scene_points_m: Any = None) -> Any:
    """The simulate view: the 3D scene large, the placement events beside it, ``sim_time``."""
    import rerun.blueprint as rrb

    from stages.common.scene import scene_view

    root = f"/{planner}/sim"
    return rrb.Blueprint(
        rrb.Horizontal(
            scene_view(f"simulate {planner}", scene_points_m, [f"/{planner}/**"]),
            rrb.TextLogView(name="placements", origin=f"{root}/events"),
            column_shares=[3, 1]),
        rrb.TimePanel(timeline=TIMELINE), collapse_panels=True)


def _contact_frames(contacts: Any) -> list[tuple[float, list[Any]]]:
    """``(t_s, active episodes)`` at every episode start and end: what is touching when."""
    times = sorted({float(c.t_start_s) for c in contacts} | {float(c.t_end_s) for c in contacts})
    out = []
    for k, t in enumerate(times):
        last = k == len(times) - 1
        active = [c for c in contacts
                  if c.t_start_s <= t and (t < c.t_end_s or (t == c.t_end_s == c.t_start_s
                                                             and not last))]
        out.append((t, active))
    return out


def log_rerun(path: str | Path, recording_id: str, planner: str, run: ActivityRun,
              T_world_base0: Any = None,
              masks: Mapping[tuple[int, int], np.ndarray] | None = None) -> None:
    """Write the ``.rrd`` of a simulated activity (see the module docstring).

    Args:
        T_world_base0: where the robot stands before the first placement (the first
            instance's base); the robot is drawn there even when no placement ran.
        masks: :func:`moved_masks` of ``run`` (None: computed here).
    """
    import rerun as rr

    from pipeline.artifacts import open_rrd
    from stages.common import scene
    from stages.common.robot import Q_NEUTRAL

    root = f"/{planner}/sim"
    # the camera frames the goals and the arm's reach above each base
    bases = [*run.base_poses.values(), *([] if T_world_base0 is None else [T_world_base0])]
    pts = [np.asarray(T)[:3, 3] for T in run.goals.values()]
    pts += [np.asarray(T)[:3, 3] + dz for T in bases for dz in (0.0, np.array([0, 0, 0.9]))]
    look = task_kind(run.kind).look
    masks = moved_masks(run) if masks is None else masks
    with open_rrd(path, recording_id, blueprint=blueprint(planner, pts or None)) as rec:
        rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        robot = scene.RerunRobot(rec, planner, "sim")
        cs = carried(run, T_world_base0)
        if cs.fixed:
            rec.log(f"{root}/static", scene.rr_scene_boxes(cs.fixed, STATIC_RGBA),
                    static=True)
        scene.rr_log_carried(rec, f"{root}/stations", cs, STATIC_RGBA,
                             lambda t: rec.set_time(TIMELINE, duration=t))
        if run.goals:
            ids = list(run.goals)
            rec.log(f"{root}/goals", scene.rr_boxes(
                np.stack([run.goals[o] for o in ids]), [run.object_sizes[o] for o in ids],
                look.goal_rgba, labels=[f"goal {o}" for o in ids]), static=True)
        for oid, size in run.object_sizes.items():
            rec.log(f"{root}/objects/{oid}", scene.rr_boxes(
                np.eye(4)[None], [size], look.object_rgba, labels=[oid], solid=True),
                static=True)
        rec.set_time(TIMELINE, duration=0.0)
        if T_world_base0 is None:
            T_world_base0 = next(iter(run.base_poses.values()), np.eye(4))
        robot.pose(T_world_base0, np.r_[Q_NEUTRAL, 0.0, 0.0], JOINT_NAMES)
        for index in sorted(run.traces):
            base = run.base_poses.get(index, np.eye(4))
            for part, tr in enumerate(run.traces[index]):
                if len(tr.t_s) == 0:
                    continue
                times = rr.TimeColumn(TIMELINE, duration=tr.t_s)
                robot.send([times], base, tr.q, JOINT_NAMES)
                moved = masks[(index, part)]
                for c, oid in enumerate(tr.object_ids):
                    k = np.flatnonzero(moved[:, c])
                    T = tr.T_world_objs[k, c]
                    rec.send_columns(
                        f"{root}/objects/{oid}",
                        indexes=[rr.TimeColumn(TIMELINE, duration=tr.t_s[k])],
                        columns=rr.Transform3D.columns(
                            translation=T[:, :3, 3], quaternion=se3.quat_xyzw_from_R(T[:, :3, :3])))
                # contacts: the points touching now, cleared when the episode ends
                for t, active in _contact_frames(tr.contacts):
                    rec.set_time(TIMELINE, duration=t)
                    if not active:
                        rec.log(f"{root}/contacts", rr.Clear(recursive=False))
                        continue
                    rec.log(f"{root}/contacts", rr.Points3D(
                        [ep.point_world for ep in active], radii=[0.004],
                        colors=[(1.0, 0.2, 0.2)], show_labels=False,
                        labels=[f"{ep.body_a}/{ep.link_a} - {ep.body_b}: "
                                f"{ep.max_force_n:.1f} N, {ep.max_depth_m * 1e3:.2f} mm"
                                for ep in active]))
        for r in run.results:
            t = _t(r.t_event_s) if r.status != "success" else _t(r.t_end_s)
            rec.set_time(TIMELINE, duration=t)
            level = rr.TextLogLevel.INFO if r.status == "success" else rr.TextLogLevel.WARN
            text = f"{planner}: instance {r.index} ({r.object_id or '-'}): {r.status}"
            if r.reason:
                text += f": {r.reason}"
            rec.log(f"{root}/events", rr.TextLog(text, level=level))
