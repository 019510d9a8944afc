"""Data contract of the instances stage (pure-core types, read by plan and simulate).

A :class:`TaskInstance` is one brick (or tile) to move: from its source pose ``T_world_O1``
(top of the pile / tile stack) to its goal pose ``T_world_O2`` (in the wall / seated in the
frame), with the robot base at ``T_world_base``. Indices follow the paper: ``i`` is the
position along the course (1-based), ``j`` the run of a polyline / corner wall (1-based; 1 for
a single straight run or arc), ``k`` the course (layer, 1-based). For a ceiling ``i`` and ``j``
are the 1-based cell indices along the frame's x and y and ``k = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common.scene import BOX_ROLES, Box

Array = NDArray[np.float64]

# The scene box is shared with simulate and every view (stages.common.scene).
__all__ = ["BOX_ROLES", "Box", "TaskInstance", "ActivityInstances"]


@dataclass(frozen=True, eq=False)
class TaskInstance:
    """One object to move.

    Attributes:
        index: 0-based position in the build order.
        i: 1-based position along the course (ceiling: cell index along the frame's x).
        j: 1-based run index (corner / polyline walls; ceiling: cell index along y).
        k: 1-based course (layer); 1 for a ceiling.
        T_world_O1: (4, 4) pose of the object at its source (pile top / stack top).
        T_world_O2: (4, 4) goal pose (in the wall / seated in the frame).
        T_world_base: (4, 4) pose of the Panda base (link0) for this instance.
        object_size_m: (l, b, h) of the object [m].
        source: where the object comes from: ``"pile:<pile id>:layer=<q>,slot=<s>"`` (a brick
            pile, :mod:`stages.instances.sources`) or ``"tile_stack:<stack id>:level=<q>"``
            (a tile magazine: every tile of one stack has the same O1'; spawn a tile there
            only when its instance starts) / ``"tile_stack:<stack id>:station=<s>"`` (a row
            of stations). After the feasibility analysis a brick's slot is the one it picks
            from (an instance declared infeasible leaves its slot to the next one,
            :mod:`stages.instances.feasibility`, "Pile slots").
    """

    index: int
    i: int
    j: int
    k: int
    T_world_O1: Array
    T_world_O2: Array
    T_world_base: Array
    object_size_m: tuple[float, float, float]
    source: str


@dataclass(frozen=True, eq=False)
class ActivityInstances:
    """All task instances of one activity, in build order, and the static scene.

    Attributes:
        kind: ``"brick"`` or ``"tile"``.
        instances: the task instances in build order.
        static_boxes: frame geometry, pile / stack and support boxes.
        unreachable: ``(index, reason)`` for instances no base pose reaches with margin.
        layout: name of the ``[layouts.*]`` table the instances came from.
        frame: for ceilings, the frame description (``CeilingFrameSpec`` fields plus ``n``,
            ``m`` and ``T_world_frame`` as nested lists); ``None`` for walls.
        base_poses: (B, 4, 4) the distinct base poses in the order the base visits them.
        verdicts: per instance, the feasibility verdict decided before planning
            (:class:`stages.instances.feasibility.Verdict`); empty when not checked.
        site: what was placed automatically (piles / stacks, base stops), as JSON-able
            records (empty when everything was fixed by hand).
        warnings: layout warnings (e.g. a run that is not a whole number of bricks).
    """

    kind: str
    instances: list[TaskInstance]
    static_boxes: list[Box]
    unreachable: list[tuple[int, str]] = field(default_factory=list)
    layout: str = ""
    frame: dict[str, Any] | None = None
    base_poses: Array = field(default_factory=lambda: np.zeros((0, 4, 4)))
    verdicts: list[Any] = field(default_factory=list)
    site: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def infeasible(self) -> dict[int, Any]:
        """Instance index -> verdict of the instances declared infeasible."""
        return {v.index: v for v in self.verdicts if not v.feasible}
