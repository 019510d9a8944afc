"""Pure placement metrics (no physics): pose errors, slip, displacement, judging rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import se3
from stages.simulate import metrics
from stages.simulate.model import ContactEpisode, ExecutionTrace, PlacementResult
from stages.simulate.params import Params


def _trace(T_objs: np.ndarray, t_s: np.ndarray, contacts=(), held=None, ref=None,
           t_release=float("nan")) -> ExecutionTrace:
    K = len(t_s)
    return ExecutionTrace(
        t_s=t_s, q=np.zeros((K, 9)), q_target=np.zeros((K, 7)), object_ids=("tile_000",),
        T_world_objs=T_objs.reshape(K, 1, 4, 4),
        T_tcp_held=held if held is not None else np.full((K, 4, 4), np.nan),
        T_tcp_ref=ref if ref is not None else np.full((4, 4), np.nan),
        contacts=tuple(contacts), grip_events=(), t_release_s=t_release, t_grip_ref_s=0.0,
        t_end_s=float(t_s[-1]), reset_jump_rad=0.0, wall_time_s=0.0, cpu_time_s=0.0, n_steps=K)


def test_pose_errors_split_yaw_roll_pitch():
    T = se3.trans(0.0, 0.006, 0.0) @ se3.rot_z(0.05) @ se3.rot_y(0.02) @ se3.rot_x(-0.01)
    e = metrics.pose_errors(T, np.eye(4))
    assert e["pos_err_m"] == pytest.approx(0.006)
    assert e["yaw_err_rad"] == pytest.approx(0.05, abs=1e-9)
    assert e["pitch_rad"] == pytest.approx(0.02, abs=1e-9)
    assert e["roll_rad"] == pytest.approx(-0.01, abs=1e-9)
    assert e["tilt_rad"] == pytest.approx(math.acos(math.cos(0.02) * math.cos(0.01)), abs=1e-9)


def test_brick_yaw_is_symmetric_under_half_turns_only_when_asked():
    T = se3.rot_z(math.pi + 0.01)
    assert metrics.pose_errors(T, np.eye(4), yaw_symmetric=True)["yaw_err_rad"] == \
        pytest.approx(0.01)
    assert metrics.pose_errors(T, np.eye(4))["yaw_err_rad"] == pytest.approx(math.pi - 0.01)


@settings(max_examples=50, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2))
def test_pose_errors_are_frame_invariant(yaw, dx, dy):
    # moving goal and object together by any rigid motion leaves the errors unchanged
    T_goal = se3.trans(0.4, 0.1, 0.02) @ se3.rot_z(0.3)
    T_obj = T_goal @ se3.trans(dx, dy, 0.0) @ se3.rot_z(yaw)
    M = se3.trans(-1.0, 2.0, 0.5) @ se3.rot_z(1.1)
    a = metrics.pose_errors(T_obj, T_goal)
    b = metrics.pose_errors(M @ T_obj, M @ T_goal)
    assert a["pos_err_m"] == pytest.approx(math.hypot(dx, dy), abs=1e-9)
    assert a["yaw_err_rad"] == pytest.approx(abs(metrics.wrap_angle(yaw)), abs=1e-9)
    for k in a:
        assert a[k] == pytest.approx(b[k], abs=1e-9)


def test_grasp_slip_is_the_largest_drift_from_the_reference():
    t = np.array([0.1, 0.2, 0.3, 0.4])
    ref = np.eye(4)
    held = np.stack([np.eye(4), se3.trans(0, 0, 0.001), se3.trans(0, 0, 0.004), np.eye(4)])
    held[3] = np.nan  # released
    tr = _trace(np.stack([np.eye(4)] * 4), t, held=held, ref=ref)
    pos, rot, t_max = metrics.grasp_slip(tr)
    assert (pos, rot, t_max) == (pytest.approx(0.004), pytest.approx(0.0), 0.3)


def _episode(t0: float, force: float, depth: float = 0.0) -> ContactEpisode:
    return ContactEpisode(t0, t0 + 0.1, "tile_000", "base", "runner_j0_flange", "frame_runner",
                          depth, force, (0.0, 0.0, 0.0), t0, 3)


def test_tile_contacts_near_the_seat_are_seating_not_collisions():
    seat = se3.trans(0.5, 0.0, 0.76)
    t = np.linspace(0.0, 3.0, 31)
    # the tile rises from 0.2 m below the seat to the seat by t = 2 s, then stays
    z = np.clip(-0.2 + 0.1 * t, -0.2, 0.0)
    T = np.stack([seat @ se3.trans(0, 0, zi) for zi in z])
    insertion = _episode(1.0, force=5.0)     # tile 0.1 m below the seat: a collision
    seated = _episode(2.5, force=3.0)        # resting on the flange: seating
    light = _episode(1.5, force=0.2)         # below the force threshold: neither
    tr = _trace(T, t, contacts=[insertion, seated, light], t_release=2.2)
    r = metrics.tile_result(0, "tile_000", seat, T[-1], T[-1], tr, None, Params(), 0.0)
    flags = {(c["t_start_s"], c["seating"], c["collision"]) for c in r.metrics["frame_contacts"]}
    assert flags == {(1.0, False, True), (2.5, True, False), (1.5, False, False)}
    assert r.status == "failure" and r.t_event_s == 1.0
    ok = metrics.tile_result(0, "tile_000", seat, T[-1], T[-1],
                             _trace(T, t, contacts=[seated, light], t_release=2.2), None,
                             Params(), 0.0)
    assert ok.status == "success", ok.reason


def test_tile_that_sinks_during_the_hold_is_not_supported():
    seat = se3.trans(0.5, 0.0, 0.76)
    t = np.array([0.0, 1.0])
    T = np.stack([seat, seat])
    tr = _trace(T, t, t_release=0.5)
    r = metrics.tile_result(0, "tile_000", seat, seat, seat @ se3.trans(0, 0, -0.05), tr, None,
                            Params(), 0.0)
    assert r.status == "failure" and not r.metrics["supported"]
    assert "not stably supported" in r.reason


def test_placement_record_round_trips_and_rejects_unknown_status():
    r = metrics.not_attempted(4, "brick", "plan failed", 12.5)
    assert PlacementResult.from_dict(r.to_dict()) == r
    with pytest.raises(ValueError, match="status"):
        PlacementResult(0, "brick", "", "maybe", "", 0.0, 0.0, 0.0)


@pytest.mark.parametrize("fingers_on, head", [(2, "grasp lost"), (1, "grasp missed"),
                                              (0, "grasp missed")])
def test_a_slipped_brick_the_fingers_never_held_is_a_missed_grasp(fingers_on, head):
    # a brick left behind 50 mm below a rising hand: "grasp lost" if both fingers were on it
    # when the grasp closed, else "grasp missed" (with how far it had moved on the pile)
    import dataclasses
    t = np.array([0.1, 0.2, 0.3])
    held = np.stack([np.eye(4), se3.trans(0, 0, -0.02), se3.trans(0, 0, -0.05)])
    tr = dataclasses.replace(_trace(np.stack([np.eye(4)] * 3), t, held=held, ref=np.eye(4)),
                             object_ids=("brick_000",), grip_fingers_on_object=fingers_on)
    source, start = se3.trans(0.4, 0.0, 0.0), se3.trans(0.4, 0.011, 0.0)
    r = metrics.brick_result(0, "brick_000", np.eye(4), np.eye(4), tr, [], np.zeros((0, 4, 4)),
                             np.zeros((0, 4, 4)), Params(), 0.0, T_world_source=source,
                             T_world_start=start)
    assert r.status == "failure" and r.reason.startswith(head), r.reason
    assert r.metrics["grip_fingers_on_brick"] == fingers_on
    assert r.metrics["source_shift_m"] == pytest.approx(0.011)
    assert ("moved 0.0110 m on the pile" in r.reason) == (fingers_on < 2)
