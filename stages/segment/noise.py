"""Tracking noise of a recording, estimated from the recording itself (pure).

The pre-filter of the segmentation must keep poses spaced well above the tracking noise, or
the stagnation test (the nearest-point parameter ``t`` must advance along the screw) fails on
noise alone. The spacing is therefore derived from the noise (``Params.prefilter_rule =
"noise"``), which is measured here as the *high-pass residual* of the samples: each sample's
distance from the time-weighted interpolation between its two neighbours,

    r_k = p_k - (w_k p_(k-1) + (1 - w_k) p_(k+1)),  w_k = (t_(k+1) - t_k) / (t_(k+1) - t_(k-1)).

For white noise of per-axis standard deviation sigma and even sampling, each axis of ``r_k``
has standard deviation ``sqrt(1.5) sigma``, and the *median* of ``|r_k|`` over 3 axes is
``1.538 sqrt(1.5) sigma = 1.884 sigma``. The median makes the estimate robust to the moving
phases (where curvature adds to the residual): it is dominated by the held and slow phases,
where the residual is the noise. Orientation is treated the same way on sign-continuous unit
quaternions; ``|q_k - q_interp|`` is in chordal units (``2 sin(angle / 4)`` for small angles).
Samples that repeat their predecessor exactly (a logger faster than its tracker) carry no
noise information and are skipped.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]

#: median |r| of a 3-D residual with per-axis std sqrt(1.5) sigma, divided by sigma.
MEDIAN_RESIDUAL_PER_SIGMA = 1.5382 * np.sqrt(1.5)


def _residual_median(t: Array, x: Array) -> float:
    """Median norm of the high-pass residual of ``x`` (N, D) sampled at ``t`` (N,)."""
    if len(t) < 3:
        return 0.0
    w = (t[2:] - t[1:-1]) / (t[2:] - t[:-2])
    interp = w[:, None] * x[:-2] + (1.0 - w[:, None]) * x[2:]
    return float(np.median(np.linalg.norm(x[1:-1] - interp, axis=1)))


def estimate_noise(t_s: Array, T_world_obj: Array) -> dict[str, float]:
    """Per-axis position noise [m] and orientation noise [chordal] of a pose recording.

    Args:
        t_s: (N,) strictly increasing times [s].
        T_world_obj: (N, 4, 4) poses.

    Returns:
        ``{"position_noise_m": sigma_p, "rotation_noise_chordal": sigma_r,
        "noise_samples": n}`` (n = samples the estimate used).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> t = np.arange(4000) / 100.0
        >>> T = np.stack([se3.trans(0.1 * np.sin(tk), 0.0, 0.0) for tk in t])
        >>> T[:, :3, 3] += rng.normal(scale=0.001, size=(4000, 3))
        >>> round(estimate_noise(t, T)["position_noise_m"], 4)
        0.001
    """
    t = np.asarray(t_s, dtype=float)
    T = np.asarray(T_world_obj, dtype=float)
    P = T[:, :3, 3]
    Q = se3.quat_wxyz_from_R(T[:, :3, :3])
    d = np.einsum("ij,ij->i", Q[1:], Q[:-1])
    Q = Q * np.concatenate([[1.0], np.cumprod(np.where(d < 0.0, -1.0, 1.0))])[:, None]
    moved = np.ones(len(t), dtype=bool)
    moved[1:] = np.any(P[1:] != P[:-1], axis=1) | np.any(Q[1:] != Q[:-1], axis=1)
    idx = np.flatnonzero(moved)
    t, P, Q = t[idx], P[idx], Q[idx]
    k = MEDIAN_RESIDUAL_PER_SIGMA
    return {"position_noise_m": float(_residual_median(t, P) / k),
            "rotation_noise_chordal": float(_residual_median(t, Q) / k),
            "noise_samples": int(len(t))}
