"""Reading and writing the segment stage's records (the MCAP layout lives here, once).

Topics of ``outputs/segment/<rec>.mcap``:

* ``/segmentation`` (JSON, one message): everything, arrays as lists; what
  :func:`read_segmentation` reads back.
* ``/segments`` (JSON Schema ``segment.Segment``, one record per segment) and ``/groups``
  (``segment.GuidingGroup``, one per group): readable tables.
* ``/guiding_poses`` (``foxglove.PoseInFrame``, frame ``world``): the demonstration's guiding
  poses; ``/guiding_poses/<O1|O2>`` the same poses in their object's frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stages.segment.model import GuidingGroup, Roi, Segment, Segmentation

TOPIC_SEGMENTATION = "/segmentation"
TOPIC_SEGMENTS = "/segments"
TOPIC_GROUPS = "/groups"
TOPIC_GUIDING_POSES = "/guiding_poses"
SCHEMA_VERSION = 1

_NUM = {"type": ["number", "null"]}
_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_MAT4 = {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}

SEGMENT_SCHEMA: dict[str, Any] = {
    "title": "segment.Segment",
    "type": "object",
    "properties": {
        "index": {"type": "integer"},
        "start_index": {"type": "integer"}, "end_index": {"type": "integer"},
        "start_time_s": {"type": "number"}, "end_time_s": {"type": "number"},
        "T_world_start": _MAT4, "T_world_end": _MAT4,
        "w": _VEC3, "m": _VEC3,
        "h": {**_NUM, "description": "pitch [m/rad]; null = inf (pure translation)"},
        "theta": {"type": "number", "description": "rad, or m for a pure translation"},
        "kind": {"enum": ["general", "rotation", "translation", "identity"]},
        "fit_pos_m": {"type": "number"}, "fit_angle_rad": {"type": "number"},
    },
    "required": ["index", "start_index", "end_index", "w", "m", "h", "theta", "kind"],
}

GROUP_SCHEMA: dict[str, Any] = {
    "title": "segment.GuidingGroup",
    "type": "object",
    "properties": {
        "object_id": {"enum": ["O1", "O2"]},
        "sample_index": {"type": "array", "items": {"type": "integer"}},
        "T_obj_G": {"type": "array", "items": _MAT4},
        "roi_radius_m": {"type": "number"},
    },
    "required": ["object_id", "sample_index", "T_obj_G"],
}

SEGMENTATION_SCHEMA: dict[str, Any] = {
    "title": "segment.Segmentation",
    "type": "object",
    "properties": {
        "schema_version": {"const": SCHEMA_VERSION},
        "name": {"type": "string"},
        "segments": {"type": "array", "items": SEGMENT_SCHEMA},
        "groups": {"type": "array", "items": GROUP_SCHEMA},
        "rois": {"type": "array"},
        "T_world_objects": {"type": "object"},
        "kept_index": {"type": "array", "items": {"type": "integer"}},
        "stats": {"type": "object"},
    },
    "required": ["schema_version", "name", "segments", "groups"],
}


def segment_record(s: Segment) -> dict[str, Any]:
    """JSON-able record of one segment (``h = inf`` becomes null)."""
    return {
        "index": s.index, "start_index": s.start_index, "end_index": s.end_index,
        "start_time_s": s.start_time_s, "end_time_s": s.end_time_s,
        "T_world_start": s.T_world_start.tolist(), "T_world_end": s.T_world_end.tolist(),
        "w": s.w.tolist(), "m": s.m.tolist(), "h": s.h if np.isfinite(s.h) else None,
        "theta": s.theta, "kind": s.kind, "fit_pos_m": s.fit_pos_m,
        "fit_angle_rad": s.fit_angle_rad,
    }


def group_record(g: GuidingGroup, roi_radius_m: float | None = None) -> dict[str, Any]:
    """JSON-able record of one guiding-pose group."""
    rec: dict[str, Any] = {"object_id": g.object_id, "sample_index": g.sample_index.tolist(),
                           "T_obj_G": g.T_obj_G.tolist()}
    if roi_radius_m is not None:
        rec["roi_radius_m"] = roi_radius_m
    return rec


def segmentation_record(seg: Segmentation) -> dict[str, Any]:
    """The single ``/segmentation`` message."""
    radius = {r.object_id: r.radius_m for r in seg.rois}
    return {
        "schema_version": SCHEMA_VERSION,
        "name": seg.name,
        "segments": [segment_record(s) for s in seg.segments],
        "groups": [group_record(g, radius.get(g.object_id)) for g in seg.groups],
        "rois": [{"object_id": r.object_id, "center_m": r.center_m.tolist(),
                  "radius_m": r.radius_m} for r in seg.rois],
        "T_world_objects": {k: np.asarray(v).tolist() for k, v in seg.T_world_objects.items()},
        "kept_index": seg.kept_index.tolist(),
        "stats": seg.stats,
    }


def segmentation_from_record(rec: dict[str, Any]) -> Segmentation:
    """Inverse of :func:`segmentation_record`."""
    if rec.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"unsupported segmentation schema_version {rec.get('schema_version')}")
    segs = [Segment(
        index=int(r["index"]), start_index=int(r["start_index"]), end_index=int(r["end_index"]),
        start_time_s=float(r["start_time_s"]), end_time_s=float(r["end_time_s"]),
        T_world_start=np.array(r["T_world_start"], dtype=float),
        T_world_end=np.array(r["T_world_end"], dtype=float),
        w=np.array(r["w"], dtype=float), m=np.array(r["m"], dtype=float),
        h=float("inf") if r["h"] is None else float(r["h"]), theta=float(r["theta"]),
        kind=str(r["kind"]), fit_pos_m=float(r["fit_pos_m"]),
        fit_angle_rad=float(r["fit_angle_rad"]),
    ) for r in rec["segments"]]
    groups = [GuidingGroup(object_id=g["object_id"],
                           T_obj_G=np.array(g["T_obj_G"], dtype=float).reshape(-1, 4, 4),
                           sample_index=np.array(g["sample_index"], dtype=np.int64))
              for g in rec["groups"]]
    rois = [Roi(object_id=r["object_id"], center_m=np.array(r["center_m"], dtype=float),
                radius_m=float(r["radius_m"])) for r in rec.get("rois", [])]
    objs = {k: np.array(v, dtype=float) for k, v in rec.get("T_world_objects", {}).items()}
    return Segmentation(name=str(rec["name"]), segments=segs, groups=groups, rois=rois,
                        T_world_objects=objs,
                        kept_index=np.array(rec.get("kept_index", []), dtype=np.int64),
                        stats=dict(rec.get("stats", {})))


def read_segmentation(path: str | Path) -> Segmentation:
    """Read ``outputs/segment/<rec>.mcap`` back into a :class:`Segmentation`.

    Raises:
        pipeline.errors.InputError: missing, damaged, or without a ``/segmentation`` record.
    """
    from pipeline.artifacts import McapReader
    from pipeline.errors import InputError

    rec = McapReader(path).one_json(TOPIC_SEGMENTATION)
    try:
        return segmentation_from_record(rec)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, TOPIC_SEGMENTATION, f"malformed segmentation record: {exc}") \
            from exc
