"""Robot base policies: where the Panda stands for each task instance.

* ``fixed``: one pose for every instance.
* ``every_k``: the paper's gantry: after every ``k`` instances the base moves along a line,
  following the work: to the projection of the group's goal centroid onto the line
  (relative to group 0), snapped to multiples of ``step_m`` when given (so the courses of a
  wall reuse the same stops: a long wall built course by course goes along and back).
* ``auto``: candidate positions along the line (or, ``search = "plane"``, on a grid in the
  floor plane, for walls of any shape); instances are taken in build order and a
  group grows while some candidate reaches all of its instances with margin (IK success with
  every joint at least ``eps_in`` inside its limits). Greedy maximal groups give the fewest
  moves for a fixed order (any group boundary earlier than the greedy one cannot reduce the
  count). The group's base is the candidate with the largest worst-case joint margin.
  Instances no candidate reaches are reported with the reason and keep the current base.

Reachability is a callable ``reach(T_base_tcp) -> Reach`` so the core stays free of the
robot model; :func:`panda_reach` builds it from ``stages.common.robot.PandaModel``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.instances.params import BaseSpec

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Reach:
    """Outcome of a reachability query.

    Attributes:
        ok: IK succeeded with every joint inside ``[lower + eps_in, upper - eps_in]``.
        margin_rad: smallest distance of a joint to its limit at the best solution [rad]
            (``-inf`` when IK failed).
        reason: why not, empty when ``ok``.
    """

    ok: bool
    margin_rad: float
    reason: str = ""


ReachFn = Callable[[Array], Reach]

#: Two base stops closer than this along the line are the same stop [m].
STOP_TOL_M = 1e-9


@dataclass(frozen=True, eq=False)
class BaseAssignment:
    """Base pose per instance.

    Attributes:
        T_world_base: (N, 4, 4) base pose of each instance.
        stop: (N,) index of the base stop (into ``base_poses``) of each instance.
        base_poses: (S, 4, 4) the stops in the order the base visits them.
        unreachable: (index, reason) of instances no stop reaches with margin.
    """

    T_world_base: Array
    stop: NDArray[np.int64]
    base_poses: Array
    unreachable: list[tuple[int, str]]


def _assign(poses: list[Array], stop: list[int], unreachable: list[tuple[int, str]]
            ) -> BaseAssignment:
    P = np.stack(poses)
    s = np.asarray(stop, dtype=np.int64)
    return BaseAssignment(P[s], s, P, unreachable)


def fixed_bases(spec: BaseSpec, count: int) -> BaseAssignment:
    """Every instance at the one base pose.

    Example:
        >>> from stages.instances.params import BaseSpec
        >>> a = fixed_bases(BaseSpec(x=0.1), 3)
        >>> a.stop.tolist(), a.base_poses.shape
        ([0, 0, 0], (1, 4, 4))
    """
    return _assign([spec.T_world_base0], [0] * count, [])


def every_k_bases(spec: BaseSpec, T_world_O2: Array) -> BaseAssignment:
    """Move along the gantry line after every ``k`` instances.

    Group ``g`` stands at ``start + s_g dir`` with ``s_g = (c_g - c_0) . dir``, ``c_g`` the
    centroid of group ``g``'s goal positions; with ``step_m``, ``s_g`` is rounded to a
    multiple of ``step_m``.

    Example:
        >>> from stages.instances.params import BaseSpec
        >>> goals = np.stack([se3.trans(0.5, y) for y in (0.0, 0.1, 0.3, 0.4)])
        >>> a = every_k_bases(BaseSpec(policy="every_k", k=2, line_yaw_deg=90.0), goals)
        >>> a.base_poses[:, 1, 3].round(3).tolist(), a.stop.tolist()
        ([0.0, 0.3], [0, 0, 1, 1])
    """
    n = len(T_world_O2)
    groups = np.arange(n) // spec.k
    d = spec.line_dir
    p = np.asarray(T_world_O2)[:, :3, 3]
    poses: list[Array] = []
    shifts: list[float] = []
    stop_of_group: list[int] = []
    c0 = p[groups == 0].mean(axis=0) if n else np.zeros(3)
    for g in range(int(groups.max()) + 1 if n else 0):
        shift = float((p[groups == g].mean(axis=0) - c0) @ d)
        if spec.step_m:
            shift = spec.step_m * round(shift / spec.step_m)
        same = [s for s, v in enumerate(shifts) if abs(v - shift) <= STOP_TOL_M]
        if same:
            stop_of_group.append(same[0])
            continue
        shifts.append(shift)
        stop_of_group.append(len(poses))
        poses.append(se3.trans(*(shift * d)) @ spec.T_world_base0)
    if not poses:
        poses = [spec.T_world_base0]
    return _assign(poses, [stop_of_group[g] for g in groups.tolist()], [])


def candidate_offsets(spec: BaseSpec) -> Array:
    """(C, 2) candidate base offsets (along the line, across it) from (x, y) [m].

    ``search = "line"``: offsets ``range_m`` along the line every ``search_step_m``.
    ``search = "plane"``: the grid of those offsets along and across the line, nearest to
    the start first (so among equally good stops the one nearest the start wins).

    Example:
        >>> from stages.instances.params import BaseSpec
        >>> candidate_offsets(BaseSpec(range_m=(-0.1, 0.1), search_step_m=0.1)).shape
        (3, 2)
        >>> c = candidate_offsets(BaseSpec(range_m=(-0.1, 0.1), search_step_m=0.1,
        ...                                search="plane"))
        >>> c.shape, c[0].tolist()
        ((9, 2), [0.0, 0.0])
    """
    lo, hi = spec.range_m
    offsets = np.arange(lo, hi + 1e-9, spec.search_step_m)
    if spec.search != "plane":
        return np.stack([offsets, np.zeros_like(offsets)], axis=1)
    a, c = np.meshgrid(offsets, offsets, indexing="ij")
    grid = np.stack([a.ravel(), c.ravel()], axis=1)
    order = np.lexsort((grid[:, 1], grid[:, 0], np.round(np.hypot(*grid.T), 9)))
    return grid[order]


#: Plane search: a tool pose nearer than this to the base axis (in the floor plane) is
#: refused without IK (the hand-down grasp there folds the arm onto its own base: IK with
#: the margin failed at 0.11 m after 0.3 s of restarts, tests/test_instances_base.py).
MIN_PLANAR_REACH_M = 0.25
#: Plane search: a tool pose farther than this from the base axis is refused without IK
#: (the Panda's stated reach is 0.855 m from the shoulder axis) [m].
MAX_PLANAR_REACH_M = 0.855


def auto_bases(spec: BaseSpec, T_world_tcp: list[list[Array]], reach: ReachFn,
               goals_m: Array | None = None,
               blocked: Callable[[Array], str] | None = None) -> BaseAssignment:
    """Fewest base moves so every instance is reachable with margin.

    Candidates are :func:`candidate_offsets` (the gantry line, or the plane grid for walls
    of any shape). Instances are taken in build order; a group grows while some candidate
    reaches all of its instances; the group's stop is the candidate with the largest
    worst-case joint margin (plane: an earlier stop that still reaches the whole group is
    reused, e.g. by a wall's next course; ties go to the candidate nearest the previous
    stop).

    Args:
        spec: the base policy (start pose, line, ``range_m``, ``search_step_m``, ``search``).
        T_world_tcp: per instance, the tool poses that must be reachable (grasp at O1' when
            the source does not move with the base, grasp at O2').
        reach: reachability of a tool pose in the base frame.
        goals_m: (N, 3) goal positions; with ``spec.max_span_m`` a group also closes when
            the next goal is farther than that from one of the group's.
        blocked: ``T_world_base -> reason`` ("" when the base may stand there): candidates
            it refuses serve no instance (the base would stand on the work, e.g. in a
            wall's footprint, and knock over what was placed from another stop).

    Returns:
        The assignment; ``unreachable`` lists instances no candidate reaches, with the
        reason at the candidate that came closest.
    """
    lo, hi = spec.range_m
    plane = spec.search == "plane"
    offs = candidate_offsets(spec)
    across = np.array([-spec.line_dir[1], spec.line_dir[0], 0.0])
    cands = [se3.trans(*(o[0] * spec.line_dir + o[1] * across)) @ spec.T_world_base0
             for o in offs]
    inv_cands = [se3.inv(T) for T in cands]
    cache: dict[tuple[int, int], Reach] = {}
    refused = [blocked(T) if blocked is not None else "" for T in cands]

    def at(c: int, idx: int) -> Reach:
        """Reach of instance idx from candidate c: the worst over its tool poses."""
        key = (c, idx)
        if key not in cache and refused[c]:
            cache[key] = Reach(False, -np.inf, refused[c])
        if key not in cache:
            results = []
            for T in T_world_tcp[idx]:
                T_local = inv_cands[c] @ T
                d = float(np.hypot(T_local[0, 3], T_local[1, 3]))
                if plane and not MIN_PLANAR_REACH_M <= d <= MAX_PLANAR_REACH_M:
                    results.append(Reach(False, -np.inf, f"{d:.3f} m from the base axis, "
                                                         f"outside {MIN_PLANAR_REACH_M:g}.."
                                                         f"{MAX_PLANAR_REACH_M:g} m"))
                else:
                    results.append(reach(T_local))
                if not results[-1].ok:
                    break
            cache[key] = min(results, key=lambda r: (r.ok, r.margin_rad))
        return cache[key]

    group_cand: list[int] = []
    group_of: list[int] = []
    unreachable: list[tuple[int, str]] = []
    members: list[int] = []
    feasible: list[int] = []

    def fits(c: int) -> bool:
        """The goals candidate ``c`` serves already and the group's within max_span_m."""
        if spec.max_span_m is None or goals_m is None:
            return True
        served = [i for i, g in enumerate(group_of)
                  if 0 <= g < len(group_cand) and group_cand[g] == c] + members
        P = np.asarray(goals_m)[served]
        return bool(np.linalg.norm(P[:, None] - P[None], axis=2).max() <= spec.max_span_m)

    def close_group() -> None:
        if not members:
            return
        if not plane:
            best = max(feasible, key=lambda c: min(at(c, i).margin_rad for i in members))
        else:
            # a stop serves goals within max_span_m of each other, over all its groups
            usable = [c for c in feasible if c not in group_cand or fits(c)] or feasible
            reuse = [c for c in usable if c in group_cand]
            prev = offs[group_cand[-1]] if group_cand else np.zeros(2)
            best = max(reuse or usable, key=lambda c: (
                round(min(at(c, i).margin_rad for i in members), 2),
                -float(np.linalg.norm(offs[c] - prev))))
        group_cand.append(best)

    def spans(idx: int) -> bool:
        if spec.max_span_m is None or goals_m is None:
            return True
        d = np.linalg.norm(np.asarray(goals_m)[members] - np.asarray(goals_m)[idx], axis=1)
        return bool(d.max() <= spec.max_span_m)

    for idx in range(len(T_world_tcp)):
        if members and spans(idx):
            still = [c for c in feasible if at(c, idx).ok]
            if still:
                feasible = still
                members.append(idx)
                group_of.append(len(group_cand))
                continue
        alone = [c for c in range(len(cands)) if at(c, idx).ok]
        if not alone:
            best = max(range(len(cands)), key=lambda c: at(c, idx).margin_rad)
            r = at(best, idx)
            where = (f"on the gantry line (offsets {lo:g}..{hi:g} m)" if not plane else
                     f"in the plane (offsets {lo:g}..{hi:g} m along and across the line)")
            unreachable.append((idx, f"no base position {where} reaches it with margin; "
                                     f"closest at {offs[best][0]:+.3f} m"
                                     + (f", {offs[best][1]:+.3f} m across" if plane else "")
                                     + f": {r.reason}"))
            group_of.append(len(group_cand) if members else -1)
            continue
        close_group()
        members, feasible = [idx], alone
        group_of.append(len(group_cand))
    close_group()
    if not group_cand:
        group_cand = [int(np.argmin(np.linalg.norm(offs, axis=1)))]
    group_of = [min(max(g, 0), len(group_cand) - 1) for g in group_of]
    stops: list[int] = []
    for c in group_cand:
        if c not in stops:
            stops.append(c)
    stop_of = [stops.index(group_cand[g]) for g in group_of]
    return _assign([cands[c] for c in stops], stop_of, unreachable)


#: A hand-up configuration (tool z along the base z) with every joint >= 0.64 rad inside its
#: limits: the tile grasp (stages.common.grasp) of a level tile centred at (0.45, 0, 0.6) m.
#: Found by IK from seeded random starts (tests/test_instances_reach.py checks the pose and
#: the margin); an informed IK start for tile poses, as the ready configuration is for
#: hand-down brick poses.
Q_HAND_UP = np.array([-1.704, 1.085, 1.462, -2.424, 1.832, 1.143, 0.149])


def panda_reach(panda: object, margin_rad: float, restarts: int, seed: int = 0,
                hopeless_pos_err_m: float = 0.02, restart_iterations: int = 100) -> ReachFn:
    """Reachability with margin from a ``stages.common.robot.PandaModel``.

    IK (``PandaModel.ik`` without its own restarts) is started from two informed
    configurations turned (joint 1) towards the target, the ready one (hand down) and
    :data:`Q_HAND_UP`, the one matching the tool's direction first; then from ``restarts``
    configurations drawn (seeded, the same for every query) inside the inner bounds
    ``[lower + margin, upper - margin]``. The first solution with every joint inside the
    inner bounds wins: the redundant Panda reaches most poses in several ways and only some
    keep the margin. A pose further from the shoulder than the sum of the link offsets is
    rejected without IK; when both informed starts end more than ``hopeless_pos_err_m`` from
    the goal the random starts (``restart_iterations`` iterations each) are skipped.
    """
    lower = np.asarray(panda.lower)  # type: ignore[attr-defined]
    upper = np.asarray(panda.upper)  # type: ignore[attr-defined]
    q_ready = np.asarray(panda.q_neutral)  # type: ignore[attr-defined]
    random_starts = np.random.default_rng(seed).uniform(lower + margin_rad, upper - margin_rad,
                                                        (restarts, len(lower)))
    chain = panda.chain()  # type: ignore[attr-defined]
    p_shoulder = (chain.placements[0] @ chain.placements[1])[:3, 3]
    # Upper bound of the shoulder-to-tool distance: the sum of the link offsets beyond it.
    reach_bound_m = float(sum(np.linalg.norm(P[:3, 3]) for P in chain.placements[2:])
                          + np.linalg.norm(chain.T_last_tcp[:3, 3]))

    def margin_of(q: Array) -> float:
        return float(np.min(np.minimum(q - lower, upper - q)))

    def towards(q: Array, p: Array, q1_ref: float) -> Array:
        out = q.copy()
        out[0] = np.clip(q[0] - q1_ref + np.arctan2(p[1], p[0]), lower[0] + margin_rad,
                         upper[0] - margin_rad)
        return out

    def reach(T_base_tcp: Array) -> Reach:
        p = T_base_tcp[:3, 3]
        dist = float(np.linalg.norm(p - p_shoulder))
        if dist > reach_bound_m:
            return Reach(False, -np.inf, f"out of reach: {dist:.3f} m from the shoulder "
                                         f"(the arm reaches at most {reach_bound_m:.3f} m)")
        informed = [towards(q_ready, p, 0.0), towards(Q_HAND_UP, p, 0.0)]
        if T_base_tcp[2, 2] > 0.0:
            informed.reverse()
        best_margin, best_err = -np.inf, np.inf
        for n, q0 in enumerate([*informed, *random_starts]):
            if n == 2 and not np.isfinite(best_margin) and best_err > hopeless_pos_err_m:
                break  # far from the goal from both informed starts: out of reach
            r = panda.ik(T_base_tcp, q0, restarts=0,  # type: ignore[attr-defined]
                         max_iterations=300 if n < 2 else restart_iterations)
            if not r.ok:
                best_err = min(best_err, r.pos_err_m)
                continue
            m = margin_of(r.q)
            if m >= margin_rad:
                return Reach(True, m)
            best_margin = max(best_margin, m)
        if np.isfinite(best_margin):
            return Reach(False, best_margin,
                         f"IK reaches the grasp only {best_margin:.3f} rad from a joint limit "
                         f"(margin {margin_rad:g} rad)")
        return Reach(False, -np.inf, f"IK fails: out of reach (position error {best_err:.3f} m)")

    return reach
