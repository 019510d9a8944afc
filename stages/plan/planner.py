"""Planning an activity: every task instance from its transferred guiding poses (pure core).

For one instance (all poses brought into the robot base frame, ``T_base_x = inv(T_world_base)
@ T_world_x``, and from object to tool with the grasp, ``T_tcp = T_obj @ T_obj_tcp``):

1. ``transit``: joint-space interpolation from the current configuration to an IK solution of
   the pre-grasp (the grasp backed off by ``approach_distance_m`` along the tool's -z);
2. ``approach``: ScLERP + RMRC from the pre-grasp to the grasp at O1'; the gripper closes;
3. ``guide_i``: ScLERP + RMRC between consecutive transferred guiding poses (the demonstrated
   constant-screw legs; legs shorter than ``min_leg_length_m`` and ``min_leg_angle_rad`` are
   merged away); ``place`` to the goal O2' if the last guiding pose is not there; the gripper
   opens;
4. ``retreat``: ScLERP + RMRC backing off along the tool's -z.

The ScLERP legs use the chosen planner (``sclerp_sew``: Modes 1 and 2; ``sclerp``: Mode 1
only); the free ``transit`` is the same for both. The next instance starts where this one
ended. A failure (IK, joint limit, iteration cap, singular, bad pose, time scaling) is a
:class:`~stages.plan.model.Failure` record; the activity then stops (``failure_policy =
"stop"``, the paper's count) or skips the instance and goes on from where the robot stands
(``"skip"``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.plan.model import (
    ActivityPlan,
    Failure,
    InstancePlan,
    LegPlan,
    TimedTrajectory,
)
from stages.plan.params import PLANNERS, Params
from stages.plan.rmrc import RmrcPlanner, screw_deviation
from stages.plan.timescale import (
    TimeScalingError,
    ToolLimits,
    carry_limits,
    tcp_jacobian,
    time_scale,
)

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class PlanTask:
    """What the planner needs of one task instance (world frame).

    Attributes:
        index: task instance index.
        T_world_base: (4, 4) robot base pose.
        T_world_O1: (4, 4) object pose at pick-up.
        T_world_O2: (4, 4) object goal pose.
        T_world_G: (M, 4, 4) transferred guiding poses of the OBJECT, in order.
    """

    index: int
    T_world_base: Array
    T_world_O1: Array
    T_world_O2: Array
    T_world_G: Array


def make_leg_planner(panda, planner: str, params: Params) -> RmrcPlanner:
    """The ScLERP leg planner for ``planner`` (``sclerp_sew`` or ``sclerp``)."""
    if planner not in PLANNERS:
        raise ValueError(f"planner {planner!r} not in {PLANNERS}")
    rm = dataclasses.replace(params.rmrc, use_sew=(planner == "sclerp_sew"))
    return RmrcPlanner(panda, rm)


def _finite_pose(T: Array) -> bool:
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[..., :3, :3]
    return bool(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(initial=0.0) < 1e-6)


def tool_targets(task: PlanTask, T_obj_tcp: Array, params: Params) -> list[tuple[str, Array]]:
    """The ScLERP leg goals ``(name, T_base_tcp)`` after the pre-grasp, in order.

    The first entry is ``("approach", grasp)``; the pre-grasp itself is returned by
    :func:`pre_grasp`.
    """
    T_base_world = se3.inv(task.T_world_base)
    T_grasp = T_base_world @ task.T_world_O1 @ T_obj_tcp
    out: list[tuple[str, Array]] = [("approach", T_grasp)]
    last = T_grasp
    k = 0
    for T_world_G in np.asarray(task.T_world_G, dtype=float):
        T = T_base_world @ T_world_G @ T_obj_tcp
        if _negligible(last, T, params):
            continue
        k += 1
        out.append((f"guide_{k}", T))
        last = T
    T_place = T_base_world @ task.T_world_O2 @ T_obj_tcp
    if not _negligible(last, T_place, params):
        out.append(("place", T_place))
        last = T_place
    out.append(("retreat", last @ se3.trans(0.0, 0.0, -params.approach_distance_m)))
    return out


def pre_grasp(task: PlanTask, T_obj_tcp: Array, params: Params) -> Array:
    """The pre-grasp tool pose in the base frame (grasp backed off along tool -z)."""
    T_grasp = se3.inv(task.T_world_base) @ task.T_world_O1 @ T_obj_tcp
    return T_grasp @ se3.trans(0.0, 0.0, -params.approach_distance_m)


def ready_pose(kind: str) -> Array:
    """Where an activity starts when ``params.q_start`` is not set: the Panda's usual ready
    pose for bricks (hand down), :data:`~stages.common.robot.Q_TILE_READY` (hand up, under
    the frame) for tiles."""
    from stages.common.robot import Q_NEUTRAL, Q_TILE_READY

    return (Q_TILE_READY if kind == "tile" else Q_NEUTRAL).copy()


def pre_grasp_ik(panda, T_base_tcp: Array, q_start: Array, params: Params):
    """IK of the pre-grasp: from ``q_start`` if that converges, else the best of the restarts.

    The solution nearest the current configuration is the natural one (a short transit); when
    the local attempt fails, ``params.ik_restarts`` seeded random starts are tried and the
    solution with the largest smallest joint margin is taken (a solution the clipped DLS finds
    *at* a joint limit would stop the next ScLERP leg at once).
    """
    tol = dict(pos_tol_m=params.ik_pos_tol_m, rot_tol_rad=params.ik_rot_tol_rad)
    local = panda.ik(T_base_tcp, q_start, restarts=0, **tol)
    if local.ok or params.ik_restarts == 0:
        return local
    rng = np.random.default_rng(0)
    best, best_margin, iterations = local, -np.inf, local.iterations
    for _ in range(int(params.ik_restarts)):
        r = panda.ik(T_base_tcp, rng.uniform(panda.lower, panda.upper), restarts=0, **tol)
        iterations += r.iterations
        if not r.ok:
            if not best.ok and r.pos_err_m + r.rot_err_rad < best.pos_err_m + best.rot_err_rad:
                best = r
            continue
        margin = float(np.min(np.minimum(r.q - panda.lower, panda.upper - r.q)))
        if margin > best_margin:
            best, best_margin = r, margin
    return dataclasses.replace(best, iterations=iterations)


def _negligible(T_a: Array, T_b: Array, params: Params) -> bool:
    return bool(se3.position_distance(T_a, T_b) < params.min_leg_length_m
                and se3.angle_distance(T_a, T_b) < params.min_leg_angle_rad)


def _failure(index: int, leg: str, kind: str, q: Array, T: Array, message: str,
             joints: Sequence[int] = ()) -> Failure:
    return Failure(index, leg, kind, tuple(int(j) for j in joints), np.array(q, dtype=float),
                   np.array(T, dtype=float), message)


def joint_interpolation(q_a: Array, q_b: Array, step_rad: float) -> Array:
    """Straight joint-space path from ``q_a`` to ``q_b`` with steps <= ``step_rad`` (rows).

    Example:
        >>> joint_interpolation(np.zeros(2), np.array([0.1, 0.0]), 0.05)
        array([[0.  , 0.  ],
               [0.05, 0.  ],
               [0.1 , 0.  ]])
    """
    n = max(1, int(np.ceil(np.max(np.abs(q_b - q_a)) / step_rad)))
    return q_a + np.linspace(0.0, 1.0, n + 1)[:, None] * (q_b - q_a)


def plan_instance(
    panda,
    leg_planner: RmrcPlanner,
    task: PlanTask,
    T_obj_tcp: Array,
    q_start: Array,
    params: Params,
) -> InstancePlan:
    """Plan one instance from ``q_start`` (see the module docstring). Never raises on data."""
    q_start = np.asarray(q_start, dtype=float)
    T_start = panda.fk(q_start) if np.all(np.isfinite(q_start)) else np.full((4, 4), np.nan)
    legs: list[LegPlan] = []

    def failed(f: Failure) -> InstancePlan:
        return InstancePlan(task.index, "failed", legs, None, f, np.asarray(task.T_world_base),
                            q_start)

    G = np.asarray(task.T_world_G, dtype=float)
    bad = [name for name, T in (("T_world_base", task.T_world_base), ("T_world_O1",
           task.T_world_O1), ("T_world_O2", task.T_world_O2)) if not _finite_pose(T)]
    if G.ndim != 3 or G.shape[1:] != (4, 4) or (len(G) and not _finite_pose(G)):
        bad.append("T_world_G")
    if bad:
        return failed(_failure(task.index, "setup", "invalid_pose", q_start, T_start,
                               f"non-finite or non-rigid pose(s): {', '.join(bad)}"))

    # 1. transit (joint space) to an IK solution of the pre-grasp
    T_pre = pre_grasp(task, T_obj_tcp, params)
    t0 = time.perf_counter()
    ik = pre_grasp_ik(panda, T_pre, q_start, params)
    if not ik.ok:
        p = T_pre[:3, 3]
        f = _failure(task.index, "transit", "unreachable", q_start, T_start,
                     f"no IK solution for the pre-grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) "
                     f"m in the base frame (best: {ik.pos_err_m:.3g} m, {ik.rot_err_rad:.3g} rad)")
        legs.append(LegPlan("transit", "joint", q_start[None], "unreachable", f, ik.iterations,
                            time.perf_counter() - t0, T_pre))
        return failed(f)
    Q = joint_interpolation(q_start, ik.q, params.free_step_rad)
    legs.append(LegPlan("transit", "joint", Q, "success", None, 0, time.perf_counter() - t0,
                        T_pre, np.ones(len(Q), dtype=np.int8), pos_err_m=ik.pos_err_m,
                        rot_err_chordal=float(2 * np.sin(ik.rot_err_rad / 4))))

    # 2.-4. the ScLERP legs
    q = ik.q
    for name, T_goal in tool_targets(task, T_obj_tcp, params):
        T_leg_start = panda.fk(q)
        r = leg_planner.plan(q, T_goal)
        dev_m, dev_rad = screw_deviation(leg_planner.tool_poses(r.q), T_leg_start, T_goal)
        fail = None
        if not r.ok:
            T_stop = panda.fk(r.q[-1])
            joints = r.limit_joints
            msg = {
                "joint_limit": f"joint(s) {list(joints)} at their limits",
                "joint_limits_mode2": f"joint(s) {list(joints)} at limits; no SEW motion helps"
                + (" (the elbow joint 4 is fixed by the shoulder-wrist distance)"
                   if 4 in joints else ""),
                "iteration_cap": f"{r.iterations} iterations without reaching the goal",
                "singular": "singular Jacobian or undefined SEW angle",
                "bad_input": "non-finite configuration or goal",
            }[r.status]
            kind = "invalid_pose" if r.status == "bad_input" else r.status
            fail = _failure(task.index, name, kind, r.q[-1], T_stop,
                            f"{msg} (left {r.pos_err_m:.3g} m, {r.rot_err_chordal:.3g} chordal)",
                            joints)
        legs.append(LegPlan(name, "sclerp", r.q, r.status if fail is None else fail.kind, fail,
                            r.iterations, r.time_s, np.asarray(T_goal), r.mode, r.episodes,
                            r.pos_err_m, r.rot_err_chordal, dev_m, dev_rad))
        if fail is not None:
            return failed(fail)
        q = r.q[-1]

    # time scaling: rest-to-rest pieces (legs split where Mode 2 starts or ends), dwell holds
    try:
        traj = timed_trajectory(legs, panda, params)
    except TimeScalingError as exc:
        f = _failure(task.index, "time_scaling", "time_scaling", q, panda.fk(q), str(exc))
        return failed(f)
    return InstancePlan(task.index, "success", legs, traj, None, np.asarray(task.T_world_base),
                        q_start)


def _mode_runs(mode: NDArray[np.int8]) -> list[tuple[int, int]]:
    """(first, last) row of each maximal run of equal mode; consecutive runs share a row."""
    if len(mode) <= 1:
        return [(0, max(len(mode) - 1, 0))]
    runs = []
    start = 0
    for k in range(1, len(mode)):
        if mode[k] != mode[k - 1]:
            runs.append((start, k - 1))
            start = k - 1
    runs.append((start, len(mode) - 1))
    return runs


def timed_trajectory(legs: list[LegPlan], panda, params: Params) -> TimedTrajectory:
    """Time-scale the legs of a successful instance, with the gripper events and dwells."""
    vlim = np.asarray(panda.velocity_limit) * params.velocity_scale
    alim = np.asarray(panda.accel_limit) * params.accel_scale
    pieces: list[Array | float] = []
    piece_leg: list[int] = []
    tool: list[ToolLimits | None] = []
    events_after: dict[int, str] = {}
    last_carrying = max(i for i, g in enumerate(legs) if g.name.startswith(("guide_", "place"))
                        or g.name == "approach")
    first_carrying = next((i + 1 for i, g in enumerate(legs) if g.name == "approach"), 0)
    carry, place = carry_limits(params)
    for i, leg in enumerate(legs):
        mode = leg.mode if len(leg.mode) == len(leg.q) else np.ones(len(leg.q), dtype=np.int8)
        lim = (place if leg.name == "place" else carry) \
            if first_carrying <= i <= last_carrying else None
        for a, b in _mode_runs(mode):
            pieces.append(leg.q[a:b + 1])
            piece_leg.append(i)
            tool.append(lim)
        for event, due in (("close", leg.name == "approach"), ("open", i == last_carrying)):
            if due:
                events_after[len(pieces) - 1] = event
                pieces.append(float(params.gripper_dwell_s))
                piece_leg.append(-1)
                tool.append(None)
    timed = time_scale(pieces, vlim, alim, sample_dt_s=params.sample_dt_s,
                       gridpoints=params.toppra_gridpoints, tool_limits=tool,
                       tool_jacobian=tcp_jacobian(panda))
    gripper = [(float(timed.piece_end_s[p]), ev) for p, ev in sorted(events_after.items())]
    leg_idx = np.asarray(piece_leg, dtype=np.int64)[timed.piece]
    return TimedTrajectory(timed.t_s, timed.q, timed.qd, timed.qdd, gripper, leg_idx)


def plan_activity(
    panda,
    activity: str,
    planner: str,
    kind: str,
    object_size_m: tuple[float, float, float],
    T_obj_tcp: Array,
    tasks: Sequence[PlanTask],
    params: Params,
    progress=None,
) -> ActivityPlan:
    """Plan every instance in order, continuing from where the previous one ended.

    Args:
        panda: :class:`stages.common.robot.PandaModel`.
        activity: activity name (recorded).
        planner: ``"sclerp_sew"`` or ``"sclerp"``.
        kind: ``"brick"`` or ``"tile"``.
        object_size_m: (l, b, h) [m].
        T_obj_tcp: (4, 4) grasp.
        tasks: the instances, in build order.
        params: stage parameters (``failure_policy`` decides stop / skip).
        progress: optional object with ``advance()``, called once per instance.

    Returns:
        The :class:`ActivityPlan` (after a stop, the remaining instances are ``not_planned``).
    """
    leg_planner = make_leg_planner(panda, planner, params)
    q = np.asarray(params.q_start if params.q_start is not None else ready_pose(kind), dtype=float)
    plans: list[InstancePlan] = []
    stopped = False
    for task in tasks:
        if stopped:
            plans.append(InstancePlan(task.index, "not_planned", [], None, None,
                                      np.asarray(task.T_world_base), q))
        else:
            p = plan_instance(panda, leg_planner, task, T_obj_tcp, q, params)
            plans.append(p)
            if p.status == "success":
                q = p.q_end
            elif params.failure_policy == "stop":
                stopped = True
        if progress is not None:
            progress.advance()
    lx, by, hz = (float(x) for x in object_size_m)
    return ActivityPlan(activity, planner, kind, (lx, by, hz),
                        np.asarray(T_obj_tcp, dtype=float), params.failure_policy, plans)
