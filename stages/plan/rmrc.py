"""One ScLERP leg: ScLERP + RMRC (Mode 1) with optional SEW self-motion (Mode 2).

A thin, allocation-once wrapper around :func:`stages.plan.kernels.plan_leg` that turns the
kernel's status codes and buffers into a :class:`LegResult`.

Example:
    >>> from stages.common.robot import load_panda
    >>> from stages.common import se3
    >>> panda = load_panda()
    >>> planner = RmrcPlanner(panda, RmrcParams(use_sew=True))
    >>> T_goal = panda.fk(panda.q_neutral) @ se3.trans(0.05, 0.0, 0.0)
    >>> res = planner.plan(panda.q_neutral, T_goal)
    >>> res.status, res.pos_err_m < 1e-4
    ('success', True)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3, sew
from stages.plan import kernels
from stages.plan.params import RmrcParams

Array = NDArray[np.float64]

#: Kernel status code -> failure kind (``"success"`` is not a failure).
STATUS_NAMES = {
    kernels.STATUS_SUCCESS: "success",
    kernels.STATUS_ITERATION_CAP: "iteration_cap",
    kernels.STATUS_JOINT_LIMIT: "joint_limit",
    kernels.STATUS_MODE2_BLOCKED: "joint_limits_mode2",
    kernels.STATUS_SINGULAR: "singular",
    kernels.STATUS_BAD_INPUT: "bad_input",
}


@dataclass(frozen=True, eq=False)
class LegResult:
    """Outcome of one ScLERP + RMRC leg.

    Attributes:
        q: (M, 7) every configuration visited, the start included [rad].
        mode: (M,) 1 (Mode 1, RMRC) or 2 (Mode 2, SEW self-motion) for each row.
        status: ``"success"`` or a failure kind (see :data:`STATUS_NAMES`).
        iterations: planner iterations (Mode 1 and Mode 2 steps).
        pos_err_m: final tool position error [m].
        rot_err_chordal: final chordal rotation error.
        limit_joints: 1-based joints at (or blocking at) their limits when it failed there.
        episodes: (E, 2) first and last row of each Mode 2 episode.
        n_episodes: number of Mode 2 episodes (may exceed ``len(episodes)``).
        time_s: wall time of the plan [s].
    """

    q: Array
    mode: NDArray[np.int8]
    status: str
    iterations: int
    pos_err_m: float
    rot_err_chordal: float
    limit_joints: tuple[int, ...]
    episodes: NDArray[np.int64]
    n_episodes: int
    time_s: float

    @property
    def ok(self) -> bool:
        """True when the leg reached its goal within tolerance."""
        return self.status == "success"


def screw_deviation(
    T_path: Array, T_a: Array, T_b: Array, *, grid_points: int = 401, refine_iterations: int = 30
) -> tuple[float, float]:
    """Largest (position [m], angle [rad]) distance of tool poses from the screw ``a -> b``.

    For each pose, the screw parameter ``s`` of least position distance to
    ``T_a exp(s log(inv(T_a) T_b))`` is found on a grid and refined by golden-section search
    (compiled: :func:`stages.plan.kernels.screw_deviation_kernel`); the angle is measured to
    the screw pose at that ``s``.

    Example:
        >>> T_b = se3.trans(0.3, 0.0, 0.0)
        >>> path = np.stack([se3.trans(0.1, 0.002, 0.0), se3.trans(0.2, 0.0, 0.0)])
        >>> [round(x, 6) for x in screw_deviation(path, np.eye(4), T_b)]
        [0.002, 0.0]
    """
    T_path = np.ascontiguousarray(np.asarray(T_path, dtype=float).reshape(-1, 4, 4))
    if len(T_path) == 0:
        return 0.0, 0.0
    xi = se3.log6(se3.inv(T_a) @ T_b)
    d = kernels.screw_deviation_kernel(T_path, np.ascontiguousarray(T_a, dtype=float), xi,
                                       grid_points, refine_iterations)
    return float(d[:, 0].max()), float(d[:, 1].max())


class RmrcPlanner:
    """Plans legs for one robot chain with fixed :class:`RmrcParams` (buffers reused).

    Not thread-safe (one set of output buffers per planner).
    """

    def __init__(self, panda, params: RmrcParams) -> None:
        if params.sew_normal not in ("elbow_axis", "cross"):
            raise ValueError(f"sew_normal must be 'elbow_axis' or 'cross', got {params.sew_normal}")
        self.params = params
        ch = panda.chain()
        self._chain = (ch.placements, ch.axes, ch.T_last_tcp)
        self._lower = np.array(panda.lower)
        self._upper = np.array(panda.upper)
        self._q_buf = np.empty((params.max_iterations + 1, panda.nq))
        self._mode_buf = np.empty(params.max_iterations + 1, dtype=np.int8)
        self._ep_buf = np.zeros((params.max_episodes, 2), dtype=np.int64)
        self._use_cross = params.sew_normal == "cross"

    def plan(self, q0: Array, T_base_goal: Array) -> LegResult:
        """Plan from ``q0`` (7,) to the tool pose ``T_base_goal`` (4, 4) in the base frame."""
        p = self.params
        q0 = np.ascontiguousarray(q0, dtype=np.float64)
        T_goal = np.ascontiguousarray(T_base_goal, dtype=np.float64)
        t0 = time.perf_counter()
        status, rows, it, n_ep, mask, pe, re = self.run_kernel(q0, T_goal)
        dt = time.perf_counter() - t0
        joints = tuple(j + 1 for j in range(q0.shape[0]) if mask >> j & 1)
        return LegResult(
            q=self._q_buf[:rows].copy(),
            mode=self._mode_buf[:rows].copy(),
            status=STATUS_NAMES[int(status)],
            iterations=int(it),
            pos_err_m=float(pe),
            rot_err_chordal=float(re),
            limit_joints=joints,
            episodes=self._ep_buf[: min(n_ep, p.max_episodes)].copy(),
            n_episodes=int(n_ep),
            time_s=dt,
        )

    def run_kernel(self, q0: Array, T_goal: Array) -> tuple:
        """The bare kernel call (for benchmarks): returns the kernel's tuple."""
        p = self.params
        pl, ax, tl = self._chain
        return kernels.plan_leg(
            q0, T_goal, pl, ax, tl, self._lower, self._upper,
            p.beta, p.tau, p.pos_tol_m, p.rot_tol_chordal, p.max_iterations,
            p.step_divisor, p.min_step_rad, p.pivot_tol, p.max_step_m, p.max_step_rad,
            p.track_screw,
            p.use_sew, p.eps_in_rad, p.eps_out_rad, p.sew_gain, p.sew_max_step_rad,
            p.psi_tol_rad, p.max_dpsi_rad, p.min_margin_gain_rad, p.max_sew_iterations,
            sew.E_T, sew.E_R, self._use_cross,
            self._q_buf, self._mode_buf, self._ep_buf,
        )

    def sew_angles(self, Q: Array) -> Array:
        """SEW angle [rad] of each row of ``Q`` (N, 7) (NaN where undefined)."""
        pl, ax, tl = self._chain
        return kernels.sew_path(
            np.ascontiguousarray(Q, dtype=np.float64), pl, ax, tl, sew.E_T, sew.E_R,
            self._use_cross,
        )

    def tool_poses(self, Q: Array) -> Array:
        """Tool poses ``T_base_tcp`` (N, 4, 4) of each row of ``Q`` (compiled FK)."""
        pl, ax, tl = self._chain
        return kernels.fk_tool_batch(np.ascontiguousarray(Q, dtype=np.float64), pl, ax, tl)
