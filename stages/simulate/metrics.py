"""Placement metrics: pure functions of poses, execution traces and parameters.

Brick success (the paper): position error below ``pos_tol_m`` (0.0075 m) and yaw error below
``yaw_tol_rad`` (2 degrees), with no previously placed brick displaced by more than
``disturb_pos_tol_m`` / turned by more than ``disturb_rot_tol_rad``. Slip in the grasp, tilt
and arm contacts with the wall or the pile are reported as numbers.

Tile success (the paper): inserted through the frame without collision and stably supported
on it. A collision is a contact of the tile, the robot or the pad extension with a frame box
whose normal force reaches ``contact_force_threshold_n`` or whose penetration exceeds
``contact_depth_threshold_m``, except the tile's own seating contacts (the tile within
``seat_zone_pos_m`` / ``seat_zone_angle_rad`` of its seat when the contact starts). Stably
supported: after settling the tile is within ``tile_pos_tol_m`` of the seat, level within
``tile_level_tol_rad``, and moves less than ``tile_support_move_tol_m`` during a further
``tile_support_hold_s``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.task import KINDS
from stages.simulate.model import ContactEpisode, ExecutionTrace, PlacementResult
from stages.simulate.params import Params

Array = NDArray[np.float64]

#: Box roles that belong to a ceiling frame.
FRAME_ROLES = ("frame_runner", "frame_tee")
#: Roles that count as "the pile" for arm-contact statistics.
PILE_ROLES = ("pile", "tile_stack")


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi).

    Example:
        >>> round(wrap_angle(3 * math.pi / 2), 6)
        -1.570796
    """
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


def pose_errors(T_world_obj: Array, T_world_goal: Array, yaw_symmetric: bool = False
                ) -> dict[str, float]:
    """Position, yaw, tilt, roll and pitch of an object relative to its goal.

    The relative rotation ``R_goal_obj = R_goal^T R_obj`` is split as ZYX Euler angles (yaw
    about the goal's z, then pitch, then roll); ``tilt`` is the angle between the two z axes.
    With ``yaw_symmetric`` (a box turned 180 degrees about z occupies the same space) the
    yaw is taken modulo pi.

    Args:
        T_world_obj: (4, 4) measured pose.
        T_world_goal: (4, 4) goal pose.
        yaw_symmetric: fold the yaw into [-pi/2, pi/2).

    Returns:
        ``pos_err_m``, ``yaw_err_rad`` (absolute), ``tilt_rad``, ``roll_rad``, ``pitch_rad``.

    Example:
        >>> e = pose_errors(se3.trans(0.003, 0.004, 0.0) @ se3.rot_z(0.1), np.eye(4))
        >>> round(e["pos_err_m"], 6), round(e["yaw_err_rad"], 6), round(e["tilt_rad"], 6)
        (0.005, 0.1, 0.0)
    """
    T_world_obj = np.asarray(T_world_obj, dtype=float)
    T_world_goal = np.asarray(T_world_goal, dtype=float)
    R = T_world_goal[:3, :3].T @ T_world_obj[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    if yaw_symmetric:
        yaw = (yaw + math.pi / 2.0) % math.pi - math.pi / 2.0
    pitch = -math.asin(float(np.clip(R[2, 0], -1.0, 1.0)))
    roll = math.atan2(R[2, 1], R[2, 2])
    tilt = math.acos(float(np.clip(R[2, 2], -1.0, 1.0)))
    return {
        "pos_err_m": float(np.linalg.norm(T_world_obj[:3, 3] - T_world_goal[:3, 3])),
        "yaw_err_rad": abs(yaw), "tilt_rad": tilt, "roll_rad": roll, "pitch_rad": pitch,
    }


def grasp_slip(trace: ExecutionTrace) -> tuple[float, float, float]:
    """Largest drift of the held object in the TCP frame from the grasp reference.

    Returns:
        ``(slip_pos_m, slip_rot_rad, t_max_s)``; zeros and NaN when nothing was held.
    """
    held = ~np.isnan(trace.T_tcp_held[:, 0, 0]) if len(trace.t_s) else np.zeros(0, bool)
    if not np.any(held) or np.isnan(trace.T_tcp_ref[0, 0]):
        return 0.0, 0.0, float("nan")
    T = trace.T_tcp_held[held]
    d_pos = np.linalg.norm(T[:, :3, 3] - trace.T_tcp_ref[:3, 3], axis=1)
    d_rot = se3.angle_distance(T, np.broadcast_to(trace.T_tcp_ref, T.shape))
    k = int(np.argmax(d_pos))
    return float(d_pos.max()), float(np.max(d_rot)), float(trace.t_s[held][k])


def _signed_yaw(T_ref: Array, T: Array, symmetric: bool) -> float:
    """Signed yaw [rad] of ``T`` about the z axis of ``T_ref`` (modulo pi if ``symmetric``)."""
    R = np.asarray(T_ref)[:3, :3].T @ np.asarray(T)[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    return (yaw + math.pi / 2.0) % math.pi - math.pi / 2.0 if symmetric else yaw


def yaw_budget(trace: ExecutionTrace, object_id: str, T_world_goal: Array,
               T_world_final: Array, symmetric: bool = True) -> dict[str, float]:
    """Split a brick's signed yaw error into where it arose (all about world z, radians).

    * ``yaw_grasp_rad``: the brick turned on the pile while the fingers closed (from the
      first recorded sample to the grasp reference, ``grip_settle_s`` after closing);
    * ``yaw_slip_rad``: it turned in the fingers between the grasp reference and the last
      sample before the release (the slip, expressed about world z);
    * ``yaw_tracking_rad``: the rest of the yaw at the release, i.e. the hand's own yaw
      error against the plan (tracking) plus any yaw of the pile brick against its nominal
      pose (``yaw_at_release - grasp - slip``);
    * ``yaw_release_rad``: it turned between the last held sample and the settled pose
      (the opening fingers dragging it, the drop);
    * ``yaw_at_release_rad``: its signed yaw against the goal at the last held sample.

    The parts add up to the signed final yaw error (small angles about near-vertical axes).
    NaN when nothing was held.

    Example:
        >>> import math
        >>> tr = ExecutionTrace(np.zeros(0), np.zeros((0, 9)), np.zeros((0, 7)), ("b",),
        ...                     np.zeros((0, 1, 4, 4)), np.zeros((0, 4, 4)),
        ...                     np.full((4, 4), np.nan), (), (), math.nan, math.nan, 0.0, 0.0,
        ...                     0.0, 0.0, 0)
        >>> math.isnan(yaw_budget(tr, "b", np.eye(4), np.eye(4))["yaw_slip_rad"])
        True
    """
    keys = ("yaw_grasp_rad", "yaw_slip_rad", "yaw_tracking_rad", "yaw_release_rad",
            "yaw_at_release_rad")
    out = dict.fromkeys(keys, float("nan"))
    held = ~np.isnan(trace.T_tcp_held[:, 0, 0]) if len(trace.t_s) else np.zeros(0, bool)
    if not np.any(held) or np.isnan(trace.T_tcp_ref[0, 0]) or object_id not in trace.object_ids:
        return out
    col = trace.object_ids.index(object_id)
    k_ref = int(np.flatnonzero(held)[0])
    k_rel = int(np.flatnonzero(held)[-1])
    T_obj0 = trace.T_world_objs[0, col]
    T_obj_ref = trace.T_world_objs[k_ref, col]
    T_obj_rel = trace.T_world_objs[k_rel, col]
    # where the brick would be at the release had it not moved in the fingers
    T_world_tcp_rel = T_obj_rel @ se3.inv(trace.T_tcp_held[k_rel])
    T_no_slip = T_world_tcp_rel @ trace.T_tcp_ref
    at_release = _signed_yaw(T_world_goal, T_obj_rel, symmetric)
    final = _signed_yaw(T_world_goal, T_world_final, symmetric)
    grasp_yaw = _signed_yaw(T_obj0, T_obj_ref, symmetric)
    slip = _signed_yaw(T_no_slip, T_obj_rel, symmetric)
    out.update(yaw_grasp_rad=grasp_yaw, yaw_slip_rad=slip,
               yaw_tracking_rad=wrap_angle(at_release - grasp_yaw - slip),
               yaw_release_rad=wrap_angle(final - at_release), yaw_at_release_rad=at_release)
    return out


def first_slip_time(trace: ExecutionTrace, tol_m: float) -> float:
    """First recorded time the held object drifted more than ``tol_m`` from the grasp
    reference (NaN if never)."""
    held = ~np.isnan(trace.T_tcp_held[:, 0, 0]) if len(trace.t_s) else np.zeros(0, bool)
    if not np.any(held) or np.isnan(trace.T_tcp_ref[0, 0]):
        return float("nan")
    d = np.linalg.norm(trace.T_tcp_held[held][:, :3, 3] - trace.T_tcp_ref[:3, 3], axis=1)
    k = np.flatnonzero(d > tol_m)
    return float(trace.t_s[held][k[0]]) if len(k) else float("nan")


def displacements(T_before: Array, T_after: Array) -> tuple[Array, Array]:
    """Per-object position [m] and rotation [rad] change between two (n, 4, 4) snapshots.

    Example:
        >>> d, r = displacements(np.stack([np.eye(4)]), np.stack([se3.trans(0, 0.01, 0)]))
        >>> d.round(4), r.round(4)
        (array([0.01]), array([0.]))
    """
    T_before = np.asarray(T_before, dtype=float).reshape(-1, 4, 4)
    T_after = np.asarray(T_after, dtype=float).reshape(-1, 4, 4)
    if len(T_before) == 0:
        return np.zeros(0), np.zeros(0)
    d = np.linalg.norm(T_after[:, :3, 3] - T_before[:, :3, 3], axis=1)
    r = np.atleast_1d(se3.angle_distance(T_before, T_after))
    return d, r


def _contact_summary(eps: Sequence[ContactEpisode]) -> list[dict[str, Any]]:
    return [e.to_dict() for e in eps]


def brick_result(
    index: int,
    object_id: str,
    T_world_goal: Array,
    T_world_final: Array,
    trace: ExecutionTrace,
    prev_ids: Sequence[str],
    T_prev_before: Array,
    T_prev_after: Array,
    params: Params,
    t_start_s: float,
    T_world_source: Array | None = None,
    T_world_start: Array | None = None,
    moved_by: int | None = None,
) -> PlacementResult:
    """Judge one brick placement.

    Args:
        index: task instance index.
        object_id: the brick's id in the world.
        T_world_goal: (4, 4) goal pose O2.
        T_world_final: (4, 4) measured pose after settling.
        trace: the execution trace of this placement.
        prev_ids: ids of the bricks placed before (the wall so far).
        T_prev_before: (n, 4, 4) their poses when this placement started.
        T_prev_after: (n, 4, 4) their poses when it was measured.
        params: tolerances.
        t_start_s: sim time the placement started.
        T_world_source: (4, 4) the brick's source pose O1 (on the pile), if known.
        T_world_start: (4, 4) where it was when this placement started, if known: how far
            earlier placements moved it on the pile (``source_shift_m`` / ``_rad``).
        moved_by: the instance whose placement first moved it there, if known.

    Returns:
        The :class:`PlacementResult` (``metrics`` holds every number).
    """
    e = pose_errors(T_world_final, T_world_goal, params.brick_yaw_symmetric)
    slip_pos, slip_rot, _t_slip = grasp_slip(trace)
    d_prev, r_prev = displacements(T_prev_before, T_prev_after)
    disturbed = [prev_ids[i] for i in range(len(prev_ids))
                 if d_prev[i] > params.disturb_pos_tol_m or r_prev[i] > params.disturb_rot_tol_rad]
    prev_set = set(prev_ids)
    arm = [c for c in trace.contacts if c.body_a in ("robot", "pad_extension")]
    arm_wall = [c for c in arm if c.body_b in prev_set]
    arm_pile = [c for c in arm if c.role_b in PILE_ROLES or (c.role_b in KINDS
                                                            and c.body_b not in prev_set)]
    shift_m, shift_rad = (displacements(T_world_source, T_world_start)
                          if T_world_source is not None and T_world_start is not None
                          else (np.zeros(1), np.zeros(1)))
    reasons: list[str] = []
    moments: list[float] = []  # when each problem began; the record keeps the earliest
    n_on = int(trace.grip_fingers_on_object)
    if math.isnan(trace.t_grip_ref_s):
        reasons.append("no grasp: the gripper never closed on the brick")
    elif slip_pos > params.grasp_lost_m and 0 <= n_on < 2:
        by = f", first by instance {moved_by}'s placement" if moved_by is not None else ""
        moved = (f" (it had been moved {float(shift_m[0]):.4f} m on the pile before its pick{by})"
                 if float(shift_m[0]) > params.disturb_pos_tol_m else "")
        reasons.append(f"grasp missed: {n_on} of 2 fingers on the brick when the grasp "
                       f"closed{moved}; it slipped {slip_pos:.3f} m")
        moments.append(first_slip_time(trace, params.grasp_lost_m))
    elif slip_pos > params.grasp_lost_m:
        reasons.append(f"grasp lost: the brick slipped {slip_pos:.3f} m in the gripper")
        moments.append(first_slip_time(trace, params.grasp_lost_m))
    if disturbed:
        k = int(np.argmax(d_prev))
        reasons.append(f"knocked the wall: {len(disturbed)} placed brick(s) moved, largest "
                       f"{prev_ids[k]} by {d_prev[k]:.4f} m / {math.degrees(r_prev[k]):.2f} deg")
        hits = [c.t_start_s for c in trace.contacts if c.body_b in disturbed]
        moments.append(min(hits) if hits else trace.t_release_s)
    moments = [m for m in moments if not math.isnan(m)]
    t_event = min(moments) if moments else float("nan")
    if e["pos_err_m"] >= params.pos_tol_m:
        reasons.append(f"position error {e['pos_err_m']:.4f} m >= {params.pos_tol_m} m")
    if e["yaw_err_rad"] >= params.yaw_tol_rad:
        reasons.append(f"yaw error {math.degrees(e['yaw_err_rad']):.2f} deg >= "
                       f"{math.degrees(params.yaw_tol_rad):.2f} deg")
    if reasons and math.isnan(t_event):
        t_event = trace.t_release_s if not math.isnan(trace.t_release_s) else trace.t_end_s
    metrics: dict[str, Any] = {
        **e,
        "yaw_err_deg": math.degrees(e["yaw_err_rad"]),
        "slip_pos_m": slip_pos, "slip_rot_rad": slip_rot,
        "grip_fingers_on_brick": n_on,
        "source_shift_m": float(shift_m[0]), "source_shift_rad": float(shift_rad[0]),
        **yaw_budget(trace, object_id, T_world_goal, T_world_final, params.brick_yaw_symmetric),
        "max_prev_disp_m": float(d_prev.max()) if len(d_prev) else 0.0,
        "max_prev_rot_rad": float(r_prev.max()) if len(r_prev) else 0.0,
        "disturbed_ids": disturbed,
        "n_prev": len(prev_ids),
        "arm_contacts_wall": len(arm_wall), "arm_contacts_pile": len(arm_pile),
        "arm_contacts": _contact_summary(arm_wall + arm_pile),
        "T_world_final": np.asarray(T_world_final).tolist(),
        "T_world_goal": np.asarray(T_world_goal).tolist(),
        "t_release_s": None if math.isnan(trace.t_release_s) else trace.t_release_s,
        "reset_jump_rad": trace.reset_jump_rad,
        "grip_events": [[g.t_s, g.action, g.detail] for g in trace.grip_events],
    }
    return PlacementResult(
        index=int(index), kind="brick", object_id=object_id,
        status="failure" if reasons else "success", reason="; ".join(reasons),
        t_start_s=float(t_start_s), t_end_s=float(trace.t_end_s), t_event_s=t_event,
        metrics=metrics,
    )


def with_source_moves(res: PlacementResult, ids: Sequence[str], T_before: Sequence[Array],
                      T_after: Sequence[Array], params: Params) -> PlacementResult:
    """``res`` with ``pile_moved``: ``[[id, displacement m], ...]`` of the objects still at
    their sources (a pile's other bricks) that this placement moved more than
    ``source_move_tol_m``. Not a failure of this placement; the later pick of such an object
    names it when it misses."""
    d, _r = displacements(np.asarray(T_before).reshape(-1, 4, 4),
                          np.asarray(T_after).reshape(-1, 4, 4))
    moved = [[ids[k], float(d[k])] for k in range(len(ids)) if d[k] > params.source_move_tol_m]
    return dataclasses.replace(res, metrics={**res.metrics, "pile_moved": moved})


def _in_seat_zone(trace: ExecutionTrace, obj_col: int, t_s: float, T_world_seat: Array,
                  params: Params) -> bool:
    """Whether the tile was within the seat zone at the recorded sample nearest ``t_s``."""
    k = int(np.clip(np.searchsorted(trace.t_s, t_s), 0, len(trace.t_s) - 1))
    e = pose_errors(trace.T_world_objs[k, obj_col], T_world_seat, yaw_symmetric=False)
    return e["pos_err_m"] <= params.seat_zone_pos_m and se3.angle_distance(
        trace.T_world_objs[k, obj_col], T_world_seat) <= params.seat_zone_angle_rad


def tile_result(
    index: int,
    object_id: str,
    T_world_seat: Array,
    T_world_settled: Array,
    T_world_after_hold: Array,
    trace: ExecutionTrace,
    hold_trace: ExecutionTrace | None,
    params: Params,
    t_start_s: float,
) -> PlacementResult:
    """Judge one tile installation.

    Args:
        index: task instance index.
        object_id: the tile's id.
        T_world_seat: (4, 4) seat pose O2.
        T_world_settled: (4, 4) tile pose after release and settling.
        T_world_after_hold: (4, 4) tile pose after a further ``tile_support_hold_s``.
        trace: the execution trace of the installation.
        hold_trace: the trace of the support hold (its contacts are reported too), or None.
        params: thresholds.
        t_start_s: sim time the installation started.

    Returns:
        The :class:`PlacementResult`.
    """
    col = trace.object_ids.index(object_id)
    frame_contacts: list[dict[str, Any]] = []
    collisions: list[ContactEpisode] = []
    for c in trace.contacts:
        if c.role_b not in FRAME_ROLES:
            continue
        seating = c.body_a == object_id and bool(_in_seat_zone(trace, col, c.t_start_s,
                                                           T_world_seat, params))
        hit = (not seating) and c.exceeds(params.contact_force_threshold_n,
                                          params.contact_depth_threshold_m)
        frame_contacts.append({**c.to_dict(), "seating": seating, "collision": hit})
        if hit:
            collisions.append(c)
    e = pose_errors(T_world_settled, T_world_seat, yaw_symmetric=False)
    move = float(np.linalg.norm(T_world_after_hold[:3, 3] - T_world_settled[:3, 3]))
    level_after = pose_errors(T_world_after_hold, T_world_seat)["tilt_rad"]
    supported = (e["pos_err_m"] <= params.tile_pos_tol_m
                 and e["tilt_rad"] <= params.tile_level_tol_rad
                 and level_after <= params.tile_level_tol_rad
                 and move <= params.tile_support_move_tol_m)
    vac = [g for g in trace.grip_events if g.action in ("vacuum_break", "vacuum_miss")]
    reasons: list[str] = []
    t_event = float("nan")
    if collisions:
        first = min(collisions, key=lambda c: c.t_start_s)
        reasons.append(f"collision: {len(collisions)} frame contact(s), first {first.body_a}/"
                       f"{first.link_a} with {first.body_b} at {first.t_start_s:.3f} s "
                       f"({first.max_force_n:.1f} N, {first.max_depth_m * 1e3:.1f} mm)")
        t_event = first.t_start_s
    for g in vac:
        reasons.append(f"{g.action} at {g.t_s:.3f} s: {g.detail}")
        if math.isnan(t_event):
            t_event = g.t_s
    if not supported:
        reasons.append(
            f"not stably supported: {e['pos_err_m']:.4f} m from the seat, level "
            f"{math.degrees(e['tilt_rad']):.2f} deg, moved {move:.4f} m in "
            f"{params.tile_support_hold_s:g} s")
        if math.isnan(t_event):
            t_event = trace.t_release_s if not math.isnan(trace.t_release_s) else trace.t_end_s
    hold_contacts = [c.to_dict() for c in hold_trace.contacts] if hold_trace else []
    metrics: dict[str, Any] = {
        **e,
        "level_err_rad": e["tilt_rad"], "level_after_hold_rad": level_after,
        "support_move_m": move, "supported": supported,
        "collided": bool(collisions), "n_collisions": len(collisions),
        "frame_contacts": frame_contacts, "hold_contacts": hold_contacts,
        "T_world_final": np.asarray(T_world_after_hold).tolist(),
        "T_world_goal": np.asarray(T_world_seat).tolist(),
        "t_release_s": None if math.isnan(trace.t_release_s) else trace.t_release_s,
        "reset_jump_rad": trace.reset_jump_rad,
        "grip_events": [[g.t_s, g.action, g.detail] for g in trace.grip_events],
    }
    t_end = hold_trace.t_end_s if hold_trace is not None else trace.t_end_s
    return PlacementResult(
        index=int(index), kind="tile", object_id=object_id,
        status="failure" if reasons else "success", reason="; ".join(reasons),
        t_start_s=float(t_start_s), t_end_s=float(t_end), t_event_s=t_event, metrics=metrics,
    )


def not_attempted(index: int, kind: str, reason: str, t_s: float) -> PlacementResult:
    """Record for a task instance the plan stage (or instances stage) could not plan."""
    return PlacementResult(index=int(index), kind=kind, object_id="", status="not_attempted",
                           reason=reason, t_start_s=t_s, t_end_s=t_s, t_event_s=t_s,
                           metrics={})
