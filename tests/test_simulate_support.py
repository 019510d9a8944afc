"""Test-only trajectories for the simulate tests (no plan stage needed).

A pick-and-place (or tile lift) is built from tool waypoints with pinocchio IK
(``stages.common.robot.PandaModel.ik``) chained along straight ScLERP legs and a
minimum-jerk time scaling. This is deliberately simple and lives in ``tests/``: the real
trajectories come from the plan stage.
"""

from __future__ import annotations

import numpy as np

from stages.common import se3
from stages.common.grasp import T_obj_tcp
from stages.common.robot import Q_TILE_READY, load_panda

BRICK_SIZE_M = (0.1016, 0.0508, 0.0508)
TILE_SIZE_M = (0.302, 0.302, 0.014)


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def joint_path(T_base_tcp_waypoints: list[np.ndarray], q_init: np.ndarray,
               samples_per_leg: int = 15) -> list[np.ndarray]:
    """IK along ScLERP legs between tool waypoints: a list of (n, 7) joint paths, one per leg."""
    panda = load_panda()
    q = np.asarray(q_init, dtype=float)
    legs = []
    for A, B in zip(T_base_tcp_waypoints[:-1], T_base_tcp_waypoints[1:], strict=True):
        qs = []
        for tau in np.linspace(0.0, 1.0, samples_per_leg):
            res = panda.ik(se3.sclerp(A, B, float(tau)), q)
            assert res.ok, f"test IK failed: pos {res.pos_err_m} rot {res.rot_err_rad}"
            q = res.q
            qs.append(q)
        legs.append(np.array(qs))
    return legs


def timed(legs: list[np.ndarray], durations_s: list[float], dwell_after_s: list[float],
          dt_s: float = 0.02) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Concatenate joint legs with min-jerk timing; return (t_s, q, leg end times)."""
    t_all, q_all, ends = [0.0], [legs[0][0]], []
    t = 0.0
    for leg, dur, dwell in zip(legs, durations_s, dwell_after_s, strict=True):
        n = max(2, int(round(dur / dt_s)))
        s_knots = np.linspace(0.0, 1.0, len(leg))
        for i in range(1, n + 1):
            s = _min_jerk(np.array(i / n))
            qi = np.array([np.interp(s, s_knots, leg[:, j]) for j in range(7)])
            t_all.append(t + dur * i / n)
            q_all.append(qi)
        t += dur
        ends.append(t)
        if dwell > 0:
            m = max(1, int(round(dwell / dt_s)))
            for i in range(1, m + 1):
                t_all.append(t + dwell * i / m)
                q_all.append(q_all[-1])
            t += dwell
    return np.array(t_all), np.array(q_all), ends


def brick_pick_place(T_world_base: np.ndarray, T_world_O1: np.ndarray, T_world_O2: np.ndarray,
                     approach_m: float = 0.08, release_above_m: float = 0.0,
                     goal_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     ) -> tuple[np.ndarray, np.ndarray, list[tuple[float, str]]]:
    """Pick a brick at O1 (from above) and put it at O2 (+ offset, + release height).

    Returns:
        ``(t_s, q, gripper)`` with close at the grasp and open at the placement.
    """
    panda = load_panda()
    G = T_obj_tcp("brick", BRICK_SIZE_M)
    T_base_world = se3.inv(T_world_base)
    up = se3.trans(0.0, 0.0, approach_m)
    off = se3.trans(goal_offset_m[0], goal_offset_m[1], goal_offset_m[2] + release_above_m)
    grasp = T_base_world @ T_world_O1 @ G
    place = T_base_world @ off @ T_world_O2 @ G
    wps = [se3.trans(0, 0, approach_m) @ grasp, grasp, up @ grasp, up @ place, place,
           up @ place]
    q0 = panda.ik(wps[0], panda.q_neutral).q
    legs = joint_path(wps, q0)
    t_s, q, ends = timed(legs, [1.0, 1.0, 2.0, 1.0, 1.0], [0.5, 0.0, 0.0, 0.5, 0.0])
    gripper = [(ends[0], "close"), (ends[3], "open")]
    return t_s, q, gripper


def tile_lift(T_world_base: np.ndarray, T_world_tile0: np.ndarray, T_world_tile1: np.ndarray,
              ) -> tuple[np.ndarray, np.ndarray, list[tuple[float, str]]]:
    """Hold a tile at its start pose with the vacuum and move it in a straight line to T1."""
    panda = load_panda()
    G = T_obj_tcp("tile", TILE_SIZE_M)
    T_base_world = se3.inv(T_world_base)
    a = T_base_world @ T_world_tile0 @ G
    b = T_base_world @ T_world_tile1 @ G
    ik = panda.ik(a, Q_TILE_READY, restarts=32)
    assert ik.ok, "tile start pose out of reach"
    legs = joint_path([a, a, b], ik.q, samples_per_leg=20)
    t_s, q, ends = timed(legs, [0.5, 3.0], [0.0, 0.5])
    return t_s, q, [(0.0, "close")]
