"""The segment stage shell: ``outputs/ingest/<rec>.mcap`` -> ``outputs/segment/<rec>.mcap``
(+ ``.rrd``).

Reads the :class:`stages.ingest.model.Demonstration`, calls the pure core
(:func:`stages.segment.core.segment_demonstration`), writes the MCAP described in
:mod:`stages.segment.io` and a Rerun view: the demonstration path coloured by segment, every
screw axis as a line labelled with its pitch, the ROI spheres, the guiding poses as frames, and
the object moving on the ``demo_time`` timeline with the active segment plotted.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.common.scene import ns as _ns
from stages.segment.params import Params

#: Where the recordings live and what marks one (the ingest stage's convention).
RECORDINGS_DIR = "recordings"
SIDECAR_NAME = "recording.toml"
#: Rerun timelines (shared with ingest).
TIMELINE_TIME = "demo_time"
TIMELINE_SAMPLE = "sample"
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


def segment_file(ingest_mcap: Path, params: Params) -> tuple[Any, Any]:
    """Read an ingest MCAP and segment it (the stage's code path, without writing)."""
    from stages.ingest.io import read_demonstration
    from stages.segment.core import segment_demonstration

    demo = read_demonstration(ingest_mcap)
    seg = segment_demonstration(demo.name, demo.task_kind, demo.t_s, demo.T_world_obj,
                                {"O1": demo.T_world_O1, "O2": demo.T_world_O2}, params,
                                source=str(ingest_mcap))
    return demo, seg


class SegmentStage(Stage):
    """One unit per recording: its ingest MCAP in, the segmentation MCAP and .rrd out."""

    name = "segment"
    params_cls = Params
    upstream = ("ingest",)

    def units(self, project: Project, params: Params) -> list[Unit]:
        root = project.path(RECORDINGS_DIR)
        if not root.is_dir():
            return []
        units = []
        from stages.ingest.sidecar import find_sidecar

        for folder in sorted(p for p in root.iterdir() if p.is_dir() and find_sidecar(p)):
            rec = folder.name
            units.append(Unit(
                unit_id=rec, deps=(f"outputs/ingest/{rec}.mcap",),
                outs=(f"outputs/segment/{rec}.mcap", f"outputs/segment/{rec}.rrd"),
                spec={"recording": rec}, recording_id=rec,
            ))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        demo, seg = segment_file(io.dep(unit.deps[0]), params)
        write_segment_mcap(io.out(unit.outs[0]), seg, demo.t_s, io.meta)
        log_rerun(io.out(unit.outs[1]), unit.recording_id, demo, seg)
        io.log.info("%s: %d segments, groups %s", unit.unit_id, len(seg.segments),
                    [(g.object_id, len(g.sample_index)) for g in seg.groups])
        return {"segments": len(seg.segments),
                "groups": {g.object_id: len(g.sample_index) for g in seg.groups},
                "kinds": {k: sum(s.kind == k for s in seg.segments)
                          for k in sorted({s.kind for s in seg.segments})},
                "nearest_calls": seg.stats.get("nearest_calls"),
                "prefilter_pos_m": seg.stats.get("prefilter_pos_m"),
                "position_noise_m": seg.stats.get("position_noise_m")}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        from stages.segment.io import read_segmentation

        if path.suffix != ".mcap":
            return None
        seg = read_segmentation(path)
        rows = [{"#": s.index, "start": s.start_index, "end": s.end_index,
                 "t0_s": s.start_time_s, "t1_s": s.end_time_s, "kind": s.kind,
                 "theta": s.theta, "h_m_rad": s.h if np.isfinite(s.h) else "inf",
                 "w": np.round(s.w, 3).tolist(), "fit_pos_m": s.fit_pos_m,
                 "fit_angle_rad": s.fit_angle_rad} for s in seg.segments]
        groups = [{"object": g.object_id, "poses": len(g.sample_index),
                   "samples": g.sample_index.tolist()} for g in seg.groups]
        return {"segments": rows, "guiding-pose groups": groups}
