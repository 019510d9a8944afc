"""The instances stage shell: units per activity, MCAP (read back exactly) and .rrd."""

from __future__ import annotations

import logging
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import McapReader
from pipeline.errors import InputError
from pipeline.stage import Project, UnitIO
from stages.common.activity import TOPIC_ALL, read_instances
from stages.instances.io import (
    TOPIC_BASE,
    TOPIC_GOALS,
    TOPIC_INSTANCES,
    TOPIC_SOURCES,
    TOPIC_STATIC,
)
from stages.instances.params import Params
from stages.instances.stage import InstancesStage

CONFIG = Path(__file__).resolve().parent / "data" / "instances_reference_layouts.toml"
#: These tests check the geometry shell; the feasibility analysis (which reads the
#: recording's segmentation) is tested in tests/test_instances_feasibility.py.
GEOMETRY = Params(feasibility=False)


@pytest.fixture(scope="module")
def cfg():
    return tomllib.loads(CONFIG.read_text())


def _project(tmp_path, cfg, activities):
    return Project(root=tmp_path, config={"layouts": cfg["layouts"]}, suite="default",
                   activities=tuple(activities))


def _run(tmp_path, project, unit):
    stage = InstancesStage()
    (tmp_path / "tmp").mkdir(exist_ok=True)
    tmp_outs = {rel: tmp_path / "tmp" / Path(rel).name for rel in unit.outs}
    io = UnitIO(project, unit, {"stage": "instances", "unit": unit.unit_id}, tmp_outs,
                logging.getLogger("test"))
    return stage.run(unit, GEOMETRY, io), tmp_outs


def test_units_one_per_activity(tmp_path, cfg):
    acts = [{"name": "wall_l1_d1", "recording": "brick_demo_1", "layout": "wall_l1_straight_x",
             "planners": ["sclerp"]},
            {"name": "ceil_p1_d1", "recording": "tile_demo_1", "layout": "ceiling_1x2_p1",
             "base": {"policy": "fixed", "x": 0.0}, "planners": ["sclerp"]}]
    units = InstancesStage().units(_project(tmp_path, cfg, acts), GEOMETRY)
    assert [u.unit_id for u in units] == ["wall_l1_d1", "ceil_p1_d1"]
    assert units[0].outs == ("outputs/instances/wall_l1_d1.mcap",
                             "outputs/instances/wall_l1_d1.rrd")
    assert units[0].recording_id == "wall_l1_d1"
    assert units[0].spec["layout"] == cfg["layouts"]["wall_l1_straight_x"]
    assert units[1].spec["base"] == {"policy": "fixed", "x": 0.0}


def test_long_wall_mcap_round_trip_and_rrd(tmp_path, cfg):
    from rerun.chunk import RrdReader

    act = {"name": "long_wall", "recording": "brick_demo_1", "layout": "wall_long_36",
           "base": {"policy": "every_k", "k": 3, "x": 0.0, "y": -0.4662,
                    "line_yaw_deg": 90.0, "step_m": 0.3108}, "planners": ["sclerp"]}
    project = _project(tmp_path, cfg, [act])
    unit = InstancesStage().units(project, GEOMETRY)[0]
    summary, outs = _run(tmp_path, project, unit)
    assert summary == {"kind": "brick", "instances": 36, "unreachable": 0, "base_stops": 4,
                       "static_boxes": 0}
    mcap = outs["outputs/instances/long_wall.mcap"]
    # read back exactly what the core built
    from stages.instances.stage import build_from_tables

    ref = build_from_tables("long_wall", "wall_long_36", cfg["layouts"]["wall_long_36"],
                            act["base"], Params())
    got = read_instances(mcap)
    assert got.kind == "brick" and got.layout == "wall_long_36" and len(got.instances) == 36
    for a, b in zip(ref.instances, got.instances, strict=True):
        assert (a.index, a.i, a.j, a.k, a.source) == (b.index, b.i, b.j, b.k, b.source)
        for f in ("T_world_O1", "T_world_O2", "T_world_base"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.object_size_m == b.object_size_m
    np.testing.assert_array_equal(ref.base_poses, got.base_poses)
    # channels: one record per instance, the all-in-one message, scene updates, base stops
    r = McapReader(mcap)
    counts = {c["topic"]: c["messages"] for c in r.summary()["channels"]}
    assert counts[TOPIC_INSTANCES] == 36 and counts[TOPIC_ALL] == 1
    assert counts[TOPIC_GOALS] == 1 and counts[TOPIC_SOURCES] == 1 and counts[TOPIC_STATIC] == 1
    assert counts[TOPIC_BASE] == 4
    recs = r.json(TOPIC_INSTANCES)
    assert [t for t, _ in recs] == [i * 1_000_000_000 for i in range(36)]
    assert recs[5][1]["O2_xyz_yaw_deg"][:2] == pytest.approx([0.5, -0.0518])
    goals = r.messages(TOPIC_GOALS)[0][1]
    assert len(goals.entities) == 36
    assert goals.entities[0].cubes[0].size.x == pytest.approx(0.1016)
    assert r.metadata()["instances"]["count"] == "36"
    table = InstancesStage().summarize(mcap)
    assert len(table["instances"]) == 36 and table["instances"][0]["base x,y"] == "0.000, -0.466"
    # the .rrd: a goal entity per instance on the 'instance' timeline, the pile, the base
    entities: dict[str, list] = {}
    for chunk in RrdReader(outs["outputs/instances/long_wall.rrd"]).store().stream():
        entities.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    goal_entities = [e for e in entities if e.startswith("/world/instances/goals/")]
    assert len(goal_entities) == 36
    cols = {f.name for b in entities["/world/instances/goals/00007"] for f in b.schema}
    assert "instance" in cols
    assert "/world/instances/sources" in entities and "/world/instances/base" in entities


def test_ceiling_frame_is_in_the_artifact(tmp_path, cfg):
    act = {"name": "ceil", "recording": "tile_demo_1", "layout": "ceiling_1x2_p1",
           "planners": ["sclerp"]}
    project = _project(tmp_path, cfg, [act])
    unit = InstancesStage().units(project, GEOMETRY)[0]
    summary, outs = _run(tmp_path, project, unit)
    got = read_instances(outs["outputs/instances/ceil.mcap"])
    assert got.kind == "tile" and len(got.instances) == 2
    assert got.frame["n"] == 1 and got.frame["m"] == 2 and got.frame["pitch_m"] == 0.314
    roles = sorted({b.role for b in got.static_boxes})
    assert roles == ["frame_runner", "frame_tee", "tile_stack"]
    assert summary["static_boxes"] == len(got.static_boxes) == 14 + 4
    static = McapReader(outs["outputs/instances/ceil.mcap"]).messages(TOPIC_STATIC)[0][1]
    assert {e.id for e in static.entities} == {b.id for b in got.static_boxes}


def test_bad_layout_raises_before_writing(tmp_path, cfg):
    table = dict(cfg["layouts"]["wall_l3_straight_y"], stretcher_offset_m=0.3)
    project = Project(root=tmp_path, config={"layouts": {"broken": table}}, suite="default",
                      activities=({"name": "b", "recording": "r", "layout": "broken",
                                   "planners": ["x"]},))
    unit = InstancesStage().units(project, GEOMETRY)[0]
    with pytest.raises(InputError, match=r"\[layouts.broken\] brick \d+ \(i=\d, j=1, k=2\)"):
        _run(tmp_path, project, unit)
    assert not any((tmp_path / "tmp").iterdir())


def test_read_instances_rejects_a_damaged_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"not an mcap")
    with pytest.raises(InputError):
        read_instances(p)


def _instances_tables(text: str) -> str:
    """The ``[stages.instances]`` and ``[layouts.*]`` tables of pipeline.toml, as text."""
    blocks = re.split(r"(?m)^(?=\[)", text)
    return "".join(b for b in blocks
                   if b.startswith(("[stages.instances]", "[layouts.")))


def test_the_runner_runs_the_stage_and_then_finds_it_fresh(tmp_path, monkeypatch):
    from pipeline import runner

    monkeypatch.setenv("PIPELINE_STAGES", "stages.ingest.stage:IngestStage,"
                       "stages.segment.stage:SegmentStage,stages.instances.stage:InstancesStage")
    toml = _instances_tables(CONFIG.read_text()).replace(
        "[stages.instances]\n", "[stages.instances]\nfeasibility = false\n") + """
[[suites.default.activities]]
name = "wall_l3_d1"
recording = "brick_demo_1"
layout = "wall_l3_straight_y"
planners = ["sclerp_sew"]
"""
    (tmp_path / "pipeline.toml").write_text(toml)
    rep = runner.run(tmp_path, ["instances"])
    assert not rep.failed
    got = read_instances(tmp_path / "outputs/instances/wall_l3_d1.mcap")
    assert len(got.instances) == 21 and got.layout == "wall_l3_straight_y"
    assert (tmp_path / "outputs/instances/wall_l3_d1.rrd").stat().st_size > 0
    again = runner.run(tmp_path, ["instances"])
    assert again.ran == [] and again.skipped_fresh == ["instances/wall_l3_d1"]
