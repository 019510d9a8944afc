"""Tile stations placed automatically: one per base stop, from reach + collision analysis.

When a ceiling layout does not fix its station (``stack = "auto"``, or a ``stack`` table
without ``pose``), every base stop gets its own magazine station (``frame = "base"``), and
its pose is chosen from a small candidate set around the stop (:class:`StationSearch`):
stations beside the stop's tiles, offset from the mean of their goals along and across the
direction in which they lie (seen from the base), at a few heights, turned like the tiles
(up to the square tile's 90 degrees) with their front towards the base. A candidate whose
rails, posts or tile overlap the frame, a goal or another station is dropped (geometry).

The rest is decided by the feasibility analysis (:mod:`stages.instances.feasibility`, the
plan stage's own planner with its collision checks): for each stop in build order, every
kept candidate is tried on the whole transferred motion of each tile of that stop (the
instances of the earlier stops with their chosen stations, from where the robot ends after
them; the stations of later stops are left out until chosen, and the final analysis checks
the whole activity with all of them). The candidate with the most tiles feasible in build
order wins; ties go to the largest joint margin along the guided motions (per tile the mean
over its configurations of their smallest joint margin, the free transit left out; the
smallest alone is the planner's outer margin, where Mode 2 holds a joint, for most
candidates alike), the smallest over the stop's tiles, then to candidate order. A candidate
is abandoned at its first infeasible tile, so the search costs at most one feasibility run
per kept candidate and stop. The choice is recorded in the instances artifact (``site``:
``what = "station"``), shown in Rerun and logged.

Without the feasibility analysis (``feasibility = false``) the clear candidate nearest
:data:`PROVISIONAL_POSE` is used and recorded as ``rule = "nearest clear candidate (not
checked)"``.

Example (the candidate set around a base at the origin with its tiles straight ahead):
    >>> c = candidate_poses(np.eye(4), se3.trans(0.4, 0.0, 0.8)[None], StationSearch())
    >>> c[0][0]
    PlanarPose(x=0.4, y=0.6, z=0.55, yaw_deg=0.0)
    >>> c[2][0]  # on the right, turned so that its front faces the base
    PlanarPose(x=0.4, y=-0.6, z=0.55, yaw_deg=180.0)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.instances.params import PROVISIONAL_STATION_POSE, PlanarPose

Array = NDArray[np.float64]

#: The provisional station in a stop's base frame (before the choice): defined with the layout
#: tables that record it (:data:`stages.instances.params.PROVISIONAL_STATION_POSE`).
PROVISIONAL_POSE = PROVISIONAL_STATION_POSE


@dataclass(frozen=True)
class StationSearch:
    """The candidate station poses around a base stop (see the module docstring).

    Positions are given in the stop's *work frame*: origin at the mean of the stop's tile
    goals (xy, seen from the base), x ("forward") along the direction from the base axis to
    that point, y ("side") to its left; heights in the base frame. The bundled demonstrations
    pick their tile 0.30-0.34 m to the side of the goal and 0.5 m below it, turned like it.

    The defaults were chosen on tile_demo_1 and tile_demo_2 only (tuning data; docs/
    DECISIONS.md, "Ceiling tiles"): of 12 candidates (forward 0 / -0.10 / -0.25 m, side
    +-0.5 / +-0.6 m) the chosen ones were all forward 0 or -0.10 m, side +0.5 or +0.6 m;
    on the right (-0.6 m) one position also worked. Each candidate costs up to one
    feasibility run per stop, so the set is kept at six.

    Attributes:
        forward_m: offsets along the work direction [m] (negative: towards the base).
        side_m: offsets to the left (negative: right) [m].
        heights_m: heights of the presented tile's centre above the base [m].
        yaws_deg: station yaws relative to the mean goal yaw of the stop's tiles [deg].
    """

    forward_m: tuple[float, ...] = (0.0, -0.10)
    side_m: tuple[float, ...] = (0.60, 0.50, -0.60)
    heights_m: tuple[float, ...] = (0.55,)
    yaws_deg: tuple[float, ...] = (0.0,)


def work_frame(T_world_stop: Array, T_world_goals: Array) -> tuple[Array, float, float]:
    """(mean goal xy, work direction [rad], mean goal yaw [rad]) in the stop's base frame."""
    local = np.einsum("ij,njk->nik", se3.inv(np.asarray(T_world_stop, dtype=float)),
                      np.asarray(T_world_goals, dtype=float).reshape(-1, 4, 4))
    m = local[:, :2, 3].mean(axis=0)
    a0 = float(np.arctan2(m[1], m[0])) if np.hypot(*m) > 1e-9 else 0.0
    yaw = float(np.arctan2(np.sin(4 * np.arctan2(local[:, 1, 0], local[:, 0, 0])).mean(),
                           np.cos(4 * np.arctan2(local[:, 1, 0], local[:, 0, 0])).mean()) / 4)
    return m, a0, yaw


#: A station keeps the tiles' yaw unless a quarter or half turn (the square tile's symmetry)
#: points its front (-y, the pad edge) this much more directly at the base [rad] (chosen on
#: tile_demo_2, position 3: a quarter turn gaining 7 degrees of facing put the tile's lift-off
#: across the station, and the tile came off the pad in simulation).
FACING_GAIN_RAD = np.radians(30.0)


def _facing(yaw: float, xy: Array) -> float:
    """``yaw`` plus the multiple of 90 degrees (a square tile's symmetry) that turns the
    station's front (-y, where the pad goes) most towards the base axis, if that gains more
    than :data:`FACING_GAIN_RAD` over ``yaw`` itself."""
    to_base = -np.asarray(xy, dtype=float) / max(float(np.hypot(*xy)), 1e-12)

    def angle(k: int) -> float:
        a = yaw + k * np.pi / 2
        return float(np.arccos(np.clip(np.array([np.sin(a), -np.cos(a)]) @ to_base, -1, 1)))

    best = min(range(4), key=angle)
    return yaw + best * np.pi / 2 if angle(0) - angle(best) > FACING_GAIN_RAD else yaw


def candidate_poses(T_world_stop: Array, T_world_goals: Array, search: StationSearch
                    ) -> list[tuple[PlanarPose, Array]]:
    """Candidate stations ``(pose in the stop's base frame, T_world_station)``, in order
    (yaws innermost, then heights, sides, forward offsets).

    The mean goal yaw is taken modulo 90 degrees (a square tile's symmetry), and each
    station turned by the multiple of 90 degrees that puts its front (-y: the grasp's pad
    edge, :mod:`stages.common.grasp`) towards the base.
    """
    m, a0, yaw0 = work_frame(T_world_stop, T_world_goals)
    u = np.array([np.cos(a0), np.sin(a0)])
    v = np.array([-u[1], u[0]])
    out = []
    for f in search.forward_m:
        for sd in search.side_m:
            xy = m + f * u + sd * v
            for z in search.heights_m:
                for dyaw in search.yaws_deg:
                    yaw = _facing(yaw0 + np.radians(dyaw), xy)
                    yaw_deg = float(np.degrees(np.arctan2(np.sin(yaw), np.cos(yaw))))
                    pose = PlanarPose(round(float(xy[0]), 6), round(float(xy[1]), 6),
                                      float(z), round(yaw_deg, 6))
                    out.append((pose, np.asarray(T_world_stop, dtype=float) @ pose.T))
    return out


def station_boxes(stack: Any, T_world_station: Array, size_m: tuple[float, float, float],
                  group: int, stop: int = -1) -> list:
    """The rails and posts of station ``group`` (ids ``stack<g>_station0_*``), travelling
    with base stop ``stop`` (-1: fixed in the world)."""
    from stages.instances import sources

    return sources.station_rails(stack, T_world_station, size_m, f"stack{group}_station0",
                                 stop)


def clear_of(T_world_station: Array, boxes: Sequence[Any], size_m: tuple[float, float, float],
             others: Sequence[Any], goals: Array, tol_m: float) -> bool:
    """The station (``boxes`` and its tile) overlaps none of ``others`` (static boxes of the
    scene) and no goal."""
    from stages.instances.checks import find_overlaps

    size = np.asarray(size_m, dtype=float)
    mine = [np.asarray(T_world_station, dtype=float)] + [b.T_world_box for b in boxes]
    mine_s = [size] + [np.asarray(b.size_m, dtype=float) for b in boxes]
    rest = [b.T_world_box for b in others] + list(np.asarray(goals).reshape(-1, 4, 4))
    rest_s = [np.asarray(b.size_m, dtype=float) for b in others] + [size] * len(goals)
    if not rest:
        return True
    T = np.concatenate([np.stack(mine), np.stack(rest)])
    S = np.concatenate([np.stack(mine_s), np.stack(rest_s)])
    pairs = find_overlaps(T, S, tol_m)
    k = len(mine)
    return not any((a < k) != (b < k) for a, b in np.asarray(pairs).reshape(-1, 2).tolist())


def stop_groups(acts: Any) -> list[tuple[int, list[int]]]:
    """``(stop, instance indices)`` per base stop with tiles, in order of first use (the
    ``stack<g>`` numbering of :func:`stages.instances.core._sources`)."""
    stops = []
    for inst in acts.instances:
        hit = [s for s, T in enumerate(acts.base_poses)
               if np.allclose(T, inst.T_world_base, atol=1e-9)]
        stops.append(hit[0] if hit else -1)
    order = sorted(set(stops))
    return [(s, [i for i, x in enumerate(stops) if x == s]) for s in order]


def with_station(acts: Any, group: int, members: Sequence[int], T_world_station: Array,
                 stack: Any, stop: int = -1) -> Any:
    """``acts`` with station ``group`` at ``T_world_station`` (its tiles' O1' and boxes),
    travelling with base stop ``stop``."""
    size = acts.instances[members[0]].object_size_m
    prefix = f"stack{group}_"
    boxes = [b for b in acts.static_boxes if not b.id.startswith(prefix)]
    boxes += station_boxes(stack, T_world_station, size, group, stop)
    insts = list(acts.instances)
    for i in members:
        insts[i] = dataclasses.replace(insts[i], T_world_O1=np.asarray(T_world_station).copy())
    return dataclasses.replace(acts, instances=insts, static_boxes=boxes)


def _record(group: int, stop: int, pose: PlanarPose, T: Array, rule: str, **extra: Any
            ) -> dict[str, Any]:
    yaw = float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))
    rec = {"what": "station", "id": f"stack{group}", "stop": int(stop),
           "x": round(float(T[0, 3]), 4), "y": round(float(T[1, 3]), 4),
           "z": round(float(T[2, 3]), 4), "yaw_deg": round(yaw, 2),
           "in_base": [pose.x, pose.y, pose.z, pose.yaw_deg], "rule": rule, **extra}
    rec["label"] = (f"stack{group} (auto, stop {stop}): base frame ({pose.x:.2f}, {pose.y:.2f}, "
                    f"{pose.z:.2f}) m, yaw {pose.yaw_deg:.0f} deg; {rule}")
    return rec


def place_stations(acts: Any, stack: Any, search: StationSearch, overlap_tol_m: float,
                   evaluate: Callable[..., tuple[list[Any], Any]] | None
                   ) -> Any:
    """Choose every stop's station (see the module docstring).

    Args:
        acts: :class:`stages.common.activity.ActivityInstances` of a tile activity whose
            stations are provisional (one per stop, ``stack<g>_station0_*`` boxes).
        stack: the layout's :class:`~stages.instances.params.TileStackSpec` (rails).
        search: the candidate set.
        overlap_tol_m: interpenetration allowed before boxes overlap [m].
        evaluate: ``(acts_prefix, members, q_start, stop_early) -> (verdicts of members,
            q_end)``: the feasibility analysis of the tiles ``members`` of ``acts_prefix``
            (the instances up to the stop's last one) from ``q_start`` (None: the
            activity's start), stopping at the first infeasible one if ``stop_early``
            (:func:`stages.instances.feasibility.subset_evaluator`); None: take the first
            clear candidate.

    Returns:
        ``acts`` with the chosen stations and a ``site`` record per station.

    Raises:
        ValueError: a stop has no candidate clear of the scene.
    """
    groups = stop_groups(acts)
    goals = np.stack([i.T_world_O2 for i in acts.instances])
    site = [r for r in acts.site if r.get("what") != "station"]
    q = None
    for g, (stop, members) in enumerate(groups):
        T_stop = np.asarray(acts.base_poses[stop], dtype=float)
        size = acts.instances[members[0]].object_size_m
        # what stands there while the base is at this stop: the fixed boxes (the stations of
        # the other stops travel with the base, so they are elsewhere then)
        others = [b for b in acts.static_boxes
                  if not b.id.startswith(f"stack{g}_") and b.stop in (-1, stop)]
        clear = []
        for pose, T in candidate_poses(T_stop, goals[members], search):
            if clear_of(T, station_boxes(stack, T, size, g, stop), size, others, goals,
                        overlap_tol_m):
                clear.append((pose, T))
        if not clear:
            raise ValueError(f"no candidate station at stop {stop} is clear of the frame, "
                             "the goals and the other stations; place the station by hand")
        if evaluate is None:  # the clear candidate nearest the provisional pose
            pose, T = min(clear, key=lambda c: float(np.hypot(c[0].x - PROVISIONAL_POSE.x,
                                                               c[0].y - PROVISIONAL_POSE.y)))
            acts = with_station(acts, g, members, T, stack, stop)
            site.append(_record(g, stop, pose, T, "nearest clear candidate (not checked)",
                                candidates=len(clear)))
            continue
        last = max(members)
        best: tuple[tuple[int, float], int, Any, Any, Any] | None = None
        tried = 0
        scores: list[list[Any]] = []
        for k, (pose, T) in enumerate(clear):
            trial = with_station(acts, g, members, T, stack, stop)
            # the instances up to this stop's last, without the stations not chosen yet
            later = tuple(f"stack{h}_" for h in range(g + 1, len(groups)))
            prefix = dataclasses.replace(
                trial, instances=trial.instances[:last + 1],
                static_boxes=[b for b in trial.static_boxes if not b.id.startswith(later)])
            # only the tiles feasible in build order count: stop at the first infeasible one
            verdicts, q_end = evaluate(prefix, members, q, stop_early=True)
            tried += 1
            ok = 0
            for v in verdicts:
                if not v.feasible:
                    break
                ok += 1
            margins = [v.mean_margin_rad for v in verdicts[:ok]
                       if np.isfinite(v.mean_margin_rad)]
            key = (ok, min(margins) if ok == len(members) and margins else -np.inf)
            scores.append([k, ok, None if not np.isfinite(key[1]) else round(key[1], 4)])
            if best is None or key > best[0]:
                best = (key, k, pose, T, q_end)
        assert best is not None
        (ok, margin), k, pose, T, q_end = best
        acts = with_station(acts, g, members, T, stack, stop)
        q = q_end
        rule = (f"{ok} of {len(members)} tiles feasible, mean joint margin "
                f"{margin:.3f} rad" if ok == len(members) else
                f"best candidate: only {ok} of {len(members)} tiles feasible")
        site.append(_record(g, stop, pose, T, rule, candidates=len(clear), tried=tried,
                            feasible_tiles=int(ok), margin_rad=None if not np.isfinite(margin)
                            else round(float(margin), 4), candidate=int(k),
                            scores=scores))
    return dataclasses.replace(acts, site=site)
