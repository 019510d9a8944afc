"""The plan stage shell: real inputs on disk -> MCAP (read back), replayable CSV, .rrd."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from pipeline.stage import Project, UnitIO
from stages.common import grasp, se3
from stages.plan.io import CSV_COLUMNS, read_plan
from stages.plan.params import Params
from stages.plan.stage import PlanStage

BRICK = (0.1016, 0.0508, 0.0508)


def _write_inputs(root: Path) -> None:
    from conftest import lift_carry_lower

    from pipeline.artifacts import McapWriter
    from stages.common.activity import ActivityInstances, TaskInstance
    from stages.instances.io import write_instances_mcap
    from stages.segment.io import TOPIC_SEGMENTATION, segmentation_record

    O1 = se3.trans(0.45, -0.3, 0.0254)
    O2 = se3.trans(0.5, 0.2, 0.0254) @ se3.rot_z(np.pi / 2)
    seg = lift_carry_lower(O1, O2)
    (root / "outputs/segment").mkdir(parents=True)
    (root / "outputs/instances").mkdir(parents=True)
    with McapWriter(root / "outputs/segment/rec.mcap") as w:
        w.json(TOPIC_SEGMENTATION, segmentation_record(seg), 0, "segment.Segmentation")
    insts = [TaskInstance(i, i + 1, 1, 1, O1, se3.trans(0.12 * i, 0.0, 0.0) @ O2, np.eye(4),
                          BRICK, f"pile:slot={i}") for i in range(2)]
    insts.append(TaskInstance(2, 3, 1, 1, se3.trans(3.0, 0, 0) @ O1, O2, np.eye(4), BRICK,
                              "pile:slot=2"))  # out of reach: a failure record
    acts = ActivityInstances("brick", insts, [], layout="test")
    write_instances_mcap(root / "outputs/instances/act.mcap", acts, {}, None)


@pytest.mark.slow
def test_stage_writes_plan_csv_and_rrd(tmp_path):
    from rerun.chunk import RrdReader

    _write_inputs(tmp_path)
    stage = PlanStage()
    project = Project(tmp_path, {}, "default", ({"name": "act", "recording": "rec",
                                                  "planners": ["sclerp_sew"]},))
    params = Params(failure_policy="skip")
    (unit,) = stage.units(project, params)
    assert unit.unit_id == "act/sclerp_sew" and unit.recording_id == "act"
    assert unit.deps == ("outputs/segment/rec.mcap", "outputs/instances/act.mcap")
    tmp_outs = {rel: tmp_path / "tmp" / rel.replace("/", "_") for rel in unit.outs}
    (tmp_path / "tmp").mkdir()
    io = UnitIO(project, unit, {"stage": "plan"}, tmp_outs, logging.getLogger("test"))
    summary = stage.run(unit, params, io)
    assert summary["success"] == 2 and summary["failures"] == ["2:transit:unreachable"]

    mcap, csv, rrd, timing = (tmp_outs[r] for r in unit.outs)
    plan = read_plan(mcap)
    times = json.loads(timing.read_text())["instance_time_s"]
    assert set(times) == {"0", "1", "2"} and all(t >= 0 for t in times.values())
    assert all(np.isnan(g.time_s) for p in plan.instances for g in p.legs)  # not in the MCAP
    assert [p.status for p in plan.instances] == ["success", "success", "failed"]
    assert plan.instances[2].failure.kind == "unreachable"
    legs = plan.instances[0].legs
    assert [g.name for g in legs] == ["transit", "approach", "guide_1", "guide_2", "guide_3",
                                      "retreat"]
    assert all(g.iterations > 0 for g in legs[1:])
    np.testing.assert_allclose(plan.T_obj_tcp, se3.trans(0, 0, grasp.BRICK_GRASP_HEIGHT_M)
                               @ se3.rot_x(np.pi), atol=1e-15)

    # the CSV replays both successful instances back to back on one clock
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert open(csv).readline().strip().split(",") == CSV_COLUMNS
    dur = [p.trajectory.duration_s for p in plan.instances[:2]]
    assert table[-1, 0] == pytest.approx(sum(dur), abs=1e-3)
    np.testing.assert_allclose(np.diff(table[:, 0]), plan.instances[0].trajectory.t_s[1], atol=2e-4)
    np.testing.assert_allclose(table[:, 1:8], np.concatenate(
        [plan.instances[0].trajectory.q, plan.instances[1].trajectory.q[1:]]), atol=1e-8)
    assert set(np.unique(table[:, 15])) == {0.0, 1.0} and set(np.unique(table[:, 16])) == {0, 1}

    entities = {str(c.entity_path) for c in RrdReader(rrd).store().stream()}
    for e in ("/sclerp_sew/plan/robot_tf/panda_joint4", "/sclerp_sew/plan/margin/joint1",
              "/sclerp_sew/plan/sew_psi", "/sclerp_sew/plan/events", "/sclerp_sew/plan/goals",
              "/sclerp_sew/plan/tool_path", "/sclerp_sew/plan/tcp/carried",
              "/sclerp_sew/panda_plan/visual_geometries/panda_link3/visual_0"):
        assert e in entities, e

    rows = stage.summarize(mcap)["instances"]
    assert [r["status"] for r in rows] == ["success", "success", "failed"]
