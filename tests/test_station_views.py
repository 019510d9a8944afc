"""Stations that travel with the base are drawn only while their stop is the current one
(issue 12): the views show what the planner's scene (``Scene.static_at``) and the simulator
(stations parked at other stops) hold, on the robot's timeline.

The helpers read the artifacts back as a viewer would: the MCAP scene channel replayed up to
a time (entities added / replaced by id, deletions applied), and a Rerun entity's latest
value at a time on a timeline. ``tests/test_instances_ceiling_stops.py`` uses them on the
plan and simulate views of a real two-stop ceiling.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stages.common import se3
from stages.common.activity import ActivityInstances, Box, TaskInstance
from stages.common.scene import carried_scene


def mcap_scene_at(path: Path, topic: str, t_ns: int) -> dict[str, np.ndarray]:
    """Entity id -> cube centre (world, m) on the SceneUpdate channel ``topic`` at ``t_ns``."""
    from pipeline.artifacts import McapReader

    shown: dict[str, np.ndarray] = {}
    for t, msg in McapReader(path).messages(topic):
        if t > t_ns:
            break
        for d in msg.deletions:
            shown.pop(d.id, None)
        for e in msg.entities:
            p = e.cubes[0].pose.position
            shown[e.id] = np.array([p.x, p.y, p.z])
    return shown


def rrd_at(path: Path, entity: str, timeline: str, t: float) -> np.ndarray | None:
    """The ``Boxes3D`` centres (N, 3) entity ``entity`` shows at ``t`` on ``timeline`` (None:
    never logged by then, or cleared)."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(path).store().stream():
        if str(chunk.entity_path) != entity:
            continue
        b = chunk.to_record_batch().to_pydict()
        assert timeline in b, f"{entity} is not on the {timeline} timeline"
        for k, when in enumerate(b[timeline]):
            when = when.total_seconds() if hasattr(when, "total_seconds") else when
            rows.append((when, b["rerun.controls.RowId"][k],
                         b.get("Boxes3D:centers", [None] * (k + 1))[k],
                         "Clear:is_recursive" in b))
    assert rows, f"{entity} is not in {path}"
    now = [r for r in sorted(rows, key=lambda r: (r[0], r[1])) if r[0] <= t]
    if not now or now[-1][3]:
        return None
    return np.asarray(now[-1][2], dtype=float)


def box_centres(boxes, stop: int) -> np.ndarray:
    return np.array([b.T_world_box[:3, 3] for b in boxes if b.stop == stop])


def _two_stop_ceiling() -> ActivityInstances:
    """Four tiles from two stops, the base going 0, 0, 1 and back to 0; each stop has its
    own station (a rail), the frame is fixed."""
    stops = [np.eye(4), se3.trans(0.0, 0.314, 0.0)]
    size = (0.302, 0.302, 0.014)
    rails = [Box(f"stack{s}_station0_rail_a", stops[s] @ se3.trans(0.25, -0.5, 0.4),
                 (0.02, 0.3, 0.02), "tile_stack", s) for s in (0, 1)]
    frame = Box("runner_0", se3.trans(0.6, 0.0, 0.8), (1.0, 0.036, 0.003), "frame_runner")
    insts = [TaskInstance(k, 1, k + 1, 1, stops[s] @ se3.trans(0.25, -0.5, 0.42),
                          se3.trans(0.6, 0.314 * k, 0.8), stops[s], size,
                          f"tile_stack:stack{s}:level=0")
             for k, s in enumerate((0, 0, 1, 0))]
    return ActivityInstances("tile", insts, [frame, *rails], base_poses=np.stack(stops))


def test_a_station_is_in_the_instances_views_only_while_its_stop_is_current(tmp_path):
    from stages.instances.io import NS_PER_INSTANCE, TOPIC_STATIC, log_rerun, write_instances_mcap

    acts = _two_stop_ceiling()
    mcap, rrd = tmp_path / "c.mcap", tmp_path / "c.rrd"
    write_instances_mcap(mcap, acts, {}, None)
    log_rerun(rrd, "c", acts)
    rail0, rail1 = (f"stack{s}_station0_rail_a" for s in (0, 1))
    c0, c1 = box_centres(acts.static_boxes, 0), box_centres(acts.static_boxes, 1)
    for index, here, away, c in ((0, rail0, rail1, c0), (1, rail0, rail1, c0),
                                 (2, rail1, rail0, c1), (3, rail0, rail1, c0)):
        shown = mcap_scene_at(mcap, TOPIC_STATIC, index * NS_PER_INSTANCE)
        assert "runner_0" in shown  # the frame stays
        assert here in shown and away not in shown, (index, sorted(shown))
        np.testing.assert_allclose(shown[here], c[0], atol=1e-12)
        stop = 1 if here == rail1 else 0
        np.testing.assert_allclose(
            rrd_at(rrd, f"/world/instances/stations/stop{stop}", "instance", index), c,
            atol=1e-6)
        assert rrd_at(rrd, f"/world/instances/stations/stop{1 - stop}", "instance",
                      index) is None, index


def test_the_objects_on_a_station_are_in_the_instances_views_only_at_its_stop(tmp_path):
    """/scene/sources (MCAP) and world/instances/sources (.rrd) show, at each instance, the
    objects still waiting at the current stop's station: the base goes 0, 0, 1, 0, so the
    stop-0 tile 3 is not drawn while the base is at stop 1 (it was, on every stop's station,
    before)."""
    from stages.common.scene import waiting_at_sources
    from stages.instances.io import NS_PER_INSTANCE, TOPIC_SOURCES, log_rerun, write_instances_mcap

    acts = _two_stop_ceiling()
    mcap, rrd = tmp_path / "c.mcap", tmp_path / "c.rrd"
    write_instances_mcap(mcap, acts, {}, None)
    log_rerun(rrd, "c", acts)
    bases = [i.T_world_base for i in acts.instances]
    assert waiting_at_sources(bases, True) == [[1, 3], [3], [], []]
    assert waiting_at_sources(bases, False) == [[1, 2, 3], [2, 3], [3], []]
    for index, waiting in enumerate(([1, 3], [3], [], [])):
        shown = mcap_scene_at(mcap, TOPIC_SOURCES, index * NS_PER_INSTANCE)
        assert sorted(shown) == [f"source_{j}" for j in waiting], (index, sorted(shown))
        got = rrd_at(rrd, "/world/instances/sources", "instance", index)
        want = np.array([acts.instances[j].T_world_O1[:3, 3] for j in waiting]).reshape(-1, 3)
        np.testing.assert_allclose(np.asarray(got).reshape(-1, 3), want, atol=1e-6)


def test_without_a_carried_station_every_source_is_drawn_at_the_start(tmp_path):
    from stages.instances.io import TOPIC_SOURCES, write_instances_mcap

    acts = _two_stop_ceiling()
    fixed = ActivityInstances("tile", acts.instances, [b for b in acts.static_boxes
                                                       if b.stop < 0],
                              base_poses=acts.base_poses)
    write_instances_mcap(tmp_path / "f.mcap", fixed, {}, None)
    assert sorted(mcap_scene_at(tmp_path / "f.mcap", TOPIC_SOURCES, 0)) == [
        f"source_{j}" for j in range(4)]


def test_the_carried_scene_follows_the_base_and_keeps_a_single_stop_as_it_was():
    acts = _two_stop_ceiling()
    moments = [(i.index, i.T_world_base) for i in acts.instances]
    cs = carried_scene(acts.static_boxes, acts.base_poses, moments)
    assert [b.id for b in cs.fixed] == ["runner_0"]
    assert cs.changes == ((0, -1, 0), (2, 0, 1), (3, 1, 0))
    # a view that stays at stop 0 (e.g. a plan whose stop-1 tile failed before moving):
    # that stop's station with the frame, the other left out, no change on the timeline
    once = carried_scene(acts.static_boxes, acts.base_poses, moments[:2] + moments[3:])
    assert [b.id for b in once.fixed] == ["runner_0", "stack0_station0_rail_a"]
    assert once.changes == ()
    # moments at the same time: the last holds (the simulator mounts before it steps)
    late = carried_scene(acts.static_boxes, acts.base_poses,
                         [(0.0, acts.base_poses[0]), (0.0, acts.base_poses[1]),
                          (5.0, acts.base_poses[0])])
    assert late.changes == ((0.0, -1, 1), (5.0, 1, 0))
    # boxes fixed in the world only: everything as before, whatever the base does
    fixed = [b for b in acts.static_boxes if b.stop < 0]
    assert carried_scene(fixed, acts.base_poses, moments).fixed == tuple(fixed)


@pytest.mark.parametrize("stop", [0, 1])
def test_stop_index_is_the_planners_and_the_simulators_test(stop):
    from stages.common.scene import SAME_BASE_TOL, same_base, stop_index

    acts = _two_stop_ceiling()
    T = acts.base_poses[stop].copy()
    assert stop_index(acts.base_poses, T) == stop
    T[0, 3] += 10 * SAME_BASE_TOL
    assert stop_index(acts.base_poses, T) == -1 and not same_base(T, acts.base_poses[stop])


def test_a_station_is_in_the_simulate_views_only_while_the_base_is_at_its_stop(tmp_path):
    """The simulate writers on a hand-made two-placement run (one per stop; the traces are
    the writer's input, no physics here: the end-to-end test runs PyBullet)."""
    from stages.simulate import io, metrics
    from stages.simulate.activity import ActivityRun
    from stages.simulate.model import ExecutionTrace

    acts = _two_stop_ceiling()
    size = acts.instances[0].object_size_m

    def trace(t0: float, oid: str) -> ExecutionTrace:
        t = t0 + np.linspace(0.0, 1.0, 5)
        return ExecutionTrace(t, np.zeros((5, 9)), np.zeros((5, 9)), (oid,),
                              np.repeat(np.eye(4)[None, None], 5, axis=0), np.eye(4), np.eye(4),
                              (), (), float("nan"), float("nan"), t[-1], 0.0, 0.0, 0.0, 5)

    run = ActivityRun(
        kind="tile", results=[metrics.not_attempted(k, "tile", "hand-made", 0.0) for k in (0, 2)],
        traces={0: [trace(0.0, "tile_000")], 2: [trace(2.0, "tile_002")]},
        object_ids={0: "tile_000", 2: "tile_002"}, object_sizes={"tile_000": size,
                                                                 "tile_002": size},
        goals={}, static_boxes=tuple(acts.static_boxes),
        base_poses={0: acts.base_poses[0], 2: acts.base_poses[1]},
        stop_poses=tuple(acts.base_poses))
    mcap, rrd = tmp_path / "s.mcap", tmp_path / "s.rrd"
    io.write_simulate_mcap(mcap, run, "sclerp_sew", {}, {}, acts.base_poses[0])
    io.log_rerun(rrd, "s", "sclerp_sew", run, acts.base_poses[0])
    rail0, rail1 = (f"stack{s}_station0_rail_a" for s in (0, 1))
    for t, stop in ((0.5, 0), (2.5, 1)):
        shown = mcap_scene_at(mcap, io.TOPIC_STATIC, int(t * 1e9))
        here, away = (rail0, rail1) if stop == 0 else (rail1, rail0)
        assert "runner_0" in shown and here in shown and away not in shown, (t, sorted(shown))
        np.testing.assert_allclose(
            rrd_at(rrd, f"/sclerp_sew/sim/stations/stop{stop}", "sim_time", t),
            box_centres(acts.static_boxes, stop), atol=1e-6)
        assert rrd_at(rrd, f"/sclerp_sew/sim/stations/stop{1 - stop}", "sim_time", t) is None
