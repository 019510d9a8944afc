"""Feasibility before planning: the plan stage's own planner, run ahead on every instance.

"The verdict and the planner must agree", so this module does not re-implement a weaker
check: it calls :func:`stages.plan.planner.plan_instance` (the same robot model, pre-grasp
IK, ScLERP + RMRC + SEW legs with the same ``eps_in`` / ``eps_out``, time scaling and
whatever else the planner checks) with the method's planner (``sclerp_sew``) on the whole
transferred motion of each instance: transit to the pre-grasp, grasp, every transferred
guiding pose, place, retreat. Instances are taken in build order from where the previous
feasible one ended (an infeasible one is not attempted, the robot stays where it is), which
is exactly what the plan stage then does, so a feasible-declared instance cannot fail in
``sclerp_sew`` planning for a reason the analysis saw. The compiled leg planner runs about
1 us per step, so checking is of the order of planning once (times the number of symmetric
candidates tried, below).

Object symmetry: a brick is the same after a 180-degree turn about its own z axis, a square
tile after 90 degrees. For each instance the candidates are the symmetric equivalents of the
goal O2' (bricks 0 / 180, square tiles 0 / 90 / 180 / 270 degrees); the pick pose O1' is
kept as it lies in the pile / station (turning it turns the demonstrated lift-off, which is
relative to the object, towards the pile's other bricks: on development seed 0, 3 of the 6
bricks picked turned 180 degrees from a pile's lower layer slipped out of the fingers;
turning the goal gives the same carry rotations, as only O1'^-1 O2' matters for them).
They are tried in order of carry rotation (the angle between the object at the pick and at
the place); the smallest rotation with a candidate whose plan keeps ``eps_in`` (the margin
the reachability checks ask) from every joint limit along the whole motion wins, and among
its candidates the one with the largest smallest joint margin, but the pose as drawn is
kept unless another gains more than ``prefer_margin_gain_rad`` (so layouts whose poses were
chosen by hand keep them). When no candidate keeps ``eps_in``, the one with the largest
margin of all that plan wins: a plan that stays only ``eps_out`` inside a limit is the one
a few millimetres of pile or setting-out noise turn into a failure (issue 14: every failure
of the baseline's outlying robustness copies was at such an instance, the other turn never
tried). The choice is recorded per instance. All candidates are planned from the pre-grasp
configuration nearest the robot first; only when none plans are they planned again with the
planner's pick restarts (``[stages.plan] pick_restarts``: other arm configurations at the
pre-grasp when a carry fails for a reason of the arm, :func:`stages.plan.planner.
pre_grasp_alternatives`), which the plan stage, failing from the nearest one, repeats.

A brick that rests on an infeasible brick is infeasible too (its support would be missing).

Pile slots: bricks are interchangeable, so an instance declared infeasible does not consume a
pile slot (issue 12: kept on top, its brick covered the ones under it and the next picks hit
it: "panda_hand hits brick k (at its source)"). Each instance of a pile (``source``
``pile:<id>:...``) takes the top free slot of its pile when the analysis reaches it (slots
in the pile's pick order, top first); the bricks left over by infeasible instances stay in
the bottom slots, which those instances are assigned at the end. An instance whose pick
itself fails (transit or approach: the same from that slot for any brick, the robot standing
where it stands) keeps its slot: that brick stays, the next instance takes the next free
slot (else every later brick would be refused at the same pick). The chosen slot is the
instance's ``T_world_O1`` and ``source``; the slot as the layout assigned it is kept in
:attr:`Verdict.source_drawn` when it differs.

Collisions: with the plan stage's ``collision = true`` (and a ``scene``), every candidate is
planned with the planner's own :class:`stages.plan.planner.LegChecks` on the scene the plan
stage will see at that instance (:func:`stages.plan.planner.scene_objects`: the static boxes
of the activity, the objects of the earlier instances declared feasible at their goals,
assuming they succeed, the others at their sources), the transit around it (RRT-Connect with
the planner's seed), and for bricks the planner's build-order repair and set-down repair. A
contact makes the candidate infeasible with the leg and both bodies named ("tile 1:
transferred guiding pose 6 (carry): collision: panda_link6 hits tile_stack
stack0_station0_rail_a (guide_6 at 16% of its path)"; the contact's time is left out,
it would cost a time scaling per candidate).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.activity import Verdict
from stages.common.task import task_kind

Array = NDArray[np.float64]

#: The planner whose kinematics decide feasibility (the method's own).
ORACLE_PLANNER = "sclerp_sew"
#: Legs that depend only on the start and the pick (not on the goal): when one fails, every
#: symmetric candidate (only the goal is turned) fails the same way, so the rest are skipped
#: (``base``: the base link stands in a box at the instance's stop, before any motion).
PICK_LEGS = ("base", "transit", "approach")


@dataclass(frozen=True, eq=False)
class Checked:
    """The chosen symmetric poses and the verdict of one instance; ``q_end``: where the
    robot stands after it (its start if infeasible); ``slot``: the instance (as drawn) whose
    pile slot it picks from (:func:`pile_of`), its own index when unchanged."""

    T_world_O1: Array
    T_world_O2: Array
    verdict: Verdict
    q_end: Array | None = None
    slot: int = -1


@dataclass(frozen=True)
class FeasibilityOptions:
    """Knobs of the analysis (``[stages.instances]`` keys of the same names).

    Attributes:
        symmetry: use the object's symmetry (else the poses as drawn).
        prefer_margin_gain_rad: keep the pose as drawn unless a symmetric candidate with the
            same carry rotation has this much more joint margin [rad].
        rotation_tie_rad: carry rotations closer than this count as equal [rad].
        comfort_margin_rad: a candidate whose plan keeps this joint margin all the way is
            preferred by carry rotation; below it the larger margin wins (None: the
            planner's ``eps_in_rad``, the margin the reachability checks ask) [rad].
        support_centre_margin_m: a brick on a course below must have its centre of mass at
            least this far inside the support polygon its feasible supports give it, else
            it tips off (``support_centre_margin_m`` of ``[stages.instances]``) [m].
    """

    symmetry: bool = True
    prefer_margin_gain_rad: float = 0.05
    rotation_tie_rad: float = 1e-3
    comfort_margin_rad: float | None = None
    support_centre_margin_m: float = 0.005


@dataclass(frozen=True, eq=False)
class Candidate:
    pick_turn: float
    place_turn: float
    T_O1: Array
    T_O2: Array
    rotation_rad: float = field(default=0.0)


def symmetry_turns(kind: str, object_size_m: Sequence[float]) -> tuple[tuple[float, ...],
                                                                     tuple[float, ...]]:
    """Turns about the object's own z that leave it unchanged: (pick turns, place turns).

    Example:
        >>> [len(t) for t in symmetry_turns("brick", (0.1016, 0.0508, 0.0508))]
        [1, 2]
        >>> [len(t) for t in symmetry_turns("tile", (0.302, 0.302, 0.014))]
        [1, 4]
    """
    return (0.0,), task_kind(kind).place_turns(object_size_m)


def candidates(kind: str, object_size_m: Sequence[float], T_O1: Array, T_O2: Array,
               symmetry: bool) -> list[Candidate]:
    """Symmetric candidates ``(O1', O2')``, the pose as drawn first."""
    picks, places = symmetry_turns(kind, object_size_m) if symmetry else ((0.0,), (0.0,))
    out = []
    for a in picks:
        for b in places:
            o1 = T_O1 @ se3.rot_z(a) if a else np.asarray(T_O1, dtype=float)
            o2 = T_O2 @ se3.rot_z(b) if b else np.asarray(T_O2, dtype=float)
            out.append(Candidate(a, b, o1, o2, float(se3.angle_distance(o1, o2))))
    return out


def leg_pose_name(leg: str) -> str:
    """The pose a planner leg ends at, in words."""
    if leg == "transit":
        return "pre-grasp"
    if leg == "approach":
        return "grasp"
    if leg.startswith("guide_"):
        return f"transferred guiding pose {leg[6:]} (carry)"
    return {"place": "place", "retreat": "retreat", "time_scaling": "time scaling",
            "setup": "instance poses", "base": "base stop"}.get(leg, leg)


def _min_margin(plan: Any, lower: Array, upper: Array, guided_only: bool = False,
                mean: bool = False) -> float:
    qs = [g.q for g in plan.legs if len(g.q) and not (guided_only and g.name == "transit")]
    if not qs:
        return float("-inf")
    q = np.concatenate(qs)
    per_step = np.min(np.minimum(q - lower, upper - q), axis=1)
    return float(per_step.mean() if mean else per_step.min())


def _reason(kind: str, index: int, plan: Any, margin_rad: float, eps_in: float
            ) -> tuple[str, str, str, float, float]:
    f = plan.failure
    pose = leg_pose_name(f.leg)
    T = np.asarray(f.T_base_tcp, dtype=float)
    axis = float(np.hypot(T[0, 3], T[1, 3])) if np.all(np.isfinite(T)) else float("nan")
    where = f"; tool {axis:.2f} m from the base axis" if np.isfinite(axis) else ""
    if f.kind == "collision":
        return (f"{kind} {index}: {pose}: collision in leg {f.leg}: {f.message}", f.leg, pose,
                margin_rad, axis)
    joints = f" (joint(s) {list(f.joints)})" if f.joints else ""
    text = (f"{kind} {index}: {pose} not reachable with {eps_in:g} rad joint margin: "
            f"{f.kind}{joints}: {f.message}{where}")
    return text, f.leg, pose, margin_rad, axis


def pile_of(source: str) -> str | None:
    """The pile an instance picks from, read from its ``source`` label (None: not a pile).

    Example:
        >>> pile_of("pile:pile0:layer=1,slot=0"), pile_of("tile_stack:stack0:level=2")
        ('pile:pile0', None)
    """
    return source.rsplit(":", 1)[0] if source.startswith("pile:") else None


class _PileSlots:
    """Which pile slot each instance picks from (see the module docstring, "Pile slots").

    A pile's slots, in its pick order, are the drawn ``O1'`` of its members in index order
    (the layout assigns them so); a slot is named by the member that was drawn in it.
    """

    def __init__(self, piles: Sequence[str | None], T_world_O1: Sequence[Array]) -> None:
        self.pile = list(piles)
        self.drawn = [np.asarray(T, dtype=float) for T in T_world_O1]
        self.members: dict[str, list[int]] = {}
        for i, g in enumerate(self.pile):
            if g is not None:
                self.members.setdefault(g, []).append(i)
        self.used = {g: 0 for g in self.members}  # slots taken by feasible instances
        self.slot = list(range(len(self.pile)))
        self.placed: set[int] = set()

    def O1(self, i: int) -> Array:
        return self.drawn[self.slot[i]]

    def assign(self, first: int | None = None) -> list[int]:
        """Give the free slots (top first) to the members not placed yet, ``first`` first
        (the instance about to be checked); returns the instances whose slot changed."""
        changed = []
        groups = self.members if first is None else {self.pile[first]: None}
        for g in groups:
            if g is None:
                continue
            m = self.members[g]
            waiting = [i for i in m if i not in self.placed]
            if first is not None:
                waiting = [first] + [i for i in waiting if i != first]
            for i, s in zip(waiting, m[self.used[g]:], strict=True):
                if self.slot[i] != s:
                    self.slot[i] = s
                    changed.append(i)
        return changed

    def done(self, i: int, feasible: bool, keeps_slot: bool = False) -> None:
        """``i`` was checked: a feasible instance takes its slot's brick away; an infeasible
        one leaves it (``keeps_slot``: its brick cannot be picked there, it stays in that
        slot, the next instance takes the next free one)."""
        if (feasible or keeps_slot) and self.pile[i] is not None:
            self.used[self.pile[i]] += 1
            self.placed.add(i)


def check_activity(
    panda: Any,
    kind: str,
    object_size_m: tuple[float, float, float],
    T_obj_tcp: Array,
    T_world_base: Sequence[Array],
    T_world_O1: Sequence[Array],
    T_world_O2: Sequence[Array],
    guides: Callable[[Array, Array], Array],
    plan_params: Any,
    supports: Mapping[int, Sequence[int]] | None = None,
    options: FeasibilityOptions = FeasibilityOptions(),
    progress: Any = None,
    scene: Any = None,
    only: Sequence[int] | None = None,
    q_start: Array | None = None,
    stop_early: bool = False,
    piles: Sequence[str | None] | None = None,
) -> list[Checked]:
    """Verdict and symmetric choice for every instance, in build order.

    Args:
        panda: :class:`stages.common.robot.PandaModel`.
        kind: ``"brick"`` or ``"tile"``.
        object_size_m: (l, b, h) [m].
        T_obj_tcp: (4, 4) the grasp the plan stage uses.
        T_world_base, T_world_O1, T_world_O2: per instance, the base, pick and goal poses.
        guides: ``(T_world_O1', T_world_O2') -> (M, 4, 4)`` transferred guiding poses of the
            object (``stages.segment.transfer``; NaN poses make the instance infeasible).
        plan_params: ``stages.plan.params.Params`` (the plan stage's parameters).
        supports: instance -> instances it rests on (infeasible support: infeasible).
        options: see :class:`FeasibilityOptions`.
        progress: optional object with ``advance()``.
        scene: :class:`stages.plan.planner.Scene` of the activity; with
            ``plan_params.collision`` every candidate is checked against it as the planner
            checks it (see the module docstring). None: kinematics only.
        only: check these instances only (the others count as feasible; no slot changes).
        q_start: the configuration the first instance starts from (None: the planner's).
        stop_early: stop at the first infeasible instance of ``only``.
        piles: per instance, the pile it picks from (:func:`pile_of`; None: not a pile):
            instances take the top free slot of their pile (module docstring, "Pile
            slots"). None: every instance picks from its drawn ``T_world_O1``.

    Returns:
        One :class:`Checked` per instance (in index order).
    """
    from stages.plan.planner import (
        LegChecks,
        PlanTask,
        make_leg_planner,
        plan_instance,
        pre_grasp,
        pre_grasp_ik,
        ready_pose,
        scene_objects,
    )

    leg_planner = make_leg_planner(panda, ORACLE_PLANNER, plan_params)
    restarts = int(getattr(plan_params, "pick_restarts", 0)) > 0
    nearest = dataclasses.replace(plan_params, pick_restarts=0) if restarts else plan_params
    lower, upper = np.asarray(panda.lower), np.asarray(panda.upper)
    eps_in = float(plan_params.rmrc.eps_in_rad)
    comfort = eps_in if options.comfort_margin_rad is None else float(options.comfort_margin_rad)
    q = np.asarray(q_start if q_start is not None else plan_params.q_start
                   if plan_params.q_start is not None else ready_pose(kind), dtype=float)
    n = len(T_world_O2)
    collide = scene is not None and bool(getattr(plan_params, "collision", False))
    size = tuple(float(x) for x in object_size_m)
    # what the scene holds, as the planner will see it (poses replaced once chosen)
    tasks = [PlanTask(i, np.asarray(T_world_base[i]), np.asarray(T_world_O1[i]),
                      np.asarray(T_world_O2[i]), np.zeros((0, 4, 4))) for i in range(n)]
    order = _build_order(tasks, kind, size, T_obj_tcp, scene, plan_params, collide)
    out_by: dict[int, Checked] = {}
    feasible: dict[int, bool] = {}
    wanted = None if only is None else set(int(i) for i in only)
    slots = _PileSlots(piles, T_world_O1) if piles is not None and wanted is None else None

    def reslot(changed: Sequence[int]) -> None:
        for i in changed:
            t = tasks[i]
            tasks[i] = PlanTask(i, t.T_world_base, slots.O1(i), t.T_world_O2, t.T_world_G)
    for pos, idx in enumerate(order):
        if wanted is not None and idx not in wanted:
            feasible[idx] = True
            continue
        if stop_early and not all(feasible.get(i, True) for i in wanted or ()):
            break
        if slots is not None:
            reslot(slots.assign(idx))
        objs = None
        if collide:
            seq = [tasks[i] for i in order]
            objs = scene_objects(seq, pos, [feasible[i] for i in order[:pos]], kind, size,
                                 scene.static_at(T_world_base[idx]), scene.sources_travel)

        def checks_for(task: Any, objs: Any = objs) -> Any:
            if objs is None:
                return task, None
            from stages.plan.repair import repair_motion

            task, _ = repair_motion(task, objs, kind, size, T_obj_tcp, plan_params)
            return task, LegChecks(task, scene, objs, kind, T_obj_tcp, plan_params)

        cands = candidates(kind, object_size_m,
                           T_world_O1[idx] if slots is None else slots.O1(idx),
                           T_world_O2[idx], options.symmetry)
        below = list((supports or {}).get(idx, ()))
        blocked = [s for s in below if not feasible.get(s, True)]
        tips = (None if blocked or not below else
                _tips_off(kind, idx, cands[0], below, T_world_O2, size,
                          options.support_centre_margin_m, q))
        if blocked or tips is not None:
            out_by[idx] = tips or _resting_on_infeasible(kind, idx, cands[0], blocked, q)
            feasible[idx] = False
            if progress is not None:
                progress.advance()
            continue

        def plan_candidate(c: Candidate, pre_ik: Any, idx: int = idx, q: Array = q,
                           checks_for: Any = checks_for, params: Any = nearest
                           ) -> tuple[Any, Any]:
            task, chk = checks_for(PlanTask(idx, np.asarray(T_world_base[idx]), c.T_O1, c.T_O2,
                                            guides(c.T_O1, c.T_O2)))
            if pre_ik is None:  # one pick for every candidate: one IK
                pre_ik = pre_grasp_ik(panda, pre_grasp(task, T_obj_tcp, params), q, params)
            return plan_instance(panda, leg_planner, task, T_obj_tcp, q, params,
                                 checks=chk, timed=False, contact_time=False,
                                 pre_ik=pre_ik), pre_ik

        # every candidate from the pick configuration nearest the robot first; only when
        # none plans, again with the planner's pick restarts (the plan stage, planning the
        # chosen candidate, fails from the nearest and meets the same alternatives)
        chosen, first_fail, tried = _first_feasible(cands, options, plan_candidate,
                                                    lower, upper, comfort)
        if chosen is None and restarts:
            chosen, first_fail, again = _first_feasible(
                cands, options, functools.partial(plan_candidate, params=plan_params),
                lower, upper, comfort)
            tried += again
        if chosen is not None:
            c, p, m = chosen
            v = _feasible_verdict(idx, c, p, m, tried, lower, upper)
            q = p.q_end
        else:
            c, p, m = first_fail
            text, leg, pose, margin, axis = _reason(kind, idx, p, m, eps_in)
            v = Verdict(idx, False, text, leg, pose, margin, axis,
                        float(np.degrees(c.pick_turn)), float(np.degrees(c.place_turn)),
                        float(np.degrees(c.rotation_rad)), tried)
        feasible[idx] = v.feasible
        out_by[idx] = Checked(c.T_O1, c.T_O2, v, q.copy(), idx)
        tasks[idx] = PlanTask(idx, np.asarray(T_world_base[idx]), c.T_O1, c.T_O2,
                              np.zeros((0, 4, 4)))
        if slots is not None:  # a pick that fails fails from that slot for every brick
            slots.done(idx, v.feasible, not v.feasible and v.leg in PICK_LEGS)
        if progress is not None:
            progress.advance()
    if slots is not None:  # the bricks of infeasible instances stay in the bottom slots
        _final_slots(slots, out_by)
    return [out_by[i] for i in range(n) if i in out_by]


def _build_order(tasks: Sequence[Any], kind: str, size: Sequence[float], T_obj_tcp: Array,
                 scene: Any, plan_params: Any, collide: bool) -> list[int]:
    """The order the planner will build in: the layout's, or with ``reorder_corners`` (walls,
    collision checks on) the planner's clearance reordering."""
    if collide and task_kind(kind).stacked and getattr(plan_params, "reorder_corners", False):
        from stages.plan.repair import reorder_for_clearance

        return [t.index for t in reorder_for_clearance(tasks, kind, size, T_obj_tcp,
                                                        scene, plan_params)[0]]
    return list(range(len(tasks)))


def _resting_on_infeasible(kind: str, idx: int, c: Candidate, blocked: Sequence[int],
                           q: Array) -> Checked:
    """An instance whose support was declared infeasible: infeasible, not planned."""
    v = Verdict(idx, False, f"{kind} {idx}: rests on {kind}(s) {list(blocked)}, declared "
                "infeasible", "support", "support", candidates=0,
                carry_rotation_deg=float(np.degrees(c.rotation_rad)))
    return Checked(c.T_O1, c.T_O2, v, q.copy(), idx)


def _tips_off(kind: str, idx: int, c: Candidate, below: Sequence[int],
              T_world_O2: Sequence[Array], size: Sequence[float], margin_m: float, q: Array
              ) -> Checked | None:
    """An instance whose supports do not hold its centre of mass ``margin_m`` inside their
    support polygon (a brick overhanging a course's end by more than half): infeasible, not
    planned (it would be released and tip off, as in simulation). None: it stands."""
    from stages.instances.checks import centre_support_margin

    s = np.asarray(size, dtype=float)
    m = centre_support_margin(np.asarray(T_world_O2[idx]), s,
                              np.stack([np.asarray(T_world_O2[i]) for i in below]),
                              np.tile(s, (len(below), 1)))
    if m >= margin_m:
        return None
    if not np.isfinite(m):
        where = "over no area they hold"
    elif m < 0:
        where = f"{-m * 1e3:.0f} mm outside their support polygon"
    else:
        where = f"only {m * 1e3:.0f} mm inside their support polygon"
    v = Verdict(idx, False, f"{kind} {idx}: would tip off {kind}(s) {list(below)}: its centre "
                f"of mass is {where} (needs {margin_m * 1e3:.0f} mm inside)",
                "support", "support", candidates=0,
                carry_rotation_deg=float(np.degrees(c.rotation_rad)))
    return Checked(c.T_O1, c.T_O2, v, q.copy(), idx)


def _first_feasible(cands: Sequence[Candidate], options: FeasibilityOptions,
                    plan_candidate: Callable[[Candidate, Any], tuple[Any, Any]],
                    lower: Array, upper: Array, comfort_rad: float
                    ) -> tuple[tuple[Candidate, Any, float] | None,
                               tuple[Candidate, Any, float], int]:
    """Plan the symmetric candidates by carry rotation, smallest first; the first rotation
    with a candidate that plans keeping ``comfort_rad`` from every joint limit wins, and
    within it the one with the largest joint margin (the pose as drawn kept unless another
    gains ``prefer_margin_gain_rad``). When no candidate keeps ``comfort_rad``, the one with
    the largest joint margin of all that plan wins (a plan that only just stays inside the
    limits is the one a few millimetres of noise turn into a failure). A failed pick ends
    the search (it does not depend on the goal's turn).

    Returns:
        (candidate, plan, margin) chosen or None; the first failure (candidate, plan, margin);
        how many candidates were planned.
    """
    tie = max(options.rotation_tie_rad, 1e-12)
    tried, pre_ik = 0, None
    first_fail: tuple[Candidate, Any, float] | None = None
    close: list[tuple[Candidate, Any, float]] = []  # planned, but within comfort_rad

    def best_of(ok: list[tuple[Candidate, Any, float]]) -> tuple[Candidate, Any, float]:
        best = ok[0]
        for cand in ok[1:]:
            gain = options.prefer_margin_gain_rad if best[0] is cands[0] else 0.0
            if cand[2] > best[2] + gain:
                best = cand
        return best

    for r in sorted({round(c.rotation_rad / tie) for c in cands}):
        ok: list[tuple[Candidate, Any, float]] = []
        for c in (c for c in cands if round(c.rotation_rad / tie) == r):
            p, pre_ik = plan_candidate(c, pre_ik)
            tried += 1
            m = _min_margin(p, lower, upper)
            if p.status == "success":
                ok.append((c, p, m))
                continue
            if first_fail is None:
                first_fail = (c, p, m)
            if p.failure.leg in PICK_LEGS:
                chosen = best_of(close) if close else None
                return chosen, first_fail, tried  # type: ignore[return-value]
        if any(m >= comfort_rad for _, _, m in ok):
            return best_of(ok), first_fail, tried  # type: ignore[return-value]
        close.extend(ok)
    if close:
        return best_of(close), first_fail, tried  # type: ignore[return-value]
    assert first_fail is not None
    return None, first_fail, tried


def _feasible_verdict(idx: int, c: Candidate, p: Any, m: float, tried: int, lower: Array,
                      upper: Array) -> Verdict:
    """The verdict of an instance whose candidate ``c`` planned (``p``, margin ``m``)."""
    return Verdict(idx, True, margin_rad=m, pick_turn_deg=float(np.degrees(c.pick_turn)),
                   place_turn_deg=float(np.degrees(c.place_turn)),
                   carry_rotation_deg=float(np.degrees(c.rotation_rad)), candidates=tried,
                   guided_margin_rad=_min_margin(p, lower, upper, guided_only=True),
                   mean_margin_rad=_min_margin(p, lower, upper, True, mean=True))


def _final_slots(slots: _PileSlots, out_by: dict[int, Checked]) -> None:
    """The bricks of infeasible instances go to the bottom slots; every pile instance's
    ``T_world_O1`` (with its chosen pick turn) and slot as assigned at the end."""
    slots.assign()
    for i, chk in out_by.items():
        if slots.pile[i] is not None:
            T_O1 = slots.O1(i) @ se3.rot_z(chk.verdict.pick_turn_deg * np.pi / 180.0) \
                if chk.verdict.pick_turn_deg else slots.O1(i)
            out_by[i] = Checked(T_O1, chk.T_world_O2, chk.verdict, chk.q_end, slots.slot[i])


def supports_of(T_world_O2: Array, size_m: Sequence[float], ijk: Array, gap_h_m: float,
                min_overlap_m: float, tol_m: float) -> dict[int, list[int]]:
    """Instance -> the instances (of the course below) it rests on (walls only)."""
    from stages.instances.checks import footprint_penetration

    T = np.asarray(T_world_O2, dtype=float)
    h = float(size_m[2])
    size = np.asarray(size_m, dtype=float)
    out: dict[int, list[int]] = {}
    k = np.asarray(ijk)[:, 2]
    for a in np.flatnonzero(k > 1).tolist():
        below = np.flatnonzero(k == k[a] - 1)
        if not len(below):
            continue
        dz = (T[a, 2, 3] - h / 2) - (T[below, 2, 3] + h / 2)
        near = below[(dz >= -tol_m) & (dz <= gap_h_m + tol_m)]
        if not len(near):
            continue
        pen = footprint_penetration(np.repeat(T[[a]], len(near), axis=0),
                                    np.tile(size, (len(near), 1)), T[near],
                                    np.tile(size, (len(near), 1)))
        out[a] = near[pen >= min_overlap_m].astype(int).tolist()
    return out


def _setup(acts: Any, segmentation: Any, plan_params: Any) -> tuple[Any, Array, Any]:
    """(object size, grasp T_obj_tcp, guides function) of an activity."""
    from stages.plan.inputs import grasp_for
    from stages.segment.transfer import transfer

    size = acts.instances[0].object_size_m
    T_obj_tcp = grasp_for(acts.kind, size, segmentation, plan_params)

    def guides(T_O1: Array, T_O2: Array) -> Array:
        try:
            return transfer(segmentation.groups, {"O1": T_O1, "O2": T_O2}).T_world_G
        except (KeyError, ValueError):
            return np.full((1, 4, 4), np.nan)

    return size, T_obj_tcp, guides


def _supports(acts: Any, size: Any, gap_h_m: float, min_overlap_m: float, tol_m: float
              ) -> dict[int, list[int]] | None:
    if not task_kind(acts.kind).stacked:
        return None
    insts = acts.instances
    return supports_of(np.stack([i.T_world_O2 for i in insts]), size,
                       np.array([[i.i, i.j, i.k] for i in insts]), gap_h_m, min_overlap_m,
                       tol_m)


def _check(panda: Any, acts: Any, segmentation: Any, plan_params: Any,
           options: FeasibilityOptions, supports: Any, progress: Any = None,
           **kw: Any) -> list[Checked]:
    from stages.plan.inputs import scene_for

    size, T_obj_tcp, guides = _setup(acts, segmentation, plan_params)
    insts = acts.instances
    piles = ([pile_of(i.source) for i in insts] if task_kind(acts.kind).source == "pile"
             else None)
    return check_activity(panda, acts.kind, size, T_obj_tcp, [i.T_world_base for i in insts],
                          [i.T_world_O1 for i in insts], [i.T_world_O2 for i in insts],
                          guides, plan_params, supports, options, progress,
                          scene_for(acts, T_obj_tcp, size), piles=piles, **kw)


def assess_instances(panda: Any, acts: Any, segmentation: Any, plan_params: Any,
                     options: FeasibilityOptions, gap_h_m: float, support_min_overlap_m: float,
                     support_tol_m: float, progress: Any = None) -> Any:
    """``acts`` with the chosen symmetric poses and a verdict per instance.

    Args:
        panda: the robot model.
        acts: :class:`stages.common.activity.ActivityInstances` (geometry checked).
        segmentation: the recording's :class:`stages.segment.model.Segmentation`.
        plan_params: the plan stage's ``Params``.
        options: symmetry options.
        gap_h_m, support_min_overlap_m, support_tol_m: "rests on" for the support rule.
        progress: optional object with ``advance()``.

    Returns:
        A new ``ActivityInstances`` (instances re-posed, ``verdicts`` filled).
    """
    import dataclasses

    if not acts.instances:
        return acts
    size = acts.instances[0].object_size_m
    supports = _supports(acts, size, gap_h_m, support_min_overlap_m, support_tol_m)
    checked = _check(panda, acts, segmentation, plan_params, options, supports, progress)
    insts = acts.instances
    new, verdicts = [], []
    for inst, c in zip(insts, checked, strict=True):
        v, source = c.verdict, inst.source
        if c.slot >= 0 and c.slot != inst.index:  # picks from another slot of its pile
            source = insts[c.slot].source
            v = dataclasses.replace(v, source_drawn=inst.source)
        new.append(dataclasses.replace(inst, T_world_O1=c.T_world_O1, T_world_O2=c.T_world_O2,
                                       source=source))
        verdicts.append(v)
    return dataclasses.replace(acts, instances=new, verdicts=verdicts)


def subset_evaluator(panda: Any, segmentation: Any, plan_params: Any,
                     options: FeasibilityOptions) -> Callable[..., tuple[list[Verdict], Any]]:
    """``(acts, members, q_start, stop_early=False) -> (verdicts of members, q_end)``: the
    analysis of the instances ``members`` of ``acts`` only, from ``q_start`` (tiles: no
    support rule), for :func:`stages.instances.stations.place_stations`."""

    def evaluate(acts: Any, members: Sequence[int], q_start: Any,
                 stop_early: bool = False) -> tuple[list[Verdict], Any]:
        checked = _check(panda, acts, segmentation, plan_params, options, None, None,
                         only=list(members), q_start=q_start, stop_early=stop_early)
        q_end = checked[-1].q_end if checked else q_start
        return [c.verdict for c in checked], q_end

    return evaluate


def summary_lines(acts: Any) -> list[str]:
    """The human summary printed when the stage runs: counts, then one line per refusal."""
    n = len(acts.instances)
    bad = acts.infeasible()
    turned = sum(1 for v in acts.verdicts if v.pick_turn_deg or v.place_turn_deg)
    lines = [f"{n - len(bad)} of {n} {acts.kind}s feasible before planning"
             + (f", {turned} turned by symmetry" if turned else "")]
    lines += [f"  infeasible: {v.reason}" for v in bad.values()]
    return lines
