"""Time scaling: joint paths -> t, q, qd, qdd samples within velocity and acceleration limits.

Each piece (a joint path that starts and ends at rest: one leg, or the part of a leg between
SEW self-motion episodes, whose junctions are corners in joint space) is interpolated by a
shape-preserving PCHIP curve per joint over the joint-space arc length (it never overshoots
its waypoints, so positions stay within the joint limits the planner respected), then
time-parameterised by toppra (TOPP-RA, time-optimal under the velocity and acceleration
limits at its grid points). Between grid points the acceleration can exceed the limit a
little; every piece is therefore checked on a grid four times finer than the output and, if
needed, slowed uniformly (``t -> k t`` scales qd by 1/k and qdd by 1/k^2), and its duration
is rounded up to whole sample periods, so every output sample is on a uniform grid and
within the limits.

Example:
    >>> Q = np.linspace(np.zeros(7), np.full(7, 0.5), 20)
    >>> tr = time_scale([Q], np.full(7, 2.0), np.full(7, 10.0), sample_dt_s=0.01)
    >>> bool(np.all(np.abs(tr.qd) <= 2.0 + 1e-9)), bool(np.all(np.abs(tr.qdd) <= 10.0 + 1e-9))
    (True, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Waypoints closer than this in joint space [rad] are merged before interpolation.
MIN_WAYPOINT_SPACING_RAD = 1e-4


class TimeScalingError(RuntimeError):
    """toppra found no parameterisation (reported as a failure record, not raised further)."""


@dataclass(frozen=True, eq=False)
class Timed:
    """Samples of a timed path.

    Attributes:
        t_s: (K,) sample times [s], uniform step.
        q, qd, qdd: (K, n) positions [rad], velocities [rad/s], accelerations [rad/s^2].
        piece: (K,) index of the piece each sample belongs to.
        piece_end_s: (P,) time at which each piece ends (the robot is at rest there).
    """

    t_s: Array
    q: Array
    qd: Array
    qdd: Array
    piece: NDArray[np.int64]
    piece_end_s: Array


def _pchip_path(Q: Array):
    import toppra.interpolator as ti
    from scipy.interpolate import PchipInterpolator

    class PchipPath(ti.AbstractGeometricPath):
        """Joint path through waypoints, PCHIP per joint over the arc length."""

        def __init__(self, ss: Array, way: Array) -> None:
            self._ss = ss
            self._way = way
            self._f = PchipInterpolator(ss, way, axis=0)
            self._d1 = self._f.derivative(1)
            self._d2 = self._f.derivative(2)

        def __call__(self, s, order: int = 0):
            s = np.clip(s, self._ss[0], self._ss[-1])
            return (self._f, self._d1, self._d2)[order](s)

        @property
        def dof(self) -> int:
            return self._way.shape[1]

        @property
        def path_interval(self):
            return np.array([self._ss[0], self._ss[-1]])

        @property
        def waypoints(self):
            return self._ss, self._way

    ss = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))]
    return PchipPath(ss, Q), ss


def thin_waypoints(Q: Array, min_spacing_rad: float = MIN_WAYPOINT_SPACING_RAD) -> Array:
    """Drop waypoints closer than ``min_spacing_rad`` to the last kept one (keeps the last).

    A path that never moves farther than ``min_spacing_rad`` from its start is one waypoint
    (its last), so time scaling holds still instead of interpolating a zero-length path.
    """
    Q = np.asarray(Q, dtype=float)
    keep = [0]
    for k in range(1, len(Q)):
        if np.linalg.norm(Q[k] - Q[keep[-1]]) >= min_spacing_rad:
            keep.append(k)
    if keep[-1] != len(Q) - 1:
        if len(keep) == 1 and np.linalg.norm(Q[-1] - Q[0]) < min_spacing_rad:
            return Q[-1:]  # no motion (e.g. a zero-length transit): one waypoint, at rest
        if len(keep) > 1 and np.linalg.norm(Q[-1] - Q[keep[-1]]) < min_spacing_rad:
            keep[-1] = len(Q) - 1
        else:
            keep.append(len(Q) - 1)
    return Q[keep]


def _scale_piece(Q: Array, vlim: Array, alim: Array, dt: float, gridpoints: int):
    """Samples (t from 0, q, qd, qdd) of one rest-to-rest piece."""
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    toppra.setup_logging("WARNING")
    path, ss = _pchip_path(Q)
    n_grid = int(min(gridpoints, max(30, 2 * len(Q))))
    grid = np.linspace(0.0, ss[-1], n_grid)
    cons = [
        constraint.JointVelocityConstraint(np.c_[-vlim, vlim]),
        constraint.JointAccelerationConstraint(np.c_[-alim, alim]),
    ]
    inst = algo.TOPPRA(cons, path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise TimeScalingError("toppra found no feasible parameterisation")
    T0 = float(traj.duration)
    fine = np.linspace(0.0, T0, max(8, int(np.ceil(T0 / (dt / 4.0))) + 1))
    qd = traj(fine, 1)
    qdd = traj(fine, 2)
    k = max(1.0, float(np.max(np.abs(qd) / vlim)), float(np.sqrt(np.max(np.abs(qdd) / alim))))
    for _ in range(8):
        # round the stretched duration up to whole sample periods, then check the samples
        n = max(1, int(np.ceil(k * T0 / dt - 1e-9)))
        k = n * dt / T0
        t_loc = np.arange(n + 1) * dt
        tau = np.clip(t_loc / k, 0.0, T0)
        qd = traj(tau, 1) / k
        qdd = traj(tau, 2) / k**2
        r = max(float(np.max(np.abs(qd) / vlim)), float(np.sqrt(np.max(np.abs(qdd) / alim))))
        if r <= 1.0:
            break
        k *= r * (1.0 + 1e-6)
    else:
        raise TimeScalingError(f"samples exceed the limits by {r:.4f} after stretching")
    q = traj(tau, 0)
    q[0], q[-1] = Q[0], Q[-1]
    qd[0] = qd[-1] = 0.0
    return t_loc, q, qd, qdd


def time_scale(
    pieces: list[Array | float],
    velocity_limit: Array,
    accel_limit: Array,
    *,
    sample_dt_s: float = 0.01,
    gridpoints: int = 400,
) -> Timed:
    """Time-scale rest-to-rest joint paths one after the other.

    Args:
        pieces: joint paths (M_i, n), each starting where the previous ended, or a float:
            hold still for that many seconds (rounded up to whole periods).
        velocity_limit: (n,) |qd| bound [rad/s] (already scaled by any safety factor).
        accel_limit: (n,) |qdd| bound [rad/s^2].
        sample_dt_s: output sample period [s].
        gridpoints: at most this many toppra grid points per piece.

    Returns:
        :class:`Timed` samples (a piece without motion contributes one sample at rest).

    Raises:
        TimeScalingError: toppra failed on a piece.
    """
    vlim = np.asarray(velocity_limit, dtype=float)
    alim = np.asarray(accel_limit, dtype=float)
    ts: list[Array] = []
    qs: list[Array] = []
    qds: list[Array] = []
    qdds: list[Array] = []
    pid: list[NDArray[np.int64]] = []
    ends: list[float] = []
    t_off = 0.0
    q_last = None
    for i, Q in enumerate(pieces):
        if isinstance(Q, float):
            if q_last is None:
                raise ValueError("a hold cannot be the first piece")
            n = max(1, int(np.ceil(Q / sample_dt_s - 1e-9)))
            t_loc = np.arange(n + 1) * sample_dt_s
            q = np.repeat(q_last[None], n + 1, axis=0)
            qd = np.zeros_like(q)
            qdd = np.zeros_like(q)
        else:
            W = thin_waypoints(np.asarray(Q, dtype=float))
            if len(W) < 2:
                t_loc = np.zeros(1)
                q = W[:1].copy()
                qd = np.zeros_like(q)
                qdd = np.zeros_like(q)
            else:
                t_loc, q, qd, qdd = _scale_piece(W, vlim, alim, sample_dt_s, gridpoints)
        start = 1 if ts else 0  # the first sample repeats the previous piece's last one
        ts.append(np.asarray(t_off + t_loc[start:], dtype=np.float64))
        qs.append(q[start:])
        qds.append(qd[start:])
        qdds.append(qdd[start:])
        pid.append(np.full(len(t_loc) - start, i, dtype=np.int64))
        t_off = t_off + float(t_loc[-1])
        ends.append(t_off)
        q_last = q[-1]
    if not ts:
        raise ValueError("time_scale needs at least one piece")
    return Timed(
        np.concatenate(ts), np.concatenate(qs), np.concatenate(qds), np.concatenate(qdds),
        np.concatenate(pid), np.array(ends),
    )


def limit_violation(
    qd: Array, qdd: Array, velocity_limit: Array, accel_limit: Array
) -> tuple[float, float]:
    """Largest ``|qd| / limit`` and ``|qdd| / limit`` over all samples (<= 1 means within)."""
    return (
        float(np.max(np.abs(qd) / velocity_limit, initial=0.0)),
        float(np.max(np.abs(qdd) / accel_limit, initial=0.0)),
    )
