"""The PyBullet world and the trajectory tracker: frames, validation, tracking, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import se3
from stages.common.robot import load_panda
from stages.simulate.execute import check_trajectory, execute
from stages.simulate.model import ObjectSpec, WorldSpec
from stages.simulate.params import Params
from stages.simulate.world import SimWorld, boxes_overlap, deferred_objects

T_BASE = se3.trans(0.3, -0.2, 0.1) @ se3.rot_z(0.7)


def test_boxes_overlap_separating_axes():
    a = np.eye(4)
    assert boxes_overlap(a, (0.1, 0.05, 0.05), se3.trans(0.09, 0, 0), (0.1, 0.05, 0.05))
    assert not boxes_overlap(a, (0.1, 0.05, 0.05), se3.trans(0.11, 0, 0), (0.1, 0.05, 0.05))
    # rotated 45 deg: the corner reaches 0.05 * sqrt(2) / 2 + ... along x
    b = se3.trans(0.085, 0, 0) @ se3.rot_z(np.pi / 4)
    assert boxes_overlap(a, (0.1, 0.1, 0.1), b, (0.1, 0.1, 0.1))
    assert not boxes_overlap(a, (0.1, 0.1, 0.1), se3.trans(0.125, 0, 0) @ se3.rot_z(np.pi / 4),
                             (0.1, 0.1, 0.1))
    # touching faces are not an overlap once shrunk by the margin
    assert not boxes_overlap(a, (0.1, 0.1, 0.1), se3.trans(0.1, 0, 0), (0.1, 0.1, 0.1), 1e-4)


def test_same_pile_slot_objects_are_deferred():
    mk = lambda i, T: ObjectSpec(f"b{i}", "brick", (0.1016, 0.0508, 0.0508), T, 0.5, 0.7)  # noqa: E731
    objs = [mk(0, se3.trans(0.4, 0, 0.0254)), mk(1, se3.trans(0.4, 0, 0.0254)),
            mk(2, se3.trans(0.4, 0, 0.0762)), mk(3, se3.trans(0.4, 0.01, 0.0254))]
    assert deferred_objects(objs) == ("b1", "b3")


def test_pybullet_tool_pose_matches_pinocchio_with_a_moved_base():
    panda = load_panda()
    rng = np.random.default_rng(3)
    q = panda.q_neutral + rng.uniform(-0.4, 0.4, 7)
    spec = WorldSpec((), (), T_BASE, q)
    with SimWorld(spec, Params()) as w:
        T_world_tcp = w.T_world_tcp()
        np.testing.assert_allclose(T_world_tcp, T_BASE @ panda.fk(q), atol=1e-6)
        q2 = panda.q_neutral - 0.2
        w.reset_arm(q2, 0.02)
        np.testing.assert_allclose(w.T_world_tcp(), T_BASE @ panda.fk(q2), atol=1e-6)
        np.testing.assert_allclose(w.joint_positions(), np.r_[q2, 0.02, 0.02], atol=1e-9)


def test_pad_extension_stays_rigidly_on_the_tool():
    panda = load_panda()
    spec = WorldSpec((), (), np.eye(4), panda.q_neutral)
    with SimWorld(spec, Params(), with_pad_extension=True, pad_extension_m=0.05) as w:
        t = np.array([0.0, 1.0])
        q = np.stack([panda.q_neutral, panda.q_neutral + 0.3])
        execute(w, t, q, [])
        T_tcp_pad = se3.inv(w.T_world_tcp()) @ w.T_world_obj("pad_extension")
        np.testing.assert_allclose(T_tcp_pad[:3, 3], [0.0, 0.0, 0.025], atol=5e-4)
        assert se3.angle_distance(T_tcp_pad, np.eye(4)) < 1e-2


@pytest.mark.parametrize("bad, match", [
    (dict(t_s=np.array([0.0, 0.0]), q=np.zeros((2, 7))), "increase"),
    (dict(t_s=np.array([0.0, 1.0]), q=np.zeros((2, 6))), "shape"),
    (dict(t_s=np.array([0.0, 1.0]), q=np.full((2, 7), np.nan)), "finite"),
    (dict(t_s=np.array([0.0, 1.0]), q=np.zeros((2, 7)), gripper=[(0.5, "grab")]), "action"),
    (dict(t_s=np.array([0.0, 1.0]), q=np.zeros((2, 7)), gripper=[(2.0, "open")]), "outside"),
])
def test_malformed_trajectories_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        check_trajectory(bad["t_s"], bad["q"], None, bad.get("gripper", []))


def _track(params: Params):
    panda = load_panda()
    t = np.linspace(0.0, 2.0, 101)
    s = 10 * (t / 2) ** 3 - 15 * (t / 2) ** 4 + 6 * (t / 2) ** 5
    q = panda.q_neutral + np.outer(s, [0.5, 0.3, -0.4, 0.4, 0.6, -0.3, 0.8])
    with SimWorld(WorldSpec((), (), np.eye(4), q[0]), params) as w:
        return q, execute(w, t, q, [], hold_until_s=2.5)


def test_position_control_tracks_the_trajectory_and_is_deterministic():
    q, tr = _track(Params())
    # tool error along the motion stays at the millimetre level, at rest it vanishes
    panda = load_panda()
    err = [np.linalg.norm(panda.fk(a[:7])[:3, 3] - panda.fk(b)[:3, 3])
           for a, b in zip(tr.q, tr.q_target, strict=True)]
    assert max(err) < 0.005
    np.testing.assert_allclose(tr.q[-1, :7], q[-1], atol=1e-3)
    assert tr.t_end_s == pytest.approx(2.5, abs=1e-9)
    _, tr2 = _track(Params())
    assert np.array_equal(tr.q, tr2.q)


def test_resting_objects_sleep_and_wake_when_hit():
    panda = load_panda()
    size = (0.1016, 0.0508, 0.0508)
    base = ObjectSpec("base", "brick", size, se3.trans(0.6, 0.0, 0.0254), 0.5, 0.7)
    # a second brick on the ground 2 cm beside the first's end, sliding into it at 0.8 m/s
    hit = ObjectSpec("hit", "brick", size, se3.trans(0.6 - 0.1016 - 0.02, 0.0, 0.0254), 0.5, 0.7)
    spec = WorldSpec((), (base, hit), np.eye(4), panda.q_neutral, deferred=("hit",))
    with SimWorld(spec, Params()) as w:
        for _ in range(60):
            w.step()
        assert w.sleep_resting() == 1
        T0 = w.T_world_obj("base")
        w.spawn("hit")
        w.pb.resetBaseVelocity(w.bodies["hit"], [0.8, 0.0, 0.0], [0.0, 0.0, 0.0],
                               physicsClientId=w.cid)
        for _ in range(240):
            w.step()
        # the sleeping brick was woken by the impact and pushed along (a sleeping body that
        # stayed asleep would act as a fixed one)
        assert w.T_world_obj("base")[0, 3] - T0[0, 3] > 1e-3



@pytest.mark.parametrize("factor", [None, 0.02])
def test_a_contact_point_does_not_outlive_the_breaking_distance(factor):
    # A released brick once followed an opening finger for ~8 mm: the pads' grasp contacts
    # outlived the release in Bullet's manifold (its default factor 0.02) with their stale
    # normals. The distance is the factor times the shape's bounding-sphere radius (the
    # smaller of the pair's): a brick on the ground, 0.062 m; lifted 0.5 mm its contacts
    # are gone with the default factor (0.19 mm), kept with Bullet's (1.2 mm).
    params = Params() if factor is None else Params(contact_breaking_threshold=factor)
    size = (0.1016, 0.0508, 0.0508)
    brick = ObjectSpec("b0", "brick", size, se3.trans(0.5, 0.0, 0.0254), 0.5, 0.7)
    spec = WorldSpec((), (brick,), np.eye(4), load_panda().q_neutral)
    breaking_m = params.contact_breaking_threshold * 0.5 * float(np.linalg.norm(size))
    lift_m, steps = 0.0005, 10
    with SimWorld(spec, params) as w:
        pb, c, body, ground = w.pb, w.cid, w.bodies["b0"], w.bodies["ground"]
        for _ in range(20):
            w.step()
        assert pb.getContactPoints(body, ground, physicsClientId=c)  # resting: kept
        pb.setGravity(0.0, 0.0, 0.0, physicsClientId=c)
        for _ in range(steps):  # lifted at a constant speed, no gravity
            pb.resetBaseVelocity(body, [0.0, 0.0, lift_m / (steps * params.dt_s)], [0, 0, 0],
                                 physicsClientId=c)
            w.step()
        pts = pb.getContactPoints(body, ground, physicsClientId=c)
        assert bool(pts) == (lift_m < breaking_m), (breaking_m, [p[8] for p in pts])
