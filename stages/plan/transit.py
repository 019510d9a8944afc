"""Collision-free free motions in joint space: the straight line if it is free, else RRT-Connect.

:func:`plan_transit` first checks the straight joint-space segment (the cheap case, almost every
transit); when it touches the scene it runs a bidirectional RRT (RRT-Connect, Kuffner and
LaValle 2000) in the joint box of the Panda, with every edge checked by the
:class:`~stages.common.collision.CollisionChecker` at the collision resolution (tool travel /
tool and joint rotation), then shortens the path by random shortcuts (each checked the same
way) and returns its corner configurations. Deterministic: every random number comes from
``numpy.random.default_rng(seed)``.

Why our own and not OMPL: ``pip install ompl`` (2.0.1) works here, but its random seed is a
process-wide setting that can only be fixed before the first planner is made, so two units in
one worker process would not get the same paths for the same seed; a 7-D box with a static
scene needs nothing more than RRT-Connect and shortcuts (docs/DECISIONS.md, "Transits").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common.collision import CollisionChecker, Hit

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TransitResult:
    """Outcome of :func:`plan_transit`.

    Attributes:
        ok: a collision-free path was found.
        q: (K, 7) corner configurations from start to goal (start and goal included).
        method: ``"straight"``, ``"rrt_connect"`` or ``"failed"``.
        straight_hit: the contact on the straight segment (None when it was free).
        iterations: RRT iterations used.
        nodes: tree nodes at the end.
        reason: why it failed (empty on success).
    """

    ok: bool
    q: Array
    method: str
    straight_hit: Hit | None = None
    iterations: int = 0
    nodes: int = 0
    reason: str = ""


class _Tree:
    def __init__(self, q0: Array, cap: int) -> None:
        self.q = np.empty((cap + 1, len(q0)))
        self.q[0] = q0
        self.parent = np.full(cap + 1, -1, dtype=np.int64)
        self.n = 1

    def nearest(self, q: Array) -> int:
        d = np.abs(self.q[:self.n] - q).max(axis=1)
        return int(np.argmin(d))

    def add(self, q: Array, parent: int) -> int:
        self.q[self.n] = q
        self.parent[self.n] = parent
        self.n += 1
        return self.n - 1

    def path_to_root(self, i: int) -> list[Array]:
        out = []
        while i >= 0:
            out.append(self.q[i].copy())
            i = int(self.parent[i])
        return out


def plan_transit(
    checker: CollisionChecker,
    q_start: Array,
    q_goal: Array,
    lower: Array,
    upper: Array,
    *,
    step_m: float,
    step_rad: float,
    seed: int = 0,
    extend_rad: float = 0.3,
    max_iterations: int = 3000,
    shortcuts: int = 60,
) -> TransitResult:
    """A collision-free joint path from ``q_start`` to ``q_goal`` (see the module docstring).

    Args:
        checker: the scene as the robot sees it during this transit.
        q_start: (7,) start [rad] (must be free).
        q_goal: (7,) goal [rad] (must be free).
        lower: (7,) joint lower limits [rad].
        upper: (7,) joint upper limits [rad].
        step_m: collision resolution: tool travel between checks [m].
        step_rad: collision resolution: tool / joint rotation between checks [rad].
        seed: random seed.
        extend_rad: RRT step (largest joint change of one extension) [rad].
        max_iterations: RRT iterations at most.
        shortcuts: random shortcut attempts on the found path.

    Returns:
        The :class:`TransitResult`.
    """
    qa = np.asarray(q_start, dtype=float)
    qb = np.asarray(q_goal, dtype=float)

    def free_edge(a: Array, b: Array) -> bool:
        return checker.check_motion(np.stack([a, b]), step_m, step_rad) is None

    hit = checker.check_motion(np.stack([qa, qb]), step_m, step_rad)
    if hit is None:
        return TransitResult(True, np.stack([qa, qb]), "straight")
    for name, q in (("start", qa), ("goal", qb)):
        h = checker.first_hit(q)
        if h is not None:
            return TransitResult(False, qa[None], "failed", hit, reason=(
                f"the transit {name} is in collision ({h[0]} in {h[1]})"))
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    trees = (_Tree(qa, max_iterations), _Tree(qb, max_iterations))

    def extend(t: _Tree, target: Array) -> tuple[str, int]:
        i = t.nearest(target)
        d = target - t.q[i]
        m = np.abs(d).max()
        reached = m <= extend_rad
        q_new = target if reached else t.q[i] + d * (extend_rad / m)
        if not free_edge(t.q[i], q_new):
            return "trapped", -1
        return ("reached" if reached else "advanced"), t.add(q_new, i)

    for it in range(1, max_iterations + 1):
        a, b = trees if it % 2 else trees[::-1]
        q_rand = rng.uniform(lo, hi)
        status, ia = extend(a, q_rand)
        if status == "trapped":
            continue
        target = a.q[ia]
        while True:  # connect b towards the new node
            status, ib = extend(b, target)
            if status != "advanced":
                break
        if status == "reached":
            pa, pb = a.path_to_root(ia), b.path_to_root(ib)
            path = pa[::-1] + pb[1:]
            if a is not trees[0]:
                path = path[::-1]
            P = _shortcut(np.stack(path), free_edge, rng, shortcuts)
            return TransitResult(True, P, "rrt_connect", hit, it,
                                 trees[0].n + trees[1].n)
    return TransitResult(False, qa[None], "failed", hit, max_iterations,
                         trees[0].n + trees[1].n,
                         f"no collision-free transit in {max_iterations} RRT-Connect iterations")


def _shortcut(P: Array, free_edge, rng: np.random.Generator, attempts: int) -> Array:
    """Random shortcuts: join two corners when the straight segment between them is free."""
    P = list(P)
    for _ in range(attempts):
        if len(P) <= 2:
            break
        i, j = sorted(rng.choice(len(P), size=2, replace=False))
        if j - i < 2:
            continue
        if free_edge(P[i], P[j]):
            P = P[:i + 1] + P[j:]
    return np.stack(P)


__all__ = ["TransitResult", "plan_transit"]
