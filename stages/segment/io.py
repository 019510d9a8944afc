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

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stages.common.scene import DEMO_TIMELINE, SAMPLE_TIMELINE
from stages.common.scene import ns as _ns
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


#: Rerun timelines (shared with ingest: :data:`stages.common.scene.DEMO_TIMELINE`).
TIMELINE_TIME = DEMO_TIMELINE
TIMELINE_SAMPLE = SAMPLE_TIMELINE
WORLD_FRAME = "world"
#: Length [m] of the drawn screw axes and of the guiding-pose frame axes.
AXIS_LINE_M = 0.4
FRAME_AXES_M = 0.05

_PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
                     (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127),
                     (188, 189, 34), (23, 190, 207)], dtype=np.uint8)
_ROI_RGB = {"O1": (60, 180, 75), "O2": (230, 25, 75)}


def write_segment_mcap(path: Path, seg: Any, t_s: np.ndarray, meta: Mapping[str, Any] | None
                       ) -> None:
    """Write the segment MCAP (layout in :mod:`stages.segment.io`)."""
    from stages.common.scene import SceneWriter
    from stages.segment import io as sio

    radius = {r.object_id: r.radius_m for r in seg.rois}
    with SceneWriter(path, meta=meta) as w:
        w.json(sio.TOPIC_SEGMENTATION, sio.segmentation_record(seg), 0,
               "segment.Segmentation", sio.SEGMENTATION_SCHEMA)
        w.frame_transforms("/tf", 0, [(WORLD_FRAME, j, T) for j, T in seg.T_world_objects.items()])
        for s in seg.segments:
            w.json(sio.TOPIC_SEGMENTS, sio.segment_record(s), _ns(s.start_time_s),
                   "segment.Segment", sio.SEGMENT_SCHEMA)
        for g in seg.groups:
            w.json(sio.TOPIC_GROUPS, sio.group_record(g, radius.get(g.object_id)),
                   _ns(t_s[g.sample_index[0]]), "segment.GuidingGroup", sio.GROUP_SCHEMA)
            T_world_O = seg.T_world_objects[g.object_id]
            for k, T_rel in zip(g.sample_index, g.T_obj_G, strict=True):
                t_ns = _ns(t_s[k])
                w.pose(sio.TOPIC_GUIDING_POSES, t_ns, WORLD_FRAME, T_world_O @ T_rel)
                w.pose(f"{sio.TOPIC_GUIDING_POSES}/{g.object_id}", t_ns, g.object_id, T_rel)
        w.metadata("segment_stats", {k: str(v) for k, v in seg.stats.items()})


def log_rerun(path: Path, recording_id: str, demo: Any, seg: Any) -> None:
    """The Rerun view of one segmentation (see the module docstring)."""
    import rerun as rr

    from pipeline.artifacts import open_rrd
    from stages.common import se3

    P = demo.T_world_obj[:, :3, 3]
    n = P.shape[0]
    seg_of_sample = np.zeros(n, dtype=np.int64)
    for s in seg.segments:
        seg_of_sample[s.start_index:s.end_index + 1] = s.index
    colors = _PALETTE[np.arange(len(seg.segments)) % len(_PALETTE)]
    from stages.common.scene import demo_blueprint

    bp = demo_blueprint(f"segment {seg.name}", P, TIMELINE_TIME, ["$origin/**"],
                        "/plots", "/log")
    with open_rrd(path, recording_id, blueprint=bp) as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/segment/path", rr.LineStrips3D(
            [P[s.start_index:s.end_index + 1] for s in seg.segments], colors=colors,
            radii=0.0015, labels=[f"#{s.index} {s.kind}" for s in seg.segments],
            show_labels=False), static=True)
        rec.log("world/segment/sparse_poses", rr.Points3D(
            P[seg.sparse_index], colors=[(0, 0, 0)], radii=0.004), static=True)
        strips, labels = [], []
        for s in seg.segments:
            mid = 0.5 * (s.T_world_start[:3, 3] + s.T_world_end[:3, 3])
            if s.kind == "translation":
                a = s.T_world_start[:3, 3]
                strips.append([a, a + s.w * max(s.theta, AXIS_LINE_M / 2)])
                labels.append(f"#{s.index} translation h=inf, d={s.theta:.3f} m")
            elif s.kind == "identity":
                continue
            else:
                # axis point nearest the segment's middle
                r = s.point + s.w * float(s.w @ (mid - s.point))
                strips.append([r - s.w * AXIS_LINE_M / 2, r + s.w * AXIS_LINE_M / 2])
                labels.append(f"#{s.index} {s.kind} h={s.h:.4f} m/rad, "
                              f"theta={np.degrees(s.theta):.1f} deg")
        if strips:
            rec.log("world/segment/screw_axes", rr.LineStrips3D(
                strips, radii=0.002, labels=labels, colors=[(20, 20, 20)], show_labels=False),
                static=True)
        for r in seg.rois:
            rec.log(f"world/roi/{r.object_id}", rr.Ellipsoids3D(
                centers=[r.center_m], half_sizes=[[r.radius_m] * 3],
                colors=[_ROI_RGB.get(r.object_id, (100, 100, 100))], fill_mode="majorwireframe",
                labels=[f"ROI {r.object_id} r={r.radius_m:.2f} m"], show_labels=False),
                static=True)
        for g in seg.groups:
            T_world_G = seg.T_world_objects[g.object_id] @ g.T_obj_G
            for j, (k, T) in enumerate(zip(g.sample_index, T_world_G, strict=True)):
                ent = f"world/guiding/{g.object_id}/{j}"
                q = se3.quat_xyzw_from_R(T[:3, :3])
                rec.log(ent, rr.Transform3D(translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=q)),
                        rr.TransformAxes3D(FRAME_AXES_M), static=True)
                rec.log(f"{ent}/label", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.003,
                                                    labels=[f"{g.object_id} G{j} (sample {k})"],
                                                    show_labels=False), static=True)
        half = (np.asarray(demo.object_size_m) / 2.0).tolist()
        rec.log("world/object/box", rr.Boxes3D(half_sizes=[half], colors=[(230, 140, 60)]),
                static=True)
        q_xyzw = se3.quat_xyzw_from_R(demo.T_world_obj[:, :3, :3])
        idx = [rr.TimeColumn(TIMELINE_TIME, duration=demo.t_s),
               rr.TimeColumn(TIMELINE_SAMPLE, sequence=np.arange(n))]
        rec.send_columns("world/object", indexes=idx, columns=rr.Transform3D.columns(
            translation=P, quaternion=q_xyzw))
        rec.send_columns("plots/segment_index", indexes=idx,
                         columns=rr.Scalars.columns(scalars=seg_of_sample.astype(float)))
        rec.set_time(TIMELINE_TIME, duration=float(demo.t_s[0]) if n else 0.0)
        rec.log("log", rr.TextLog(
            f"segment {seg.name}: {len(seg.segments)} segments, "
            f"{sum(len(g.sample_index) for g in seg.groups)} guiding poses "
            f"({', '.join(g.object_id for g in seg.groups)}), mode {seg.stats.get('mode')}"))
        for s in seg.segments:
            rec.set_time(TIMELINE_TIME, duration=float(demo.t_s[s.start_index]))
            rec.log("log", rr.TextLog(f"segment #{s.index}: {s.kind}", level=rr.TextLogLevel.DEBUG))
