"""Planning instances: the paper's way from a bundled demonstration, and bad instances."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.plan.params import Params
from stages.plan.planner import PlanTask, plan_activity, tool_targets
from stages.plan.timescale import limit_violation

ROOT = Path(__file__).resolve().parents[1]
BRICK = (0.1016, 0.0508, 0.0508)


@pytest.fixture(scope="module")
def panda():
    return load_panda()


def demo_guiding_poses(name: str):
    """Ingest + segment a bundled recording (the real stages' cores) -> demo and groups."""
    from stages.ingest.core import ingest
    from stages.ingest.params import Params as IngestParams
    from stages.ingest.readers import read_stream
    from stages.ingest.sidecar import read_sidecar
    from stages.segment.core import segment_demonstration
    from stages.segment.params import Params as SegmentParams

    sc = read_sidecar(ROOT / "recordings" / name)
    d = ingest(sc, read_stream(sc.source), IngestParams()).demo
    seg = segment_demonstration(d.name, d.task_kind, d.t_s, d.T_world_obj,
                                {"O1": d.T_world_O1, "O2": d.T_world_O2}, SegmentParams())
    return d, seg


def _task(index, seg, T_world_base, T_world_O1, T_world_O2):
    from stages.segment.transfer import transfer

    G = transfer(seg.groups, {"O1": T_world_O1, "O2": T_world_O2}).T_world_G
    return PlanTask(index, T_world_base, T_world_O1, T_world_O2, G)


@pytest.mark.slow
def test_brick_instances_from_the_bundled_demo_reach_their_goals(panda):
    d, seg = demo_guiding_poses("brick_demo_1")
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    # the demonstrated instance and two new ones further along the wall (new base too)
    shift = [se3.trans(0.0, 0.0, 0.0), se3.trans(0.0, 0.06, 0.0), se3.trans(0.05, 0.11, 0.0)]
    tasks = [_task(i, seg, se3.trans(0.0, -0.03 * i, 0.0), d.T_world_O1, S @ d.T_world_O2)
             for i, S in enumerate(shift)]
    params = Params()
    plan = plan_activity(panda, "test", "sclerp_sew", "brick", BRICK, T_obj_tcp, tasks, params)
    assert [p.status for p in plan.instances] == ["success"] * 3
    tol = params.rmrc
    for p, task in zip(plan.instances, tasks, strict=True):
        T_base_goal = se3.inv(task.T_world_base) @ task.T_world_O2 @ T_obj_tcp
        release = [g for g in p.legs if g.name.startswith(("guide_", "place"))][-1]
        T_end = panda.fk(release.q[-1])
        assert se3.position_distance(T_end, T_base_goal) < tol.pos_tol_m
        assert se3.chordal_distance(T_end, T_base_goal) < tol.rot_tol_chordal
        # every guiding leg follows its demonstrated screw
        for g in p.legs:
            if g.kind == "sclerp":
                assert g.screw_dev_m < 1e-3 and np.degrees(g.screw_dev_rad) < 0.5, g.name
        names = [g.name for g in p.legs]
        assert names[:2] == ["transit", "approach"] and names[-1] == "retreat"
        assert sum(n.startswith("guide_") for n in names) == len(task.T_world_G) - 1
        # the timed trajectory: limits, gripper closes at the grasp and opens at the goal
        tr = p.trajectory
        v, a = limit_violation(tr.qd, tr.qdd, panda.velocity_limit, panda.accel_limit)
        assert v <= 1.0 and a <= 1.0
        assert [e for _t, e in tr.gripper] == ["close", "open"]
        k_close = int(np.argmin(np.abs(tr.t_s - tr.gripper[0][0])))
        T_grasp = se3.inv(task.T_world_base) @ task.T_world_O1 @ T_obj_tcp
        assert se3.position_distance(panda.fk(tr.q[k_close]), T_grasp) < 1e-4
        k_open = int(np.argmin(np.abs(tr.t_s - tr.gripper[1][0])))
        assert se3.position_distance(panda.fk(tr.q[k_open]), T_base_goal) < 1e-4
        np.testing.assert_allclose(tr.qd[[0, -1]], 0.0, atol=1e-12)
    # continuity: each instance starts where the previous one ended
    for a_, b_ in zip(plan.instances[:-1], plan.instances[1:], strict=True):
        np.testing.assert_array_equal(b_.q_start, a_.q_end)


def test_tile_demo_needs_self_motion(panda):
    """The paper's tile result on position 1 (the first cell, from the station of
    pipeline.toml): the baseline stops at a joint limit, sclerp_sew installs the tile."""
    import tomllib

    from stages.instances.params import Params as InstancesParams
    from stages.instances.stage import build_from_tables

    d, seg = demo_guiding_poses("tile_demo_1")
    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    acts = build_from_tables("p1", "ceiling_1x2_p1", cfg["layouts"]["ceiling_1x2_p1"], None,
                             InstancesParams())
    inst = acts.instances[0]
    task = _task(0, seg, inst.T_world_base, inst.T_world_O1, inst.T_world_O2)
    edge = grasp.trailing_edge_of(_task(0, seg, np.eye(4), d.T_world_O1, d.T_world_O2).T_world_G,
                                  d.object_size_m)
    T_obj_tcp = grasp.T_obj_tcp("tile", d.object_size_m, trailing_edge=edge)
    out = {}
    for planner in ("sclerp_sew", "sclerp"):
        out[planner] = plan_activity(panda, "t", planner, "tile", d.object_size_m, T_obj_tcp,
                                     [task], Params()).instances[0]
    assert out["sclerp_sew"].status == "success"
    assert any(len(g.episodes) for g in out["sclerp_sew"].legs)
    f = out["sclerp"].failure
    assert out["sclerp"].status == "failed" and f.kind == "joint_limit" and f.joints


def _simple_task(index, T_world_O1=None, T_world_O2=None, T_world_base=None):
    O1 = se3.trans(0.45, -0.3, 0.0254) if T_world_O1 is None else T_world_O1
    O2 = se3.trans(0.5, 0.25, 0.0254) @ se3.rot_z(np.pi / 2) if T_world_O2 is None else T_world_O2
    G = np.stack([O1, O1 @ se3.trans(0, 0, 0.15), O2 @ se3.trans(0, 0, 0.1), O2])
    return PlanTask(index, np.eye(4) if T_world_base is None else T_world_base, O1, O2, G)


def test_bad_instances_give_failure_records_and_the_policy_decides(panda):
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    nan_O2 = np.full((4, 4), np.nan)
    tasks = [_simple_task(0),
             _simple_task(1, T_world_O2=nan_O2),
             _simple_task(2, T_world_O1=se3.trans(2.5, 0.0, 0.0)),  # far out of reach
             _simple_task(3)]
    skip = plan_activity(panda, "a", "sclerp_sew", "brick", BRICK, T_obj_tcp, tasks,
                         dataclasses.replace(Params(), failure_policy="skip"))
    assert [p.status for p in skip.instances] == ["success", "failed", "failed", "success"]
    f1, f2 = skip.instances[1].failure, skip.instances[2].failure
    assert (f1.instance, f1.leg, f1.kind) == (1, "setup", "invalid_pose")
    assert "T_world_O2" in f1.message
    assert (f2.instance, f2.leg, f2.kind) == (2, "transit", "unreachable")
    assert f2.q.shape == (7,) and np.all(np.isfinite(f2.T_base_tcp))
    # skipped instances are not executed: the next one starts where the last success ended
    np.testing.assert_array_equal(skip.instances[3].q_start, skip.instances[0].q_end)
    stop = plan_activity(panda, "a", "sclerp_sew", "brick", BRICK, T_obj_tcp, tasks, Params())
    assert [p.status for p in stop.instances] == ["success", "failed", "not_planned",
                                                  "not_planned"]
    assert stop.n_before_first_failure == 1 and skip.n_success == 2


def test_tool_targets_merge_coincident_poses_and_add_place_and_retreat():
    task = _simple_task(0)
    T_obj_tcp = grasp.T_obj_tcp("brick", BRICK)
    G = np.concatenate([task.T_world_G[:1], task.T_world_G])  # a repeated first pose
    task = dataclasses.replace(task, T_world_G=G[:-1] @ np.eye(4))
    names = [n for n, _ in tool_targets(task, T_obj_tcp, Params())]
    assert names == ["approach", "guide_1", "guide_2", "place", "retreat"]
    T = dict(tool_targets(task, T_obj_tcp, Params()))
    np.testing.assert_allclose(T["retreat"][:3, 3] - T["place"][:3, 3], [0, 0, 0.1], atol=1e-12)
