"""Simulating a whole activity in one world: every placement in build order, then judged.

Inputs are plain (duck-typed) objects so the core does not depend on the plan stage's types:
task instances with ``index, T_world_O1, T_world_O2, T_world_base, object_size_m``; static
boxes with ``id, T_world_box, size_m, role``; one :class:`PlannedMotion` (arrays) per planned
instance and a reason per unplanned one. The world persists across placements: placed bricks
stay where physics leaves them and later bricks are laid on them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import grasp, se3
from stages.common.robot import Q_NEUTRAL
from stages.common.scene import same_base
from stages.common.task import TaskKind, task_kind
from stages.simulate import metrics
from stages.simulate.execute import execute
from stages.simulate.model import ExecutionTrace, ObjectSpec, PlacementResult, StaticBox, WorldSpec
from stages.simulate.params import Params
from stages.simulate.world import SimWorld, deferred_objects

Array = NDArray[np.float64]
#: Height [m] of the vacuum cup between the end of the pad extension rod and the pad face
#: (the rod leans from the tile normal, so its square end stops short of the tile).
PAD_CUP_M = 0.008


@dataclass(frozen=True, eq=False)
class PlannedMotion:
    """The time-parameterized motion of one task instance (from the plan stage).

    Attributes:
        index: task instance index.
        t_s: (N,) times [s] (any origin; the simulation starts it at the current sim time).
        q: (N, 7) joint positions [rad].
        qd: (N, 7) joint velocities [rad/s] or None.
        gripper: ``(t_s, "close" | "open")`` events on the same time axis.
    """

    index: int
    t_s: Array
    q: Array
    qd: Array | None = None
    gripper: tuple[tuple[float, str], ...] = ()


@dataclass(frozen=True, eq=False)
class ActivityRun:
    """Everything a simulated activity produced.

    Attributes:
        kind: ``"brick"`` or ``"tile"``.
        results: one record per task instance, in build order.
        traces: index -> the execution traces of that placement (main, and the support hold
            for tiles).
        object_ids: instance index -> object id.
        object_sizes: object id -> (l, b, h).
        goals: object id -> (4, 4) goal pose.
        static_boxes: the static boxes of the world.
        base_poses: instance index -> (4, 4) robot base pose used.
        sim_time_s: total sim time [s]; wall_time_s: wall-clock time stepping [s].
        stop_poses: the activity's base stops (a static box's ``stop`` indexes them).
    """

    kind: str
    results: list[PlacementResult]
    traces: dict[int, list[ExecutionTrace]]
    object_ids: dict[int, str]
    object_sizes: dict[str, tuple[float, float, float]]
    goals: dict[str, Array]
    static_boxes: tuple[StaticBox, ...]
    base_poses: dict[int, Array] = field(default_factory=dict)
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    stop_poses: tuple[Array, ...] = ()


def object_id(kind: str, index: int) -> str:
    """Id of the object of task instance ``index``, e.g. ``brick_003``."""
    return f"{kind}_{int(index):03d}"


def _static(boxes: Sequence[Any]) -> tuple[StaticBox, ...]:
    return tuple(StaticBox(str(b.id), np.asarray(b.T_world_box, dtype=float),
                           tuple(float(s) for s in b.size_m), str(b.role),  # type: ignore[arg-type]
                           int(getattr(b, "stop", -1)))
                 for b in boxes)


#: Where a box that travels with the base waits while the base is at another stop: this far
#: along the world x, out of every contact [m].
PARKED_OFFSET_M = 1000.0


def _mount(world: Any, statics: Sequence[StaticBox], base_poses: Sequence[Array],
           T_world_base: Array) -> None:
    """Boxes that travel with the base (``stop >= 0``) at their poses while the base is at
    their stop, parked far away otherwise (the station is on the mobile base)."""
    B = np.asarray(T_world_base, dtype=float)
    for b in statics:
        if b.stop < 0:
            continue
        here = b.stop < len(base_poses) and same_base(base_poses[b.stop], B)
        world.move_box(b.id, b.T_world_box if here else
                       se3.trans(PARKED_OFFSET_M, 0.0, 0.0) @ b.T_world_box)


def simulate_activity(
    kind: str,
    instances: Sequence[Any],
    static_boxes: Sequence[Any],
    motions: Mapping[int, PlannedMotion],
    not_planned: Mapping[int, str],
    params: Params,
    on_result: Callable[[PlacementResult], None] | None = None,
    T_tcp_pad: Array | None = None,
    base_poses: Sequence[Array] = (),
) -> ActivityRun:
    """Run every planned placement of an activity in one PyBullet world and judge each.

    Args:
        kind: ``"brick"`` or ``"tile"``.
        instances: task instances in build order (``index, T_world_O1, T_world_O2,
            T_world_base, object_size_m``).
        static_boxes: fixed boxes (``id, T_world_box, size_m, role``).
        motions: instance index -> planned motion.
        not_planned: instance index -> why there is no motion (recorded as not attempted).
        params: simulation parameters.
        on_result: called with each placement record as soon as it is judged (progress,
            logging); it must not touch the world.
        T_tcp_pad: tiles: (4, 4) the vacuum pad face in the tool frame (from the plan's grasp,
            :func:`stages.common.grasp.pad_in_tcp`); None: the default tile grasp's. The pad
            extension rod runs along tool z from the TCP to ``PAD_CUP_M`` short of the pad
            face (the cup).
        base_poses: the activity's base stops; a static box with ``stop >= 0`` travels with
            the base and is in the world only while the base stands at ``base_poses[stop]``.

    Returns:
        The :class:`ActivityRun`.

    Raises:
        ValueError: unknown kind, duplicate indices, or a malformed trajectory.
    """
    tk = task_kind(kind)
    spec, ids, goals = _world_spec(tk, instances, static_boxes, motions, params)
    sizes = {o.id: o.size_m for o in spec.objects}
    results: list[PlacementResult] = []
    traces: dict[int, list[ExecutionTrace]] = {}
    bases: dict[int, Array] = {}
    placed: list[str] = []
    moved_by: dict[str, int] = {}  # waiting object -> the first instance whose placement moved it
    wall = 0.0
    if T_tcp_pad is None:
        T_tcp_pad = grasp.T_tcp_pad()
    T_tcp_pad = np.asarray(T_tcp_pad, dtype=float)
    rod_m = float(T_tcp_pad[2, 3]) - PAD_CUP_M
    with SimWorld(spec, params, with_pad_extension=(tk.hold == "vacuum"),
                  pad_extension_m=rod_m) as world:
        _mount(world, spec.static_boxes, base_poses, world.T_world_base)
        for inst in instances:
            i = int(inst.index)
            if i not in motions:
                reason = not_planned.get(i, "no motion plan for this task instance")
                res = metrics.not_attempted(i, kind, reason, world.time_s)
            else:
                T_base = np.asarray(inst.T_world_base, dtype=float)
                if not same_base(T_base, world.T_world_base):
                    world.set_base(T_base)
                    _mount(world, spec.static_boxes, base_poses, T_base)
                bases[i] = T_base
                w0 = time.perf_counter()
                res, traces[i] = _place(world, tk, i, ids[i], goals[ids[i]], motions[i],
                                        list(placed), params, T_tcp_pad, moved_by.get(ids[i]))
                wall += time.perf_counter() - w0
                for oid, _d in (res.metrics or {}).get("pile_moved", []):
                    moved_by.setdefault(oid, i)
                placed.append(ids[i])
            results.append(res)
            if on_result is not None:
                on_result(res)
        sim_time = world.time_s
    return ActivityRun(kind=kind, results=results, traces=traces, object_ids=ids,
                       object_sizes=sizes, goals=goals, static_boxes=spec.static_boxes,
                       base_poses=bases, sim_time_s=sim_time, wall_time_s=wall,
                       stop_poses=tuple(np.asarray(T, dtype=float) for T in base_poses))


def _world_spec(tk: TaskKind, instances: Sequence[Any], static_boxes: Sequence[Any],
                motions: Mapping[int, PlannedMotion], params: Params
                ) -> tuple[WorldSpec, dict[int, str], dict[str, Array]]:
    """The world to build (objects at their sources, the robot where the first motion
    starts), object id per instance index and goal pose per object id."""
    idx = [int(i.index) for i in instances]
    if len(set(idx)) != len(idx):
        raise ValueError(f"duplicate task instance indices in {idx}")
    mass = tk.of(params, "{}_mass_kg")
    friction = tk.of(params, "{}_friction")
    objects = tuple(
        ObjectSpec(object_id(tk.name, i.index), tk.name, tuple(float(s) for s in i.object_size_m),
                   np.asarray(i.T_world_O1, dtype=float), mass, friction)  # type: ignore[arg-type]
        for i in instances)
    first = next((motions[i] for i in idx if i in motions), None)
    q_init = np.asarray(first.q[0], dtype=float) if first is not None else Q_NEUTRAL.copy()
    T_base0 = (np.asarray(instances[0].T_world_base, dtype=float) if instances
               else np.eye(4))
    statics = _static(static_boxes)
    deferred = deferred_objects(objects)
    if any(b.stop >= 0 for b in statics):
        # stations travel with the base: a tile is in the world from its instance on (the
        # magazine presents it then), never on a station parked at another stop
        deferred = tuple(o.id for o in objects)
    spec = WorldSpec(statics, objects, T_base0, q_init, deferred)
    ids = {int(i.index): object_id(tk.name, i.index) for i in instances}
    goals = {ids[int(i.index)]: np.asarray(i.T_world_O2, dtype=float) for i in instances}
    return spec, ids, goals


def _place(world: SimWorld, tk: TaskKind, i: int, oid: str, T_goal: Array, m: PlannedMotion,
           prev: list[str], params: Params, T_tcp_pad: Array, moved_by: int | None = None
           ) -> tuple[PlacementResult, list[ExecutionTrace]]:
    """One placement: spawn the object, execute its motion, judge it (a wall's neighbours
    disturbed; a tile held under the frame until it must stay by itself). ``moved_by``: the
    instance whose placement first moved this object at its source, if any."""
    world.spawn(oid)
    t_start = world.time_s
    T_start = world.T_world_obj(oid)
    T_prev_before = np.stack([world.T_world_obj(o) for o in prev]) if prev else \
        np.zeros((0, 4, 4))
    done = set(prev)
    waiting = [o for o in world.object_ids() if o != oid and o not in done]
    T_wait_before = [world.T_world_obj(o) for o in waiting]
    trace = execute(world, m.t_s, m.q, m.gripper, qd=m.qd, handled=oid, hold=tk.hold,
                    settle_after_release_s=params.settle_s, T_tcp_pad=T_tcp_pad)
    T_final = world.T_world_obj(oid)
    if tk.stacked:
        T_prev_after = np.stack([world.T_world_obj(o) for o in prev]) if prev else \
            np.zeros((0, 4, 4))
        res = metrics.brick_result(i, oid, T_goal, T_final, trace, prev, T_prev_before,
                                   T_prev_after, params, t_start,
                                   T_world_source=world.source_pose(oid), T_world_start=T_start,
                                   moved_by=moved_by)
        res = metrics.with_source_moves(res, waiting, T_wait_before,
                                        [world.T_world_obj(o) for o in waiting], params)
        out = [trace]
    else:
        q_hold = trace.q_target[-1] if len(trace.q_target) else m.q[-1]
        hold = execute(world, np.array([0.0, params.tile_support_hold_s]),
                       np.stack([q_hold, q_hold]), (), handled=oid, hold=tk.hold,
                       T_tcp_pad=T_tcp_pad)
        T_after = world.T_world_obj(oid)
        res = metrics.tile_result(i, oid, T_goal, T_final, T_after, trace, hold, params,
                                  t_start)
        out = [trace, hold]
    if params.sleep_after_settle and params.enable_sleeping:
        world.sleep_resting()
    return res, out

__all__ = ["ActivityRun", "PlannedMotion", "object_id", "simulate_activity"]
