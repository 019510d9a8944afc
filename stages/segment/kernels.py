"""Compiled kernels of the constant-screw segmentation (numba; pure functions on arrays).

The method (docs/method.md section 2, kinlib ``getNearestPoseOnScrew`` / ``getScrewSegments``):

* ``nearest(G_s, G_e, G_k)``: sample ScLERP(G_s, G_e, t) at ``t = 0, 1/n, ..., 1``, take the
  ``t`` of least cost (position distance, or position + chordal), and when that cost is above
  ``tol_m`` refine a bracket of +-1/n around it (three probes per step, the bracket halves)
  until the cost is at or below ``tol_m`` or the bracket is shorter than ``bracket_tol``.
  Returns ``t`` and the position / chordal distances of ScLERP(t) to ``G_k``.
* predicate ``P(s, e)``: every ``k`` in ``(s, e]`` is within ``max_pos_m`` and
  ``max_rot_chordal`` of the screw ``s -> e`` and its ``t`` advances by ``min_dt_step`` over
  the previous ``k`` (``t_{s} := -1``).
* greedy: from ``s``, the segment ends at the first ``e`` with ``not P(s, e)`` (or one before).

Both search strategies call the same ``_nearest`` so they can only differ in *which*
``(s, e)`` they evaluate, never in a number:

* ``faithful``: every ``e = s+1, s+2, ...`` is evaluated over all its ``k`` (kinlib's three
  nested loops: ``sum L_i^2 / 2`` nearest-pose searches for segments of ``L_i`` samples,
  quadratic in N for long segments; the issue's O(N^3) counts the loops over start, end and
  sample).
* ``fast``: the faithful loop for the first ``exact_below`` end indices (a segment that ends
  there is found exactly, at the faithful cost). A longer segment is then probed
  exponentially (``e = s + 2 exact_below, s + 4 exact_below, ...``) until ``P`` fails,
  bisected between the last passing and the first failing probe, and confirmed by a sweep
  over every unprobed ``e`` before that boundary, in increasing order, that checks for each
  ``e`` a watch list: the end sample; the ``watch`` samples with the smallest margins in the
  passing probes and any with a margin below ``watch_margin`` (up to ``watch_max``; a sample
  whose ``t`` advance changed sign between probes counts as the riskiest); every sample that
  made a probe fail; every sample closer to its predecessor than two search tolerances plus
  ``min_dt_step`` times the path length (such a pair can stop at the same probe of the
  nearest-pose search, or advance by less than ``min_dt_step``, whatever the screw); and the
  two samples before the end plus any others within ``tail_m`` of it (noisy samples around
  the end pose project together onto the bracket edge at ``t ~ 1``).

  A failure found on the watch list is a real failure of ``P`` (one failing ``k`` fails the
  predicate), so the sweep only moves the boundary earlier, towards where the faithful loop
  stops. Cost ``O(L log L + L * |watch|)`` per segment. The result equals the faithful one
  whenever ``P(s, .)`` first fails on a watched sample; the tests check equality on every
  bundled recording, the real pouring recordings and the synthetic trajectories.

Screw of ``(s, e)``: body twist ``[v; w] = log(G_s^-1 G_e)`` (short way); along it the origin
moves as ``p(t) = p_s + R_s (t v + B(t) [w] v + C(t) [w]^2 v)`` with
``B = (1 - cos t|w|) / |w|^2``, ``C = (t|w| - sin t|w|) / |w|^3`` (series near 0), and the
orientation is ``q(t) = q_s (cos(t|w|/2), w_hat sin(t|w|/2))``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

#: Below this body rotation angle [rad] the screw coefficients use their series
#: (se3.SERIES_ANGLE_RAD: the closed forms cancel catastrophically below it).
_SERIES_RAD = 1e-2
#: Size of the packed screw coefficient vector.
_NC = 21
#: The confirmation sweep re-checks at least _TAIL_MIN and at most _TAIL_MAX samples before
#: each end (those within ``tail_m`` of it).
_TAIL_MIN = 2
_TAIL_MAX = 16
#: ``t_prev`` sentinel meaning "no stagnation test for this sample".
_NO_TEST = 2.0
#: Cost modes.
COST_POSITION = 0
COST_POSITION_PLUS_CHORDAL = 1


class Criteria(NamedTuple):
    """The predicate's thresholds and the nearest-pose search (both strategies).

    Attributes:
        max_pos_m: largest position distance of a sample from the screw [m].
        max_rot_chordal: largest chordal distance of its orientation.
        min_dt_step: smallest advance of ``t`` from one sample to the next.
        nearest_tol_m: the search stops refining at this cost.
        bracket_tol: ... or when the bracket is shorter than this.
        cost_mode: :data:`COST_POSITION` or :data:`COST_POSITION_PLUS_CHORDAL`.
        n_coarse: coarse samples of ScLERP(t) over [0, 1].
        require_t_increase: ``t`` must increase (else only move by ``min_dt_step``).
        close_at_last_passing: a segment ends at the last passing end, not the first
            failing one.
        skip_end_stagnation: no stagnation test for the end sample itself.
    """

    max_pos_m: float
    max_rot_chordal: float
    min_dt_step: float
    nearest_tol_m: float
    bracket_tol: float
    cost_mode: int
    n_coarse: int
    require_t_increase: bool
    close_at_last_passing: bool
    skip_end_stagnation: bool


class FastOptions(NamedTuple):
    """The fast strategy's search options (see the module docstring).

    Attributes:
        watch: samples of smallest margin always on the watch list.
        watch_margin: more samples join while their margin is below this ...
        watch_max: ... up to this many.
        exact_below: end indices checked by the faithful loop before probing.
        tail_m: samples within this distance of the end are re-checked [m].
    """

    watch: int
    watch_margin: float
    watch_max: int
    exact_below: int
    tail_m: float


class Work(NamedTuple):
    """Scratch arrays: screw coefficients, the coarse grid, one pose, and per sample the
    nearest ``t`` and its position / chordal distance; ``calls[0]`` counts the searches."""

    c: np.ndarray
    grid: np.ndarray
    pq: np.ndarray
    t: np.ndarray
    dp: np.ndarray
    dr: np.ndarray
    calls: np.ndarray


class FastWork(NamedTuple):
    """The fast strategy's scratch: each sample's risk and ``t``-advance sign, the probed
    ends (mask and list), the watch list and the samples that made a probe fail."""

    risk: np.ndarray
    sgn: np.ndarray
    probed: np.ndarray
    ks: np.ndarray
    fail_ks: np.ndarray
    probed_list: np.ndarray


@nb.njit(cache=True)
def _screw_coeffs(P, Q, R, s, e, out):
    """Pack the screw ``s -> e``: p_s(3) Rv(3) Ru1(3) Ru2(3) theta(1) qa(4) qb(4)."""
    qs0, qs1, qs2, qs3 = Q[s, 0], Q[s, 1], Q[s, 2], Q[s, 3]
    qe0, qe1, qe2, qe3 = Q[e, 0], Q[e, 1], Q[e, 2], Q[e, 3]
    # q_rel = conj(q_s) * q_e
    r0 = qs0 * qe0 + qs1 * qe1 + qs2 * qe2 + qs3 * qe3
    r1 = qs0 * qe1 - qs1 * qe0 - qs2 * qe3 + qs3 * qe2
    r2 = qs0 * qe2 + qs1 * qe3 - qs2 * qe0 - qs3 * qe1
    r3 = qs0 * qe3 - qs1 * qe2 + qs2 * qe1 - qs3 * qe0
    if r0 < 0.0:
        r0, r1, r2, r3 = -r0, -r1, -r2, -r3
    nv = math.sqrt(r1 * r1 + r2 * r2 + r3 * r3)
    th = 2.0 * math.atan2(nv, r0)
    if nv > 0.0:
        a0, a1, a2 = r1 / nv, r2 / nv, r3 / nv
    else:
        a0, a1, a2 = 0.0, 0.0, 0.0
    w0, w1, w2 = th * a0, th * a1, th * a2
    # body translation p_rel = R_s^T (p_e - p_s)
    d0 = P[e, 0] - P[s, 0]
    d1 = P[e, 1] - P[s, 1]
    d2 = P[e, 2] - P[s, 2]
    p0 = R[s, 0, 0] * d0 + R[s, 1, 0] * d1 + R[s, 2, 0] * d2
    p1 = R[s, 0, 1] * d0 + R[s, 1, 1] * d1 + R[s, 2, 1] * d2
    p2 = R[s, 0, 2] * d0 + R[s, 1, 2] * d1 + R[s, 2, 2] * d2
    # v = V^-1 p, V^-1 = I - [w]/2 + k [w]^2
    if th < _SERIES_RAD:
        k = 1.0 / 12.0 + th * th / 720.0 + th ** 4 / 30240.0
    else:
        k = (1.0 - th * math.sin(th) / (2.0 * (1.0 - math.cos(th)))) / (th * th)
    c0 = w1 * p2 - w2 * p1
    c1 = w2 * p0 - w0 * p2
    c2 = w0 * p1 - w1 * p0
    cc0 = w1 * c2 - w2 * c1
    cc1 = w2 * c0 - w0 * c2
    cc2 = w0 * c1 - w1 * c0
    v0 = p0 - 0.5 * c0 + k * cc0
    v1 = p1 - 0.5 * c1 + k * cc1
    v2 = p2 - 0.5 * c2 + k * cc2
    u10 = w1 * v2 - w2 * v1
    u11 = w2 * v0 - w0 * v2
    u12 = w0 * v1 - w1 * v0
    u20 = w1 * u12 - w2 * u11
    u21 = w2 * u10 - w0 * u12
    u22 = w0 * u11 - w1 * u10
    out[0], out[1], out[2] = P[s, 0], P[s, 1], P[s, 2]
    for i in range(3):
        out[3 + i] = R[s, i, 0] * v0 + R[s, i, 1] * v1 + R[s, i, 2] * v2
        out[6 + i] = R[s, i, 0] * u10 + R[s, i, 1] * u11 + R[s, i, 2] * u12
        out[9 + i] = R[s, i, 0] * u20 + R[s, i, 1] * u21 + R[s, i, 2] * u22
    out[12] = th
    out[13], out[14], out[15], out[16] = qs0, qs1, qs2, qs3
    # q_s * (0, a)
    out[17] = -qs1 * a0 - qs2 * a1 - qs3 * a2
    out[18] = qs0 * a0 + qs2 * a2 - qs3 * a1
    out[19] = qs0 * a1 - qs1 * a2 + qs3 * a0
    out[20] = qs0 * a2 + qs1 * a1 - qs2 * a0


@nb.njit(cache=True)
def _pose_at(c, t, pq):
    """Position (pq[0:3]) and quaternion wxyz (pq[3:7]) of ScLERP at ``t``."""
    th = c[12]
    phi = t * th
    if th < _SERIES_RAD:
        th2 = th * th
        f2 = t * t * th2
        B = t * t * (0.5 - f2 / 24.0 + f2 * f2 / 720.0)
        C = t * t * t * (1.0 / 6.0 - f2 / 120.0 + f2 * f2 / 5040.0)
    else:
        B = (1.0 - math.cos(phi)) / (th * th)
        C = (phi - math.sin(phi)) / (th * th * th)
    for i in range(3):
        pq[i] = c[i] + t * c[3 + i] + B * c[6 + i] + C * c[9 + i]
    ch = math.cos(0.5 * phi)
    sh = math.sin(0.5 * phi)
    for i in range(4):
        pq[3 + i] = ch * c[13 + i] + sh * c[17 + i]


@nb.njit(cache=True)
def _pose_at_cs(c, t, cphi, sphi, chalf, shalf, pq):
    """:func:`_pose_at` from given cos/sin of ``t * theta`` and of its half (non-series)."""
    th = c[12]
    B = (1.0 - cphi) / (th * th)
    C = (t * th - sphi) / (th * th * th)
    for i in range(3):
        pq[i] = c[i] + t * c[3 + i] + B * c[6 + i] + C * c[9 + i]
    for i in range(4):
        pq[3 + i] = chalf * c[13 + i] + shalf * c[17 + i]


@nb.njit(cache=True)
def _pos_cost_cs(c, t, cphi, sphi, pk):
    """Position distance of ScLERP(t) to ``pk`` from given cos/sin of ``t * theta``."""
    th = c[12]
    B = (1.0 - cphi) / (th * th)
    C = (t * th - sphi) / (th * th * th)
    d2 = 0.0
    for i in range(3):
        x = c[i] + t * c[3 + i] + B * c[6 + i] + C * c[9 + i] - pk[i]
        d2 += x * x
    return math.sqrt(d2)


@nb.njit(cache=True)
def _dists(pq, pk, qk):
    dp = math.sqrt((pq[0] - pk[0]) ** 2 + (pq[1] - pk[1]) ** 2 + (pq[2] - pk[2]) ** 2)
    dot = abs(pq[3] * qk[0] + pq[4] * qk[1] + pq[5] * qk[2] + pq[6] * qk[3])
    dr = math.sqrt(max(0.0, 2.0 - 2.0 * dot))
    return dp, dr


@nb.njit(cache=True)
def _cost(c, t, pk, qk, cost_mode, pq):
    """Cost of ScLERP(t) against sample k (fills pq with the position, and the quaternion
    only when the cost needs it)."""
    th = c[12]
    phi = t * th
    if th < _SERIES_RAD:
        th2 = th * th
        f2 = t * t * th2
        B = t * t * (0.5 - f2 / 24.0 + f2 * f2 / 720.0)
        C = t * t * t * (1.0 / 6.0 - f2 / 120.0 + f2 * f2 / 5040.0)
    else:
        B = (1.0 - math.cos(phi)) / (th * th)
        C = (phi - math.sin(phi)) / (th * th * th)
    d2 = 0.0
    for i in range(3):
        x = c[i] + t * c[3 + i] + B * c[6 + i] + C * c[9 + i] - pk[i]
        d2 += x * x
    dp = math.sqrt(d2)
    if cost_mode == COST_POSITION:
        return dp
    ch = math.cos(0.5 * phi)
    sh = math.sin(0.5 * phi)
    dot = 0.0
    for i in range(4):
        dot += (ch * c[13 + i] + sh * c[17 + i]) * qk[i]
    return dp + math.sqrt(max(0.0, 2.0 - 2.0 * abs(dot)))


@nb.njit(cache=True)
def _nearest(c, grid, pk, qk, cost_mode, n_coarse, tol_m, bracket_tol, pq):
    """kinlib's nearest pose on the screw: returns (t, d_pos, d_rot)."""
    step = 1.0 / n_coarse
    min_d = 1.0e300
    idx = 0
    for i in range(n_coarse + 1):
        dp = math.sqrt((grid[i, 0] - pk[0]) ** 2 + (grid[i, 1] - pk[1]) ** 2
                       + (grid[i, 2] - pk[2]) ** 2)
        if cost_mode == COST_POSITION:
            d = dp
        else:
            dot = abs(grid[i, 3] * qk[0] + grid[i, 4] * qk[1] + grid[i, 5] * qk[2]
                      + grid[i, 6] * qk[3])
            d = dp + math.sqrt(max(0.0, 2.0 - 2.0 * dot))
        if d < min_d:
            min_d = d
            idx = i
    t = idx * step
    if min_d >= tol_m:
        if idx == 0:
            ti, tf = 0.0, step
        elif idx == n_coarse:
            ti, tf = 1.0 - step, 1.0
        else:
            ti, tf = t - step, t + step
        # The new bracket's midpoint is always one of the last three probes: reuse its cost.
        # Position cost: cos/sin of t * theta follow the probes by angle-addition
        # recurrences (the probe offset halves every step), so no trigonometry per probe.
        th = c[12]
        rec = cost_mode == COST_POSITION and th >= _SERIES_RAD
        tm = 0.5 * (ti + tf)
        cm = sm = cd = sd = 0.0
        if rec:
            cm = math.cos(th * tm)
            sm = math.sin(th * tm)
            dl = 0.25 * th * (tf - ti)
            cd = math.cos(dl)
            sd = math.sin(dl)
            d1 = _pos_cost_cs(c, tm, cm, sm, pk)
        else:
            d1 = _cost(c, tm, pk, qk, cost_mode, pq)
        while min_d > tol_m:
            L = tf - ti
            if L < bracket_tol:
                t = 0.5 * (ti + tf)
                break
            t0 = ti + 0.25 * L
            t1 = ti + 0.5 * L
            t2 = tf - 0.25 * L
            if rec:
                c0 = cm * cd + sm * sd
                s0 = sm * cd - cm * sd
                c2 = cm * cd - sm * sd
                s2 = sm * cd + cm * sd
                d0 = _pos_cost_cs(c, t0, c0, s0, pk)
                d2 = _pos_cost_cs(c, t2, c2, s2, pk)
            else:
                c0 = s0 = c2 = s2 = 0.0
                d0 = _cost(c, t0, pk, qk, cost_mode, pq)
                d2 = _cost(c, t2, pk, qk, cost_mode, pq)
            if d0 < d1:
                tf = t1
                t = t0
                min_d = d0
                d1 = d0
                cm, sm = c0, s0
            elif d2 < d1:
                ti = t1
                t = t2
                min_d = d2
                d1 = d2
                cm, sm = c2, s2
            else:
                ti = t0
                tf = t2
                t = t1
                min_d = d1
            if rec:
                cd_half = math.sqrt(0.5 * (1.0 + cd))
                sd = sd / (2.0 * cd_half)
                cd = cd_half
    _pose_at(c, t, pq)
    dp, dr = _dists(pq, pk, qk)
    return t, dp, dr


@nb.njit(cache=True)
def _prepare(P, Q, R, s, e, n_coarse, c, grid, pq):
    """Screw coefficients of ``s -> e`` and its coarse grid of poses (t = i / n_coarse)."""
    _screw_coeffs(P, Q, R, s, e, c)
    th = c[12]
    if th < _SERIES_RAD:
        for i in range(n_coarse + 1):
            _pose_at(c, i / n_coarse, pq)
            for j in range(7):
                grid[i, j] = pq[j]
        return
    a = th / n_coarse
    c1, s1 = math.cos(a), math.sin(a)
    ch1, sh1 = math.cos(0.5 * a), math.sin(0.5 * a)
    cp, sp, chp, shp = 1.0, 0.0, 1.0, 0.0
    for i in range(n_coarse + 1):
        _pose_at_cs(c, i / n_coarse, cp, sp, chp, shp, pq)
        for j in range(7):
            grid[i, j] = pq[j]
        cp, sp = cp * c1 - sp * s1, sp * c1 + cp * s1
        chp, shp = chp * ch1 - shp * sh1, shp * ch1 + chp * sh1


@nb.njit(cache=True)
def _fails(t, dp, dr, t_prev, max_p, max_r, min_dt, incr):
    if dp > max_p or dr > max_r:
        return True
    if t_prev > 1.0:  # sentinel: no stagnation test for this sample
        return False
    dt = t - t_prev
    if incr:
        return dt < min_dt
    return abs(dt) < min_dt


@nb.njit(cache=True)
def _check_full(P, Q, R, s, e, cr, w):
    """Evaluate P(s, e) over all k (stops at the first failure); returns failing k or -1.
    Fills ``w.t`` / ``w.dp`` / ``w.dr`` for the samples evaluated."""
    # locals, not field reads in the loop (numba would count references on every read)
    max_p, max_r, min_dt, tol_m, btol = (cr.max_pos_m, cr.max_rot_chordal, cr.min_dt_step,
                                         cr.nearest_tol_m, cr.bracket_tol)
    cost_mode, n_coarse, incr, skip_end = (cr.cost_mode, cr.n_coarse, cr.require_t_increase,
                                           cr.skip_end_stagnation)
    c, grid, pq, t_arr, dp_arr, dr_arr, calls = w
    _prepare(P, Q, R, s, e, n_coarse, c, grid, pq)
    t_prev = -1.0
    for k in range(s + 1, e + 1):
        t, dp, dr = _nearest(c, grid, P[k], Q[k], cost_mode, n_coarse, tol_m, btol, pq)
        calls[0] += 1
        t_arr[k], dp_arr[k], dr_arr[k] = t, dp, dr
        if _fails(t, dp, dr, _NO_TEST if (skip_end and k == e) else t_prev, max_p, max_r,
                  min_dt, incr):
            return k
        t_prev = t
    return -1


@nb.njit(cache=True)
def _check_subset(P, Q, R, s, e, ks, nks, cr, w, tail_m):
    """Evaluate the conditions of P(s, e) for the samples ``ks[:nks]`` (<= e) and for e."""
    max_p, max_r, min_dt, tol_m, btol = (cr.max_pos_m, cr.max_rot_chordal, cr.min_dt_step,
                                         cr.nearest_tol_m, cr.bracket_tol)
    cost_mode, n_coarse, incr, skip_end = (cr.cost_mode, cr.n_coarse, cr.require_t_increase,
                                           cr.skip_end_stagnation)
    c, grid, pq, calls = w.c, w.grid, w.pq, w.calls
    _prepare(P, Q, R, s, e, n_coarse, c, grid, pq)
    for j in range(nks + 1):
        k = e if j == nks else ks[j]
        if k > e or k <= s:
            continue
        t, dp, dr = _nearest(c, grid, P[k], Q[k], cost_mode, n_coarse, tol_m, btol, pq)
        calls[0] += 1
        if skip_end and k == e:
            t_prev = _NO_TEST
        elif k - 1 > s:
            t_prev, _, _ = _nearest(c, grid, P[k - 1], Q[k - 1], cost_mode, n_coarse, tol_m,
                                    btol, pq)
            calls[0] += 1
        else:
            t_prev = -1.0
        if _fails(t, dp, dr, t_prev, max_p, max_r, min_dt, incr):
            return True
    # the samples just before e: near the end pose their t can saturate at the bracket edge
    k = e - 1
    while k > s and k > e - 1 - _TAIL_MAX:
        if k < e - _TAIL_MIN and math.sqrt((P[k, 0] - P[e, 0]) ** 2 + (P[k, 1] - P[e, 1]) ** 2
                                           + (P[k, 2] - P[e, 2]) ** 2) >= tail_m:
            break
        t, dp, dr = _nearest(c, grid, P[k], Q[k], cost_mode, n_coarse, tol_m, btol, pq)
        if k - 1 > s:
            t_prev, _, _ = _nearest(c, grid, P[k - 1], Q[k - 1], cost_mode, n_coarse, tol_m,
                                    btol, pq)
            calls[0] += 1
        else:
            t_prev = -1.0
        calls[0] += 1
        if _fails(t, dp, dr, t_prev, max_p, max_r, min_dt, incr):
            return True
        k -= 1
    return False


@nb.njit(cache=True)
def _pair_dist(P, Q, k, cost_mode):
    """Distance of sample k from k-1 in the units of the nearest-pose cost."""
    dp = math.sqrt((P[k, 0] - P[k - 1, 0]) ** 2 + (P[k, 1] - P[k - 1, 1]) ** 2
                   + (P[k, 2] - P[k - 1, 2]) ** 2)
    if cost_mode == COST_POSITION:
        return dp
    dot = abs(Q[k, 0] * Q[k - 1, 0] + Q[k, 1] * Q[k - 1, 1] + Q[k, 2] * Q[k - 1, 2]
              + Q[k, 3] * Q[k - 1, 3])
    return dp + math.sqrt(max(0.0, 2.0 - 2.0 * dot))


@nb.njit(cache=True)
def _close(s, e_fail, n, last_passing):
    if last_passing and e_fail - 1 > s:
        return e_fail - 1
    return e_fail


@nb.njit(cache=True)
def _work(n, n_coarse):
    """The scratch arrays of one segmentation of ``n`` samples."""
    return Work(np.empty(_NC), np.empty((n_coarse + 1, 7)), np.empty(7), np.empty(n),
                np.empty(n), np.empty(n), np.zeros(1, dtype=np.int64))


@nb.njit(cache=True)
def segment_faithful(P, Q, R, cr):
    """kinlib's greedy loops. Returns (end indices, nearest-call count)."""
    n = P.shape[0]
    w = _work(n, cr.n_coarse)
    ends = np.empty(n, dtype=np.int64)
    n_ends = 0
    s = 0
    while True:
        e = s + 1
        failed = False
        while True:
            failed = _check_full(P, Q, R, s, e, cr, w) >= 0
            if failed or e == n - 1:
                break
            e += 1
        if not failed:
            ends[n_ends] = n - 1
            n_ends += 1
            break
        end = _close(s, e, n, cr.close_at_last_passing)
        ends[n_ends] = end
        n_ends += 1
        if end == n - 1:
            break
        s = end
    return ends[:n_ends].copy(), w.calls[0]


@nb.njit(cache=True)
def _fast_work(n, fo):
    """The fast search's own scratch arrays (margins, probes, watch list)."""
    watch_max = max(fo.watch_max, fo.watch)
    return FastWork(np.empty(n), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_),
                    np.empty(watch_max + 64 + n, dtype=np.int64), np.empty(64, dtype=np.int64),
                    np.empty(128, dtype=np.int64))


@nb.njit(cache=True)
def _exact_start(P, Q, R, s, cr, fo, w):
    """The faithful loop over the first ``exact_below`` end indices after ``s``.

    Returns:
        ``(e_seq, hi)``: the last passing end (``s`` if none) and the first failing one
        (-1 if none failed).
    """
    n = P.shape[0]
    e_seq = s
    for e in range(s + 1, min(s + max(fo.exact_below, 1), n - 1) + 1):
        if _check_full(P, Q, R, s, e, cr, w) >= 0:
            return e_seq, e
        e_seq = e
    return e_seq, -1


@nb.njit(cache=True)
def _risk(s, e, lo, cr, w, fw):
    _update_risk(s, e, lo, w.t, w.dp, w.dr, fw.risk, fw.sgn, cr.max_pos_m, cr.max_rot_chordal,
                 cr.min_dt_step, cr.require_t_increase)


@nb.njit(cache=True)
def _probe(P, Q, R, s, e, cr, w, fw, counts):
    """Evaluate P(s, e) as a probe: mark it probed, record a failing sample
    (``counts = [failing samples, probes]``). Returns the failing k or -1."""
    kf = _check_full(P, Q, R, s, e, cr, w)
    fw.probed[e] = True
    fw.probed_list[counts[1]] = e
    counts[1] += 1
    if kf >= 0 and counts[0] < 64:
        fw.fail_ks[counts[0]] = kf
        counts[0] += 1
    return kf


@nb.njit(cache=True)
def _probe_and_bisect(P, Q, R, s, e_seq, cr, w, fw, counts):
    """Exponential probes from ``e_seq`` until P fails, then bisection between the last
    passing and the first failing probe. Returns the first failing end found (``n``: none)."""
    n = P.shape[0]
    _risk(s, e_seq, s, cr, w, fw)
    lo = e_seq
    hi = -1
    step = 2 * (e_seq - s)
    while True:
        e = min(s + step, n - 1)
        if _probe(P, Q, R, s, e, cr, w, fw, counts) >= 0:
            hi = e
            break
        _risk(s, e, lo, cr, w, fw)
        lo = e
        if e == n - 1:
            break
        step *= 2
    if hi < 0:
        return n
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _probe(P, Q, R, s, mid, cr, w, fw, counts) >= 0:
            hi = mid
        else:
            _risk(s, mid, lo, cr, w, fw)
            lo = mid
    return hi


@nb.njit(cache=True)
def _watch_list(P, Q, s, top, cr, fo, fw, n_fail_k):
    """Fill ``fw.ks`` with the samples the confirmation sweep checks; returns their count."""
    watch_max = max(fo.watch_max, fo.watch)
    nk = 0
    order = np.argsort(fw.risk[s + 1:top])
    for j in range(min(top - 1 - s, watch_max)):
        k = s + 1 + order[j]
        if j >= fo.watch and fw.risk[k] >= fo.watch_margin:
            break
        fw.ks[nk] = k
        nk += 1
    for j in range(n_fail_k):
        fw.ks[nk] = fw.fail_ks[j]
        nk += 1
    # pairs that can share a nearest t whatever the screw: closer than two search
    # tolerances plus the stagnation step along the path
    path = 0.0
    for k in range(s + 1, top):
        path += _pair_dist(P, Q, k, cr.cost_mode)
    close = 2.0 * cr.nearest_tol_m + cr.min_dt_step * path
    for k in range(s + 2, top):
        if _pair_dist(P, Q, k, cr.cost_mode) < close:
            fw.ks[nk] = k
            nk += 1
    return nk


@nb.njit(cache=True)
def _confirm(P, Q, R, s, e_seq, e_b, cr, fo, w, fw, counts):
    """The confirmation sweep over the unprobed ends in ``(e_seq, e_b)``: the first that
    fails on the watch list becomes the boundary. Clears the probe marks."""
    n = P.shape[0]
    top = min(e_b, n)
    nk = _watch_list(P, Q, s, top, cr, fo, fw, counts[0])
    for e in range(e_seq + 1, top):
        if not fw.probed[e] and _check_subset(P, Q, R, s, e, fw.ks, nk, cr, w, fo.tail_m):
            e_b = e
            break
    for j in range(counts[1]):
        fw.probed[fw.probed_list[j]] = False
    return e_b


@nb.njit(cache=True)
def segment_fast(P, Q, R, cr, fo):
    """Sequential start, probe, bisect and confirm (see module docstring).

    Returns:
        (end indices, nearest-call count).
    """
    n = P.shape[0]
    w = _work(n, cr.n_coarse)
    fw = _fast_work(n, fo)
    counts = np.zeros(2, dtype=np.int64)  # failing samples recorded, probes made
    ends = np.empty(n, dtype=np.int64)
    n_ends = 0
    s = 0
    while True:
        e_seq, hi = _exact_start(P, Q, R, s, cr, fo, w)
        if hi >= 0:
            e_b = hi
        elif e_seq == n - 1:
            e_b = n  # no failure up to the last sample
        else:  # a long segment
            counts[:] = 0
            e_b = _probe_and_bisect(P, Q, R, s, e_seq, cr, w, fw, counts)
            e_b = _confirm(P, Q, R, s, e_seq, e_b, cr, fo, w, fw, counts)
        if e_b >= n:
            ends[n_ends] = n - 1
            n_ends += 1
            break
        end = _close(s, e_b, n, cr.close_at_last_passing)
        ends[n_ends] = end
        n_ends += 1
        if end == n - 1:
            break
        s = end
    return ends[:n_ends].copy(), w.calls[0]


@nb.njit(cache=True)
def _update_risk(s, e, lo_prev, t_arr, dp_arr, dr_arr, risk, sgn, max_p, max_r, min_dt, incr):
    """Smallest normalised margin of each k over the passing probes.

    Passing probes come in increasing ``e``; samples beyond the previous passing probe
    ``lo_prev`` are seen for the first time. Margins: position and rotation as fractions of
    their thresholds, stagnation as the ``t`` advance beyond ``min_dt`` in units of the mean
    advance ``1 / (e - s)``. A sample whose ``t`` advance changed sign between two probes
    must have passed near zero in between: it gets the lowest risk (-1).
    """
    scale_t = float(e - s)
    t_prev = -1.0
    for k in range(s + 1, e + 1):
        dt = t_arr[k] - t_prev
        sg = 1 if dt >= 0.0 else -1
        if not incr:
            dt = abs(dt)
        r = min((max_p - dp_arr[k]) / max_p, (max_r - dr_arr[k]) / max_r)
        r = min(r, (dt - min_dt) * scale_t)
        t_prev = t_arr[k]
        if k > lo_prev:
            risk[k] = r
            sgn[k] = sg
        else:
            if sg != sgn[k]:
                r = -1.0
            if r < risk[k]:
                risk[k] = r


@nb.njit(cache=True)
def nearest_many(P, Q, R, s, e, ks, cost_mode, n_coarse, tol_m, bracket_tol):
    """Nearest-pose results (t, d_pos, d_rot) of samples ``ks`` on the screw ``s -> e``."""
    c = np.empty(_NC)
    grid = np.empty((n_coarse + 1, 7))
    pq = np.empty(7)
    _prepare(P, Q, R, s, e, n_coarse, c, grid, pq)
    out = np.empty((ks.shape[0], 3))
    for j in range(ks.shape[0]):
        k = ks[j]
        t, dp, dr = _nearest(c, grid, P[k], Q[k], cost_mode, n_coarse, tol_m, bracket_tol, pq)
        out[j, 0], out[j, 1], out[j, 2] = t, dp, dr
    return out


@nb.njit(cache=True)
def sclerp_many(P, Q, R, s, e, ts):
    """Positions (M, 3) and quaternions wxyz (M, 4) of ScLERP(G_s, G_e, t) at ``ts``."""
    c = np.empty(_NC)
    pq = np.empty(7)
    _screw_coeffs(P, Q, R, s, e, c)
    out = np.empty((ts.shape[0], 7))
    for j in range(ts.shape[0]):
        _pose_at(c, ts[j], pq)
        for i in range(7):
            out[j, i] = pq[i]
    return out[:, :3].copy(), out[:, 3:].copy()


@nb.njit(cache=True)
def prefilter(P, Q, pos_m, chordal):
    """Indices of the poses kept by the pre-filter (first and last always kept).

    A pose is kept when it is at least ``pos_m`` or ``chordal`` away from the last kept pose.
    """
    n = P.shape[0]
    keep = np.empty(n, dtype=np.int64)
    nk = 0
    if n == 0:
        return keep[:0].copy()
    keep[0] = 0
    nk = 1
    last = 0
    for k in range(1, n):
        dp = math.sqrt((P[k, 0] - P[last, 0]) ** 2 + (P[k, 1] - P[last, 1]) ** 2
                       + (P[k, 2] - P[last, 2]) ** 2)
        dot = abs(Q[k, 0] * Q[last, 0] + Q[k, 1] * Q[last, 1] + Q[k, 2] * Q[last, 2]
                  + Q[k, 3] * Q[last, 3])
        dr = math.sqrt(max(0.0, 2.0 - 2.0 * dot))
        if dp >= pos_m or dr >= chordal:
            keep[nk] = k
            nk += 1
            last = k
    if keep[nk - 1] != n - 1:
        keep[nk] = n - 1
        nk += 1
    return keep[:nk].copy()


@nb.njit(cache=True)
def fit_many(P, Q, R, starts, ends, cost_mode, n_coarse, bracket_tol):
    """Largest (d_pos, d_rot) of the samples of each segment from its ScLERP (exact search)."""
    c = np.empty(_NC)
    grid = np.empty((n_coarse + 1, 7))
    pq = np.empty(7)
    out = np.zeros((starts.shape[0], 2))
    for i in range(starts.shape[0]):
        s, e = starts[i], ends[i]
        _prepare(P, Q, R, s, e, n_coarse, c, grid, pq)
        for k in range(s, e + 1):
            _, dp, dr = _nearest(c, grid, P[k], Q[k], cost_mode, n_coarse, 0.0, bracket_tol, pq)
            out[i, 0] = max(out[i, 0], dp)
            out[i, 1] = max(out[i, 1], dr)
    return out
