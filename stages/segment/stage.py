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

from pipeline.config import RECORDINGS_DIR
from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.segment.io import log_rerun, write_segment_mcap
from stages.segment.params import Params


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
