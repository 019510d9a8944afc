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

While an object is carried the tool itself can be limited too (:class:`ToolLimits`: the
tool's angular and linear speed and acceleration, e.g. to keep wrist turns from shaking a
brick loose in the fingers): ``time_scale(..., tool_limits=[...], tool_jacobian=J)`` gives
each piece its own limits (None: joint limits only); they are toppra constraints on the
tool twist ``V = J(q) q'(s) sdot`` and its derivative ``J q'' sdot^2 + (dJ/ds q') sdot^2 +
J q' sddot`` at the grid points (acceleration per axis of the world frame).

Example:
    >>> Q = np.linspace(np.zeros(7), np.full(7, 0.5), 20)
    >>> tr = time_scale([Q], np.full(7, 2.0), np.full(7, 10.0), sample_dt_s=0.01)
    >>> bool(np.all(np.abs(tr.qd) <= 2.0 + 1e-9)), bool(np.all(np.abs(tr.qdd) <= 10.0 + 1e-9))
    (True, True)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Waypoints closer than this in joint space [rad] are merged before interpolation.
MIN_WAYPOINT_SPACING_RAD = 1e-4


@dataclass(frozen=True)
class ToolLimits:
    """Limits on the tool (TCP) motion of one piece; ``inf`` = no limit.

    Attributes:
        ang_vel_radps: |tool angular velocity| [rad/s].
        ang_acc_radps2: tool angular acceleration, per world axis [rad/s^2].
        lin_vel_mps: |TCP speed| [m/s].
        lin_acc_mps2: TCP acceleration, per world axis [m/s^2].
    """

    ang_vel_radps: float = float("inf")
    ang_acc_radps2: float = float("inf")
    lin_vel_mps: float = float("inf")
    lin_acc_mps2: float = float("inf")

    def active(self) -> bool:
        """Whether any limit is finite."""
        return bool(np.isfinite([self.ang_vel_radps, self.ang_acc_radps2, self.lin_vel_mps,
                                 self.lin_acc_mps2]).any())


def _tool_constraint(limits: ToolLimits, tool_jacobian):
    """A toppra canonical linear constraint on the tool twist of a path (see module doc)."""
    from toppra.constraint import LinearConstraint

    class ToolConstraint(LinearConstraint):
        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            q = path(gridpoints, 0)
            qs = path(gridpoints, 1)
            qss = path(gridpoints, 2)
            n = len(gridpoints)
            V = np.zeros((n, 6))
            A = np.zeros((n, 6))
            for k in range(n):
                Jk = tool_jacobian(q[k])
                span = float(np.linalg.norm(qs[k]))
                h = 1e-4 / span if span > 0.0 else 0.0
                if h > 0.0:
                    dJ = (tool_jacobian(q[k] + h * qs[k]) - tool_jacobian(q[k] - h * qs[k])) / (
                        2.0 * h)
                else:
                    dJ = np.zeros_like(Jk)
                V[k] = Jk @ qs[k]
                A[k] = Jk @ qss[k] + dJ @ qs[k]
            acc = np.r_[np.full(3, limits.lin_acc_mps2), np.full(3, limits.ang_acc_radps2)]
            big = 1e6  # finite stand-in for "no limit" (the solver needs finite rows)
            acc = np.where(np.isfinite(acc), acc, big)
            F = np.vstack([np.eye(6), -np.eye(6)])
            g = np.r_[acc, acc]
            x_max = np.full(n, np.inf)
            for sl, vmax in ((slice(0, 3), limits.lin_vel_mps),
                             (slice(3, 6), limits.ang_vel_radps)):
                if np.isfinite(vmax):
                    nv = np.linalg.norm(V[:, sl], axis=1)
                    with np.errstate(divide="ignore"):
                        x_max = np.minimum(x_max, np.where(nv > 0.0, (vmax / nv) ** 2, np.inf))
            x_max = np.where(np.isfinite(x_max), x_max, big)
            xbound = np.c_[np.zeros(n), x_max]
            return V, A, np.zeros_like(V), F, g, None, xbound

    c = ToolConstraint()
    c.identical = True
    return c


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


@functools.lru_cache(maxsize=16)
def _joint_constraints(vlim: tuple[float, ...], alim: tuple[float, ...]) -> tuple[Any, Any]:
    """toppra's joint velocity and acceleration constraints of these limits, made once per
    process: they hold only the limits (toppra never changes them), and making one formats
    every limit into its description string, ~4 ms per piece."""
    import toppra.constraint as constraint

    v, a = np.asarray(vlim, dtype=float), np.asarray(alim, dtype=float)
    return (constraint.JointVelocityConstraint(np.c_[-v, v]),
            constraint.JointAccelerationConstraint(np.c_[-a, a]))


def grid_sizes(n_grid: int) -> tuple[int, ...]:
    """The toppra grids a piece is tried on, in order: ``n_grid`` points, then twice and half
    as many (at least 30). A grid point that lands in the crowded tail of a converging RMRC
    leg (steps shrinking to 1e-6 rad) can make toppra's controllable sets empty on one grid
    and not on its neighbours (a paper-suite retreat: 200 points failed, 100 and 400
    scaled it): the grid is a numerical choice, the limits it enforces are the same.

    Example:
        >>> grid_sizes(200)
        (200, 400, 100)
    """
    return tuple(dict.fromkeys((n_grid, 2 * n_grid, max(30, n_grid // 2))))


def _scale_piece(Q: Array, vlim: Array, alim: Array, dt: float, gridpoints: int,
                 tool: ToolLimits | None = None, tool_jacobian=None):
    """Samples (t from 0, q, qd, qdd) of one rest-to-rest piece."""
    import toppra
    import toppra.algorithm as algo

    toppra.setup_logging("WARNING")
    path, ss = _pchip_path(Q)
    n_grid = int(min(gridpoints, max(30, 2 * len(Q))))
    cons = list(_joint_constraints(tuple(vlim.tolist()), tuple(alim.tolist())))
    if tool is not None and tool.active() and tool_jacobian is not None:
        cons.append(_tool_constraint(tool, tool_jacobian))
    traj = None
    for n in grid_sizes(n_grid):
        inst = algo.TOPPRA(cons, path, gridpoints=np.linspace(0.0, ss[-1], n),
                           parametrizer="ParametrizeConstAccel")
        traj = inst.compute_trajectory(0.0, 0.0)
        if traj is not None:
            break
    if traj is None:
        raise TimeScalingError("toppra found no feasible parameterisation (grids of "
                               f"{', '.join(str(n) for n in grid_sizes(n_grid))} points)")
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
    tool_limits: list[ToolLimits | None] | None = None,
    tool_jacobian=None,
) -> Timed:
    """Time-scale rest-to-rest joint paths one after the other.

    Args:
        pieces: joint paths (M_i, n), each starting where the previous ended, or a float:
            hold still for that many seconds (rounded up to whole periods).
        velocity_limit: (n,) |qd| bound [rad/s] (already scaled by any safety factor).
        accel_limit: (n,) |qdd| bound [rad/s^2].
        sample_dt_s: output sample period [s].
        gridpoints: at most this many toppra grid points per piece.
        tool_limits: per piece (same length as ``pieces``), :class:`ToolLimits` or None.
        tool_jacobian: ``q -> (6, 7)`` Jacobian of the TCP twist ``[v; w]`` (TCP point,
            world-aligned axes); needed when any ``tool_limits`` entry is active.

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
                tl = tool_limits[i] if tool_limits is not None else None
                t_loc, q, qd, qdd = _scale_piece(W, vlim, alim, sample_dt_s, gridpoints, tl,
                                                 tool_jacobian)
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


def carry_limits(params) -> tuple[ToolLimits, ToolLimits]:
    """The tool limits while an object is carried, and on its final approach (the ``place``
    leg), from the plan parameters (``carry_*`` and ``place_*`` keys of ``[stages.plan]``;
    None = no limit)."""
    def lim(v: float | None) -> float:
        return float("inf") if v is None else float(v)

    carry = ToolLimits(lim(params.carry_tool_ang_vel_radps), lim(params.carry_tool_ang_acc_radps2),
                       lim(params.carry_tool_lin_vel_mps), lim(params.carry_tool_lin_acc_mps2))
    place = ToolLimits(carry.ang_vel_radps, carry.ang_acc_radps2,
                       min(carry.lin_vel_mps, lim(params.place_tool_lin_vel_mps)),
                       carry.lin_acc_mps2)
    return carry, place


def tcp_jacobian(panda):
    """``q -> (6, 7)`` Jacobian of the TCP twist ``[v; w]`` (TCP point, base-aligned axes)
    of a :class:`stages.common.robot.PandaModel` (from its spatial Jacobian)."""

    def J(q: Array) -> Array:
        Js, p = panda.jacobian_spatial_and_tcp(q)
        # v_tcp = v_origin + w x p, i.e. v - p x w per column; written out, not np.cross
        # (which costs ~10 us per call here), with np.cross's own products and differences
        p0, p1, p2 = float(p[0]), float(p[1]), float(p[2])
        w0, w1, w2 = Js[3], Js[4], Js[5]
        out = Js.copy()
        out[0] = Js[0] - (p1 * w2 - p2 * w1)
        out[1] = Js[1] - (p2 * w0 - p0 * w2)
        out[2] = Js[2] - (p0 * w1 - p1 * w0)
        return out

    return J


def tool_twist(panda, q: Array, qd: Array) -> Array:
    """(K, 6) TCP twists ``[v; w]`` of samples (for checks): ``tcp_jacobian(q) @ qd``."""
    J = tcp_jacobian(panda)
    return np.stack([J(qk) @ qdk for qk, qdk in zip(q, qd, strict=True)])


def limit_violation(
    qd: Array, qdd: Array, velocity_limit: Array, accel_limit: Array
) -> tuple[float, float]:
    """Largest ``|qd| / limit`` and ``|qdd| / limit`` over all samples (<= 1 means within)."""
    return (
        float(np.max(np.abs(qd) / velocity_limit, initial=0.0)),
        float(np.max(np.abs(qdd) / accel_limit, initial=0.0)),
    )
