"""The segment stage shell: ingest MCAP in, MCAP + .rrd out, read back, errors, show table."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import McapReader
from pipeline.errors import InputError
from pipeline.stage import Project, UnitIO
from stages.common import se3
from stages.ingest.io import write_ingest_mcap
from stages.ingest.model import Demonstration
from stages.segment.core import segment_boundaries
from stages.segment.io import read_segmentation
from stages.segment.params import Params
from stages.segment.stage import SegmentStage
from stages.segment.synthetic import screw_chain

ROOT = Path(__file__).resolve().parents[1]


def _demo(name: str, T: np.ndarray, t_s: np.ndarray, O2: np.ndarray | None = None
          ) -> Demonstration:
    return Demonstration(
        name=name, task_kind="brick", object_size_m=np.array([0.1016, 0.0508, 0.0508]),
        t_s=t_s, T_world_obj=T, T_world_O1=T[0], T_world_O2=T[-1] if O2 is None else O2,
        T_world_ref=se3.trans(0.0, 0.0, -0.05) @ T[-1], frame=None, cleaning={},
        source_format="synthetic")


def _project(tmp_path: Path, demo: Demonstration) -> tuple[Project, UnitIO, object]:
    rec = demo.name
    (tmp_path / "recordings" / rec).mkdir(parents=True)
    (tmp_path / "recordings" / rec / "recording.toml").write_text("")
    ing = tmp_path / "outputs" / "ingest" / f"{rec}.mcap"
    ing.parent.mkdir(parents=True)
    write_ingest_mcap(ing, demo, se3.quat_wxyz_from_R(demo.T_world_obj[:, :3, :3]), {}, {},
                      {"stage": "ingest"})
    project = Project(root=tmp_path, config={}, suite="default", activities=())
    stage = SegmentStage()
    (unit,) = stage.units(project, Params())
    outs = {rel: tmp_path / "tmp" / Path(rel).name for rel in unit.outs}
    (tmp_path / "tmp").mkdir()
    io = UnitIO(project, unit, {"stage": "segment", "unit": unit.unit_id}, outs,
                logging.getLogger("test"))
    return project, io, unit


def test_stage_writes_readable_artifacts(tmp_path: Path) -> None:
    c = screw_chain(30, 5, kinds=("translation", "general", "rotation", "general",
                                  "translation"), noise_m=0.0005)
    demo = _demo("brick_synth", c.T_world_obj, c.t_s)
    _, io, unit = _project(tmp_path, demo)
    stage = SegmentStage()
    summary = stage.run(unit, Params(), io)
    assert summary["segments"] == 5 and set(summary["groups"]) == {"O1", "O2"}
    mcap = io.out(unit.outs[0])
    seg = read_segmentation(mcap)
    ref, _, _ = segment_boundaries(c.T_world_obj, Params(mode="faithful"))
    np.testing.assert_array_equal(seg.boundaries, ref)
    # the tracking noise estimate and the pre-filter steps it gave are in the artifact
    assert abs(seg.stats["position_noise_m"] - 0.0005) < 0.0002, seg.stats
    assert seg.stats["prefilter_pos_m"] == summary["prefilter_pos_m"] >= 0.005
    # guiding poses: one PoseInFrame each, in the world and in the object's frame
    r = McapReader(mcap)
    n_g = sum(len(g.sample_index) for g in seg.groups)
    poses = r.messages("/guiding_poses")
    assert len(poses) == n_g
    g0 = seg.groups[0]
    p0 = poses[0][1].pose.position
    T0 = seg.T_world_objects[g0.object_id] @ g0.T_obj_G[0]
    np.testing.assert_allclose([p0.x, p0.y, p0.z], T0[:3, 3], atol=1e-12)
    assert len(r.json("/segments")) == 5
    assert r.json("/segments")[2][1]["kind"] == seg.segments[2].kind
    assert all(m.frame_id == g0.object_id for _, m in r.messages(f"/guiding_poses/{g0.object_id}"))
    # pipeline show table
    table = stage.summarize(mcap)
    assert [row["end"] for row in table["segments"]] == seg.boundaries.tolist()
    # Rerun: the entities the view promises
    from rerun.chunk import RrdReader

    ents = {str(ch.entity_path) for ch in RrdReader(str(io.out(unit.outs[1]))).store().stream()}
    for e in ("/world/segment/path", "/world/segment/screw_axes", "/world/roi/O1",
              "/world/roi/O2", "/world/object", "/plots/segment_index"):
        assert e in ents, (e, sorted(ents))
    assert any(e.startswith("/world/guiding/O2/") for e in ents)


def test_stage_never_entering_roi_raises_and_writes_nothing(tmp_path: Path) -> None:
    c = screw_chain(31, 3)
    demo = _demo("brick_far", c.T_world_obj, c.t_s, O2=se3.trans(4.0, 0.0, 0.0))
    _, io, unit = _project(tmp_path, demo)
    with pytest.raises(InputError, match="brick_far.mcap.*never enters"):
        SegmentStage().run(unit, Params(), io)
    assert not any(io.out(o).exists() for o in unit.outs)


BUNDLED = sorted((ROOT / "recordings").glob("*/recording.toml"))


@pytest.mark.skipif(not BUNDLED, reason="no bundled recordings")
def test_bundled_recordings_segment_and_fast_equals_faithful(tmp_path: Path) -> None:
    from stages.ingest.stage import check_recording
    from stages.segment.stage import segment_file

    for sidecar in BUNDLED:
        out = tmp_path / f"{sidecar.parent.name}.mcap"
        check_recording(sidecar.parent, out)
        demo, seg = segment_file(out, Params())
        assert 2 <= len(seg.segments) <= 20, (sidecar.parent.name, len(seg.segments))
        assert [g.object_id for g in seg.groups] == ["O1", "O2"]
        ref, _, _ = segment_boundaries(demo.T_world_obj, Params(mode="faithful"))
        np.testing.assert_array_equal(seg.boundaries, ref, err_msg=sidecar.parent.name)


def test_stage_output_is_deterministic(tmp_path: Path) -> None:
    c = screw_chain(32, 3, noise_m=0.0005)
    demo = _demo("brick_det", c.T_world_obj, c.t_s)
    _, io, unit = _project(tmp_path, demo)
    stage = SegmentStage()
    stage.run(unit, Params(), io)
    first = io.out(unit.outs[0]).read_bytes()
    stage.run(unit, Params(), io)
    assert io.out(unit.outs[0]).read_bytes() == first


@pytest.mark.skipif(not (ROOT / "recordings" / "brick_demo_1").is_dir(),
                    reason="no bundled recordings")
def test_runner_runs_ingest_then_segment(tmp_path: Path) -> None:
    import shutil

    from pipeline.runner import run

    shutil.copytree(ROOT / "recordings" / "brick_demo_1", tmp_path / "recordings" / "brick_demo_1")
    text = (ROOT / "pipeline.toml").read_text()
    segment = next(b for b in re.split(r"(?m)^(?=\[)", text) if b.startswith("[stages.segment]"))
    (tmp_path / "pipeline.toml").write_text(segment + "\n[suites.default]\nactivities = []\n")
    run(tmp_path, ["segment"])
    seg = read_segmentation(tmp_path / "outputs" / "segment" / "brick_demo_1.mcap")
    assert len(seg.segments) >= 2 and [g.object_id for g in seg.groups] == ["O1", "O2"]
    assert (tmp_path / "outputs" / "segment" / "brick_demo_1.rrd").stat().st_size > 0
