"""A kinlib-style greedy segmentation written from docs/method.md section 2 alone (plain numpy).

This is the *reference* the product is compared with on real recordings
(tests/test_segment_kinlib_reference.py): it shares no code with :mod:`stages.segment.kernels`
(its ScLERP is ``stages.common.se3.exp6 / log6``, its loops are Python), and it takes
kinlib's settings where the project departs from them:

* pre-filter: keep a pose only if it is >= 5 mm or >= 0.01 chordal from the last kept pose;
* nearest pose on a screw: ScLERP sampled at t = 0, 0.1, ..., 1, least position distance,
  then a bracket of +-0.1 around it is shrunk (three probes, the bracket halves) until the
  distance is <= 1 mm or the bracket is shorter than 1e-3;
* greedy: from ``start`` try ``end = start + 1, ...``; [start, end] holds when every k in
  (start, end] has d_p <= 0.015 m, d_r <= 0.15 and ``|t_k - t_(k-1)| >= 1e-3`` (kinlib's
  absolute form, applied to the end sample too; the first k has no predecessor); the segment
  closes at the first end that fails and the next one starts there.

Quadratic per segment and slow (seconds for a few thousand kept poses): a test oracle, not a
product path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]


@dataclass(frozen=True)
class KinlibSettings:
    """kinlib's thresholds (docs/method.md section 2)."""

    prefilter_pos_m: float = 0.005
    prefilter_chordal: float = 0.01
    max_pos_m: float = 0.015
    max_rot_chordal: float = 0.15
    min_dt_step: float = 1e-3
    coarse_steps: int = 10
    tol_m: float = 1e-3
    bracket_tol: float = 1e-3


def _chordal_q(qa: Array, qb: Array) -> Array:
    return np.minimum(np.linalg.norm(qa - qb, axis=-1), np.linalg.norm(qa + qb, axis=-1))


def kinlib_prefilter(T_world_obj: Array, s: KinlibSettings) -> NDArray[np.int64]:
    """Indices kept by the pre-filter (first and last always kept)."""
    P = T_world_obj[:, :3, 3]
    Q = se3.quat_wxyz_from_R(T_world_obj[:, :3, :3])
    keep = [0]
    for k in range(1, len(P)):
        j = keep[-1]
        if (np.linalg.norm(P[k] - P[j]) >= s.prefilter_pos_m
                or _chordal_q(Q[k], Q[j]) >= s.prefilter_chordal):
            keep.append(k)
    if keep[-1] != len(P) - 1:
        keep.append(len(P) - 1)
    return np.asarray(keep, dtype=np.int64)


def _sclerp(T_a: Array, xi: Array, t: Array) -> Array:
    return T_a @ se3.exp6(np.asarray(t, dtype=float)[:, None] * xi[None, :])


def nearest_on_screw(T_a: Array, T_b: Array, T_k: Array, s: KinlibSettings
                     ) -> tuple[Array, Array, Array]:
    """kinlib's nearest pose on the screw ``T_a -> T_b`` of each ``T_k`` (K, 4, 4).

    Returns:
        ``(t, d_p, d_r)``, each (K,).
    """
    xi = se3.log6(se3.inv(T_a) @ T_b)
    pk = T_k[:, :3, 3]
    qk = se3.quat_wxyz_from_R(T_k[:, :3, :3])
    n = s.coarse_steps
    grid_t = np.arange(n + 1) / n
    G = _sclerp(T_a, xi, grid_t)
    d = np.linalg.norm(G[None, :, :3, 3] - pk[:, None, :], axis=2)       # (K, n+1)
    idx = np.argmin(d, axis=1)
    best = d[np.arange(len(pk)), idx]
    t = idx / n
    step = 1.0 / n
    ti = np.clip(t - step, 0.0, 1.0 - step)
    tf = ti + np.where((idx == 0) | (idx == n), step, 2 * step)
    active = best >= s.tol_m

    def cost(tt: Array, rows: NDArray[np.int64]) -> Array:
        Tt = _sclerp(T_a, xi, tt)
        return np.linalg.norm(Tt[:, :3, 3] - pk[rows], axis=1)

    rows = np.flatnonzero(active)
    if rows.size:
        d1 = cost(0.5 * (ti[rows] + tf[rows]), rows)
    while rows.size:
        L = tf[rows] - ti[rows]
        small = L < s.bracket_tol
        if np.any(small):
            done = rows[small]
            t[done] = 0.5 * (ti[done] + tf[done])
            rows, d1, L = rows[~small], d1[~small], L[~small]
            if not rows.size:
                break
        t0, t1, t2 = ti[rows] + 0.25 * L, ti[rows] + 0.5 * L, tf[rows] - 0.25 * L
        d0, d2 = cost(t0, rows), cost(t2, rows)
        left = d0 < d1
        right = ~left & (d2 < d1)
        mid = ~left & ~right
        new_ti, new_tf = ti[rows].copy(), tf[rows].copy()
        new_t, new_d = t1.copy(), d1.copy()
        new_tf[left], new_t[left], new_d[left] = t1[left], t0[left], d0[left]
        new_ti[right], new_t[right], new_d[right] = t1[right], t2[right], d2[right]
        new_ti[mid], new_tf[mid] = t0[mid], t2[mid]
        ti[rows], tf[rows], t[rows] = new_ti, new_tf, new_t
        d1 = new_d
        keep = d1 > s.tol_m
        rows, d1 = rows[keep], d1[keep]
    Tn = _sclerp(T_a, xi, t)
    d_p = np.linalg.norm(Tn[:, :3, 3] - pk, axis=1)
    d_r = _chordal_q(se3.quat_wxyz_from_R(Tn[:, :3, :3]), qk)
    return t, d_p, d_r


def _holds(T: Array, a: int, b: int, s: KinlibSettings) -> bool:
    t, d_p, d_r = nearest_on_screw(T[a], T[b], T[a + 1:b + 1], s)
    if np.any(d_p > s.max_pos_m) or np.any(d_r > s.max_rot_chordal):
        return False
    return bool(np.all(np.abs(np.diff(t)) >= s.min_dt_step))


def kinlib_segment(T_world_obj: Array, settings: KinlibSettings | None = None
                   ) -> NDArray[np.int64]:
    """Segment end indices (into the original samples) of the kinlib-style greedy.

    Example:
        >>> T = np.stack([se3.trans(0.01 * k, 0.0, 0.0) for k in range(10)]
        ...              + [se3.trans(0.09, 0.01 * k, 0.0) for k in range(1, 10)])
        >>> kinlib_segment(T).tolist()
        [11, 18]
    """
    s = settings or KinlibSettings()
    T_all = np.asarray(T_world_obj, dtype=float)
    kept = kinlib_prefilter(T_all, s)
    T = T_all[kept]
    n = len(T)
    ends: list[int] = []
    start = 0
    while start < n - 1:
        end = start + 1
        while end < n - 1 and _holds(T, start, end + 1, s):
            end += 1
        if end < n - 1:
            end += 1          # kinlib closes at the failing index
        ends.append(end)
        start = end
    return kept[np.asarray(ends, dtype=np.int64)]
