"""Planning an activity: every task instance from its transferred guiding poses (pure core).

For one instance (all poses brought into the robot base frame, ``T_base_x = inv(T_world_base)
@ T_world_x``, and from object to tool with the grasp, ``T_tcp = T_obj @ T_obj_tcp``):

1. ``transit``: joint-space interpolation from the current configuration to an IK solution of
   the pre-grasp (the grasp backed off by ``approach_distance_m`` along the tool's -z): the
   nearest one; when a later leg of ``sclerp_sew`` fails for a reason of the arm, not of the
   tool's path, other solutions are tried (``pick_restarts``, :func:`pre_grasp_alternatives`);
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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.collision import (
    ARM_LINKS,
    BASE_LINK,
    Body,
    CheckStats,
    CollisionChecker,
    Hit,
    Part,
    SceneObjects,
    base_clash,
    held_part,
    robot_geometry,
    same_slot,
)
from stages.common.scene import FINGER_OPEN_M, GROUND_Z_M, same_base
from stages.common.task import task_kind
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
from stages.plan.transit import plan_transit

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


@dataclass(frozen=True, eq=False)
class Scene:
    """The fixed world of an activity, for the collision checks (world frame).

    Attributes:
        static: fixed boxes (frame flanges and webs, stations, supports).
        tool_parts: boxes carried on the tool besides the object (the tile tool's pad rod).
        carried: ``(T_world_base of a stop, box)``: boxes that travel with the base (a tile
            station on the mobile base), in the scene only while the base is at that stop.
        sources_travel: the objects' sources travel with the base too (a carried station's
            magazine): an object waiting for another stop is not in the scene.
    """

    static: tuple[Body, ...] = ()
    tool_parts: tuple[Part, ...] = ()
    carried: tuple[tuple[Array, Body], ...] = ()
    sources_travel: bool = False

    def static_at(self, T_world_base: Array) -> tuple[Body, ...]:
        """The fixed boxes and those carried to the stop ``T_world_base``."""
        if not self.carried:
            return self.static
        return self.static + tuple(b for T, b in self.carried if same_base(T, T_world_base))


#: Robot bodies that may touch the object being picked or just released (open fingers).
FINGERS = ("panda_leftfinger", "panda_rightfinger")


class LegChecks:
    """Collision checkers of one instance: per phase (free, approach, carry, retreat).

    ``free``: gripper open, nothing held, the object to pick at its source; ``approach``: the
    same, the fingers (and tool parts) may touch the object to pick; ``carry``: the object
    held (shrunk by ``collision_clearance_m``), fingers closed on it; ``retreat``: gripper
    open, the object at its goal, the fingers may touch it.
    """

    def __init__(self, task: PlanTask, scene: Scene, objects: SceneObjects, kind: str,
                 T_obj_tcp: Array, params: Params) -> None:
        geo = robot_geometry()
        size = objects.size_m
        bodies = objects.bodies()
        tool = list(scene.tool_parts)
        near_tool = [p.name for p in tool] + list(FINGERS)
        pick = Body(f"{kind} {task.index} (to pick)", np.asarray(task.T_world_O1), size)
        done = Body(f"{kind} {task.index} (just placed)", np.asarray(task.T_world_O2), size)
        held = held_part(f"held {kind} {task.index}", T_obj_tcp, size,
                         params.collision_clearance_m)
        closed = task_kind(kind).closed_finger_m(size, FINGER_OPEN_M)
        kw = dict(ground_z_m=GROUND_Z_M)
        B = task.T_world_base
        self.by_phase = {
            "free": CollisionChecker(geo, B, bodies + [pick], tool, FINGER_OPEN_M,
                                     margin_m=params.transit_margin_m, **kw),
            "approach": CollisionChecker(geo, B, bodies + [pick], tool, FINGER_OPEN_M,
                                         allowed=[(n, pick.name) for n in near_tool], **kw),
            "carry": CollisionChecker(geo, B, bodies, tool + [held], closed, **kw),
            "retreat": CollisionChecker(geo, B, bodies + [done], tool, FINGER_OPEN_M,
                                        allowed=[(n, done.name) for n in near_tool], **kw),
        }
        self.step = (params.collision_step_m, params.collision_step_rad)
        #: the base link against what lies around at this stop (placed objects, waiting
        #: sources, fixed boxes): the motion checks leave it out
        self.base_hit = base_clash(B, bodies + [pick])

    @staticmethod
    def phase_of(leg: str) -> str:
        if leg == "transit":
            return "free"
        return leg if leg in ("approach", "retreat") else "carry"

    def check(self, leg: str, Q: Array) -> Hit | None:
        return self.by_phase[self.phase_of(leg)].check_motion(Q, *self.step)

    def stats(self) -> CheckStats:
        out = CheckStats()
        for c in self.by_phase.values():
            out.add(c.stats)
        return out

    def snapshot(self) -> tuple[int, float]:
        s = self.stats()
        return s.configs, s.seconds

    def since(self, snap: tuple[int, float]) -> tuple[int, float]:
        """Configurations checked and seconds spent since ``snap``."""
        s = self.stats()
        return s.configs - snap[0], s.seconds - snap[1]


def scene_objects(tasks: Sequence[PlanTask], k: int, done: Sequence[bool], kind: str,
                  size_m: tuple[float, float, float], static: Sequence[Body] = (),
                  sources_travel: bool = False) -> SceneObjects:
    """What lies around while ``tasks[k]`` is worked on: the objects of the earlier
    successful instances at their goals, every other object at its source (one per source
    slot, none in the slot being picked from: :func:`stages.common.collision.same_slot`;
    with ``sources_travel`` only those whose source is at the current base stop)."""
    placed = tuple((t.index, np.asarray(t.T_world_O2)) for t, ok in zip(tasks[:k], done[:k],
                                                                          strict=True) if ok)
    here = np.asarray(tasks[k].T_world_O1)
    waiting: list[tuple[int, Array]] = []
    rest = [t for t, ok in zip(tasks[:k], done[:k], strict=True) if not ok] + list(tasks[k + 1:])
    if sources_travel:
        B = np.asarray(tasks[k].T_world_base, dtype=float)
        rest = [t for t in rest if np.max(np.abs(np.asarray(t.T_world_base) - B)) <= 1e-9]
    for t in rest:
        T = np.asarray(t.T_world_O1)
        if same_slot(here, T, size_m) or any(same_slot(w, T, size_m) for _, w in waiting):
            continue
        waiting.append((t.index, T))
    return SceneObjects(tuple(static), placed, tuple(waiting), size_m, kind)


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

    return (Q_TILE_READY if task_kind(kind).in_frame else Q_NEUTRAL).copy()


def _sigma(panda, q: Array) -> float:
    """Smallest singular value of the tool Jacobian at ``q``."""
    return float(np.linalg.svd(panda.jacobian_spatial(q), compute_uv=False)[-1])


def _joint_margin(panda, q: Array) -> float:
    """Smallest distance of ``q`` to a joint limit [rad]."""
    return float(np.min(np.minimum(q - np.asarray(panda.lower), np.asarray(panda.upper) - q)))


def pre_grasp_ik(panda, T_base_tcp: Array, q_start: Array, params: Params):
    """IK of the pre-grasp: from ``q_start`` if that converges to a well-conditioned
    configuration, else the best of the restarts.

    The solution nearest the current configuration is the natural one (a short transit). When
    the local attempt fails, or lands near a singularity (smallest singular value of the tool
    Jacobian below ``params.ik_min_sigma``: the approach leg leaving it would have to be damped
    and would leave its screw), ``params.ik_restarts`` seeded random starts are tried; the
    well-conditioned solutions win over the others, and among them the one with the largest
    smallest joint margin (a solution the clipped DLS finds *at* a joint limit would stop the
    next ScLERP leg at once).
    """
    tol = dict(pos_tol_m=params.ik_pos_tol_m, rot_tol_rad=params.ik_rot_tol_rad)

    local = panda.ik(T_base_tcp, q_start, restarts=0, **tol)
    if params.ik_restarts == 0 or (local.ok and _sigma(panda, local.q) >= params.ik_min_sigma):
        return local
    rng = np.random.default_rng(0)
    best, best_key, iterations = local, (-np.inf, -np.inf), local.iterations
    if local.ok:  # converged but ill-conditioned: a fallback, beaten by any conditioned one
        best_key = (0.0, _joint_margin(panda, local.q))
    for _ in range(int(params.ik_restarts)):
        r = panda.ik(T_base_tcp, rng.uniform(panda.lower, panda.upper), restarts=0, **tol)
        iterations += r.iterations
        if not r.ok:
            if not best.ok and r.pos_err_m + r.rot_err_rad < best.pos_err_m + best.rot_err_rad:
                best = r
            continue
        margin = _joint_margin(panda, r.q)
        key = (1.0 if _sigma(panda, r.q) >= params.ik_min_sigma else 0.0, margin)
        if key > best_key:
            best, best_key = r, key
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
    checks: LegChecks | None = None,
    timed: bool = True,
    contact_time: bool = True,
    pre_ik=None,
) -> InstancePlan:
    """Plan one instance from ``q_start`` (see the module docstring). Never raises on data.

    With ``checks`` every leg is checked against the scene along its path (a contact fails
    the instance with kind ``collision``, both bodies and the time named) and the transit
    goes around the scene (:func:`stages.plan.transit.plan_transit`).

    ``timed = False`` stops after the kinematic legs (a success without a trajectory: the
    feasibility analysis of :mod:`stages.instances.feasibility`: time scaling is ~90 % of
    the planning time, and a toppra failure is the one planner failure it does not foresee).
    ``contact_time = False`` leaves the time out of a collision message (it time-scales the
    legs up to the contact: ~2.5 s of toppra per contact, which the feasibility analysis,
    trying several symmetric candidates, does not spend). ``pre_ik``: the result of
    :func:`pre_grasp_ik` for this start and pre-grasp, if already known (the feasibility
    analysis plans several goals from one pick).
    """
    q_start = np.asarray(q_start, dtype=float)
    T_start = panda.fk(q_start) if np.all(np.isfinite(q_start)) else np.full((4, 4), np.nan)

    def failed(f: Failure, legs: list[LegPlan] | None = None) -> InstancePlan:
        return InstancePlan(task.index, "failed", legs or [], None, f,
                            np.asarray(task.T_world_base), q_start)

    G = np.asarray(task.T_world_G, dtype=float)
    bad = [name for name, T in (("T_world_base", task.T_world_base), ("T_world_O1",
           task.T_world_O1), ("T_world_O2", task.T_world_O2)) if not _finite_pose(T)]
    if G.ndim != 3 or G.shape[1:] != (4, 4) or (len(G) and not _finite_pose(G)):
        bad.append("T_world_G")
    if bad:
        return failed(_failure(task.index, "setup", "invalid_pose", q_start, T_start,
                               f"non-finite or non-rigid pose(s): {', '.join(bad)}"))

    if checks is not None and checks.base_hit is not None:
        body, gap = checks.base_hit
        return failed(_failure(task.index, "base", "collision", q_start, T_start,
                               f"{BASE_LINK} at this base stop stands in {body.name} "
                               f"({-gap * 1e3:.1f} mm deep): the base cannot stand here"))
    # 1. transit (joint space) to an IK solution of the pre-grasp
    T_pre = pre_grasp(task, T_obj_tcp, params)
    t0 = time.perf_counter()
    ik = pre_ik if pre_ik is not None else pre_grasp_ik(panda, T_pre, q_start, params)
    legs, fail, q, hit = _legs_from(panda, leg_planner, task, T_obj_tcp, q_start, T_start,
                                    params, checks, contact_time, ik, T_pre, t0)
    if fail is not None and _restartable(fail, hit, leg_planner, params):
        alts = pre_grasp_alternatives(panda, T_pre, ik.q, params)
        for alt in alts:
            # contact_time off: a failed alternative's message is not kept
            legs_b, fail_b, q_b, _ = _legs_from(panda, leg_planner, task, T_obj_tcp, q_start,
                                                T_start, params, checks, False, alt, T_pre,
                                                time.perf_counter())
            if fail_b is None:
                legs, fail, q = legs_b, None, q_b
                break
        if fail is not None and alts:  # the first attempt's failure, the others named
            fail = dataclasses.replace(fail, message=f"{fail.message}; the same from "
                                       f"{len(alts)} other arm configuration(s) at the pick")
    if fail is not None:
        return failed(fail, legs)

    if not timed:
        return InstancePlan(task.index, "success", legs, None, None,
                            np.asarray(task.T_world_base), q_start)
    # time scaling: rest-to-rest pieces (legs split where Mode 2 starts or ends), dwell holds
    try:
        traj = timed_trajectory(legs, panda, params)
    except TimeScalingError as exc:
        f = _failure(task.index, "time_scaling", "time_scaling", q, panda.fk(q), str(exc))
        return failed(f, legs)
    return InstancePlan(task.index, "success", legs, traj, None, np.asarray(task.T_world_base),
                        q_start)


#: failure kinds of a ScLERP leg that another arm configuration at the pick can avoid (the
#: tool's path is the same; where the joints run along it is not)
RESTART_KINDS = frozenset({"joint_limit", "joint_limits_mode2", "singular", "iteration_cap"})


def _restartable(fail: Failure, hit: Hit | None, leg_planner: RmrcPlanner,
                 params: Params) -> bool:
    """A failure of a ScLERP leg of the SEW planner (pick restarts on) that depends on the
    arm's configuration, not on the tool's path: a kinematic one (:data:`RESTART_KINDS`) or a
    contact of an arm link (``panda_link1..7``, with the scene or the carried object; the
    hand, the fingers and the held object go where the tool goes)."""
    if int(params.pick_restarts) <= 0 or not bool(leg_planner.params.use_sew) \
            or fail.leg in ("transit", "setup", "base"):
        return False
    if fail.kind == "collision":
        return hit is not None and bool({hit.robot_body, hit.scene_body} & set(ARM_LINKS))
    return fail.kind in RESTART_KINDS


def pre_grasp_alternatives(panda, T_base_tcp: Array, q_first: Array, params: Params) -> list:
    """Up to ``params.pick_restarts`` other IK solutions of the pre-grasp, best first.

    Seeded random starts (``params.ik_restarts`` of them, at least 4 per wanted solution);
    a converged, well-conditioned solution (``params.ik_min_sigma``) counts when it differs
    from ``q_first`` and from every one kept by more than ``PICK_RESTART_MIN_RAD`` in some
    joint; they come ordered by their smallest joint margin, largest first. Deterministic
    (a fixed seed): the plan stage meets the same alternatives the feasibility analysis did.
    """
    n = int(params.pick_restarts)
    if n <= 0:
        return []
    tol = dict(pos_tol_m=params.ik_pos_tol_m, rot_tol_rad=params.ik_rot_tol_rad)
    rng = np.random.default_rng(PICK_RESTART_SEED)
    lower, upper = np.asarray(panda.lower), np.asarray(panda.upper)
    kept: list[tuple[float, object]] = []
    seen = [np.asarray(q_first, dtype=float)]
    for _ in range(max(int(params.ik_restarts), 4 * n)):
        r = panda.ik(T_base_tcp, rng.uniform(lower, upper), restarts=0, **tol)
        if not r.ok or any(np.max(np.abs(r.q - s)) <= PICK_RESTART_MIN_RAD for s in seen):
            continue
        if _sigma(panda, r.q) < params.ik_min_sigma:
            continue
        seen.append(r.q)
        kept.append((_joint_margin(panda, r.q), r))
    kept.sort(key=lambda t: -t[0])
    return [r for _, r in kept[:n]]


#: the seed of :func:`pre_grasp_alternatives` (not the IK fallback's 0: other starts)
PICK_RESTART_SEED = 1
#: two pre-grasp solutions closer than this in every joint are the same arm configuration
PICK_RESTART_MIN_RAD = 0.25


def _legs_from(panda, leg_planner: RmrcPlanner, task: PlanTask, T_obj_tcp: Array,
               q_start: Array, T_start: Array, params: Params, checks: LegChecks | None,
               contact_time: bool, ik, T_pre: Array, t0: float
               ) -> tuple[list[LegPlan], Failure | None, Array, Hit | None]:
    """The transit from ``q_start`` (tool at ``T_start``) to the pre-grasp solution ``ik``
    and the ScLERP legs from it: ``(legs, failure or None, the last configuration, the
    contact of a ScLERP leg's collision failure or None)``."""
    legs: list[LegPlan] = []
    if not ik.ok:
        p = T_pre[:3, 3]
        f = _failure(task.index, "transit", "unreachable", q_start, T_start,
                     f"no IK solution for the pre-grasp at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) "
                     f"m in the base frame (best: {ik.pos_err_m:.3g} m, {ik.rot_err_rad:.3g} rad)")
        legs.append(LegPlan("transit", "joint", q_start[None], "unreachable", f, ik.iterations,
                            time.perf_counter() - t0, T_pre))
        return legs, f, q_start, None
    c0 = checks.snapshot() if checks is not None else (0, 0.0)
    method = ""
    if checks is None:
        Q = joint_interpolation(q_start, ik.q, params.free_step_rad)
    else:
        tr = plan_transit(checks.by_phase["free"], q_start, ik.q, panda.lower, panda.upper,
                          step_m=params.collision_step_m, step_rad=params.collision_step_rad,
                          seed=int(params.transit_seed) + int(task.index),
                          extend_rad=params.transit_extend_rad,
                          max_iterations=int(params.transit_max_iterations),
                          shortcuts=int(params.transit_shortcuts))
        if not tr.ok:
            h = tr.straight_hit
            f = _failure(task.index, "transit", "collision", q_start, T_start,
                         f"{tr.reason}; the straight transit: {h.robot_body} hits "
                         f"{h.scene_body} at {h.s:.0%} of it" if h is not None else tr.reason)
            n, dt = checks.since(c0)
            legs.append(LegPlan("transit", "joint", q_start[None], "collision", f,
                                tr.iterations, time.perf_counter() - t0, T_pre,
                                method=tr.method, check_configs=n, check_time_s=dt))
            return legs, f, q_start, None
        method = tr.method
        Q = np.concatenate([joint_interpolation(a, b, params.free_step_rad)[:-1]
                            for a, b in zip(tr.q[:-1], tr.q[1:], strict=True)] + [tr.q[-1:]])
    n, dt = checks.since(c0) if checks is not None else (0, float("nan"))
    legs.append(LegPlan("transit", "joint", Q, "success", None, 0, time.perf_counter() - t0,
                        T_pre, np.ones(len(Q), dtype=np.int8), pos_err_m=ik.pos_err_m,
                        rot_err_chordal=float(2 * np.sin(ik.rot_err_rad / 4)), method=method,
                        check_configs=n, check_time_s=dt))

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
            rm = leg_planner.params
            msg = {
                "joint_limit": f"joint(s) {list(joints)} at their limits",
                "joint_limits_mode2": f"joint(s) {list(joints)} at limits; no SEW motion helps"
                + (" (the self-motion holds the tool, so the shoulder-wrist distance |W - S|, "
                   "a function of q4..q6, stays fixed: joint 4 moves only with joints 5 and 6)"
                   if 4 in joints else ""),
                "iteration_cap": f"{r.iterations} iterations without reaching the goal",
                "singular": r.detail + (
                    f": {dev_m * 1e3:.1f} mm / {dev_rad:.3g} rad off the screw (allowed "
                    f"{rm.max_screw_dev_m * 1e3:.1f} mm / {rm.max_screw_dev_rad:.3g} rad)"
                    if r.off_screw else ""),
                "bad_input": "non-finite configuration or goal",
            }[r.status]
            kind = "invalid_pose" if r.status == "bad_input" else r.status
            fail = _failure(task.index, name, kind, r.q[-1], T_stop,
                            f"{msg} (left {r.pos_err_m:.3g} m, {r.rot_err_chordal:.3g} chordal)",
                            joints)
        n, dt, hit = 0, float("nan"), None
        if fail is None and checks is not None:
            c0 = checks.snapshot()
            hit = checks.check(name, r.q)
            n, dt = checks.since(c0)
            if hit is not None:
                fail = collision_failure(task.index, name, hit, legs, r.q, panda, params,
                                         contact_time)
        legs.append(LegPlan(name, "sclerp", r.q, r.status if fail is None else fail.kind, fail,
                            r.iterations, r.time_s, np.asarray(T_goal), r.mode, r.episodes,
                            r.pos_err_m, r.rot_err_chordal, dev_m, dev_rad,
                            check_configs=n, check_time_s=dt))
        if fail is not None:
            return legs, fail, q, hit
        q = r.q[-1]

    return legs, None, q, None


def collision_failure(index: int, leg: str, hit: Hit, legs: Sequence[LegPlan], Q_leg: Array,
                      panda, params: Params, with_time: bool = True) -> Failure:
    """The ``collision`` failure of leg ``leg`` (path ``Q_leg``) of instance ``index``.

    The time (``with_time``) is where the contact would happen in the instance's timed
    trajectory: the legs before it and this leg up to the contact, time-scaled as a
    successful instance would be (:func:`time_to`)."""
    when = ""
    if with_time:
        cut = int(np.floor(hit.row))
        part = np.concatenate([Q_leg[:cut + 1], hit.q[None]]) if np.all(np.isfinite(hit.q)) \
            else Q_leg[:cut + 1]
        t = time_to([g.q for g in legs] + [part], [g.name for g in legs] + [leg], panda, params)
        when = f" at t = {t:.2f} s of the instance" if np.isfinite(t) else " at t unknown"
    return _failure(index, leg, "collision", hit.q, panda.fk(hit.q),
                    f"{hit.robot_body} hits {hit.scene_body}{when} ({leg} at "
                    f"{hit.s:.0%} of its path)")


def time_to(paths: Sequence[Array], names: Sequence[str], panda, params: Params) -> float:
    """Duration [s] of the joint paths ``paths`` (legs ``names``) time-scaled one after the
    other as in :func:`timed_trajectory` (gripper dwell after ``approach``); NaN if toppra
    fails."""
    vlim = np.asarray(panda.velocity_limit) * params.velocity_scale
    alim = np.asarray(panda.accel_limit) * params.accel_scale
    pieces: list[Array | float] = []
    for Q, name in zip(paths, names, strict=True):
        if len(Q) >= 2 and np.max(np.abs(np.diff(Q, axis=0)), initial=0.0) > 0:
            pieces.append(np.asarray(Q, dtype=float))
        if name == "approach" and Q is not paths[-1]:
            pieces.append(float(params.gripper_dwell_s))
    if not pieces:
        return 0.0
    try:
        timed = time_scale(pieces, vlim, alim, sample_dt_s=params.sample_dt_s,
                           gridpoints=params.toppra_gridpoints)
    except (TimeScalingError, ValueError):
        return float("nan")
    return float(timed.t_s[-1])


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
    scene: Scene | None = None,
    infeasible: Mapping[int, tuple[str, str]] | None = None,
) -> ActivityPlan:
    """Plan every instance in order, continuing from where the previous one ended.

    Instances in ``infeasible`` (declared so before planning, index -> (leg, reason)) are
    not attempted: they get status ``"infeasible"`` with the reason, the robot stays where
    it is and the activity goes on (they do not count as a planner failure for ``stop``).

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
        scene: the activity's fixed boxes and tool parts; with ``params.collision`` every leg
            is checked against them and the other objects (:class:`LegChecks`), and the
            build order may be repaired (:func:`stages.plan.repair.reorder_for_clearance`).
            None: no collision checks (the kinematic planner alone).
        infeasible: index -> (leg, reason) of the instances not to attempt.

    Returns:
        The :class:`ActivityPlan`, its instances in the order they are built (after a stop,
        the remaining instances are ``not_planned``); repairs are in ``repairs``.
    """
    from stages.plan.repair import reorder_for_clearance, repair_motion

    leg_planner = make_leg_planner(panda, planner, params)
    q = np.asarray(params.q_start if params.q_start is not None else ready_pose(kind), dtype=float)
    plans: list[InstancePlan] = []
    stopped = False
    size = tuple(float(x) for x in object_size_m)
    check = scene is not None and params.collision
    repairs: dict[int, str] = {}
    tasks = list(tasks)
    if check and params.reorder_corners:
        tasks, repairs = reorder_for_clearance(tasks, kind, size, T_obj_tcp, scene, params)
    done: list[bool] = []
    skip = dict(infeasible or {})
    for k, task in enumerate(tasks):
        if task.index in skip:
            leg, reason = skip[task.index]
            f = _failure(task.index, leg or "setup", "infeasible", q, np.full((4, 4), np.nan),
                         f"not attempted: {reason}")
            plans.append(InstancePlan(task.index, "infeasible", [], None, f,
                                      np.asarray(task.T_world_base), q))
        elif stopped:
            plans.append(InstancePlan(task.index, "not_planned", [], None, None,
                                      np.asarray(task.T_world_base), q))
        else:
            checks = None
            if check:
                objs = scene_objects(tasks, k, done, kind, size,
                                     scene.static_at(task.T_world_base), scene.sources_travel)
                task, text = repair_motion(task, objs, kind, size, T_obj_tcp, params)
                if text is not None:
                    repairs[task.index] = "; ".join(
                        x for x in (repairs.get(task.index), text) if x)
                checks = LegChecks(task, scene, objs, kind, T_obj_tcp, params)
            p = plan_instance(panda, leg_planner, task, T_obj_tcp, q, params, checks)
            plans.append(p)
            if p.status == "success":
                q = p.q_end
            elif params.failure_policy == "stop":
                stopped = True
        done.append(plans[-1].status == "success")
        if progress is not None:
            progress.advance()
    lx, by, hz = (float(x) for x in object_size_m)
    return ActivityPlan(activity, planner, kind, (lx, by, hz),
                        np.asarray(T_obj_tcp, dtype=float), params.failure_policy, plans,
                        repairs)
