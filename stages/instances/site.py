"""Automatic site layout: where the piles go when the user does not fix them (pure core).

A layout with ``pile = "auto"`` (or ``pile = { auto = true, ... }``) gets one pile per base
stop, more when a stop serves more bricks than ``rows x cols x max_layers`` (piles never grow
past ``max_layers``). Each pile's pose is chosen among candidates on rings around its stop
(radii :data:`RING_RADII_M`, every :data:`RING_STEP_DEG` degrees) by the rules the
hand-placed layouts follow (pipeline.toml, "Workspace"), all checked, none assumed:

* the pile is turned either so the demonstration's carry direction (the demonstrated O2
  seen from O1, in O1's frame) points from the pile at the centroid of the goals it serves,
  or as the goals are (either way round); preferred are poses where the carry leaves
  forward (within 60 degrees of the goals) and the brick turns little (mean <= 30 degrees,
  modulo its symmetry: larger turns slipped bricks in the fingers, development seed 0);
* its footprint keeps ``clear_m`` from every goal brick (the wall's footprint), from every
  other pile and from the robot's own footprint (:data:`BASE_CLEAR_M` around the base axis);
  with ``base_boxes`` (the robot's base link at every stop), it keeps ``base_clear_m`` from
  the base at every other stop too: a pile keeps its bricks while the base works at the next
  stop (those of refused instances for good), and a base that stands in them is refused
  (``stages.common.collision.base_clash``);
* every carry line (pile centre to goal centre, in the plane) keeps at least
  ``axis_clear_m`` from the base axis (closer, the elbow folds to its limit: measured with
  the former layout 1) and passes no other pile closer than ``clear_m``;
* preferred are piles whose farthest brick is within :data:`PICK_REACH_M` of the stop;
* among the candidates that pass, the one that keeps farthest from the rays base -> goal
  the arm reaches along (up to :data:`ARM_CLEAR_M` beyond its own radius; the hand-placed
  piles stand beside the robot, not between it and the wall), then with the largest
  smallest carry-line distance to the base axis (capped at :data:`AXIS_ENOUGH_M`, beyond
  which it does not help), then the smaller carry rotation, then the ring nearest
  :data:`PREFERRED_RADIUS_M` wins.

Whether the robot can then carry each brick is decided, like for hand-placed piles, by the
feasibility analysis (:mod:`stages.instances.feasibility`). The choice is recorded
(``ActivityInstances.site``), drawn in Rerun and listed in the report.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]

RING_RADII_M = (0.33, 0.40, 0.47, 0.54, 0.61, 0.68)
RING_STEP_DEG = 10.0
PREFERRED_RADIUS_M = 0.47
BASE_CLEAR_M = 0.22
AXIS_ENOUGH_M = 0.32
#: Wanted clearance of the pile's edge from the rays base -> goal the arm reaches along [m].
ARM_CLEAR_M = 0.10
#: One pile serves goals within this bearing sector seen from its base stop [deg]: carry
#: lines to goals spread wider pass near the base axis (a 300-degree arc around one stop:
#: 0.01 m with one pile per stop, development case of issue 12).
SECTOR_MAX_DEG = 90.0
#: A pile's farthest corner stays this close to its stop's base axis [m] (development cases
#: of issue 12, a U wall and an arc of radius 0.9 m: picks 0.67-0.68 m from the stop failed
#: IK with the 0.2 rad margin, 0.63 m passed).
PICK_REACH_M = 0.70
#: The demonstrated carry direction must point within 60 degrees of the goals.
FORWARD_MIN_COS = 0.5
#: A mean carry turn up to this is "small" [rad] (modulo the brick's symmetry).
SMALL_TURN_RAD = np.radians(30.0)


@dataclass(frozen=True, eq=False)
class PilePlacement:
    """One automatically placed pile.

    Attributes:
        stop: base stop it serves.
        members: instance indices it holds, in pick order.
        T_world_pile: (4, 4) pile origin (bottom layer centre height).
        axis_clear_m: smallest distance of its carry lines from the base axis [m].
        rule: which rules held ("all" or the relaxed one).
        rows, cols: its layer pattern (narrower than asked where the asked one found no
            place).
    """

    stop: int
    members: NDArray[np.int64]
    T_world_pile: Array
    axis_clear_m: float
    rule: str
    rows: int = 2
    cols: int = 3


def pile_gaps(size_m: tuple[float, float, float], reach_xy_m: Array, noise_pos_m: float,
              noise_yaw_rad: float, clear_m: float, asked_m: tuple[float, float]
              ) -> tuple[float, float]:
    """Gaps ``(gap_l_m, gap_b_m)`` of an automatic pile: room for the open fingers between
    two bricks that both lie off their slots by the site noise.

    The open hand reaches ``reach_xy_m`` sideways around the brick it picks (object frame,
    within the brick's height: :func:`stages.common.collision.tool_reach_in_obj`). A brick
    off its slot by ``noise_pos_m`` in x, y and ``noise_yaw_rad`` moves a point at distance
    ``r`` from its centre by at most ``noise_pos_m + r sin(noise_yaw_rad)`` along either
    axis: the neighbour's face (``r`` = half the brick's diagonal) and the fingers, which
    follow the picked brick (``r = |reach|``), close in by at most the sum. The gap along
    each axis holds the reach beyond the brick's side, that closing and ``clear_m``; never
    less than asked.

    Example (the Panda's open fingers reach 0.0577 m from a brick's centre along its y,
    within its length along x; 3 mm / 1 deg noise, 5 mm clearance):
        >>> g = pile_gaps((0.1016, 0.0508, 0.0508), np.array([0.0508, 0.0577]), 0.003,
        ...               np.radians(1.0), 0.005, (0.02, 0.04))
        >>> [round(x, 4) for x in g]
        [0.02, 0.0456]
    """
    l, b, _ = size_m
    reach = np.asarray(reach_xy_m, dtype=float)
    s = np.sin(abs(noise_yaw_rad))
    closing = (noise_pos_m + 0.5 * np.hypot(l, b) * s) + (noise_pos_m + np.linalg.norm(reach) * s)
    need = reach - np.array([l, b]) / 2.0 + closing + clear_m
    return float(max(asked_m[0], need[0])), float(max(asked_m[1], need[1]))


def _sectors(g_xy: Array, idx: NDArray[np.int64], base_xy: Array,
             max_deg: float = None) -> list[NDArray[np.int64]]:  # type: ignore[assignment]
    """Split a stop's instances into equal bearing sectors (seen from the base) of at most
    :data:`SECTOR_MAX_DEG`, each in build order; one pile per sector.

    The cut is at the widest empty bearing gap, so a wall that surrounds the base (an arc
    of 300 degrees) is cut where it is open.

    Example:
        >>> xy = np.array([[np.cos(a), np.sin(a)] for a in np.radians([0, 40, 100, 170])])
        >>> [s.tolist() for s in _sectors(xy, np.arange(4), np.zeros(2))]
        [[0, 1], [2, 3]]
    """
    max_deg = SECTOR_MAX_DEG if max_deg is None else max_deg
    if len(idx) < 2:
        return [idx] if len(idx) else []
    d = g_xy[idx] - base_xy
    bear = np.arctan2(d[:, 1], d[:, 0])
    srt = np.sort(bear)
    gaps = np.diff(np.concatenate([srt, srt[:1] + 2 * np.pi]))
    cut = srt[(int(np.argmax(gaps)) + 1) % len(srt)]  # first bearing after the widest gap
    rel = np.mod(bear - cut, 2 * np.pi)
    span = float(rel.max())
    n = max(1, int(np.ceil(np.degrees(span) / max_deg - 1e-9)))
    sector = np.minimum((rel / max(span, 1e-12) * n).astype(int), n - 1)
    return [idx[sector == k] for k in range(n) if np.any(sector == k)]


def _yaw_options(base_xy: Array, base_yaw: float, r: float, a: float, centroid: Array,
                 d_yaw: float, aligned_yaw: float) -> tuple[float, ...]:
    """Pile yaws tried at a ring position: carry direction at the goals' centroid, and the
    goals' own yaw (both ways: the brick is symmetric, the carry direction is not)."""
    p = base_xy + r * np.array([np.cos(base_yaw + a), np.sin(base_yaw + a)])
    to_c = centroid - p
    return (float(np.arctan2(to_c[1], to_c[0])) - d_yaw, aligned_yaw, aligned_yaw + np.pi)


def _seg_dist(p: Array, a: Array, b: Array) -> Array:
    """Distance of point ``p`` (2,) from segments ``a[i] -> b[i]`` (n, 2)."""
    d = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / L2, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - p, axis=1)


def _rect_clearance(c: Array, yaw: float, half: Array, pts: Array) -> Array:
    """Distance of points (n, 2) from a rectangle (centre, yaw, half extents); 0 inside."""
    R = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    q = np.abs((pts - c) @ R.T) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1)


def place_piles(
    T_world_goal: Array,
    stop: NDArray[np.int64],
    base_poses: Array,
    size_m: tuple[float, float, float],
    rows: int,
    cols: int,
    gap_l_m: float,
    gap_b_m: float,
    max_layers: int,
    carry_dir_obj: Array,
    clear_m: float = 0.08,
    axis_clear_m: float = 0.22,
    base_boxes: Sequence[tuple[Array, Sequence[float]]] = (),
    base_clear_m: float = 0.02,
) -> list[PilePlacement]:
    """Piles for every base stop (see the module docstring).

    Args:
        T_world_goal: (N, 4, 4) goal poses, in build order.
        stop: (N,) base stop of each instance.
        base_poses: (S, 4, 4) the stops.
        size_m: brick (l, b, h) [m].
        rows, cols, gap_l_m, gap_b_m: the pile's layer pattern.
        max_layers: most layers a pile may have.
        carry_dir_obj: (2,) the demonstrated carry direction in the pile object's frame.
        clear_m: footprint clearance to goals, other piles and carry lines [m].
        axis_clear_m: carry lines keep this from the base axis [m].
        base_boxes: ``(T_world_box, size_m)`` of the robot's base link at each stop (empty:
            not checked).
        base_clear_m: a pile's footprint keeps this from every stop's base link [m].

    Returns:
        The piles in the order of their first instance. Where no candidate fits the asked
        ``rows x cols`` pattern, narrower patterns (1 x cols, 1 x 2, 1 x 1: more piles of
        fewer bricks) are tried for the whole site.

    Raises:
        ValueError: no pattern finds a place for every pile.
    """
    patterns = [(rows, cols)] + [p for p in ((1, cols), (1, 2), (1, 1)) if p != (rows, cols)
                                 and p[0] * p[1] < rows * cols]
    last: ValueError | None = None
    for pr, pc in patterns:
        try:
            return _place(T_world_goal, stop, base_poses, size_m, pr, pc, gap_l_m, gap_b_m,
                          max_layers, carry_dir_obj, clear_m, axis_clear_m, base_boxes,
                          base_clear_m)
        except ValueError as exc:
            last = exc
    assert last is not None
    raise last


def _place(T_world_goal: Array, stop: NDArray[np.int64], base_poses: Array,
           size_m: tuple[float, float, float], rows: int, cols: int, gap_l_m: float,
           gap_b_m: float, max_layers: int, carry_dir_obj: Array, clear_m: float,
           axis_clear_m: float, base_boxes: Sequence[tuple[Array, Sequence[float]]] = (),
           base_clear_m: float = 0.02) -> list[PilePlacement]:
    from stages.common.collision import box_gap

    l, b, h = size_m
    goals = np.asarray(T_world_goal, dtype=float)
    g_xy = goals[:, :2, 3]
    # goal footprints as sample points (corners and centre) for the clearance test
    corners = np.array([[sx * l / 2, sy * b / 2, 0.0, 1.0] for sx in (-1, 0, 1)
                        for sy in (-1, 0, 1)])
    g_pts = np.einsum("nij,kj->nki", goals, corners)[:, :, :2].reshape(-1, 2)
    half = np.array([(rows * (l + gap_l_m) - gap_l_m) / 2, (cols * (b + gap_b_m) - gap_b_m) / 2])
    radius = float(np.linalg.norm(half))
    cap = rows * cols * max_layers
    d = np.asarray(carry_dir_obj, dtype=float)[:2]
    d_yaw = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-9 else np.pi / 2
    placed: list[PilePlacement] = []
    chunks: list[tuple[int, NDArray[np.int64]]] = []
    for s in range(len(base_poses)):
        for sector in _sectors(g_xy, np.flatnonzero(stop == s), base_poses[s][:2, 3]):
            for c in range(0, len(sector), cap):
                chunks.append((s, sector[c:c + cap]))
    chunks.sort(key=lambda sc: int(sc[1][0]))
    for s, idx in chunks:
        B = np.asarray(base_poses[s], dtype=float)
        base_xy = B[:2, 3]
        base_yaw = float(np.arctan2(B[1, 0], B[0, 0]))
        centroid = g_xy[idx].mean(axis=0)
        best: tuple[tuple[float, ...], Array, float, str] | None = None
        for r in RING_RADII_M:
            gy_all = np.arctan2(goals[idx, 1, 0], goals[idx, 0, 0])
            aligned_yaw = float(np.angle(np.mean(np.exp(2j * gy_all)))) / 2  # mod 180
            angles = np.radians(np.arange(-180.0, 180.0, RING_STEP_DEG))
            for a, yaw in ((a0, y0) for a0 in angles
                           for y0 in _yaw_options(base_xy, base_yaw, r, a0, centroid, d_yaw,
                                                  aligned_yaw)):
                p = base_xy + r * np.array([np.cos(base_yaw + a), np.sin(base_yaw + a)])
                to_c = centroid - p
                c_dir = np.array([np.cos(yaw + d_yaw), np.sin(yaw + d_yaw)])
                forward = float(c_dir @ to_c / max(np.linalg.norm(to_c), 1e-9))
                ok = True
                # footprint clear of the wall, the other piles and the robot
                if np.min(_rect_clearance(p, yaw, half, g_pts)) < clear_m:
                    ok = False
                if ok and np.min(_rect_clearance(p, yaw, half, base_xy[None])) < BASE_CLEAR_M:
                    ok = False
                if ok and any(np.linalg.norm(p - q.T_world_pile[:2, 3]) < 2 * radius + clear_m
                              for q in placed):
                    ok = False
                if ok and base_boxes:  # ... and of the base at every stop (one layer high)
                    T_p = se3.trans(p[0], p[1], h / 2.0) @ se3.rot_z(yaw)
                    s_p = (2.0 * half[0], 2.0 * half[1], h)
                    ok = all(box_gap(T_p, s_p, T_b, s_b) >= base_clear_m
                             for T_b, s_b in base_boxes)
                if not ok:
                    continue
                axis = float(np.min(_seg_dist(base_xy, np.repeat(p[None], len(idx), 0),
                                              g_xy[idx])))
                rule = "all"
                # carry lines of this pile and of the piles placed before keep off the piles
                crosses = any(np.min(_seg_dist(q.T_world_pile[:2, 3],
                                               np.repeat(p[None], len(idx), 0), g_xy[idx]))
                              < radius + clear_m for q in placed)
                crosses |= any(np.min(_seg_dist(p, np.repeat(q.T_world_pile[:2, 3][None],
                                                             len(q.members), 0),
                                                g_xy[q.members])) < radius + clear_m
                               for q in placed)
                if crosses:
                    rule = "carry line near another pile"
                if axis < axis_clear_m:
                    rule = f"carry line {axis:.2f} m from the base axis"
                # the arm reaches its goals over the rays base -> goal: keep the pile from
                # under them (soft: an arc around the robot leaves no such place)
                arm = float(np.min(_seg_dist(p, np.repeat(base_xy[None], len(idx), 0),
                                             g_xy[idx])))
                turn = np.abs(np.angle(np.exp(2j * (gy_all - yaw)))) / 2  # modulo the symmetry
                # the demonstrated carry leaves the pile forward (towards the goals) and the
                # brick turns little on the way (a large turn slips it in the fingers)
                # every brick of the pile within the arm's reach at floor height
                key = (float(r + radius <= PICK_REACH_M), float(rule == "all"),
                       float(forward >= FORWARD_MIN_COS),
                       float(turn.mean() <= SMALL_TURN_RAD), min(arm, radius + ARM_CLEAR_M),
                       min(axis, AXIS_ENOUGH_M), -float(turn.mean()),
                       -abs(r - PREFERRED_RADIUS_M))
                if best is None or key > best[0]:
                    T = se3.trans(p[0], p[1], h / 2.0) @ se3.rot_z(yaw)
                    best = (key, T, axis, rule)
        if best is None:
            raise ValueError(f"no place for a pile at base stop {s}: every candidate "
                             f"within {RING_RADII_M[-1]:g} m overlaps the wall or the robot")
        placed.append(PilePlacement(s, idx.astype(np.int64), best[1], best[2], best[3], rows,
                                    cols))
    return placed


def site_markdown(activities: list[tuple[str, Array, list[dict]]]) -> str:
    """Markdown table of what each activity's site is: its base stops and its piles.

    Args:
        activities: (activity name, (S, 4, 4) base stops, ``ActivityInstances.site`` records).

    Returns:
        One row per activity: the stops as (x, y, yaw) and every automatically placed pile
        (stop, position, bricks x layers, its rule); "as written" where the layout fixes
        the piles or stacks by hand.

    Example:
        >>> md = site_markdown([("a", np.eye(4)[None], [{"id": "pile0", "stop": 0, "x": 0.1,
        ...     "y": 0.4, "yaw_deg": 90.0, "bricks": 6, "layers": 1, "rule": "all",
        ...     "carry_axis_clear_m": 0.3}])])
        >>> md.splitlines()[2][:60]
        '| a | 1: (0.00, 0.00, 0 deg) | pile0 at stop 0: (0.10, 0.40,'
    """
    lines = ["| activity | base stops (x, y, yaw) | piles placed automatically |",
             "|---|---|---|"]
    for name, stops, site in activities:
        S = np.asarray(stops, dtype=float).reshape(-1, 4, 4)
        st = "; ".join(f"({T[0, 3]:.2f}, {T[1, 3]:.2f}, "
                       f"{np.degrees(np.arctan2(T[1, 0], T[0, 0])):.0f} deg)" for T in S)
        piles = "; ".join(_site_entry(r) for r in site) or "as written in the layout"
        lines.append(f"| {name} | {len(S)}: {st} | {piles} |")
    return "\n".join(lines) + "\n"


def _site_entry(r: dict) -> str:
    """One automatically placed pile (bricks, layers, carry clearance) or tile station (a
    station has no brick count or carry line: only where it stands and its rule)."""
    head = (f"{r.get('id')} at stop {r.get('stop')}: ({r.get('x', 0.0):.2f}, "
            f"{r.get('y', 0.0):.2f}, {r.get('yaw_deg', 0.0):.0f} deg)")
    rule = "" if r.get("rule") == "all" else f" ({r.get('rule')})"
    if r.get("bricks") is None:
        return f"{head}, station{rule}"
    return (f"{head}, {r.get('bricks')} bricks in {r.get('layers')} layer(s), carry "
            f"{r.get('carry_axis_clear_m', 0.0):.2f} m off the axis{rule}")
