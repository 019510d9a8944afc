"""Layout + base policy -> :class:`ActivityInstances` (pure: no files, no globals).

:func:`build_instances` generates the goal poses (:mod:`stages.instances.layouts`), checks
the layout before anything is written (bottom faces level, no two objects overlapping, every
brick of course k > 1 resting on one below; tile fit and degenerate values are checked when
the table is parsed), places the robot base (:mod:`stages.instances.base`), assigns each
object its source pose O1' (:mod:`stages.instances.sources`) and collects the static scene:
plinths under raised course-1 bricks (role ``table``), pile pallets, tile-station rails and
the ceiling frame. Errors are ``InputError`` naming the layout and the offending index.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import ceiling, se3
from stages.common.activity import ActivityInstances, Box, TaskInstance
from stages.common.task import task_kind
from stages.instances import base as base_policies
from stages.instances import checks, layouts, sources
from stages.instances.params import CONFIG_FILE, BaseSpec, LayoutSpec, Params

Array = NDArray[np.float64]
#: ``(T_world_O1, T_world_O2) -> (N, 4, 4)``: the object's poses along a transferred carry.
CarryPath = Callable[[Array, Array], Array]


def goals_of(spec: LayoutSpec, warnings: list[str] | None = None) -> layouts.Goals:
    """Goal poses of a parsed layout, in build order (layout warnings go to ``warnings``).

    Raises:
        InputError: the layout's geometry is degenerate (e.g. a polyline corner that is not
            90 degrees, a run too short for one brick).
    """
    l, b, h = spec.object_size_m
    B = spec.start.T
    try:
        if spec.shape == "straight":
            return layouts.straight_wall(B, spec.courses, spec.bricks_per_course,
                                         spec.object_size_m, spec.gap_l_m, spec.gap_h_m,
                                         spec.stretcher_offset_m, spec.rack_back_ends)
        if spec.shape == "arc":
            return layouts.arc_wall(B, spec.courses, spec.bricks_per_course, spec.object_size_m,
                                    spec.radius_m, np.radians(spec.arc_deg), spec.gap_h_m,
                                    spec.stretcher_offset_m, spec.rack_back_ends)
        if spec.shape == "corner":
            return layouts.corner_wall(B, spec.courses, spec.bricks_per_course,
                                       spec.before_corner, spec.object_size_m, spec.gap_l_m,
                                       spec.gap_h_m, 1 if spec.turn == "left" else -1)
        if spec.shape == "polyline":
            return layouts.polyline_wall(np.asarray(spec.vertices_m), spec.z_m, spec.closed,
                                         spec.courses, spec.object_size_m, spec.gap_l_m,
                                         spec.gap_h_m, spec.stretcher_offset_m, warnings)
        return layouts.ceiling_grid(spec.frame, spec.n, spec.m, spec.frame_pose.T,
                                    spec.object_size_m)
    except ValueError as exc:
        raise InputError(CONFIG_FILE, spec.where, str(exc)) from None


def _label(spec: LayoutSpec, ijk: NDArray[np.int64], idx: int) -> str:
    i, j, k = (int(v) for v in ijk[idx])
    return f"{spec.kind} {idx} (i={i}, j={j}, k={k})"


def check_goals(spec: LayoutSpec, goals: layouts.Goals, params: Params) -> None:
    """Level, overlap and support checks of the goal poses.

    Raises:
        InputError: ``[layouts.<name>] brick 12 (i=5, j=1, k=2)``: the problem.
    """
    T = goals.T_world_obj
    n = len(T)
    if n == 0:
        raise InputError(CONFIG_FILE, spec.where, "the layout has no objects")
    size = np.tile(np.asarray(spec.object_size_m, dtype=float), (n, 1))
    bad = checks.non_level(T, params.level_tol_rad)
    if len(bad):
        raise InputError(CONFIG_FILE, f"{spec.where} {_label(spec, goals.ijk, int(bad[0]))}",
                         "its bottom face is not parallel to the ground")
    pairs = checks.find_overlaps(T, size, params.overlap_tol_m)
    if len(pairs):
        a, b = (int(v) for v in pairs[0])
        pen = checks.footprint_penetration(T[[a]], size[[a]], T[[b]], size[[b]])[0]
        raise InputError(CONFIG_FILE, f"{spec.where} {_label(spec, goals.ijk, b)}",
                         f"overlaps {_label(spec, goals.ijk, a)} by {pen:.4f} m "
                         f"({len(pairs)} overlapping pair(s) in all)")
    if task_kind(spec.kind).stacked:
        needs = goals.ijk[:, 2] > 1
        loose = checks.find_unsupported(T, size, needs, spec.gap_h_m,
                                        params.support_min_overlap_m, params.support_tol_m)
        if len(loose):
            raise InputError(CONFIG_FILE, f"{spec.where} {_label(spec, goals.ijk, int(loose[0]))}",
                             f"rests on no brick of the course below (needs a footprint "
                             f"overlap of {params.support_min_overlap_m:g} m; {len(loose)} "
                             f"such brick(s))")


def _tool_targets(spec: LayoutSpec, T_world_O: Array) -> Array:
    from stages.common import grasp

    return np.einsum("nij,jk->nik", T_world_O, grasp.T_obj_tcp(spec.kind, spec.object_size_m))


def auto_pile_spec(spec: LayoutSpec, params: Params, finger_open_m: float | None = None):
    """The layout's pile pattern with the gaps an automatic pile gets
    (:func:`stages.instances.site.pile_gaps`: the open fingers, the site noise
    ``params.pile_noise_*`` and ``params.pile_finger_clear_m``; ``finger_open_m``: the
    hand's opening, None: :data:`stages.common.scene.FINGER_OPEN_M`)."""
    import dataclasses

    from stages.common import grasp
    from stages.common.collision import tool_reach_in_obj
    from stages.instances.site import pile_gaps

    if finger_open_m is None:
        from stages.common.scene import FINGER_OPEN_M

        finger_open_m = FINGER_OPEN_M
    size = spec.object_size_m
    reach = tool_reach_in_obj(grasp.T_obj_tcp(spec.kind, size), finger_open_m, size)
    gl, gb = pile_gaps(size, reach, params.pile_noise_pos_m,
                       float(np.radians(params.pile_noise_yaw_deg)), params.pile_finger_clear_m,
                       (spec.pile.gap_l_m, spec.pile.gap_b_m))
    return dataclasses.replace(spec.pile, gap_l_m=gl, gap_b_m=gb)


def _sources(spec: LayoutSpec, stops: NDArray[np.int64], T_world_stop: Array, params: Params,
             T_goal: Array | None = None, carry_dir_obj: Array | None = None,
             site: list[dict] | None = None, finger_open_m: float | None = None,
             carry_path: CarryPath | None = None
             ) -> tuple[Array, list[str], list[Box], Array, NDArray[np.int64]]:
    """O1' per instance, source labels, the source's static boxes, the distinct source
    objects (for the overlap check: a magazine's coinciding tiles count once) and the base
    stop each travels with (-1: fixed). Automatic piles (:mod:`stages.instances.site`) are
    recorded in ``site``. With ``carry_path`` a pile's picks in each layer are ordered so
    each carry clears the bricks still in it (:func:`sources.clear_pick_slots`)."""
    n = len(stops)
    T_O1 = np.zeros((n, 4, 4))
    labels = [""] * n
    boxes: list[Box] = []
    objects: list[Array] = []
    object_stops: list[int] = []
    src_frame = getattr(spec, task_kind(spec.kind).source).frame
    pile_specs: list = []
    if task_kind(spec.kind).stacked and spec.pile.auto and T_goal is not None:
        import dataclasses

        from stages.instances.site import place_piles

        pl = auto_pile_spec(spec, params, finger_open_m)
        try:
            from stages.common.collision import base_link_box

            T_base_box, base_size = base_link_box()
            placed = place_piles(T_goal, stops, T_world_stop, spec.object_size_m, pl.rows,
                                 pl.cols, pl.gap_l_m, pl.gap_b_m, pl.max_layers,
                                 np.array([0.0, 1.0]) if carry_dir_obj is None
                                 else carry_dir_obj,
                                 base_boxes=[(np.asarray(T, dtype=float) @ T_base_box,
                                              base_size) for T in T_world_stop],
                                 base_clear_m=params.base_clearance_m)
        except ValueError as exc:
            raise InputError(CONFIG_FILE, spec.where + ".pile", str(exc)) from None
        groups = [(p.members, p.T_world_pile) for p in placed]
        pile_specs = [dataclasses.replace(pl, rows=p.rows, cols=p.cols) for p in placed]
        if site is not None:
            for g, p in enumerate(placed):
                T = p.T_world_pile
                site.append({"what": "pile", "id": f"pile{g}", "stop": int(p.stop),
                             "x": round(float(T[0, 3]), 4), "y": round(float(T[1, 3]), 4),
                             "yaw_deg": round(float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))), 2),
                             "bricks": len(p.members), "rows": p.rows, "cols": p.cols,
                             "layers": int(-(-len(p.members) // (p.rows * p.cols))),
                             "gap_l_m": round(pl.gap_l_m, 4), "gap_b_m": round(pl.gap_b_m, 4),
                             "carry_axis_clear_m": round(p.axis_clear_m, 4), "rule": p.rule})
    elif src_frame == "world":
        groups = [(np.arange(n), getattr(spec, task_kind(spec.kind).source).pose.T)]
    else:
        local = getattr(spec, task_kind(spec.kind).source).pose.T
        groups = [(np.flatnonzero(stops == s), T_world_stop[s] @ local)
                  for s in range(len(T_world_stop)) if np.any(stops == s)]
    # a tile station given in the base frame is mounted on the mobile base: it travels with
    # it, so it is in the scene only while the base stands at its stop (docs/DECISIONS.md)
    carried = task_kind(spec.kind).in_frame and src_frame == "base"
    stop_of_group = [int(stops[idx[0]]) if carried and len(idx) else -1 for idx, _ in groups]
    for g, (idx, T_world_src) in enumerate(groups):
        name = f"{task_kind(spec.kind).source}{g}"
        if task_kind(spec.kind).stacked:
            pile = pile_specs[g] if pile_specs else spec.pile
            slots = None
            if carry_path is not None and T_goal is not None:
                slots = sources.clear_pick_slots(
                    pile, len(idx), spec.object_size_m, T_world_src, T_goal[idx], carry_path,
                    params.pile_carry_clear_m + 2.0 * params.pile_noise_pos_m)
            T_src_obj, lab = sources.pile_poses(pile, len(idx), spec.object_size_m, slots)
            T = np.einsum("ij,njk->nik", T_world_src, T_src_obj)
            boxes += sources.pile_pallet(pile, T_world_src, spec.object_size_m,
                                         f"{name}_pallet", params.plinth_min_height_m)
            objects += list(T)
            object_stops += [-1] * len(T)
        else:
            T_src_obj, lab = sources.station_poses(spec.stack, len(idx))
            T = np.einsum("ij,njk->nik", T_world_src, T_src_obj)
            distinct = T[:1] if spec.stack.mode == "magazine" else T
            for s, T_st in enumerate(distinct):
                boxes += sources.station_rails(spec.stack, T_st, spec.object_size_m,
                                               f"{name}_station{s}", stop_of_group[g])
            objects += list(distinct)
            object_stops += [stop_of_group[g]] * len(distinct)
        T_O1[idx] = T
        for q, i in enumerate(idx.tolist()):
            labels[i] = f"{task_kind(spec.kind).source_label}:{name}:{lab[q]}"
    return (T_O1, labels, boxes, np.asarray(objects).reshape(-1, 4, 4),
            np.asarray(object_stops, dtype=np.int64))


def _plinths(spec: LayoutSpec, goals: layouts.Goals, params: Params) -> list[Box]:
    if not task_kind(spec.kind).stacked:
        return []
    h = spec.object_size_m[2]
    out = []
    for idx in np.flatnonzero(goals.ijk[:, 2] == 1):
        T = goals.T_world_obj[idx]
        height = float(T[2, 3]) - h / 2.0
        if height > params.plinth_min_height_m:
            T_box = T @ se3.trans(0.0, 0.0, -h / 2.0 - height / 2.0)
            out.append(Box(f"table_{idx}", T_box, (spec.object_size_m[0],
                                                   spec.object_size_m[1], height), "table"))
    return out


def _check_scene(spec: LayoutSpec, T_goal: Array, T_src: Array, boxes: list[Box],
                 params: Params, src_stops: NDArray[np.int64] | None = None) -> None:
    """No goal, source object (all piles / stations) or static box may overlap another
    (stations that travel with the base, and their tiles, ``src_stops``, only what stands
    at the same stop)."""
    size = np.asarray(spec.object_size_m, dtype=float)
    names = ([f"goal {i}" for i in range(len(T_goal))] + [f"source object {i}"
                                                           for i in range(len(T_src))]
             + [f"static box {b.id!r}" for b in boxes])
    T = np.concatenate([T_goal, T_src] + [b.T_world_box[None] for b in boxes])
    S = np.concatenate([np.tile(size, (len(T_goal) + len(T_src), 1)),
                        np.asarray([b.size_m for b in boxes], dtype=float).reshape(-1, 3)])
    kind = np.array([0] * len(T_goal) + [1] * len(T_src) + [2] * len(boxes))
    bad = checks.non_level(T, params.level_tol_rad)
    if len(bad):
        raise InputError(CONFIG_FILE, spec.where, f"{names[bad[0]]} is not level")
    pairs = checks.find_overlaps(T, S, params.overlap_tol_m)
    if len(pairs):  # goal-goal pairs were checked (with indices) by check_goals
        pairs = pairs[(kind[pairs[:, 0]] != 0) | (kind[pairs[:, 1]] != 0)]
    stop = np.concatenate([np.full(len(T_goal), -1), np.full(len(T_src), -1) if src_stops is None
                           else np.asarray(src_stops), [b.stop for b in boxes]]).astype(int)
    if len(pairs):  # never at the same time: carried by the base to different stops
        sa, sb = stop[pairs[:, 0]], stop[pairs[:, 1]]
        pairs = pairs[(sa < 0) | (sb < 0) | (sa == sb)]
    if len(pairs):
        a, b = (int(v) for v in pairs[0])
        raise InputError(CONFIG_FILE, spec.where,
                         f"{names[b]} overlaps {names[a]} ({len(pairs)} overlapping pair(s); "
                         "move the pile / stack or the layout)")


def build_instances(
    spec: LayoutSpec,
    base: BaseSpec,
    params: Params,
    reach: base_policies.ReachFn | None = None,
    carry_dir_obj: Array | None = None,
    finger_open_m: float | None = None,
    T_goal_tcp: Array | None = None,
    base_box: tuple[Array, tuple[float, float, float]] | None = None,
    carry_path: CarryPath | None = None,
) -> ActivityInstances:
    """All task instances of an activity, checked.

    Args:
        spec: the parsed layout.
        base: the activity's base policy.
        params: stage parameters.
        reach: reachability function (required for ``base.policy == "auto"``, see
            :func:`stages.instances.base.panda_reach`).
        carry_dir_obj: (2,) the demonstration's carry direction in the pile object's frame
            (automatic piles face it at the wall; default +y, the bundled demonstrations').
        finger_open_m: the plan stage's finger opening (automatic piles leave room for the
            open fingers); None: the plan stage's default.
        T_goal_tcp: (K, 4, 4) tool poses in the goal object's frame that ``auto`` base stops
            must reach with margin besides the grasp at the goal: the demonstration's
            guiding poses attached to the goal (a tile's tilted passage through the grid),
            with the grasp; None: the grasp at the goal only.
        base_box: ``(T_base_box, size_m)``, the robot's base link as a box in the base frame
            (:func:`stages.common.collision.base_link_box`): ``auto`` stops keep it
            ``params.base_clearance_m`` clear of every goal; None: not checked.
        carry_path: ``(T_world_O1, T_world_O2) -> (N, 4, 4)`` the object's poses along the
            demonstration's carry transferred to that pick and goal: a pile's picks in each
            layer are then ordered so each carry keeps clear of the bricks still in it
            (:func:`stages.instances.sources.clear_pick_slots`); None: by slot index.

    Returns:
        The instances in build order with their base poses, sources and the static scene.

    Raises:
        InputError: a layout problem (named layout and index) or ``auto`` without ``reach``.
    """
    from stages.instances.params import layout_in_world

    spec = layout_in_world(spec, base.T_world_base0)
    warnings: list[str] = []
    goals = goals_of(spec, warnings)
    check_goals(spec, goals, params)
    T_O2 = goals.T_world_obj
    assignment = _assign_bases(spec, base, params, T_O2, reach, T_goal_tcp, base_box)
    site: list[dict] = []
    T_O1, labels, src_boxes, src_objects, src_stops = _sources(spec, assignment.stop,
                                                    assignment.base_poses, params, T_O2,
                                                    carry_dir_obj, site, finger_open_m,
                                                    carry_path)
    unreachable = _with_unreachable_picks(spec, base, reach, assignment, T_O1)
    boxes, frame = _static_scene(spec, goals, params, src_boxes)
    auto_stations = task_kind(spec.kind).in_frame and spec.stack.auto
    if not auto_stations:
        _check_scene(spec, T_O2, src_objects, boxes, params, src_stops)
    acts = _activity(spec, goals, T_O1, labels, assignment, boxes, unreachable, frame,
                     warnings, site)
    if auto_stations:
        acts = _place_provisional_stations(acts, spec, params, T_O2, assignment.stop)
    return acts


def _source_frame(spec: LayoutSpec) -> str:
    """Where the layout's source stands: ``"world"``, ``"base"`` or ``"auto"`` (automatic
    piles, placed after the base stops)."""
    if task_kind(spec.kind).stacked and spec.pile.auto:
        return "auto"
    return getattr(spec, task_kind(spec.kind).source).frame


def _base_blocked(spec: LayoutSpec, T_O2: Array, params: Params,
                  base_box: tuple[Array, tuple[float, float, float]] | None
                  ) -> Callable[[Array], str] | None:
    """``T_world_base -> reason``: a base stop whose base link comes closer than
    ``params.base_clearance_m`` to a goal (it would stand in the wall and knock over what
    was placed from another stop); None without ``base_box``."""
    if base_box is None:
        return None
    from stages.common.collision import box_gap

    T_base_box, size = base_box
    reach_m = float(np.linalg.norm(size) + np.linalg.norm(spec.object_size_m)) / 2.0
    reach_m += params.base_clearance_m

    def blocked(T_world_base: Array) -> str:
        T_box = T_world_base @ T_base_box
        near = np.flatnonzero(np.linalg.norm(T_O2[:, :3, 3] - T_box[:3, 3], axis=1) < reach_m)
        for i in near:
            gap = box_gap(T_box, size, T_O2[i], spec.object_size_m)
            if gap < params.base_clearance_m:
                return (f"the base would stand {gap * 1e3:.0f} mm from goal {int(i)} "
                        f"(keeps {params.base_clearance_m * 1e3:.0f} mm)")
        return ""

    return blocked


def _assign_bases(spec: LayoutSpec, base: BaseSpec, params: Params, T_O2: Array,
                  reach: base_policies.ReachFn | None, T_goal_tcp: Array | None,
                  base_box: tuple[Array, tuple[float, float, float]] | None = None
                  ) -> base_policies.BaseAssignment:
    """The base stop of every instance by the activity's base policy (``auto``: every
    instance's grasp at the goal, its pick when the source stands in the world, and the
    demonstrated tool poses near the goal ``T_goal_tcp`` reachable with margin)."""
    n = len(T_O2)
    if base.policy == "fixed":
        return base_policies.fixed_bases(base, n)
    if base.policy == "every_k":
        return base_policies.every_k_bases(base, T_O2)
    if reach is None:
        raise InputError(CONFIG_FILE, spec.where, "base policy 'auto' needs a robot model")
    targets = _tool_targets(spec, T_O2)
    near = (np.zeros((0, 4, 4)) if T_goal_tcp is None
            else np.asarray(T_goal_tcp, dtype=float).reshape(-1, 4, 4))
    if _source_frame(spec) == "world":
        T_O1_world, _, _, _, _ = _sources(spec, np.zeros(n, dtype=np.int64),
                                       base.T_world_base0[None], params)
        picks = _tool_targets(spec, T_O1_world)
        per = [[picks[i], targets[i]] for i in range(n)]
    else:
        per = [[targets[i]] for i in range(n)]
    for i in range(n):  # and the demonstrated motion near the goal
        per[i] += list(np.einsum("ij,njk->nik", T_O2[i], near))
    return base_policies.auto_bases(base, per, reach, T_O2[:, :3, 3],
                                    _base_blocked(spec, T_O2, params, base_box))


def _with_unreachable_picks(spec: LayoutSpec, base: BaseSpec,
                            reach: base_policies.ReachFn | None,
                            assignment: base_policies.BaseAssignment, T_O1: Array
                            ) -> list[tuple[int, str]]:
    """The base policy's unreachable instances plus, for ``auto`` stops whose source was
    placed after them (base frame, automatic piles), those whose pick the stop misses."""
    unreachable = list(assignment.unreachable)
    if reach is not None and base.policy == "auto" and _source_frame(spec) != "world":
        local = _tool_targets(spec, se3.inv(assignment.T_world_base) @ T_O1)
        for i in range(len(T_O1)):
            r = reach(local[i])
            if not r.ok:
                unreachable.append((i, f"the pick at the source: {r.reason}"))
        unreachable.sort()
    return unreachable


def _static_scene(spec: LayoutSpec, goals: layouts.Goals, params: Params, src_boxes: list[Box]
                  ) -> tuple[list[Box], dict | None]:
    """The static boxes (plinths, sources, a ceiling's frame) and the frame record (None
    for walls)."""
    boxes = _plinths(spec, goals, params) + src_boxes
    if not task_kind(spec.kind).in_frame:
        return boxes, None
    boxes += ceiling.frame_boxes(spec.frame, spec.n, spec.m, spec.frame_pose.T)
    return boxes, {**spec.frame.to_dict(), "n": spec.n, "m": spec.m,
                   "T_world_frame": spec.frame_pose.T.tolist()}


def _activity(spec: LayoutSpec, goals: layouts.Goals, T_O1: Array, labels: list[str],
              assignment: base_policies.BaseAssignment, boxes: list[Box],
              unreachable: list[tuple[int, str]], frame: dict | None, warnings: list[str],
              site: list[dict]) -> ActivityInstances:
    """The task instances in build order and the activity around them."""
    size = (float(spec.object_size_m[0]), float(spec.object_size_m[1]),
            float(spec.object_size_m[2]))
    ijk = goals.ijk.tolist()
    O1, O2, bases = list(T_O1), list(goals.T_world_obj), list(assignment.T_world_base)
    instances = [
        TaskInstance(index=n, i=ijk[n][0], j=ijk[n][1], k=ijk[n][2], T_world_O1=O1[n],
                     T_world_O2=O2[n], T_world_base=bases[n], object_size_m=size,
                     source=labels[n])
        for n in range(len(ijk))
    ]
    return ActivityInstances(kind=spec.kind, instances=instances, static_boxes=boxes,
                             unreachable=unreachable, layout=spec.name, frame=frame,
                             base_poses=assignment.base_poses,
                             warnings=[f"{spec.where}: {w}" for w in warnings], site=site)


def _place_provisional_stations(acts: ActivityInstances, spec: LayoutSpec, params: Params,
                                T_O2: Array, stops: NDArray[np.int64]) -> ActivityInstances:
    """Automatic tile stations, provisionally: the first candidate clear of the scene, per
    stop (the feasibility analysis then chooses among the candidates), scene re-checked."""
    from stages.instances.stations import StationSearch, place_stations

    try:
        acts = place_stations(acts, spec.stack, StationSearch(), params.overlap_tol_m, None)
    except ValueError as exc:
        raise InputError(CONFIG_FILE, spec.where + ".stack", str(exc)) from None
    distinct = {np.asarray(i.T_world_O1).round(9).tobytes(): (i.T_world_O1, int(s))
                for i, s in zip(acts.instances, stops, strict=True)}
    src = np.stack([T for T, _ in distinct.values()])
    _check_scene(spec, T_O2, src, acts.static_boxes, params,
                 np.array([s for _, s in distinct.values()], dtype=np.int64))
    return acts
