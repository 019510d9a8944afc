"""Geometric checks on a layout's boxes: level, overlaps, support (pure, vectorised).

Boxes are given as poses ``T_world_box`` (N, 4, 4) (box centre, axes along the box edges)
and full sizes ``size_m`` (N, 3). Overlap and support tests assume *level* boxes (z axis
up, the layouts' only kind; :func:`non_level` finds the others first): two level boxes
overlap when their z intervals and their footprints (rectangles, separating-axis test on
the four edge normals) both interpenetrate by more than a tolerance, so bricks that touch
(zero joints) do not count. Candidate pairs come from a k-d tree on the centres, so a
10,000-brick plan is checked in milliseconds.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def non_level(T_world_box: Array, tol_rad: float) -> IntArray:
    """Indices of boxes whose z axis is more than ``tol_rad`` from the world z (bottom face
    not parallel to the ground).

    Example:
        >>> from stages.common import se3
        >>> non_level(np.stack([np.eye(4), se3.rot_x(0.1)]), 1e-6).tolist()
        [1]
    """
    zz = np.clip(np.asarray(T_world_box)[:, 2, 2], -1.0, 1.0)
    return np.flatnonzero(np.arccos(zz) > tol_rad).astype(np.int64)


def footprint_penetration(T_a: Array, size_a: Array, T_b: Array, size_b: Array) -> Array:
    """Smallest interpenetration [m] of pairs of level footprints over the 4 separating axes.

    Positive: the rectangles overlap by at least that much along every axis; zero: they
    touch; negative: the gap along the best separating axis.

    Args:
        T_a, T_b: (P, 4, 4) level box poses.
        size_a, size_b: (P, 3) full sizes [m].

    Example:
        >>> from stages.common import se3
        >>> T_a, T_b = np.eye(4)[None], se3.trans(0.09)[None]
        >>> s = np.array([[0.1, 0.05, 0.05]])
        >>> footprint_penetration(T_a, s, T_b, s).round(6)
        array([0.01])
    """
    d = T_b[:, :2, 3] - T_a[:, :2, 3]
    axes = [T_a[:, :2, 0], T_a[:, :2, 1], T_b[:, :2, 0], T_b[:, :2, 1]]
    pen = np.full(len(d), np.inf)
    for n in axes:
        r_a = 0.5 * (size_a[:, 0] * np.abs(np.einsum("pi,pi->p", T_a[:, :2, 0], n))
                     + size_a[:, 1] * np.abs(np.einsum("pi,pi->p", T_a[:, :2, 1], n)))
        r_b = 0.5 * (size_b[:, 0] * np.abs(np.einsum("pi,pi->p", T_b[:, :2, 0], n))
                     + size_b[:, 1] * np.abs(np.einsum("pi,pi->p", T_b[:, :2, 1], n)))
        pen = np.minimum(pen, r_a + r_b - np.abs(np.einsum("pi,pi->p", d, n)))
    return pen


def candidate_pairs(T_world_box: Array, size_m: Array, reach_m: float) -> IntArray:
    """(P, 2) index pairs ``a < b`` whose centres are closer than any two boxes can touch
    (the largest full diagonal) plus ``reach_m``."""
    from scipy.spatial import cKDTree

    size_m = np.asarray(size_m, dtype=float)
    if len(size_m) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    r = float(np.max(np.linalg.norm(size_m, axis=1))) + reach_m
    pairs = cKDTree(np.asarray(T_world_box)[:, :3, 3]).query_pairs(r, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def find_overlaps(T_world_box: Array, size_m: Array, tol_m: float) -> IntArray:
    """(P, 2) pairs of level boxes that interpenetrate by more than ``tol_m`` in 3D.

    Example:
        >>> from stages.common import se3
        >>> T = np.stack([np.eye(4), se3.trans(0.1), se3.trans(0.15)])
        >>> find_overlaps(T, np.tile([0.1, 0.05, 0.05], (3, 1)), 1e-6).tolist()
        [[1, 2]]
    """
    T = np.asarray(T_world_box, dtype=float)
    size = np.asarray(size_m, dtype=float)
    pairs = candidate_pairs(T, size, 0.0)
    if len(pairs) == 0:
        return pairs
    a, b = pairs[:, 0], pairs[:, 1]
    pen_z = 0.5 * (size[a, 2] + size[b, 2]) - np.abs(T[b, 2, 3] - T[a, 2, 3])
    hit = pen_z > tol_m
    a, b = a[hit], b[hit]
    hit = footprint_penetration(T[a], size[a], T[b], size[b]) > tol_m
    out = np.stack([a[hit], b[hit]], axis=1)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def find_unsupported(
    T_world_box: Array,
    size_m: Array,
    needs_support: NDArray[np.bool_],
    gap_h_m: float,
    min_overlap_m: float,
    tol_m: float,
) -> IntArray:
    """Indices of boxes (among ``needs_support``) that rest on no other box.

    Box ``s`` supports box ``a`` when ``a``'s bottom is between ``-tol_m`` and ``gap_h_m +
    tol_m`` above ``s``'s top and their footprints overlap by at least ``min_overlap_m``.

    Example:
        >>> from stages.common import se3
        >>> T = np.stack([np.eye(4), se3.trans(0.05, 0.0, 0.05), se3.trans(0.3, 0.0, 0.05)])
        >>> size = np.tile([0.1, 0.05, 0.05], (3, 1))
        >>> find_unsupported(T, size, np.array([False, True, True]), 0.0, 0.01, 1e-6).tolist()
        [2]
    """
    T = np.asarray(T_world_box, dtype=float)
    size = np.asarray(size_m, dtype=float)
    needs = np.asarray(needs_support, dtype=bool)
    supported = ~needs
    pairs = candidate_pairs(T, size, gap_h_m + tol_m)
    if len(pairs):
        both = np.concatenate([pairs, pairs[:, ::-1]])  # (upper, lower) both ways
        up, lo = both[:, 0], both[:, 1]
        keep = needs[up]
        up, lo = up[keep], lo[keep]
        gap = (T[up, 2, 3] - size[up, 2] / 2.0) - (T[lo, 2, 3] + size[lo, 2] / 2.0)
        keep = (gap >= -tol_m) & (gap <= gap_h_m + tol_m)
        up, lo = up[keep], lo[keep]
        ok = footprint_penetration(T[up], size[up], T[lo], size[lo]) >= min_overlap_m
        supported[up[ok]] = True
    return np.flatnonzero(~supported).astype(np.int64)


def footprint_corners(T_world_box: Array, size_m: Array) -> Array:
    """(4, 2) corners of a level box's footprint, counter-clockwise.

    Example:
        >>> footprint_corners(np.eye(4), np.array([0.2, 0.1, 0.05])).round(3).tolist()
        [[-0.1, -0.05], [0.1, -0.05], [0.1, 0.05], [-0.1, 0.05]]
    """
    T = np.asarray(T_world_box, dtype=float)
    hx, hy = np.asarray(size_m, dtype=float)[:2] / 2.0
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ T[:2, :2].T + T[:2, 3]


def _clip(poly: Array, clip: Array) -> Array:
    """Sutherland-Hodgman: the part of convex polygon ``poly`` inside convex ``clip``
    (both counter-clockwise, (K, 2)); (0, 2) when they do not overlap."""
    out = poly
    for a, b in zip(clip, np.roll(clip, -1, axis=0), strict=True):
        if not len(out):
            break
        e = b - a
        side = e[0] * (out[:, 1] - a[1]) - e[1] * (out[:, 0] - a[0])  # >= 0: inside
        nxt: list[Array] = []
        for i in range(len(out)):
            p, q, sp, sq = out[i], out[(i + 1) % len(out)], side[i], side[(i + 1) % len(out)]
            if sp >= 0:
                nxt.append(p)
            if (sp >= 0) != (sq >= 0):
                nxt.append(p + (q - p) * (sp / (sp - sq)))
        out = np.asarray(nxt).reshape(-1, 2)
    return out


def centre_support_margin(T_world_box: Array, size_m: Array, T_supports: Array,
                          size_supports: Array) -> float:
    """How far [m] a level box's centre lies inside the convex hull of the areas its
    supports hold under it (its footprint clipped by each support's footprint): the support
    polygon a rigid box standing on them has. Negative: the centre is outside by that much
    (the box tips off); ``-inf`` when nothing holds it.

    Example:
        >>> from stages.common import se3
        >>> s = np.array([0.1, 0.05, 0.05])
        >>> round(centre_support_margin(se3.trans(0.0, 0.0, 0.05), s,
        ...                             np.stack([se3.trans(0.03, 0.0, 0.0)]), s[None]), 6)
        0.02
        >>> round(centre_support_margin(se3.trans(0.0, 0.0, 0.05), s,
        ...                             np.stack([se3.trans(0.06, 0.0, 0.0)]), s[None]), 6)
        -0.01
    """
    from scipy.spatial import ConvexHull, QhullError

    foot = footprint_corners(T_world_box, size_m)
    pts = [_clip(foot, footprint_corners(T, s))
           for T, s in zip(np.asarray(T_supports), np.asarray(size_supports), strict=True)]
    P = np.concatenate(pts + [np.zeros((0, 2))])
    if len(P) < 3:
        return float("-inf")
    try:
        hull = ConvexHull(P)
    except QhullError:  # a sliver (collinear points): holds no area
        return float("-inf")
    c = np.asarray(T_world_box, dtype=float)[:2, 3]
    # hull.equations: n . x + d <= 0 inside, n unit length
    return float(-np.max(hull.equations[:, :2] @ c + hull.equations[:, 2]))
