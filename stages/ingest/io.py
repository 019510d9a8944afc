"""Reading and writing the ingest stage's MCAP artifact.

Channels of ``outputs/ingest/<rec>.mcap``:

* ``/demonstration`` (JSON, one message at log time 0): the :class:`Demonstration` with
  arrays as lists: ``t_s`` (N), ``position_m`` (N x 3), ``quat_wxyz`` (N x 4),
  ``T_world_O1/O2/ref`` (4 x 4), ``object_size_m``, ``frame``, ``cleaning``, ...;
* ``/ingest/report`` (JSON, one message): the validation report, the raw sample lines dropped
  and the indices of filled samples;
* ``/object/pose`` (``foxglove.PoseInFrame`` per cleaned sample, frame ``world``, log time =
  demo time) for Foxglove's 3D panel;
* ``/scene`` (``foxglove.SceneUpdate`` at t = 0): O1, O2 and the reference (brick or frame);
* metadata ``pipeline`` (stage, params, code hash), ``ingest_cleaning`` (the counts) and
  ``ingest_source`` (format, file, frame convention, units).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from stages.common import se3
from stages.common.scene import ns_array
from stages.common.task import TASK_KINDS, task_kind
from stages.ingest.model import Demonstration, poses_from_pq

DEMO_TOPIC = "/demonstration"
REPORT_TOPIC = "/ingest/report"
POSE_TOPIC = "/object/pose"
SCENE_TOPIC = "/scene"
WORLD_FRAME = "world"

DEMO_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "stages.ingest.model.Demonstration",
    "required": ["name", "task_kind", "object_size_m", "t_s", "position_m", "quat_wxyz",
                 "T_world_O1", "T_world_O2", "T_world_ref", "frame", "cleaning",
                 "source_format"],
    "properties": {
        "name": {"type": "string"},
        "task_kind": {"enum": list(TASK_KINDS)},
        "object_size_m": {"type": "array", "items": {"type": "number"}},
        "t_s": {"type": "array", "items": {"type": "number"}, "description": "seconds from 0"},
        "position_m": {"type": "array", "description": "N x 3, world frame, metres"},
        "quat_wxyz": {"type": "array", "description": "N x 4 unit quaternions [w, x, y, z]"},
        "T_world_O1": {"type": "array", "description": "4 x 4 row-major"},
        "T_world_O2": {"type": "array"},
        "T_world_ref": {"type": "array"},
        "frame": {"type": ["object", "null"], "description": "CeilingFrameSpec fields"},
        "cleaning": {"type": "object"},
        "source_format": {"type": "string"},
    },
}
REPORT_SCHEMA: dict[str, Any] = {"type": "object", "title": "ingest validation report"}


def demonstration_record(demo: Demonstration, quat_wxyz: np.ndarray | None = None
                         ) -> dict[str, Any]:
    """The JSON-able ``/demonstration`` record.

    Args:
        demo: the demonstration.
        quat_wxyz: the (N, 4) quaternions ``demo.T_world_obj`` was built from (exact round
            trip); derived from the rotations when omitted.
    """
    q = se3.quat_wxyz_from_R(demo.T_world_obj[:, :3, :3]) if quat_wxyz is None else quat_wxyz
    return {
        "name": demo.name, "task_kind": demo.task_kind,
        "object_size_m": demo.object_size_m, "t_s": demo.t_s,
        "position_m": demo.T_world_obj[:, :3, 3], "quat_wxyz": np.asarray(q),
        "T_world_O1": demo.T_world_O1, "T_world_O2": demo.T_world_O2,
        "T_world_ref": demo.T_world_ref, "frame": demo.frame, "cleaning": demo.cleaning,
        "source_format": demo.source_format,
    }


def demonstration_from_record(rec: Mapping[str, Any], path: str | Path = "<record>"
                              ) -> Demonstration:
    """Inverse of :func:`demonstration_record`.

    Raises:
        InputError: a missing field or malformed arrays.
    """
    try:
        t_s = np.asarray(rec["t_s"], dtype=float)
        p = np.asarray(rec["position_m"], dtype=float).reshape(-1, 3)
        q = np.asarray(rec["quat_wxyz"], dtype=float).reshape(-1, 4)
        return Demonstration(
            name=str(rec["name"]), task_kind=str(rec["task_kind"]),
            object_size_m=np.asarray(rec["object_size_m"], dtype=float), t_s=t_s,
            T_world_obj=poses_from_pq(p, q),
            T_world_O1=np.asarray(rec["T_world_O1"], dtype=float).reshape(4, 4),
            T_world_O2=np.asarray(rec["T_world_O2"], dtype=float).reshape(4, 4),
            T_world_ref=np.asarray(rec["T_world_ref"], dtype=float).reshape(4, 4),
            frame=dict(rec["frame"]) if rec["frame"] is not None else None,
            cleaning=dict(rec["cleaning"]), source_format=str(rec["source_format"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, DEMO_TOPIC, f"malformed demonstration record ({exc})") from None


def read_demonstration(path: str | Path) -> Demonstration:
    """Read the :class:`Demonstration` an ingest MCAP stores on ``/demonstration``.

    Raises:
        InputError: missing/damaged file or no demonstration record.
    """
    from pipeline.artifacts import McapReader

    return demonstration_from_record(McapReader(path).one_json(DEMO_TOPIC), path)


def read_report(path: str | Path) -> dict[str, Any]:
    """The validation report an ingest MCAP stores on ``/ingest/report``."""
    from pipeline.artifacts import McapReader

    return McapReader(path).one_json(REPORT_TOPIC)


def scene_boxes(demo: Demonstration, frame_grid: tuple[int, int] = (1, 1)
                ) -> list[dict[str, Any]]:
    """Static boxes to show with a demonstration: O1, O2 and the reference (brick or frame)."""
    size = tuple(float(v) for v in demo.object_size_m)
    boxes: list[dict[str, Any]] = [
        {"id": "O1", "T": demo.T_world_O1, "size_m": size, "rgba": (0.2, 0.6, 1.0, 0.35)},
        {"id": "O2", "T": demo.T_world_O2, "size_m": size, "rgba": (0.2, 0.9, 0.3, 0.35)},
    ]
    if task_kind(demo.task_kind).stacked:
        boxes.append({"id": "reference", "T": demo.T_world_ref, "size_m": size,
                      "rgba": (0.7, 0.3, 0.2, 1.0)})
    elif demo.frame is not None:
        from stages.common.ceiling import CeilingFrameSpec, frame_boxes

        spec = CeilingFrameSpec.from_dict(demo.frame)
        for b in frame_boxes(spec, frame_grid[0], frame_grid[1], demo.T_world_ref):
            boxes.append({"id": b.id, "T": b.T_world_box, "size_m": b.size_m,
                          "rgba": (0.75, 0.75, 0.78, 1.0)})
    return boxes


def write_poses(w: Any, topic: str, log_time_ns: np.ndarray, frame_id: str,
                position_m: np.ndarray, quat_wxyz: np.ndarray) -> None:
    """Many ``foxglove.PoseInFrame`` messages at once (``McapWriter.poses``)."""
    w.poses(topic, log_time_ns, frame_id, position_m, quat_wxyz)


def write_ingest_mcap(path: str | Path, demo: Demonstration, quat_wxyz: np.ndarray,
                      report: Mapping[str, Any], extras: Mapping[str, Any],
                      meta: Mapping[str, Any] | None, frame_grid: tuple[int, int] = (1, 1),
                      pose_stride: int = 1) -> None:
    """Write the ingest MCAP (see the module docstring).

    Args:
        path: destination (a temporary path; the caller renames it).
        demo: the demonstration.
        quat_wxyz: (N, 4) quaternions of ``demo.T_world_obj`` (exact round trip).
        report: the validation report.
        extras: also stored in the report record (dropped lines, filled indices, ...).
        meta: the ``pipeline`` metadata record (stage, params, code hash).
        frame_grid: the demo frame's cells (for the scene).
        pose_stride: write every n-th sample as a PoseInFrame.
    """
    from stages.common.scene import SceneWriter

    with SceneWriter(path, meta=meta) as w:
        w.json(DEMO_TOPIC, demonstration_record(demo, quat_wxyz), 0, "ingest.Demonstration",
               DEMO_SCHEMA)
        w.json(REPORT_TOPIC, {**report, **extras}, 0, "ingest.Report", REPORT_SCHEMA)
        w.boxes(SCENE_TOPIC, 0, WORLD_FRAME, scene_boxes(demo, frame_grid))
        step = max(int(pose_stride), 1)
        write_poses(w, POSE_TOPIC, ns_array(demo.t_s[::step]),
                    WORLD_FRAME, demo.T_world_obj[::step, :3, 3], quat_wxyz[::step])
        w.metadata("ingest_cleaning", {k: str(v) for k, v in demo.cleaning.items()})
        w.metadata("ingest_source", {
            "format": demo.source_format, "file": str(report.get("source_file", "")),
            "frame_convention": str(report.get("frame_convention", "")),
            "length_unit": str(report.get("length_unit", "")),
        })
