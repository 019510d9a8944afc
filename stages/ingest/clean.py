"""Validation and cleaning of a canonical pose stream (pure: arrays in, arrays out).

Order of operations (each step's count goes to the output metadata):

1. reject non-finite values, time going backwards, two different poses at one time,
   zero-norm quaternions and quaternions whose norm is off by more than ``quat_norm_tol``;
2. drop exact duplicate rows (same time, same pose; ``q`` and ``-q`` count as the same) and
   *repeated poses*: a logger that runs
   faster than its tracker writes the last pose again with a new time (the KU Leuven logs
   repeat every pose). Of a run of identical poses only the first sample is kept, plus the
   last one when the run spans at least ``hold_min_s`` (a real hold: the object lay still);
3. renormalise the quaternions and make their signs continuous (``q`` and ``-q`` are the same
   rotation; a flip would look like a 360-degree turn to anything that differentiates);
4. fill gaps (intervals longer than ``gap_factor`` x the median interval, not inside a
   hold) up to ``max_gap_s`` by ScLERP at the median interval; a longer gap is an error;
5. optionally resample on a uniform grid (ScLERP between neighbours) and smooth
   (centred moving average of positions and of sign-continuous quaternions).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import se3
from stages.ingest.model import PoseStream, poses_from_pq
from stages.ingest.params import Params

Array = NDArray[np.float64]

#: A quaternion whose norm is below this is "zero-norm" (no rotation information).
ZERO_NORM = 1e-9
#: Norm deviations below this are float formatting, not renormalisation worth counting.
RENORM_COUNT_EPS = 1e-6


@dataclass(frozen=True, eq=False)
class Cleaned:
    """A cleaned stream.

    Attributes:
        t_s: (M,) times [s] (source clock).
        position_m: (M, 3) positions.
        quat_wxyz: (M, 4) unit quaternions, sign-continuous.
        source_index: (M,) index of each sample in the raw stream; -1 for made-up samples
            (gap fill, resampling).
        filled: (M,) True where the sample was made up by gap filling (or resampled inside a
            filled gap).
        dropped_index: raw indices dropped as duplicates or repeated poses.
        counts: what each step did (see the module docstring).
    """

    t_s: Array
    position_m: Array
    quat_wxyz: Array
    source_index: NDArray[np.int64]
    filled: NDArray[np.bool_]
    dropped_index: NDArray[np.int64]
    counts: dict[str, Any]

    @property
    def T_world_obj(self) -> Array:
        """(M, 4, 4) object poses."""
        return poses_from_pq(self.position_m, self.quat_wxyz)


def validate(stream: PoseStream, params: Params) -> Array:
    """Reject bad samples; return the raw quaternion norms.

    Raises:
        InputError: empty stream, non-finite value, time going backwards, zero-norm or
            non-unit quaternion (naming the source line).
    """
    f = stream.source_file
    if len(stream) == 0:
        raise InputError(f, None, "empty file (no samples)")
    finite = (np.isfinite(stream.t_s) & np.all(np.isfinite(stream.position_m), axis=1)
              & np.all(np.isfinite(stream.quat_wxyz), axis=1))
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise InputError(f, stream.where(k), "NaN or inf in the sample")
    dt = np.diff(stream.t_s)
    back = np.flatnonzero(dt < 0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(f, stream.where(k),
                         f"time goes backwards: t = {stream.t_s[k]:.6f} s after "
                         f"{stream.t_s[k - 1]:.6f} s")
    norms = np.linalg.norm(stream.quat_wxyz, axis=1)
    zero = np.flatnonzero(norms < ZERO_NORM)
    if zero.size:
        raise InputError(f, stream.where(int(zero[0])), "zero-norm quaternion")
    off = np.flatnonzero(np.abs(norms - 1.0) > params.quat_norm_tol)
    if off.size:
        k = int(off[0])
        raise InputError(f, stream.where(k),
                         f"quaternion norm {norms[k]:.6g} is not 1 within quat_norm_tol "
                         f"{params.quat_norm_tol:g} (wrong columns, order or scale?)")
    return norms


def drop_repeats(stream: PoseStream, hold_min_s: float
                 ) -> tuple[NDArray[np.int64], NDArray[np.bool_], dict[str, int]]:
    """Indices to keep after dropping duplicate rows and repeated poses.

    Returns:
        keep: raw indices kept (increasing).
        hold_after: (len(keep),) True where the interval *after* a kept sample is a hold.
        counts: ``duplicate_rows_dropped``, ``repeated_poses_dropped``, ``holds_kept``.

    Raises:
        InputError: two samples at the same time with different poses.

    Example:
        >>> s = PoseStream(np.array([0.0, 0.1, 0.2, 0.5, 0.6]), np.zeros((5, 3)),
        ...                np.tile([1.0, 0, 0, 0], (5, 1)), np.arange(1, 6), "f", "csv")
        >>> keep, hold, counts = drop_repeats(s, 0.1)
        >>> keep.tolist(), hold.tolist(), counts["repeated_poses_dropped"]
        ([0, 4], [True, False], 3)
    """
    n = len(stream)
    p, q = stream.position_m, stream.quat_wxyz

    def same(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.bool_]:
        # q and -q are the same rotation: a repeated pose may be written with either sign.
        return np.all(p[a] == p[b], axis=1) & (np.all(q[a] == q[b], axis=1)
                                                | np.all(q[a] == -q[b], axis=1))

    def same_adjacent(pp: Array, qq: Array) -> NDArray[np.bool_]:
        # the same test on consecutive rows, on views (no copies of the columns)
        eq_q = np.all(qq[1:] == qq[:-1], axis=1)
        eq_q |= np.all(qq[1:] == -qq[:-1], axis=1)
        return np.all(pp[1:] == pp[:-1], axis=1) & eq_q

    same_pose = np.zeros(n, dtype=bool)
    same_pose[1:] = same_adjacent(p, q)
    same_t = np.zeros(n, dtype=bool)
    same_t[1:] = stream.t_s[1:] == stream.t_s[:-1]
    clash = np.flatnonzero(same_t & ~same_pose)
    if clash.size:
        k = int(clash[0])
        raise InputError(stream.source_file, stream.where(k),
                         f"two different poses at the same time t = {stream.t_s[k]:.6f} s")
    dup_rows = int(np.count_nonzero(same_t))
    idx = np.flatnonzero(~same_t)
    t = stream.t_s[idx]
    sp = np.zeros(len(idx), dtype=bool)
    if len(idx) == n:
        sp[1:] = same_pose[1:]
    else:
        sp[1:] = same(idx[1:], idx[:-1])
    run_start = ~sp
    starts = np.flatnonzero(run_start)
    ends = np.append(starts[1:] - 1, len(idx) - 1)
    span = t[ends] - t[starts]
    is_hold = (ends > starts) & (span >= hold_min_s)
    keep_local = run_start.copy()
    keep_local[ends[is_hold]] = True
    kept_pos = np.flatnonzero(keep_local)
    hold_after = np.zeros(len(kept_pos), dtype=bool)
    hold_after[np.searchsorted(kept_pos, starts[is_hold])] = True
    keep = idx[kept_pos]
    counts = {
        "duplicate_rows_dropped": dup_rows,
        "repeated_poses_dropped": int(len(idx) - len(kept_pos)),
        "holds_kept": int(np.count_nonzero(is_hold)),
    }
    return keep, hold_after, counts


def make_sign_continuous(q_wxyz: Array) -> tuple[Array, int]:
    """Flip quaternion signs so consecutive ones have a non-negative dot product.

    Example:
        >>> q, flips = make_sign_continuous(np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]))
        >>> q.tolist(), flips
        ([[1.0, 0.0, 0.0, 0.0], [1.0, -0.0, -0.0, -0.0]], 1)
    """
    d = np.einsum("ij,ij->i", q_wxyz[1:], q_wxyz[:-1])
    step = np.where(d < 0.0, -1.0, 1.0)
    sign = np.concatenate([[1.0], np.cumprod(step)])
    return q_wxyz * sign[:, None], int(np.count_nonzero(d < 0.0))


def _align_to(q_ref: Array, q: Array) -> Array:
    return np.where(np.einsum("ij,ij->i", q, q_ref)[:, None] < 0.0, -q, q)


def fill_gaps(t: Array, p: Array, q: Array, hold_after: NDArray[np.bool_], params: Params,
              stream: PoseStream, src: NDArray[np.int64]
              ) -> tuple[Array, Array, Array, NDArray[np.int64], NDArray[np.bool_], dict[str, Any]]:
    """Insert ScLERP samples into gaps (see the module docstring); error on a too-long gap."""
    dt = np.diff(t)
    free = ~hold_after[:-1]
    nominal = float(np.median(dt[free])) if np.any(free) else float(np.median(dt)) if dt.size \
        else 0.0
    counts: dict[str, Any] = {"nominal_dt_s": nominal, "gaps_filled": 0, "samples_filled": 0,
                              "longest_gap_s": 0.0}
    if dt.size == 0 or nominal <= 0.0:
        return t, p, q, src, np.zeros(len(t), dtype=bool), counts
    gaps = np.flatnonzero((dt > params.gap_factor * nominal) & free)
    if gaps.size:
        counts["longest_gap_s"] = float(dt[gaps].max())
    too_long = gaps[dt[gaps] > params.max_gap_s]
    if too_long.size:
        k = int(too_long[0])
        raise InputError(stream.source_file, stream.where(int(src[k + 1])),
                         f"gap of {dt[k]:.3f} s before this sample is longer than max_gap_s "
                         f"{params.max_gap_s:g} s (median interval {nominal * 1e3:.1f} ms)")
    if not gaps.size:
        return t, p, q, src, np.zeros(len(t), dtype=bool), counts
    # All gaps at once: one batched log6 per gap, one batched exp6 for every new sample.
    n_new = np.maximum(np.round(dt[gaps] / nominal).astype(np.int64) - 1, 1)
    T_a = poses_from_pq(p[gaps], q[gaps])
    T_b = poses_from_pq(p[gaps + 1], q[gaps + 1])
    xi = se3.log6(se3.inv(T_a) @ T_b)                            # (G, 6)
    owner = np.repeat(np.arange(gaps.size), n_new)                # gap of each new sample
    j = np.arange(owner.size) - np.repeat(np.cumsum(n_new) - n_new, n_new) + 1
    tau = j / (n_new[owner] + 1.0)
    Tm = T_a[owner] @ se3.exp6(tau[:, None] * xi[owner])
    qm = _align_to(q[gaps][owner], se3.quat_wxyz_from_R(Tm[:, :3, :3]))
    tm = t[gaps][owner] + tau * dt[gaps][owner]
    # Insert the new samples after their gap's first sample.
    at = np.repeat(gaps + 1, n_new)
    t_out = np.insert(t, at, tm)
    p_out = np.insert(p, at, Tm[:, :3, 3], axis=0)
    q_out = np.insert(q, at, qm, axis=0)
    src_out = np.insert(src, at, -1)
    filled = np.insert(np.zeros(len(t), dtype=bool), at, True)
    counts["gaps_filled"] = int(gaps.size)
    counts["samples_filled"] = int(n_new.sum())
    return t_out, p_out, q_out, src_out, filled, counts


def resample(t: Array, p: Array, q: Array, filled: NDArray[np.bool_], rate_hz: float
             ) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """Resample on a uniform grid from ``t[0]`` at ``rate_hz`` by ScLERP between neighbours.

    Example:
        >>> t = np.array([0.0, 1.0]); p = np.array([[0.0, 0, 0], [1.0, 0, 0]])
        >>> q = np.tile([1.0, 0, 0, 0], (2, 1))
        >>> tr, pr, _, _ = resample(t, p, q, np.zeros(2, bool), 4.0)
        >>> tr.tolist(), pr[:, 0].tolist()
        ([0.0, 0.25, 0.5, 0.75, 1.0], [0.0, 0.25, 0.5, 0.75, 1.0])
    """
    n_out = int(np.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1
    grid = t[0] + np.arange(n_out) / rate_hz
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    tau = np.clip((grid - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    T = poses_from_pq(p, q)
    xi = se3.log6(se3.inv(T[i]) @ T[i + 1])
    Tr = T[i] @ se3.exp6(tau[:, None] * xi)
    qr = _align_to(q[i], se3.quat_wxyz_from_R(Tr[:, :3, :3]))
    fr = filled[i] | filled[i + 1]
    return grid, Tr[:, :3, 3], qr, fr


def smooth(p: Array, q: Array, window: int) -> tuple[Array, Array]:
    """Centred moving average (``window`` samples, odd) of positions and quaternions."""
    from scipy.ndimage import uniform_filter1d

    ps = uniform_filter1d(p, size=window, axis=0, mode="nearest")
    qs = uniform_filter1d(q, size=window, axis=0, mode="nearest")
    return ps, qs / np.linalg.norm(qs, axis=1, keepdims=True)


def clean(stream: PoseStream, params: Params) -> Cleaned:
    """Validate and clean a canonical pose stream (see the module docstring).

    Raises:
        InputError: bad input (naming the source line and the problem).
    """
    norms = validate(stream, params)
    keep, hold_after, repeats = drop_repeats(stream, params.hold_min_s)
    counts: dict[str, Any] = {"samples_read": len(stream),
                              "truncated_lines_dropped": len(stream.dropped_lines), **repeats}
    q = stream.quat_wxyz[keep] / norms[keep, None]
    counts["quaternions_renormalised"] = int(np.count_nonzero(
        np.abs(norms[keep] - 1.0) > RENORM_COUNT_EPS))
    counts["max_quat_norm_error"] = float(np.abs(norms - 1.0).max())
    q, counts["sign_flips"] = make_sign_continuous(q)
    t, p, q, src, filled, gap_counts = fill_gaps(
        stream.t_s[keep], stream.position_m[keep], q, hold_after, params, stream, keep)
    counts.update(gap_counts)
    counts["resampled_hz"] = float(params.resample_hz)
    if params.resample_hz > 0 and len(t) >= 2:
        t, p, q, filled = resample(t, p, q, filled, params.resample_hz)
        src = np.full(len(t), -1, dtype=np.int64)
    window = 0
    if params.smooth_window_s > 0 and gap_counts["nominal_dt_s"] > 0:
        dt = 1.0 / params.resample_hz if params.resample_hz > 0 else gap_counts["nominal_dt_s"]
        window = int(round(params.smooth_window_s / dt)) // 2 * 2 + 1
        if window >= 3:
            p, q = smooth(p, q, window)
    counts["smoothing_window_samples"] = window if window >= 3 else 0
    counts["samples_out"] = len(t)
    kept_mask = np.zeros(len(stream), dtype=bool)
    kept_mask[keep] = True
    return Cleaned(t, p, q, src, filled, np.flatnonzero(~kept_mask).astype(np.int64), counts)
