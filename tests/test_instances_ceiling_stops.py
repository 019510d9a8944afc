"""Base stops and stations for ceiling grids of any size (issue 12, the ceiling side).

* A 4 x 4 ceiling with ``base = { policy = "auto", search = "plane", max_span_m = 0.35 }``:
  the reach analysis (stages.instances.base, the planner's joint margin eps_in) gives every
  tile a stop from which its seated grasp and the demonstrated passage through the grid (the
  guiding poses attached to the goal, tile_demo_1) are reachable with margin, re-checked here
  with more IK restarts; no stop serves goals farther apart than ``max_span_m``.
* Stations travel with the base: each stop's station boxes carry its stop, the planner's
  scene at a stop holds that stop's station only, the tiles waiting for other stops are not
  in it, and the stop survives the instances artifact's round trip.
* (slow) A 1 x 2 ceiling built from two stops (``every_k``), end to end through the real
  pipeline: two carried stations, both tiles feasible, planned and installed in simulation
  (where each station is in the world only while the base is at its stop); the plan and
  simulate views (.rrd, and the simulate MCAP's scene channel) show each station only while
  its stop is current.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from stages.common import se3

ROOT = Path(__file__).resolve().parents[1]
PITCH_M = 0.314
TABLE_4X4 = {"kind": "tile", "shape": "ceiling", "n": 4, "m": 4, "stack": "auto",
             "frame_pose": {"x": 0.871, "y": 0.0, "z": 0.80, "yaw_deg": 0.0}}
BASE_AUTO = {"policy": "auto", "search": "plane", "x": 0.4, "y": 0.0, "line_yaw_deg": 0.0,
             "range_m": [-0.6, 0.6], "search_step_m": 0.2, "max_span_m": 0.35}


@pytest.fixture(scope="module")
def ceiling_4x4():
    """(instances of the 4 x 4 ceiling before the feasibility analysis, screening poses)."""
    from conftest import recording_segmentation

    from stages.instances.params import Params
    from stages.instances.stage import build_from_tables, carry_direction, goal_tool_poses

    plan_table = tomllib.loads((ROOT / "pipeline.toml").read_text())["stages"]["plan"]
    seg = recording_segmentation("tile_demo_1")
    near = goal_tool_poses(seg, "tile", Params().tile_size_m, plan_table)
    acts = build_from_tables("c44", "c44", TABLE_4X4, BASE_AUTO, Params(),
                             carry_dir_obj=carry_direction(seg), T_goal_tcp=near)
    return acts, near


def _stop_of(acts, inst) -> int:
    return int(np.argmin([np.abs(T - inst.T_world_base).max() for T in acts.base_poses]))


@pytest.mark.slow
def test_every_tile_of_a_4x4_ceiling_gets_a_stop_that_reaches_its_passage(ceiling_4x4):
    from stages.common import grasp
    from stages.common.robot import load_panda
    from stages.instances.base import panda_reach
    from stages.instances.stage import joint_margin_rad

    acts, near = ceiling_4x4
    assert len(acts.instances) == 16 and acts.unreachable == []
    assert len(near) >= 3  # the passage: several poses besides the seated grasp
    stops = [_stop_of(acts, i) for i in acts.instances]
    for s in set(stops):
        goals = np.stack([i.T_world_O2[:3, 3] for i, t in zip(acts.instances, stops,
                                                              strict=True) if t == s])
        span = np.linalg.norm(goals[:, None] - goals[None], axis=2).max()
        assert span <= BASE_AUTO["max_span_m"], (s, span)
    assert len(set(stops)) >= 8  # at most two neighbouring cells per stop
    margin = joint_margin_rad(tomllib.loads((ROOT / "pipeline.toml").read_text())
                              ["stages"]["plan"])
    reach = panda_reach(load_panda(), margin, restarts=24, seed=5)
    T_obj_tcp = grasp.T_obj_tcp("tile", acts.instances[0].object_size_m)
    for inst in acts.instances:
        T_base_goal = se3.inv(inst.T_world_base) @ inst.T_world_O2
        for k, T in enumerate([T_base_goal @ T_obj_tcp, *(T_base_goal @ near)]):
            r = reach(T)
            assert r.ok and r.margin_rad >= margin, (inst.index, k, r.reason)


@pytest.mark.slow
def test_a_stop_reused_by_a_later_cell_keeps_within_the_span():
    """3 x 3: a row's third cell may be reachable from the stop of the row's first two; that
    stop then serves no goals farther apart than max_span_m (its one station)."""
    from conftest import recording_segmentation

    from stages.instances.params import Params
    from stages.instances.stage import build_from_tables, carry_direction, goal_tool_poses

    seg = recording_segmentation("tile_demo_1")
    near = goal_tool_poses(seg, "tile", Params().tile_size_m)
    table = {**TABLE_4X4, "n": 3, "m": 3, "frame_pose": {**TABLE_4X4["frame_pose"], "x": 0.714}}
    acts = build_from_tables("c33", "c33", table, BASE_AUTO, Params(),
                             carry_dir_obj=carry_direction(seg), T_goal_tcp=near)
    assert acts.unreachable == []
    stops = np.array([_stop_of(acts, i) for i in acts.instances])
    goals = np.stack([i.T_world_O2[:3, 3] for i in acts.instances])
    for s in set(stops.tolist()):
        P = goals[stops == s]
        assert np.linalg.norm(P[:, None] - P[None], axis=2).max() <= BASE_AUTO["max_span_m"]


@pytest.mark.slow
def test_stations_travel_with_the_base(ceiling_4x4):
    from stages.common import grasp
    from stages.common.activity import from_dict, to_dict
    from stages.instances.stations import stop_groups
    from stages.plan.inputs import build_tasks, scene_for
    from stages.plan.planner import scene_objects

    acts, _ = ceiling_4x4
    stations = [b for b in acts.static_boxes if b.role == "tile_stack"]
    assert stations and all(b.stop >= 0 for b in stations)
    assert all(b.stop == -1 for b in acts.static_boxes if b.role != "tile_stack")
    size = acts.instances[0].object_size_m
    scene = scene_for(acts, grasp.T_obj_tcp("tile", size), size)
    assert scene.sources_travel and len(scene.carried) == len(stations)
    groups = stop_groups(acts)
    assert len(groups) == len(acts.base_poses)
    seg = type("Seg", (), {"groups": []})()
    tasks = build_tasks(seg, acts)
    for g, (stop, members) in enumerate(groups):
        here = {b.name for b in scene.static_at(acts.base_poses[stop])}
        mine = {f"tile_stack {b.id}" for b in stations if b.stop == stop}
        assert mine and mine <= here and all(b.id.startswith(f"stack{g}_")
                                            for b in stations if b.stop == stop)
        assert not {f"tile_stack {b.id}" for b in stations} - mine & here
        k = members[0]
        objs = scene_objects(tasks, k, [True] * k, "tile", size,
                             scene.static_at(tasks[k].T_world_base), scene.sources_travel)
        waiting = {i for i, _ in objs.waiting}
        assert waiting <= set(members) - {k}, (stop, waiting)
    back = from_dict(to_dict(acts))
    assert [b.stop for b in back.static_boxes] == [b.stop for b in acts.static_boxes]


@pytest.mark.slow(seconds=73)
def test_a_1x2_ceiling_from_two_stops_end_to_end(tmp_path, compiled_kernels):
    from conftest import copy_project, run_suite_subprocess

    from stages.common.activity import read_instances
    from stages.plan.io import read_plan
    from stages.simulate.io import read_results

    proj = copy_project(tmp_path / "p", ("tile_demo_1",))
    with (proj / "pipeline.toml").open("a") as f:
        f.write('''
[layouts.test_1x2_two_stops]
kind = "tile"
shape = "ceiling"
n = 1
m = 2
frame_pose = { x = 0.40, y = 0.157, z = 0.80, yaw_deg = 0.0 }
stack = "auto"

[suites.test_two_stops]
description = "a 1 x 2 ceiling, the base moving to the second cell"

[[suites.test_two_stops.activities]]
name = "two_stops"
recording = "tile_demo_1"
layout = "test_1x2_two_stops"
base = { policy = "every_k", k = 1, line_yaw_deg = 90.0, step_m = 0.314 }
planners = ["sclerp_sew"]
''')
    run_suite_subprocess(proj, "test_two_stops")
    acts = read_instances(proj / "outputs/instances/two_stops.mcap")
    assert len(acts.base_poses) == 2
    assert sorted({b.stop for b in acts.static_boxes if b.role == "tile_stack"}) == [0, 1]
    assert all(v.feasible for v in acts.verdicts), [v.reason for v in acts.verdicts]
    plan = read_plan(proj / "outputs/plan/two_stops/sclerp_sew.mcap")
    assert [p.status for p in plan.instances] == ["success", "success"]
    res = read_results(proj / "outputs/simulate/two_stops/sclerp_sew.mcap")
    assert [r.status for r in res] == ["success", "success"], [r.reason for r in res]
    # the views draw each station only while its stop is current (test_station_views.py)
    from test_station_views import box_centres, mcap_scene_at, rrd_at

    from stages.simulate.io import TOPIC_STATIC

    stop = [_stop_of(acts, i) for i in acts.instances]
    assert stop == [0, 1]
    ids = {s: {b.id for b in acts.static_boxes if b.stop == s} for s in (0, 1)}
    centre = {s: box_centres(acts.static_boxes, s) for s in (0, 1)}
    first_step = [0, sum(len(g.q) for g in plan.instances[0].legs)]
    out = proj / "outputs"
    for k, s in enumerate(stop):
        t_mid = 0.5 * (res[k].t_start_s + res[k].t_end_s)
        shown = mcap_scene_at(out / "simulate/two_stops/sclerp_sew.mcap", TOPIC_STATIC,
                              int(t_mid * 1e9))
        assert ids[s] <= set(shown) and not ids[1 - s] & set(shown), (k, sorted(shown))
        for view, timeline, t in (("plan", "plan_step", first_step[k] + 1),
                                  ("sim", "sim_time", t_mid)):
            rrd = out / f"{view if view == 'plan' else 'simulate'}/two_stops/sclerp_sew.rrd"
            np.testing.assert_allclose(
                rrd_at(rrd, f"/sclerp_sew/{view}/stations/stop{s}", timeline, t), centre[s],
                atol=1e-6)
            assert rrd_at(rrd, f"/sclerp_sew/{view}/stations/stop{1 - s}", timeline, t) is None
        # each tile's station holds no other tile (one tile per stop): no waiting sources
        assert rrd_at(out / "plan/two_stops/sclerp_sew.rrd", "/sclerp_sew/plan/sources",
                      "plan_step", first_step[k] + 1) is None
