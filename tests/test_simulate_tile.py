"""Tile insertion with collision monitoring (vacuum pad as a breakable constraint)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_simulate_support import TILE_SIZE_M, tile_lift

from stages.common import ceiling, se3
from stages.common.activity import TaskInstance
from stages.simulate import metrics
from stages.simulate.activity import PlannedMotion, simulate_activity
from stages.simulate.params import Params

SPEC = ceiling.CeilingFrameSpec()
T_WORLD_FRAME = se3.trans(0.45, 0.0, 0.75)
BOXES = ceiling.frame_boxes(SPEC, 1, 1, T_WORLD_FRAME)
SEAT = ceiling.seat_poses(SPEC, 1, 1, T_WORLD_FRAME, TILE_SIZE_M)[0]


def _run(start: np.ndarray, end: np.ndarray, release: bool, params: Params):
    t, q, g = tile_lift(np.eye(4), start, end)
    if release:
        g = g + [(float(t[-1]) - 0.3, "open")]
    inst = TaskInstance(0, 1, 1, 1, start, SEAT, np.eye(4), TILE_SIZE_M, "test")
    return simulate_activity("tile", [inst], BOXES, {0: PlannedMotion(0, t, q, None, tuple(g))},
                             {}, params)


@pytest.fixture(scope="module")
def pushed_up():
    # flat tile 8 cm below its seat, pushed straight up: the opening (0.278 m) is smaller
    # than the tile (0.302 m), so its edges must hit the flanges from below
    return _run(SEAT @ se3.trans(0, 0, -0.08), SEAT, release=False, params=Params())


def test_flat_tile_pushed_into_smaller_opening_collides_and_fails(pushed_up):
    r = pushed_up.results[0]
    assert SPEC.opening_m < TILE_SIZE_M[0]
    assert r.status == "failure"
    assert r.metrics["collided"] is True
    hits = [c for c in r.metrics["frame_contacts"] if c["collision"]]
    assert hits, "no tile-frame collision recorded"
    assert all(c["role_b"] in ("frame_runner", "frame_tee") for c in hits)
    first = min(hits, key=lambda c: c["t_start_s"])
    assert first["max_force_n"] >= Params().contact_force_threshold_n or \
        first["max_depth_m"] > Params().contact_depth_threshold_m
    # the contact is at the flanges' bottom plane, where the tile's top meets them
    z_flange_bottom = T_WORLD_FRAME[2, 3]
    assert first["point_world"][2] == pytest.approx(z_flange_bottom, abs=0.004)
    assert r.t_event_s == pytest.approx(first["t_start_s"])
    assert "collision" in r.reason
    assert not r.metrics["supported"]
    # the plan never released the tile: it is let go at the end of its trajectory
    last = r.metrics["grip_events"][-1]
    assert last[1] == "vacuum_off" and "ended with the gripper closed" in last[2]


def test_contact_threshold_is_a_parameter(pushed_up):
    r0 = pushed_up.results[0]
    trace, hold = pushed_up.traces[0]
    lax = dataclasses.replace(Params(), contact_force_threshold_n=1e9,
                              contact_depth_threshold_m=1.0)
    T_settled = trace.T_world_objs[-1, 0]
    T_after = hold.T_world_objs[-1, 0]
    r1 = metrics.tile_result(0, r0.object_id, SEAT, T_settled, T_after, trace, hold, lax,
                             r0.t_start_s)
    assert r0.metrics["n_collisions"] > 0
    assert r1.metrics["n_collisions"] == 0
    assert len(r1.metrics["frame_contacts"]) == len(r0.metrics["frame_contacts"])


def test_tile_lowered_onto_the_flanges_is_seated_and_supported():
    run = _run(SEAT @ se3.trans(0, 0, 0.012), SEAT @ se3.trans(0, 0, 0.001), release=True,
               params=Params())
    r = run.results[0]
    assert r.status == "success", r.reason
    assert r.metrics["supported"] is True
    assert r.metrics["pos_err_m"] < 0.002
    assert r.metrics["level_err_rad"] < np.radians(0.5)
    seating = [c for c in r.metrics["frame_contacts"] if c["seating"]]
    assert seating and not any(c["collision"] for c in r.metrics["frame_contacts"])
    actions = [g[1] for g in r.metrics["grip_events"]]
    assert actions == ["vacuum_on", "vacuum_off"]
    # held by the pad for the 2 s support check: the last trace is the hold
    main, hold = run.traces[0]
    assert hold.t_end_s - main.t_end_s == pytest.approx(Params().tile_support_hold_s, abs=0.01)
    assert r.t_end_s == pytest.approx(hold.t_end_s)
