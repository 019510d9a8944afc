"""Simulate artifacts: byte-identical MCAP for identical inputs, results read back, .rrd."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from test_simulate_support import BRICK_SIZE_M, brick_pick_place

from pipeline.artifacts import McapReader
from pipeline.errors import InputError
from stages.common import se3
from stages.common.activity import TaskInstance
from stages.plan.model import ActivityPlan, Failure, InstancePlan, TimedTrajectory
from stages.simulate import io
from stages.simulate.activity import PlannedMotion, simulate_activity
from stages.simulate.params import Params
from stages.simulate.stage import SimulateStage, plan_to_motions

O1 = se3.trans(0.45, -0.30, 0.0254)
GOAL = se3.trans(0.50, 0.25, 0.0254) @ se3.rot_z(0.3)


def _run():
    insts = [TaskInstance(0, 1, 1, 1, O1, GOAL, np.eye(4), BRICK_SIZE_M, "pile:slot=0"),
             TaskInstance(1, 2, 1, 1, O1, GOAL @ se3.trans(0.104, 0, 0), np.eye(4),
                          BRICK_SIZE_M, "pile:slot=0")]
    t, q, g = brick_pick_place(np.eye(4), O1, GOAL)
    return simulate_activity("brick", insts, [], {0: PlannedMotion(0, t, q, None, tuple(g))},
                             {1: "unreachable: no base pose"}, Params())


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    paths = []
    for k in range(2):  # two independent simulations of the same inputs
        run = _run()
        p = d / f"run{k}.mcap"
        io.write_simulate_mcap(p, run, "sclerp", {"stage": "simulate"}, {"physics_hz": 240})
        paths.append(p)
    rrd = d / "run.rrd"
    io.log_rerun(rrd, "wall_test", "sclerp", run)
    return paths, rrd, run


@pytest.mark.slow
def test_same_inputs_give_byte_identical_mcap(artifacts):
    (a, b), _, _ = artifacts
    assert hashlib.sha256(a.read_bytes()).hexdigest() == hashlib.sha256(b.read_bytes()).hexdigest()


def test_results_read_back_one_record_per_placement(artifacts):
    (a, _), _, run = artifacts
    res = io.read_results(a)
    assert [r.index for r in res] == [0, 1]
    assert res[0].status == "success" and res[0].object_id == "brick_000"
    assert res[0].metrics["pos_err_m"] == pytest.approx(run.results[0].metrics["pos_err_m"])
    assert res[1].status == "not_attempted" and res[1].reason == "unreachable: no base pose"
    s = McapReader(a).summary()
    topics = {c["topic"]: c["messages"] for c in s["channels"]}
    assert topics[io.TOPIC_RESULTS] == 2
    assert topics[io.TOPIC_PLACEMENTS] == 1
    assert topics[io.TOPIC_JOINTS] == len(run.traces[0][0].t_s)
    assert topics[io.TOPIC_TF] >= 1
    # the recorded arrays hold the brick's trajectory (only objects that moved)
    rec = McapReader(a).json(io.TOPIC_PLACEMENTS)[0][1]
    assert rec["object_ids"] == ["brick_000"]
    assert np.asarray(rec["q"]).shape == (len(rec["t_s"]), 9)


def test_damaged_results_file_is_an_input_error(tmp_path):
    p = tmp_path / "bad.mcap"
    p.write_bytes(b"not an mcap")
    with pytest.raises(InputError):
        io.read_results(p)


def test_rrd_has_robot_objects_ghosts_and_events(artifacts):
    from rerun.chunk import RrdReader

    _, rrd, _ = artifacts
    paths = {ch.entity_path for ch in RrdReader(rrd).store().stream()}
    for p in ("/sclerp/sim/objects/brick_000", "/sclerp/sim/goals", "/sclerp/sim/events",
              "/sclerp/sim/robot_tf/panda_joint4", "/sclerp/sim/robot_base"):
        assert p in paths, p
    assert any(p.startswith("/sclerp/panda_sim") for p in paths)  # URDF geometry


def _plan(statuses):
    traj = TimedTrajectory(np.array([0.0, 1.0]), np.zeros((2, 7)), np.zeros((2, 7)),
                           np.zeros((2, 7)), [(0.5, "close")])
    out = []
    for i, s in enumerate(statuses):
        fail = None
        if s == "failed":
            fail = Failure(i, "guide_2", "joint_limit", (4,), np.zeros(7), np.eye(4),
                           "joint 4 at its lower limit")
        out.append(InstancePlan(i, s, [], traj if s == "success" else None, fail))
    return ActivityPlan("a", "sclerp", "brick", BRICK_SIZE_M, np.eye(4), "stop", out)


def test_plan_failures_become_not_attempted_reasons():
    motions, reasons = plan_to_motions(_plan(["success", "failed", "not_planned"]), {})
    assert list(motions) == [0]
    assert motions[0].gripper == ((0.5, "close"),)
    assert "guide_2" in reasons[1] and "joint 4" in reasons[1]
    assert "stopped at instance 1" in reasons[2]


def test_stage_units_one_per_activity_and_planner():
    from pipeline.stage import Project

    proj = Project(root=__import__("pathlib").Path("."), config={}, suite="default",
                   activities=({"name": "wall_a", "planners": ["sclerp_sew", "sclerp"]},))
    units = SimulateStage().units(proj, Params())
    assert [u.unit_id for u in units] == ["wall_a/sclerp_sew", "wall_a/sclerp"]
    assert units[0].deps == ("outputs/instances/wall_a.mcap", "outputs/plan/wall_a/sclerp_sew.mcap")
    assert units[0].outs == ("outputs/simulate/wall_a/sclerp_sew.mcap",
                             "outputs/simulate/wall_a/sclerp_sew.rrd")
    assert units[0].recording_id == "wall_a"


def _moved_mask_one_by_one(T):
    """The definition: each sample against the object's last published one, in order."""
    K, n = T.shape[:2]
    out = np.zeros((K, n), dtype=bool)
    if K:
        out[0] = True
        last = T[0].copy()
        for k in range(1, K):
            m = io._moved(last, T[k])
            out[k] = m
            last[m] = T[k, m]
    return out


def test_moved_mask_equals_its_one_by_one_definition():
    """Objects at rest (bit-identical samples), creeping below the thresholds (so only the
    sum of many steps counts), moving, and jumping: the batched mask gives the same bits."""
    rng = np.random.default_rng(3)
    for _ in range(150):
        K, n = int(rng.integers(1, 50)), int(rng.integers(1, 6))
        T = np.tile(np.eye(4), (K, n, 1, 1))
        x, w = np.zeros((n, 3)), np.zeros((n, 3))
        for k in range(K):
            kind = rng.integers(0, 4, size=n)  # 0 / 3: at rest, 1: creep, 2: move
            x[kind == 1] += rng.normal(0.0, 0.4 * io.MOVE_EPS_M, (int((kind == 1).sum()), 3))
            w[kind == 1] += rng.normal(0.0, 0.4 * io.MOVE_EPS_RAD, (int((kind == 1).sum()), 3))
            x[kind == 2] += rng.normal(0.0, 1e-3, (int((kind == 2).sum()), 3))
            w[kind == 2] += rng.normal(0.0, 1e-2, (int((kind == 2).sum()), 3))
            T[k, :, :3, 3], T[k, :, :3, :3] = x, se3.exp_so3(w)
        expected = _moved_mask_one_by_one(T)
        assert np.array_equal(io._moved_mask(T), expected)
    assert io._moved_mask(np.zeros((0, 2, 4, 4))).shape == (0, 2)
