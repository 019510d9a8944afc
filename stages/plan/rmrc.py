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
    kernels.STATUS_OFF_SCREW: "singular",
}

#: Kernel status code -> what happened, in words (for failure messages).
STATUS_DETAILS = {
    kernels.STATUS_SUCCESS: "",
    kernels.STATUS_ITERATION_CAP: "iteration cap reached",
    kernels.STATUS_JOINT_LIMIT: "a step would cross a joint limit",
    kernels.STATUS_MODE2_BLOCKED: "no SEW self-motion moves the joints away from their limits",
    kernels.STATUS_SINGULAR: "singular Jacobian or undefined SEW angle",
    kernels.STATUS_BAD_INPUT: "non-finite configuration or goal",
    kernels.STATUS_OFF_SCREW: "the tool left the leg's screw (near a singularity the damped "
                              "step cannot follow it)",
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
        detail: what happened, in words (:data:`STATUS_DETAILS`; empty on success).
        off_screw: the leg failed (``"singular"``) because the tool left its screw by more
            than ``max_screw_dev_m`` / ``max_screw_dev_rad``; the last row is that pose.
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
    detail: str = ""
    off_screw: bool = False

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
        self._use_cross = params.sew_normal == "cross"
        p = params
        self.chain = kernels.Chain(
            np.ascontiguousarray(ch.placements, dtype=np.float64),
            np.ascontiguousarray(ch.axes, dtype=np.float64),
            np.ascontiguousarray(ch.T_last_tcp, dtype=np.float64),
            np.array(panda.lower, dtype=np.float64), np.array(panda.upper, dtype=np.float64))
        self.mode1 = kernels.Mode1Options(
            float(p.beta), float(p.tau), float(p.pos_tol_m), float(p.rot_tol_chordal),
            int(p.max_iterations), float(p.step_divisor), float(p.min_step_rad),
            float(p.pivot_tol), float(p.max_step_m), float(p.max_step_rad), bool(p.track_screw),
            float(p.damping_onset_sigma), float(p.max_damping), float(p.max_joint_step_rad),
            float(p.max_screw_dev_m), float(p.max_screw_dev_rad), float(p.exact_step_ratio))
        self.mode2 = kernels.Mode2Options(
            bool(p.use_sew), float(p.eps_in_rad), float(p.eps_out_rad), float(p.sew_gain),
            float(p.sew_max_step_rad), float(p.psi_tol_rad), float(p.max_dpsi_rad),
            float(p.min_margin_gain_rad), int(p.max_sew_iterations),
            np.ascontiguousarray(sew.E_T, dtype=np.float64),
            np.ascontiguousarray(sew.E_R, dtype=np.float64), self._use_cross)
        self.buffers = kernels.LegBuffers(
            np.empty((p.max_iterations + 1, panda.nq)),
            np.empty(p.max_iterations + 1, dtype=np.int8),
            np.zeros((p.max_episodes, 2), dtype=np.int64))

    def plan(self, q0: Array, T_base_goal: Array) -> LegResult:
        """Plan from ``q0`` (7,) to the tool pose ``T_base_goal`` (4, 4) in the base frame."""
        p = self.params
        q0 = np.ascontiguousarray(q0, dtype=np.float64)
        T_goal = np.ascontiguousarray(T_base_goal, dtype=np.float64)
        t0 = time.perf_counter()
        status, rows, it, n_ep, mask, pe, re = self.run_kernel(q0, T_goal)
        dt = time.perf_counter() - t0
        joints = tuple(j + 1 for j in range(q0.shape[0]) if mask >> j & 1)
        b = self.buffers
        return LegResult(
            q=b.q[:rows].copy(),
            mode=b.mode[:rows].copy(),
            status=STATUS_NAMES[int(status)],
            iterations=int(it),
            pos_err_m=float(pe),
            rot_err_chordal=float(re),
            limit_joints=joints,
            episodes=b.episodes[: min(n_ep, p.max_episodes)].copy(),
            n_episodes=int(n_ep),
            time_s=dt,
            detail=STATUS_DETAILS[int(status)],
            off_screw=int(status) == kernels.STATUS_OFF_SCREW,
        )

    def run_kernel(self, q0: Array, T_goal: Array) -> tuple:
        """The bare kernel call (for benchmarks): returns the kernel's tuple."""
        return kernels.plan_leg(q0, T_goal, self.chain, self.mode1, self.mode2, self.buffers)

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
