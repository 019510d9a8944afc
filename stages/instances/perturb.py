"""Robustness runs: the task instances of an activity under one seeded site perturbation.

A perturbed copy of an activity (``pipeline.config.robustness_copies``: name ``<a>~r<k>``,
a ``perturb`` table with a ``seed`` and bounds) gets, drawn uniformly within +- each bound
from ``numpy.random.default_rng(seed)`` in this order:

1. the whole goal structure (every ``T_world_O2`` and the ceiling frame's boxes) moved
   rigidly by ``goal_pos_m`` in x, y and turned by ``goal_yaw_deg`` about the vertical
   through the first goal (a real wall's setting-out tolerance; bricks keep their joints,
   tiles their frame);
2. each object's source pose (``T_world_O1``, pile brick or station tile) moved by
   ``pile_pos_m`` in x, y and turned by ``pile_yaw_deg`` about its own vertical (heights are
   kept, so stacked bricks still rest on each other);
3. every entry of every ``T_world_O1`` / ``T_world_O2`` nudged by an integer number of ULP in
   ``[-input_ulp, input_ulp]`` (floating-point noise on the inputs).

The friction part (``friction_rel``) is applied by the simulate stage
(``stages.simulate.params.perturbed``). The same table gives the same instances on every run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from stages.common import se3

#: Box roles that belong to the goal structure (they move with the goals).
GOAL_ROLES = ("frame_runner", "frame_tee")


def _about_z(p: np.ndarray, yaw_rad: float, dx: float, dy: float) -> np.ndarray:
    """Turn by ``yaw_rad`` about the vertical through ``p``, then shift by (dx, dy)."""
    return se3.trans(p[0] + dx, p[1] + dy, 0.0) @ se3.rot_z(yaw_rad) @ se3.trans(-p[0], -p[1], 0.0)


def _ulp_noise(T: np.ndarray, rng: np.random.Generator, n_ulp: int) -> np.ndarray:
    if n_ulp <= 0:
        return T
    steps = rng.integers(-n_ulp, n_ulp + 1, size=T.shape)
    out = T.copy()
    out[:3] = T[:3] + steps[:3] * np.spacing(T[:3])
    return out


def perturb_instances(acts: Any, perturb: Mapping[str, Any]) -> Any:
    """The activity's instances (``ActivityInstances``) under the perturbation ``perturb``.

    Args:
        acts: :class:`stages.common.activity.ActivityInstances`.
        perturb: the activity's ``perturb`` table (``seed`` and the bounds of
            ``pipeline.config.ROBUSTNESS_DEFAULTS``).

    Returns:
        A new ``ActivityInstances`` (the input is not changed).

    Example:
        >>> from stages.common.activity import ActivityInstances, TaskInstance
        >>> t = TaskInstance(0, 1, 1, 1, se3.trans(0.4, 0, 0.02), se3.trans(0.5, 0.3, 0.02),
        ...                  np.eye(4), (0.1, 0.05, 0.05), "pile:p:layer=1,slot=1")
        >>> a = ActivityInstances("brick", [t], [])
        >>> p = {"seed": 7, "pile_pos_m": 0.003, "pile_yaw_deg": 1.0, "goal_pos_m": 0.0,
        ...      "goal_yaw_deg": 0.0, "input_ulp": 0}
        >>> b = perturb_instances(a, p).instances[0]
        >>> bool(0 < np.linalg.norm(b.T_world_O1[:2, 3] - [0.4, 0]) <= 0.003 * 2 ** 0.5)
        True
        >>> bool(np.allclose(b.T_world_O2, t.T_world_O2)), float(b.T_world_O1[2, 3])
        (True, 0.02)
    """
    rng = np.random.default_rng(int(perturb["seed"]))
    gp, gy = float(perturb.get("goal_pos_m", 0.0)), np.radians(float(perturb.get("goal_yaw_deg",
                                                                                  0.0)))
    pp, py = float(perturb.get("pile_pos_m", 0.0)), np.radians(float(perturb.get("pile_yaw_deg",
                                                                                 0.0)))
    n_ulp = int(round(float(perturb.get("input_ulp", 0.0))))
    insts = list(acts.instances)
    if not insts:
        return acts
    dx, dy = rng.uniform(-gp, gp, 2)
    dyaw = rng.uniform(-gy, gy)
    T_goal = _about_z(np.asarray(insts[0].T_world_O2)[:3, 3], dyaw, dx, dy)
    out = []
    for inst in insts:
        O1 = np.asarray(inst.T_world_O1, dtype=float)
        ox, oy = rng.uniform(-pp, pp, 2)
        O1 = _about_z(O1[:3, 3], rng.uniform(-py, py), ox, oy) @ O1
        O2 = T_goal @ np.asarray(inst.T_world_O2, dtype=float)
        out.append(dataclasses.replace(inst, T_world_O1=_ulp_noise(O1, rng, n_ulp),
                                       T_world_O2=_ulp_noise(O2, rng, n_ulp)))
    boxes = [dataclasses.replace(b, T_world_box=T_goal @ np.asarray(b.T_world_box))
             if b.role in GOAL_ROLES else b for b in acts.static_boxes]
    frame = acts.frame
    if frame is not None and "T_world_frame" in frame:
        frame = {**frame, "T_world_frame": (T_goal @ np.asarray(frame["T_world_frame"])).tolist()}
    return dataclasses.replace(acts, instances=out, static_boxes=boxes, frame=frame)
