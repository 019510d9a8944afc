"""The instances stage's data contract, below every stage that reads it.

What the instances stage hands on (read by plan, simulate and report, and by the instances
stage itself): :class:`TaskInstance` and :class:`ActivityInstances` (pure-core types), the
feasibility :class:`Verdict` decided before planning, and the artifact's all-in-one JSON record
(:func:`to_dict` / :func:`from_dict` on topic :data:`TOPIC_ALL`, :func:`read_instances`). It
imports no stage, so the plan stage's shell can read the instances artifact while the
instances stage's feasibility analysis plans with the plan stage's core, and the imports
still run one way (instances -> plan -> common). The writers are in :mod:`stages.instances.io`.

A :class:`TaskInstance` is one brick (or tile) to move: from its source pose ``T_world_O1``
(top of the pile / tile stack) to its goal pose ``T_world_O2`` (in the wall / seated in the
frame), with the robot base at ``T_world_base``. Indices follow the paper: ``i`` is the
position along the course (1-based), ``j`` the run of a polyline / corner wall (1-based; 1 for
a single straight run or arc), ``k`` the course (layer, 1-based). For a ceiling ``i`` and ``j``
are the 1-based cell indices along the frame's x and y and ``k = 1``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import se3
from stages.common.scene import BOX_ROLES, Box

Array = NDArray[np.float64]

# The scene box is shared with simulate and every view (stages.common.scene).
__all__ = ["BOX_ROLES", "Box", "TaskInstance", "ActivityInstances", "Verdict", "TOPIC_ALL",
           "SCHEMA_ALL", "INSTANCE_SCHEMA", "instance_record", "to_dict", "from_dict",
           "read_instances", "scene_points"]

#: The all-in-one topic of the instances MCAP: everything :func:`read_instances` needs.
TOPIC_ALL = "/activity_instances"
SCHEMA_ALL = "construction_pipeline.ActivityInstances"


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
            (:class:`Verdict`); empty when not checked.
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


@dataclass(frozen=True)
class Verdict:
    """Feasibility of one task instance, decided before planning.

    Attributes:
        index: task instance index.
        feasible: the method's planner plans the whole transferred motion.
        reason: why not (one line, names the object and the failing pose); empty if feasible.
        leg: the planner leg that failed (``transit``, ``approach``, ``guide_k``, ``place``,
            ``retreat``, ``time_scaling``, ``support``), empty if feasible.
        pose: the failing pose in words (``"pre-grasp"``, ``"transferred guiding pose 3"``).
        margin_rad: smallest joint margin along the motion (feasible) or at the stop [rad].
        base_axis_m: distance of the tool from the base z axis at the failing pose [m] (NaN).
        pick_turn_deg: symmetric turn applied to the pick pose O1' about its z [deg].
        place_turn_deg: symmetric turn applied to the goal pose O2' about its z [deg].
        carry_rotation_deg: rotation of the object between pick and place [deg].
        candidates: symmetric candidates planned for this instance.
        guided_margin_rad: smallest joint margin along the guided (ScLERP) legs alone, the
            free transit left out [rad] (NaN).
        mean_margin_rad: mean over the guided legs' configurations of their smallest joint
            margin [rad] (NaN): how far the motion keeps from the limits overall (the
            smallest is often the planner's outer margin ``eps_out``, where Mode 2 holds a
            joint, for every candidate alike).
        source_drawn: the pile slot the layout assigned, when the instance picks from
            another one (an earlier instance of its pile was declared infeasible); else "".
    """

    index: int
    feasible: bool
    reason: str = ""
    leg: str = ""
    pose: str = ""
    margin_rad: float = float("nan")
    base_axis_m: float = float("nan")
    pick_turn_deg: float = 0.0
    place_turn_deg: float = 0.0
    carry_rotation_deg: float = 0.0
    candidates: int = 0
    guided_margin_rad: float = float("nan")
    mean_margin_rad: float = float("nan")
    source_drawn: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Verdict:
        def f(key: str, default: float = float("nan")) -> float:
            v = d.get(key)
            return default if v is None else float(v)

        return cls(int(d["index"]), bool(d["feasible"]), str(d.get("reason", "")),
                   str(d.get("leg", "")), str(d.get("pose", "")), f("margin_rad"),
                   f("base_axis_m"), f("pick_turn_deg", 0.0), f("place_turn_deg", 0.0),
                   f("carry_rotation_deg", 0.0), int(d.get("candidates", 0)),
                   f("guided_margin_rad"), f("mean_margin_rad"),
                   str(d.get("source_drawn") or ""))


_MAT44 = {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}
INSTANCE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "index": {"type": "integer"}, "i": {"type": "integer"}, "j": {"type": "integer"},
        "k": {"type": "integer"}, "T_world_O1": _MAT44, "T_world_O2": _MAT44,
        "T_world_base": _MAT44,
        "object_size_m": {"type": "array", "items": {"type": "number"}},
        "source": {"type": "string"}, "unreachable": {"type": ["string", "null"]},
        "feasible": {"type": ["boolean", "null"]},
        "infeasible_reason": {"type": ["string", "null"]},
        "verdict": {"type": ["object", "null"]},
    },
}


def _xyz_yaw(T: np.ndarray) -> list[float]:
    return [float(T[0, 3]), float(T[1, 3]), float(T[2, 3]),
            float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))]


def instance_record(inst: TaskInstance, unreachable: str | None, verdict: Any = None
                    ) -> dict[str, Any]:
    """The ``/instances`` record of one instance (poses as arrays: the MCAP writer's JSON
    conversion turns a whole array into lists in one call)."""
    return {
        "feasible": None if verdict is None else bool(verdict.feasible),
        "infeasible_reason": None if verdict is None or verdict.feasible else verdict.reason,
        "verdict": None if verdict is None else verdict.to_dict(),
        "index": inst.index, "i": inst.i, "j": inst.j, "k": inst.k,
        "T_world_O1": np.asarray(inst.T_world_O1, dtype=float),
        "T_world_O2": np.asarray(inst.T_world_O2, dtype=float),
        "T_world_base": np.asarray(inst.T_world_base, dtype=float),
        "object_size_m": list(inst.object_size_m), "source": inst.source,
        "unreachable": unreachable,
        "O1_xyz_yaw_deg": _xyz_yaw(inst.T_world_O1), "O2_xyz_yaw_deg": _xyz_yaw(inst.T_world_O2),
    }


def to_dict(acts: ActivityInstances) -> dict[str, Any]:
    """Everything in :class:`ActivityInstances` as a dict of JSON-able values and arrays
    (``pipeline.artifacts.to_jsonable`` makes it plain JSON)."""
    reasons = dict(acts.unreachable)
    verdicts = {v.index: v for v in acts.verdicts}
    return {
        "kind": acts.kind, "layout": acts.layout, "frame": acts.frame,
        "instances": [instance_record(i, reasons.get(i.index), verdicts.get(i.index))
                      for i in acts.instances],
        "site": list(acts.site), "warnings": list(acts.warnings),
        "static_boxes": [{"id": b.id, "T_world_box": np.asarray(b.T_world_box, dtype=float),
                          "size_m": list(b.size_m), "role": b.role,
                          **({"stop": int(b.stop)} if b.stop >= 0 else {})}
                         for b in acts.static_boxes],
        "unreachable": [[int(i), str(r)] for i, r in acts.unreachable],
        "base_poses": np.asarray(acts.base_poses, dtype=float),
    }


def _size3(v: Any) -> tuple[float, float, float]:
    x, y, z = (float(a) for a in v)
    return (x, y, z)


def from_dict(d: Mapping[str, Any], path: str | Path = "<dict>") -> ActivityInstances:
    """Inverse of :func:`to_dict` (raises ``InputError`` naming the missing field)."""
    try:
        verdicts = [Verdict.from_dict(r["verdict"]) for r in d["instances"]
                    if r.get("verdict") is not None]
        instances = [TaskInstance(
            index=int(r["index"]), i=int(r["i"]), j=int(r["j"]), k=int(r["k"]),
            T_world_O1=se3.check_pose(np.asarray(r["T_world_O1"], dtype=float), "T_world_O1"),
            T_world_O2=se3.check_pose(np.asarray(r["T_world_O2"], dtype=float), "T_world_O2"),
            T_world_base=se3.check_pose(np.asarray(r["T_world_base"], dtype=float),
                                        "T_world_base"),
            object_size_m=_size3(r["object_size_m"]), source=str(r["source"]),
        ) for r in d["instances"]]
        boxes = [Box(str(b["id"]), np.asarray(b["T_world_box"], dtype=float),
                     _size3(b["size_m"]), str(b["role"]), int(b.get("stop", -1)))
                 for b in d["static_boxes"]]
        return ActivityInstances(
            kind=str(d["kind"]), instances=instances, static_boxes=boxes,
            unreachable=[(int(i), str(r)) for i, r in d["unreachable"]],
            layout=str(d.get("layout", "")), frame=d.get("frame"),
            base_poses=np.asarray(d["base_poses"], dtype=float).reshape(-1, 4, 4),
            verdicts=verdicts, site=list(d.get("site", [])),
            warnings=[str(x) for x in d.get("warnings", [])])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, TOPIC_ALL, f"bad activity instances record: {exc!r}") from None


def read_instances(path: str | Path) -> ActivityInstances:
    """Read an instances MCAP back into :class:`ActivityInstances`.

    Raises:
        InputError: missing / damaged file or a bad record.
    """
    from pipeline.artifacts import McapReader

    return from_dict(McapReader(path).one_json(TOPIC_ALL), path)


def scene_points(root: Path, activity: str) -> list[Any] | None:
    """What the plan / simulate views frame: every instance's source, goal and base, and the
    arm's reach above each base (world frame, m), from the instances output of ``activity``
    under ``root``; None when it cannot be read (the camera then falls back to Rerun's own)."""
    try:
        acts = read_instances(Path(root) / "outputs" / "instances" / f"{activity}.mcap")
    except Exception:  # noqa: BLE001 - a missing / damaged output: no framing
        return None
    up = np.array([0.0, 0.0, 0.9])
    pts = [np.asarray(T)[:3, 3] + dz for i in acts.instances
           for T, dz in ((i.T_world_O1, 0.0), (i.T_world_O2, 0.0), (i.T_world_base, 0.0),
                         (i.T_world_base, up))]
    return pts or None
