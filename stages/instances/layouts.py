"""Goal poses of construction layouts: the paper's ``T_{i,j,k}`` equations (pure maths).

Notation (paper, Section V "Generation of Task Instances"): ``B`` is the pose of the first
object ``T_{1,1,1}``; ``X(t)``, ``Y(t)``, ``Z(t)`` translate along the local axes, ``R(theta)``
rotates about the local z; ``l, b, h`` are the object's length, breadth and height (object
frame x, y, z; docs/ARCHITECTURE.md) and ``eps_l, eps_b, eps_h`` the joint gaps; ``delta`` is
the stretcher-bond offset and ``Delta(k, delta) = delta`` on even courses, 0 on odd ones.

Interpretation choices (the paper's equations are written in a brick frame whose y is the
course direction and leave some terms implicit; each choice is tested):

* Along a course we step ``X(l + eps_l)`` (our object x is the brick length).
* The course offset is taken relative to course 1, ``T_{1,k} = B Z((k-1)(h + eps_h))
  X(Delta(k, delta))``, so even courses are offset and odd ones aligned (stretcher bond); the
  paper's cumulative form would rack every course by another ``delta``.
* Arcs: the paper's recursion ``Q_i = Q_{i-1} X(s) R(theta)`` gives chord frames; each brick
  is ``P_i = Q_i R(-theta/2)`` with ``Q_1 = B R(theta/2)``, i.e. ``P_i = P_{i-1} R(theta/2)
  X(s) R(theta/2)``: brick centres on the circle, each brick tangent to it (the literal
  ``Q_i`` also has its centres on a circle, but each brick is yawed ``theta/2`` off the
  tangent at its centre, so the wall face zig-zags).
  ``theta = arc / (beta - 1)`` so the last brick sits at the arc's end angle; ``s = 2 r
  sin(theta/2)``. Even courses are turned by ``delta / r`` about the arc centre.
* Corners: ``l' = (l + b) / 2``. At the corner the step is ``X(l' + eps_l) Y(s (l - b)/2)
  R(s 90deg)`` on odd courses (the turned brick owns the corner) and ``X((l - b)/2)
  Y(s (l' + eps_l)) R(s 90deg)`` on even courses (run 1's last brick owns it): the ``l'`` term
  alternates between X and Y as in the paper's equation; the lateral ``(l - b)/2`` term (left
  implicit in the paper) makes the corner an L instead of a T. On even courses run 1 starts
  at ``X(b + eps_l)``, which the corner bond dictates (the half-bond when ``l = 2b + eps_l``).
* Polylines: runs between 2D vertices along the wall's centre line, right-angle corners; the
  corner square belongs to the outgoing run on odd courses and the incoming run on even ones.
  A run holds as many whole bricks as fit; a remainder is left at the run's end.
* Ceilings: the seat poses of :func:`stages.common.ceiling.seat_poses`; with ``eps = pitch -
  tile side`` they equal the paper's ``T_{i,1} = T_{i-1,1} Y(b + eps_b)``, ``T_{1,j} =
  T_{1,j-1} X(l + eps_l)``.

All generators return goal poses in build order (course by course, along the wall) and the
1-based ``(i, j, k)`` of each: ``i`` the position along the course, ``j`` the run (1 for a
straight or arc wall), ``k`` the course.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import ceiling, se3

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Tolerance [rad] on a polyline corner's turn being +-90 degrees.
CORNER_ANGLE_TOL_RAD = 1e-6
#: Guard [m] added when counting how many whole bricks fit a run (float round-off).
FIT_EPS_M = 1e-9


@dataclass(frozen=True, eq=False)
class Goals:
    """Goal poses of a layout in build order.

    Attributes:
        T_world_obj: (N, 4, 4) goal poses.
        ijk: (N, 3) 1-based indices (i along the course, j run, k course).
    """

    T_world_obj: Array
    ijk: IntArray


def delta(k: int | IntArray, offset_m: float) -> float | Array:
    """The paper's ``Delta(k, delta)``: the offset on even courses, 0 on odd ones.

    Example:
        >>> delta(1, 0.05), delta(2, 0.05)
        (0.0, 0.05)
    """
    k = np.asarray(k)
    out = np.where(k % 2 == 0, float(offset_m), 0.0)
    return float(out) if out.ndim == 0 else out


def _yaw_poses(p: Array, yaw_rad: Array) -> Array:
    """(N, 4, 4) poses with z up, yaw about z and positions ``p`` (N, 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.zeros((len(p), 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, :3, 3] = p
    return T


def _course_grid(courses: int, per_course: int, offset_m: float,
                 rack_back: bool) -> tuple[IntArray, IntArray]:
    """(course k, index i) of every brick in build order.

    With ``rack_back`` and a stretcher offset, even courses hold ``per_course - 1`` bricks
    (the wall's ends are "racked back"): otherwise the last brick of an offset course would
    overhang the course below by delta and, at delta = l / 2, tip over (its centre of mass
    sits on the edge of its support).
    """
    kk, ii = (a.ravel() for a in np.meshgrid(np.arange(1, courses + 1),
                                             np.arange(1, per_course + 1), indexing="ij"))
    if rack_back and offset_m > 0.0:
        keep = ~((kk % 2 == 0) & (ii == per_course))
        kk, ii = kk[keep], ii[keep]
    return kk, ii


def straight_wall(
    T_world_B: Array,
    courses: int,
    per_course: int,
    size_m: tuple[float, float, float],
    gap_l_m: float,
    gap_h_m: float,
    offset_m: float,
    rack_back: bool = False,
) -> Goals:
    """Straight wall along B's x.

    ``T_{i,k} = B Z((k-1)(h + eps_h)) X(Delta(k, delta)) X((i-1)(l + eps_l))``.

    Args:
        T_world_B: (4, 4) pose of brick (1, 1, 1).
        courses: number of courses (alpha).
        per_course: bricks per course (beta).
        size_m: (l, b, h) [m].
        gap_l_m: joint gap along the course eps_l [m].
        gap_h_m: joint gap between courses eps_h [m].
        offset_m: stretcher offset delta of even courses [m].
        rack_back: even courses one brick shorter (no overhanging end brick).

    Example:
        >>> g = straight_wall(np.eye(4), 2, 2, (0.1016, 0.0508, 0.0508), 0.002, 0.0, 0.0518)
        >>> g.T_world_obj[:, :3, 3].round(4)
        array([[0.    , 0.    , 0.    ],
               [0.1036, 0.    , 0.    ],
               [0.0518, 0.    , 0.0508],
               [0.1554, 0.    , 0.0508]])
    """
    l, _, h = size_m
    kk, ii = _course_grid(courses, per_course, offset_m, rack_back)
    x = delta(kk, offset_m) + (ii - 1) * (l + gap_l_m)
    z = (kk - 1) * (h + gap_h_m)
    p_B = np.stack([x, np.zeros_like(x), z], axis=1)
    T_B_obj = _yaw_poses(p_B, np.zeros(len(p_B)))
    T = np.einsum("ij,njk->nik", np.asarray(T_world_B, dtype=float), T_B_obj)
    return Goals(T, np.stack([ii, np.ones_like(ii), kk], axis=1).astype(np.int64))


def arc_wall(
    T_world_B: Array,
    courses: int,
    per_course: int,
    size_m: tuple[float, float, float],
    radius_m: float,
    arc_rad: float,
    gap_h_m: float,
    offset_m: float,
    rack_back: bool = False,
) -> Goals:
    """Circular wall starting at B, turning left (``arc_rad > 0``) or right about a centre.

    The arc centre is ``B Y(sign(arc) r)``; brick ``i`` of an odd course sits at the angle
    ``(i - 1) theta``, ``theta = arc / (beta - 1)``, tangent to the circle of radius ``r``
    (the wall's centre line); even courses are turned on by ``delta / r``. Equivalent to the
    recursion ``P_i = P_{i-1} R(theta/2) X(2 r sin(theta/2)) R(theta/2)`` (module docstring).

    Args:
        T_world_B: (4, 4) pose of brick (1, 1, 1).
        courses: number of courses (alpha).
        per_course: bricks per course (beta), at least 2.
        size_m: (l, b, h) [m].
        radius_m: radius of the wall's centre line [m].
        arc_rad: signed angle from the first to the last brick of a course [rad].
        gap_h_m: joint gap between courses eps_h [m].
        offset_m: stretcher offset delta of even courses, along the arc [m].
        rack_back: even courses one brick shorter (no overhanging end brick).

    Example:
        >>> g = arc_wall(np.eye(4), 1, 3, (0.1016, 0.0508, 0.0508), 0.5, np.pi / 2, 0.0, 0.0)
        >>> g.T_world_obj[-1, :3, 3].round(4)  # a quarter circle: the end is at (r, r)
        array([0.5, 0.5, 0. ])
    """
    h = size_m[2]
    sign = 1.0 if arc_rad >= 0 else -1.0
    theta = abs(arc_rad) / (per_course - 1)
    kk, ii = _course_grid(courses, per_course, offset_m, rack_back)
    phi = np.asarray(sign * ((ii - 1) * theta + delta(kk, offset_m) / radius_m), dtype=float)
    # In B's frame: centre at (0, sign r); brick at centre + R(phi) (0, -sign r).
    p_B = np.stack([sign * radius_m * np.sin(phi),
                    sign * radius_m * (1.0 - np.cos(phi)),
                    (kk - 1) * (h + gap_h_m)], axis=1)
    T_B_obj = _yaw_poses(p_B, phi)
    T = np.einsum("ij,njk->nik", np.asarray(T_world_B, dtype=float), T_B_obj)
    return Goals(T, np.stack([ii, np.ones_like(ii), kk], axis=1).astype(np.int64))


def corner_wall(
    T_world_B: Array,
    courses: int,
    per_course: int,
    before_corner: int,
    size_m: tuple[float, float, float],
    gap_l_m: float,
    gap_h_m: float,
    turn: int = 1,
) -> Goals:
    """The paper's corner wall: along B's x, a 90 degree corner, then along B's +-y.

    Odd courses: bricks ``1..c`` along X, brick ``c+1`` turned (it owns the corner),
    ``T_{c+1} = T_c X(l' + eps_l) Y(s (l-b)/2) R(s 90deg)``. Even courses: run 1 starts at
    ``X(b + eps_l)``, its brick ``c`` owns the corner, ``T_{c+1} = T_c X((l-b)/2)
    Y(s (l' + eps_l)) R(s 90deg)``. Then ``X(l + eps_l)`` along run 2. ``l' = (l + b)/2``.

    Args:
        T_world_B: (4, 4) pose of brick (1, 1, 1).
        courses: number of courses (alpha).
        per_course: bricks per course (beta), the corner brick included.
        before_corner: bricks of run 1 per course (c), ``1 <= c < beta``.
        size_m: (l, b, h) [m].
        gap_l_m: joint gap eps_l [m].
        gap_h_m: joint gap between courses eps_h [m].
        turn: +1 turns left (to B's +y), -1 right.

    Example:
        >>> g = corner_wall(np.eye(4), 1, 3, 2, (0.1016, 0.0508, 0.0508), 0.0, 0.0)
        >>> g.T_world_obj[2, :3, 3].round(4), g.ijk[2].tolist()
        (array([0.1778, 0.0254, 0.    ]), [3, 2, 1])
    """
    l, b, h = size_m
    s = 1.0 if turn >= 0 else -1.0
    lp = (l + b) / 2.0
    T_B = np.asarray(T_world_B, dtype=float)
    poses, ijk = [], []
    step = se3.trans(l + gap_l_m)
    turn_odd = se3.trans(lp + gap_l_m, s * (l - b) / 2.0) @ se3.rot_z(s * np.pi / 2)
    turn_even = se3.trans((l - b) / 2.0, s * (lp + gap_l_m)) @ se3.rot_z(s * np.pi / 2)
    for k in range(1, courses + 1):
        odd = k % 2 == 1
        T = T_B @ se3.trans(0.0, 0.0, (k - 1) * (h + gap_h_m))
        if not odd:
            T = T @ se3.trans(b + gap_l_m)
        for i in range(1, per_course + 1):
            if i > 1:
                T = T @ ((turn_odd if odd else turn_even) if i == before_corner + 1 else step)
            poses.append(T)
            ijk.append((i, 1 if i <= before_corner else 2, k))
    return Goals(np.stack(poses), np.asarray(ijk, dtype=np.int64))


#: Sharpest polyline corner accepted [rad] (a turn beyond this leaves no room for bricks).
MAX_CORNER_TURN_RAD = np.radians(135.0)
#: A brick may overhang a run's nominal end by this much [m]: vertices typed to 3 decimals
#: are up to 0.5 mm off, which must not drop a whole brick.
RUN_FIT_TOL_M = 1.5e-3
#: A run whose whole bricks leave more than this unfilled at its end gets a warning [m].
RUN_GAP_WARN_M = 2e-3


def _corner_geometry(turn: float, b: float, gap_l_m: float, l: float) -> tuple[float, float]:
    """(owner extension, other run's clearance) at a corner turning by ``turn`` [rad].

    The run that owns the corner (alternating by course) runs past the vertex by ``ext =
    b/2 tan(|turn|/2)`` (its outer face reaches the corner of the two outer faces); the other
    run starts (or ends) ``clear`` from the vertex so its first brick keeps ``gap_l_m`` from
    the owner's corner brick (found by bisection on the footprints; a right angle gives the
    exact ``b/2`` and ``b/2 + gap_l_m``).
    """
    from stages.instances.checks import footprint_penetration

    a = abs(turn)
    if abs(a - np.pi / 2) <= 1e-9:
        return b / 2.0, b / 2.0 + gap_l_m
    ext = b / 2.0 * np.tan(a / 2.0)
    # the vertex at the origin, the owner (outgoing run) along +x; the incoming run arrives
    # along d_in = (cos(-turn), sin(-turn)): its centre line is -s d_in, s > 0
    owner = se3.trans(l / 2.0 - ext, 0.0, 0.0)
    d_in = np.array([np.cos(-turn), np.sin(-turn)])
    yaw_in = np.arctan2(d_in[1], d_in[0])
    size = np.array([[l, b, 1.0]])

    def pen(c: float) -> float:
        p = -(c + l / 2.0) * d_in
        T = se3.trans(p[0], p[1], 0.0) @ se3.rot_z(yaw_in)
        return float(footprint_penetration(owner[None], size, T[None], size)[0])

    lo, hi = 0.0, 2.0 * (l + b) + ext
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if pen(mid) > -gap_l_m:
            lo = mid
        else:
            hi = mid
    return float(ext), float(hi)


def polyline_wall(
    vertices_m: Array,
    z0_m: float,
    closed: bool,
    courses: int,
    size_m: tuple[float, float, float],
    gap_l_m: float,
    gap_h_m: float,
    offset_m: float,
    warnings: list[str] | None = None,
) -> Goals:
    """A floor plan: straight runs along a 2D centre line joined by corners of any angle.

    Run ``r`` goes from vertex ``r`` to ``r + 1`` (closed: back to vertex 0). In course ``k``
    the corner belongs to the outgoing run when ``k`` is odd, to the incoming run when even.
    The owner runs ``ext`` past the vertex, the other run stops ``clear`` short of it
    (:func:`_corner_geometry`; a right angle: ``ext = b/2``, ``clear = b/2 + eps_l``, so the
    corner square of side ``b`` belongs to the owner); an open start begins at
    ``Delta(k, delta)``, an open end at ``L``. Runs fill whole bricks from their start; a
    brick may overhang the nominal end by :data:`RUN_FIT_TOL_M` (typed decimals), and a run
    that leaves more than :data:`RUN_GAP_WARN_M` unfilled adds a warning to ``warnings``.

    Args:
        vertices_m: (V, 2) centre-line vertices in the world xy plane [m]; for a closed plan
            do not repeat the first vertex.
        z0_m: height of the first course's brick centres [m].
        closed: whether the last vertex joins the first.
        courses: number of courses (alpha).
        size_m: (l, b, h) [m].
        gap_l_m: joint gap eps_l [m].
        gap_h_m: joint gap between courses eps_h [m].
        offset_m: stretcher offset at an open start on even courses [m].
        warnings: list the "not a whole number of bricks" warnings are appended to.

    Returns:
        Goals; ``ijk[:, 1]`` is the 1-based run. Raises ``ValueError`` naming the vertex or run
        for a corner sharper than 135 degrees or a run too short for one brick.

    Example:
        >>> v = np.array([[0.0, 0.0], [0.3556, 0.0], [0.3556, 0.3]])
        >>> g = polyline_wall(v, 0.0, False, 1, (0.1016, 0.0508, 0.0508), 0.0, 0.0, 0.0)
        >>> g.ijk[:, 1].tolist(), g.T_world_obj[3, :3, 3].round(4)
        ([1, 1, 1, 2, 2, 2], array([0.3556, 0.0254, 0.    ]))
    """
    l, b, h = size_m
    V = np.asarray(vertices_m, dtype=float)
    n_runs = len(V) if closed else len(V) - 1
    ends = np.roll(V, -1, axis=0)[:n_runs] if closed else V[1:]
    starts = V[:n_runs]
    d = ends - starts
    L = np.linalg.norm(d, axis=1)
    for r in range(n_runs):
        if L[r] <= 0.0:
            raise ValueError(f"run {r + 1} (vertex {r} to {(r + 1) % len(V)}) has zero length")
    u = d / L[:, None]
    yaw = np.arctan2(u[:, 1], u[:, 0])
    corner_at_start = np.array([closed or r > 0 for r in range(n_runs)])
    corner_at_end = np.array([closed or r < n_runs - 1 for r in range(n_runs)])
    # corner r sits at the end of run r (between run r and run r + 1)
    geom: dict[int, tuple[float, float]] = {}
    for r in range(n_runs):
        if corner_at_end[r]:
            r2 = (r + 1) % n_runs
            turn = float(np.arctan2(np.sin(yaw[r2] - yaw[r]), np.cos(yaw[r2] - yaw[r])))
            if abs(turn) > MAX_CORNER_TURN_RAD:
                raise ValueError(
                    f"vertex {(r + 1) % len(V)}: corner turns {np.degrees(turn):.1f} deg; "
                    f"corners up to +-{np.degrees(MAX_CORNER_TURN_RAD):.0f} deg are supported")
            if abs(turn) < 1e-9:
                geom[r] = (0.0, gap_l_m / 2.0)  # collinear: a plain joint
            else:
                geom[r] = _corner_geometry(turn, b, gap_l_m, l)
    pitch = l + gap_l_m
    p_all, yaw_all, ijk = [], [], []
    warned: set[int] = set()
    for k in range(1, courses + 1):
        odd = k % 2 == 1
        i0 = 0
        for r in range(n_runs):
            if corner_at_start[r]:
                ext, clear = geom[(r - 1) % n_runs]
                a = -ext if odd else clear
            else:
                a = float(delta(k, offset_m))
            if corner_at_end[r]:
                ext, clear = geom[r]
                e = L[r] - clear if odd else L[r] + ext
            else:
                e = L[r]
            span = e - a + gap_l_m
            n = int(np.floor((span + RUN_FIT_TOL_M) / pitch + FIT_EPS_M))
            if n < 1:
                raise ValueError(
                    f"run {r + 1} (length {L[r]:.4f} m) holds no whole brick in course {k}")
            left = span - n * pitch
            if left > RUN_GAP_WARN_M and warnings is not None and r not in warned:
                warned.add(r)
                warnings.append(
                    f"run {r + 1} (vertex {r} to {(r + 1) % len(V)}, {L[r]:.3f} m) is not a "
                    f"whole number of bricks: {n} bricks leave a {left * 1000:.0f} mm gap at "
                    f"its end in course {k} (make it {left:.3f} m shorter or "
                    f"{pitch - left:.3f} m longer)")
            c = a + l / 2.0 + pitch * np.arange(n)
            p = starts[r][None, :] + c[:, None] * u[r][None, :]
            p_all.append(np.column_stack([p, np.full(n, z0_m + (k - 1) * (h + gap_h_m))]))
            yaw_all.append(np.full(n, yaw[r]))
            ijk.append(np.column_stack([i0 + 1 + np.arange(n), np.full(n, r + 1), np.full(n, k)]))
            i0 += n
    return Goals(_yaw_poses(np.concatenate(p_all), np.concatenate(yaw_all)),
                 np.concatenate(ijk).astype(np.int64))


def ceiling_grid(
    spec: ceiling.CeilingFrameSpec,
    n: int,
    m: int,
    T_world_frame: Array,
    tile_size_m: tuple[float, float, float],
) -> Goals:
    """Seated tile poses of an ``n x m`` ceiling, order ``i`` outer, ``j`` inner; ``k = 1``.

    Example:
        >>> g = ceiling_grid(ceiling.CeilingFrameSpec(), 2, 2, np.eye(4), (0.302, 0.302, 0.014))
        >>> g.ijk.tolist()
        [[1, 1, 1], [1, 2, 1], [2, 1, 1], [2, 2, 1]]
    """
    T = ceiling.seat_poses(spec, n, m, T_world_frame, tile_size_m)
    ii, jj = np.meshgrid(np.arange(1, n + 1), np.arange(1, m + 1), indexing="ij")
    ijk = np.stack([ii.ravel(), jj.ravel(), np.ones(n * m, dtype=np.int64)], axis=1)
    return Goals(T, ijk.astype(np.int64))
