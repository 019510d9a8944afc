"""Data types of the simulate stage (frozen dataclasses; arrays in SI units).

The world is described by :class:`WorldSpec` (static boxes, movable objects, robot base); a
run of one trajectory produces an :class:`ExecutionTrace` (decimated joint states and object
poses, contact episodes, gripper / vacuum events); :mod:`stages.simulate.metrics` turns a trace
into a :class:`PlacementResult`, the record written on ``/placement_results``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common.scene import Box

Array = NDArray[np.float64]

#: Status values of a placement record.
STATUSES = ("success", "failure", "not_attempted")
#: Gripper event actions a trajectory may carry.
GRIPPER_ACTIONS = ("close", "open")


#: A fixed collision box (ground slab, pile support, frame flange or web): the scene's box.
StaticBox = Box


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """A movable object (brick or tile) and where it starts.

    Attributes:
        id: unique name, e.g. ``"brick_003"``.
        kind: ``"brick"`` or ``"tile"``.
        size_m: (l, b, h) [m] along the object frame's x, y, z.
        T_world_obj: (4, 4) initial pose of the box centre.
        mass_kg: mass [kg].
        friction: lateral friction coefficient.
    """

    id: str
    kind: str
    size_m: tuple[float, float, float]
    T_world_obj: Array
    mass_kg: float
    friction: float


@dataclass(frozen=True, eq=False)
class WorldSpec:
    """Everything the simulated world is built from.

    Attributes:
        static_boxes: fixed collision boxes.
        objects: movable objects, spawned at build time unless listed in ``deferred``.
        T_world_base: (4, 4) initial pose of the Panda base (``panda_link0``).
        q_init: (7,) initial arm joint vector [rad].
        deferred: ids of objects whose start pose overlaps an earlier object's (same pile
            slot): they are spawned when their placement starts (:meth:`SimWorld.spawn`).
    """

    static_boxes: tuple[StaticBox, ...]
    objects: tuple[ObjectSpec, ...]
    T_world_base: Array
    q_init: Array
    deferred: tuple[str, ...] = ()


@dataclass(frozen=True)
class ContactEpisode:
    """One contact between two bodies, merged over consecutive checks.

    Attributes:
        t_start_s: sim time of the first check that saw it [s].
        t_end_s: sim time of the last check that saw it [s].
        body_a: ``"robot"`` or an object id.
        link_a: link name on ``body_a`` (``"base"`` for a single-link body).
        body_b: the other body's id (object, static box, ``"ground"``).
        role_b: what ``body_b`` is: an object kind (``"brick"``/``"tile"``), a box role or
            ``"ground"``.
        max_depth_m: deepest penetration seen [m] (>= 0).
        max_force_n: largest normal force seen [N].
        point_world: (3,) contact point on ``body_b`` at the largest force [m].
        t_max_force_s: when the largest force was seen [s].
        n_checks: number of checks that saw the contact.
    """

    t_start_s: float
    t_end_s: float
    body_a: str
    link_a: str
    body_b: str
    role_b: str
    max_depth_m: float
    max_force_n: float
    point_world: tuple[float, float, float]
    t_max_force_s: float
    n_checks: int

    def exceeds(self, force_threshold_n: float, depth_threshold_m: float) -> bool:
        """True when the contact is a collision by the given thresholds."""
        return self.max_force_n >= force_threshold_n or self.max_depth_m > depth_threshold_m

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        d = asdict(self)
        d["point_world"] = [float(v) for v in self.point_world]
        return d


@dataclass(frozen=True)
class GripEvent:
    """A gripper / vacuum event as executed.

    Attributes:
        t_s: sim time [s].
        action: ``"close"``, ``"open"``, ``"vacuum_on"``, ``"vacuum_off"``, ``"vacuum_miss"``
            (close commanded but no tile at the pad) or ``"vacuum_break"`` (force limit).
        detail: free text (e.g. the force that broke the pad).
    """

    t_s: float
    action: str
    detail: str = ""


@dataclass(frozen=True, eq=False)
class ExecutionTrace:
    """What happened while one trajectory was tracked (plus settling).

    Attributes:
        t_s: (K,) sim times of the recorded samples [s] (activity time, not trajectory time).
        q: (K, 9) arm joints 1..7 and the two finger joints [rad, m].
        q_target: (K, 7) commanded arm joints at the same times [rad].
        object_ids: ids of the objects whose poses are recorded (column order).
        T_world_objs: (K, n_obj, 4, 4) object poses.
        T_tcp_held: (K, 4, 4) pose of the held object in the TCP frame (NaN when none).
        T_tcp_ref: (4, 4) the same, taken ``grip_settle_s`` after the grasp (NaN if none):
            the reference the slip is measured against.
        contacts: contact episodes (robot with anything, held object with anything).
        grip_events: gripper / vacuum events in time order.
        t_release_s: sim time of the release (open) event, NaN if there was none.
        t_grip_ref_s: sim time at which the grasp reference was taken, NaN if none.
        t_end_s: sim time at the end (after settling) [s].
        reset_jump_rad: largest joint jump made to start the trajectory (0 = none).
        wall_time_s: wall-clock time spent stepping [s].
        cpu_time_s: CPU time of this process spent stepping [s] (robust to a busy machine).
        n_steps: control ticks simulated.
        grip_fingers_on_object: fingers touching the handled object when the grasp reference
            was taken (0-2; -1: no finger grasp).
    """

    t_s: Array
    q: Array
    q_target: Array
    object_ids: tuple[str, ...]
    T_world_objs: Array
    T_tcp_held: Array
    T_tcp_ref: Array
    contacts: tuple[ContactEpisode, ...]
    grip_events: tuple[GripEvent, ...]
    t_release_s: float
    t_grip_ref_s: float
    t_end_s: float
    reset_jump_rad: float
    wall_time_s: float
    cpu_time_s: float
    n_steps: int
    grip_fingers_on_object: int = -1


@dataclass(frozen=True)
class PlacementResult:
    """One record on ``/placement_results``.

    Attributes:
        index: build-order index of the task instance.
        kind: ``"brick"`` or ``"tile"``.
        object_id: the simulated object's id (``""`` when not attempted).
        status: one of :data:`STATUSES`.
        reason: why it failed / was not attempted (``""`` on success).
        t_start_s: sim time the placement started [s].
        t_end_s: sim time it was measured and ended [s].
        t_event_s: sim time of the moment it went wrong (first collision, grasp lost,
            release of a misplaced object, ...); equals ``t_end_s`` when not known; NaN on
            success.
        metrics: the numbers (see :mod:`stages.simulate.metrics`): JSON-able dict.
    """

    index: int
    kind: str
    object_id: str
    status: str
    reason: str
    t_start_s: float
    t_end_s: float
    t_event_s: float
    metrics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    @property
    def success(self) -> bool:
        return self.status == "success"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (NaN times become None)."""
        d = asdict(self)
        for k in ("t_start_s", "t_end_s", "t_event_s"):
            v = d[k]
            d[k] = None if v is None or not np.isfinite(v) else float(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PlacementResult:
        """Inverse of :meth:`to_dict`."""
        def t(v: Any) -> float:
            return float("nan") if v is None else float(v)

        return cls(
            index=int(d["index"]), kind=str(d["kind"]), object_id=str(d["object_id"]),
            status=str(d["status"]), reason=str(d["reason"]), t_start_s=t(d["t_start_s"]),
            t_end_s=t(d["t_end_s"]), t_event_s=t(d["t_event_s"]), metrics=dict(d["metrics"]),
        )
