"""Repairs of guided motions that would hit what is built: a changed build order at corners.

The one repair made before planning: when the hand holding an object *at its goal pose*
(hand, fingers closed on it, the held object; no arm, so no IK is needed) would touch an
object placed earlier, no path can put it there: on the corner wall (layout 5) the first brick
after the corner has its long face 2 mm from the end of the corner brick, and a finger (15 mm
thick) would have to stand in that joint. Placing the later brick first and the blocking one
after it solves it when (a) neither then touches the other (the blocking brick's fingers are
on its long faces, away from the joint), (b) the moved brick does not rest on any brick it now
comes before (same course or lower), and (c) its source is not under a source it now comes
before (pile layers). The change is recorded per instance (``ActivityPlan.repairs``) and the
simulator builds in the plan's order.

A symmetric grasp (the hand turned 180 degrees about the brick's z) puts the fingers on the
same two faces, and an approach from above along the set-down direction still ends with a
finger in the joint, so neither repairs this case; a leg that collides on the way (not at the
goal) fails with its ``collision`` reason.

The second repair, per instance while planning (:func:`set_down_from_above`): the
transferred set-down is the demonstration's, which ends with a few millimetres of sideways
motion (e.g. +1.2 mm along the brick on layout 5 with demo 1: the demonstrator slid the brick
away from the brick laid before it). When that brings the brick closer than
``setdown_clearance_m`` to a brick of its own course (after the corner repair, the corner
brick goes down beside the turned brick with that motion towards it: 0.8 mm left of the
2 mm joint, and in PyBullet it caught the neighbour and slipped out of the fingers), the
guiding poses less than ``setdown_height_m`` above the goal are replaced by one pose that high
straight above the goal: the brick is aligned above its course and goes straight down along
the set-down direction (world z).

Its counterpart for tiles (:func:`seat_from_above`): the transferred descent into the cell
is the demonstration's, whose last pose above the webs is a few millimetres and a degree or two
off the cell centre (tile demo 1: 3.7 mm and 1.5 degrees), so the tile corrects that on
its way down between the webs (4 mm each side) and in PyBullet touched a web at 150-280 N.
When the full-size tile on the descent comes closer than ``setdown_clearance_m`` to a web, the
guiding poses after the last one from which the tile is above the web tops are replaced by
one pose at that height straight above the goal: the tile is aligned above its cell and goes
straight down.

Its mirror at the pick (:func:`lift_off_vertically`): when the transferred lift-off (the
demonstration's, sideways or turning while the brick is still between its pile neighbours)
would bring the hand closed on the brick, or the brick, into contact with a brick still in
the pile, the brick is first lifted ``setdown_height_m`` straight up (issue 12: the default
arc wall's bricks 15-19 and layout 5's demos 2 and 3 were refused for a finger touching a
pile neighbour at 1-2 % of the first carry leg).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from stages.common.collision import Body, CollisionChecker, held_part, robot_geometry
from stages.common.scene import FINGER_OPEN_M
from stages.common.task import task_kind
from stages.segment.transfer import carried_poses

Array = NDArray[np.float64]


def _clash(task, placed: Sequence, kind: str, size, T_obj_tcp: Array, params
           ) -> tuple[str, int] | None:
    """``(robot body, index of the placed object)`` the hand at ``task``'s goal touches."""
    if not placed:
        return None
    bodies = [Body(f"{kind} {t.index} (placed)", np.asarray(t.T_world_O2), size) for t in placed]
    held = held_part("held", T_obj_tcp, size, params.collision_clearance_m)
    closed = task_kind(kind).closed_finger_m(size, FINGER_OPEN_M)
    chk = CollisionChecker(robot_geometry(), np.eye(4), bodies, [held], closed, ground_z_m=None)
    h = chk.check_tool_at(np.asarray(task.T_world_O2) @ T_obj_tcp)
    if h is None:
        return None
    return h[0], int(h[1].split()[1])


def _may_precede(t, others: Sequence, size) -> bool:
    """``t`` may be built before every task in ``others``: it does not rest on any of their
    goals and its source is not under any of their sources."""
    reach = float(max(size[0], size[1]))
    z2, z1 = float(t.T_world_O2[2, 3]), float(t.T_world_O1[2, 3])
    for o in others:
        d2 = np.linalg.norm(np.asarray(o.T_world_O2)[:2, 3] - np.asarray(t.T_world_O2)[:2, 3])
        if float(o.T_world_O2[2, 3]) < z2 - 1e-3 and d2 < reach:
            return False
        d1 = np.linalg.norm(np.asarray(o.T_world_O1)[:2, 3] - np.asarray(t.T_world_O1)[:2, 3])
        if float(o.T_world_O1[2, 3]) > z1 + 1e-3 and d1 < reach:
            return False
    return True


def reorder_for_clearance(tasks: Sequence, kind: str, size_m, T_obj_tcp: Array, scene, params
                          ) -> tuple[list, dict[int, str]]:
    """The build order with the corner repair (see the module docstring).

    Args:
        tasks: :class:`~stages.plan.planner.PlanTask` in the instances stage's order.
        kind: ``"brick"`` or ``"tile"`` (tiles are returned unchanged).
        size_m: object size (l, b, h) [m].
        T_obj_tcp: (4, 4) the grasp.
        scene: the activity's :class:`~stages.plan.planner.Scene` (unused: only objects
            placed by the activity can block a goal this way).
        params: plan parameters (``collision_clearance_m``).

    Returns:
        ``(tasks in build order, instance index -> repair text)``.
    """
    order = list(tasks)
    repairs: dict[int, str] = {}
    if not task_kind(kind).stacked:
        return order, repairs
    size = tuple(float(x) for x in size_m)
    k = 0
    while k < len(order):
        t = order[k]
        hit = _clash(t, order[:k], kind, size, T_obj_tcp, params)
        if hit is not None and t.index not in repairs:
            body, j = hit
            m = next(i for i, o in enumerate(order[:k]) if o.index == j)
            new = order[:m] + [t] + order[m:k] + order[k + 1:]
            ok = _may_precede(t, order[m:k], size) and all(
                _clash(new[x], new[:x], kind, size, T_obj_tcp, params) is None
                for x in range(m, k + 1))
            if ok:
                repairs[t.index] = (f"built before {kind} {j}: at its goal the {body} would "
                                    f"touch {kind} {j} placed before it")
                repairs.setdefault(j, f"built after {kind} {t.index} (changed order)")
                order = new
        k += 1
    return order, repairs


def setdown_clearance(task, placed: Sequence[tuple[int, Array]], size_m, params
                      ) -> tuple[float, int] | None:
    """Smallest distance [m] from the carried object, while it is less than
    ``setdown_height_m`` above its goal, to a placed object of the same course, and that
    object's index (None when there is none)."""
    import coal

    size = np.asarray(size_m, dtype=float)
    z_goal = float(task.T_world_O2[2, 3])
    near = [(i, np.asarray(T)) for i, T in placed if abs(float(T[2, 3]) - z_goal) < size[2] / 2]
    if not near or len(task.T_world_G) == 0:
        return None
    S = carried_poses(task.T_world_G, task.T_world_O2)
    S = S[(S[:, 2, 3] - z_goal) < params.setdown_height_m]
    box = coal.Box(*size)
    req, best = coal.DistanceRequest(), None
    for i, T in near:
        tf_b = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
        for A in S:
            res = coal.DistanceResult()
            d = coal.distance(box, coal.Transform3s(A[:3, :3].copy(), A[:3, 3].copy()), box,
                              tf_b, req, res)
            if best is None or d < best[0]:
                best = (float(d), int(i))
    return best


def set_down_from_above(task, placed: Sequence[tuple[int, Array]], size_m, params):
    """``(task, repair text)``: the task with its set-down straight from above when the
    demonstrated one comes too close to a neighbour (see the module docstring), else
    ``(task, None)``."""
    import dataclasses

    from stages.common import se3

    c = setdown_clearance(task, placed, size_m, params)
    if c is None or c[0] >= params.setdown_clearance_m:
        return task, None
    G = np.asarray(task.T_world_G, dtype=float)
    O2 = np.asarray(task.T_world_O2, dtype=float)
    keep = [T for T in G if float(T[2, 3] - O2[2, 3]) >= params.setdown_height_m]
    G_new = np.stack(keep + [se3.trans(0.0, 0.0, params.setdown_height_m) @ O2, O2])
    text = (f"set down from {params.setdown_height_m * 1000:.0f} mm straight above its goal: "
            f"the demonstrated set-down came within {c[0] * 1000:.1f} mm of brick {c[1]}")
    return dataclasses.replace(task, T_world_G=G_new), text


def _is_web(body: Body) -> bool:
    """A frame web (a T-bar's vertical part): the static boxes ``frame_* <id>_web``."""
    return body.name.startswith("frame_") and body.name.endswith("_web")


def _top_z(body: Body) -> float:
    """World z of a box's highest point."""
    T = np.asarray(body.T_world_body, dtype=float)
    return float(T[2, 3] + np.abs(T[2, :3]) @ np.asarray(body.size_m, dtype=float) / 2.0)


def seat_clearance(task, static: Sequence[Body], size_m) -> tuple[float, str, int] | None:
    """Smallest distance [m] from the full-size carried tile to a web of the frame on the
    descent (from the last guiding pose with the tile's bottom above every web top to the
    goal), the web's name and that guiding pose's index; None without webs near the goal or
    without such a pose."""
    import coal

    size = np.asarray(size_m, dtype=float)
    O2 = np.asarray(task.T_world_O2, dtype=float)
    G = np.asarray(task.T_world_G, dtype=float)
    reach = float(np.linalg.norm(size[:2])) / 2.0 + 0.05
    webs = [b for b in static if _is_web(b)
            and np.linalg.norm(np.asarray(b.T_world_body)[:2, 3] - O2[:2, 3]) < reach
            + float(np.max(b.size_m)) / 2.0]
    if not webs or len(G) == 0:
        return None
    top = max(_top_z(b) for b in webs)
    above = np.flatnonzero(G[:, 2, 3] - size[2] / 2.0 >= top)
    if not len(above):
        return None
    j = int(above[-1])
    tf_tile = [coal.Transform3s(A[:3, :3].copy(), A[:3, 3].copy())
               for A in carried_poses(G[j:], O2)]
    box = coal.Box(*size)
    req, best = coal.DistanceRequest(), None
    for b in webs:
        T = np.asarray(b.T_world_body, dtype=float)
        tf_b, shape_b = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy()), coal.Box(*b.size_m)
        for tf_a in tf_tile:
            d = coal.distance(box, tf_a, shape_b, tf_b, req, coal.DistanceResult())
            if best is None or d < best[0]:
                best = (float(d), b.name.split()[-1], j)
    return best


def seat_from_above(task, static: Sequence[Body], size_m, params):
    """``(task, repair text)``: the tile's descent into its cell straight from above when the
    demonstrated one comes closer than ``setdown_clearance_m`` to a web (see the module
    docstring), else ``(task, None)``."""
    import dataclasses

    from stages.common import se3

    c = seat_clearance(task, static, size_m)
    if c is None or c[0] >= params.setdown_clearance_m:
        return task, None
    G = np.asarray(task.T_world_G, dtype=float)
    O2 = np.asarray(task.T_world_O2, dtype=float)
    j = c[2]
    h = float(G[j, 2, 3] - O2[2, 3])
    G_new = np.concatenate([G[:j], np.stack([se3.trans(0.0, 0.0, h) @ O2, O2])])
    text = (f"seated from {h * 1000:.0f} mm straight above its cell: the demonstrated descent "
            f"came within {c[0] * 1000:.1f} mm of web {c[1]}")
    return dataclasses.replace(task, T_world_G=G_new), text


def liftoff_hit(task, waiting: Sequence[tuple[int, Array]], size_m, T_obj_tcp: Array, params
                ) -> tuple[str, int] | None:
    """``(robot or held body, index of the source object)`` that the hand, closed on the
    object, touches on the transferred lift-off (the carried path while the object is less
    than ``setdown_height_m`` above its pick pose) among the objects still at their source
    in its layer (a pile's other bricks); None when clear. No arm, no IK: the tool alone at
    the sampled object poses."""
    size = np.asarray(size_m, dtype=float)
    O1 = np.asarray(task.T_world_O1, dtype=float)
    z1 = float(O1[2, 3])
    near = [(i, np.asarray(T)) for i, T in waiting if abs(float(T[2, 3]) - z1) < size[2] / 2]
    if not near or len(task.T_world_G) == 0:
        return None
    S = carried_poses(np.concatenate([O1[None], np.asarray(task.T_world_G, dtype=float)]),
                 task.T_world_O2)
    low = np.flatnonzero(S[:, 2, 3] - z1 >= params.setdown_height_m)
    S = S[: int(low[0]) if len(low) else len(S)]
    bodies = [Body(f"brick {i}", T, tuple(size)) for i, T in near]
    held = held_part("held", T_obj_tcp, size, params.collision_clearance_m)
    chk = CollisionChecker(robot_geometry(), np.eye(4), bodies, [held], float(size[1] / 2.0),
                           ground_z_m=None)
    for A in S:
        h = chk.check_tool_at(A @ T_obj_tcp)
        if h is not None:
            return h[0], int(h[1].split()[1])
    return None


def lift_off_vertically(task, waiting: Sequence[tuple[int, Array]], size_m, T_obj_tcp: Array,
                        params):
    """``(task, repair text)``: the task lifted straight up ``setdown_height_m`` off its pick
    pose first when the demonstrated lift-off would touch a brick still in the pile
    (:func:`liftoff_hit`; the mirror of :func:`set_down_from_above`: the demonstration's
    lift-off moves sideways or turns the brick while it is still between its neighbours),
    else ``(task, None)``. The guiding poses before the first one that high are dropped."""
    import dataclasses

    from stages.common import se3

    hit = liftoff_hit(task, waiting, size_m, T_obj_tcp, params)
    if hit is None:
        return task, None
    G = np.asarray(task.T_world_G, dtype=float)
    O1 = np.asarray(task.T_world_O1, dtype=float)
    high = np.flatnonzero(G[:, 2, 3] - O1[2, 3] >= params.setdown_height_m)
    rest = G[int(high[0]):] if len(high) else G[:0]
    G_new = np.concatenate([np.stack([O1, se3.trans(0.0, 0.0, params.setdown_height_m) @ O1]),
                            rest])
    text = (f"lifted {params.setdown_height_m * 1000:.0f} mm straight up off its source first: "
            f"on the demonstrated lift-off the {hit[0]} touched brick {hit[1]} (at its source)")
    return dataclasses.replace(task, T_world_G=G_new), text


def repair_motion(task, objs, kind: str, size_m, T_obj_tcp: Array, params):
    """``(task, repair text or None)``: the per-instance repairs of the transferred motion
    against what lies around (``objs``, a :class:`stages.common.collision.SceneObjects`):
    bricks set down from above and lifted off vertically, tiles seated from above. The one
    entry point of the planner and the feasibility analysis, so the two see the same motion."""
    if task_kind(kind).stacked:
        task, down = set_down_from_above(task, objs.placed, size_m, params)
        task, lift = lift_off_vertically(task, objs.waiting, size_m, T_obj_tcp, params)
        texts = [t for t in (down, lift) if t is not None]
    else:
        task, seat = seat_from_above(task, objs.static, size_m, params)
        texts = [seat] if seat is not None else []
    return task, ("; ".join(texts) if texts else None)


__all__ = ["lift_off_vertically", "liftoff_hit", "reorder_for_clearance", "repair_motion",
           "seat_clearance", "seat_from_above", "set_down_from_above", "setdown_clearance"]
