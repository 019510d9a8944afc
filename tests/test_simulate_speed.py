"""Speed measures of the simulate stage that must not change results (machine-independent)."""

from __future__ import annotations

import dataclasses

import numpy as np

from stages.common import se3
from stages.common.robot import load_panda
from stages.simulate.execute import _poses_from_pq, _tcp_held, execute
from stages.simulate.model import ObjectSpec, WorldSpec
from stages.simulate.params import Params
from stages.simulate.world import SimWorld, pq_from_pose

BRICK_M = (0.1016, 0.0508, 0.0508)


def test_batched_grasp_record_matches_per_sample_poses():
    rng = np.random.default_rng(3)
    rows, expected = [], []
    for i in range(5):
        T_world_tcp = se3.make_T(se3.exp_so3(rng.normal(size=3)), rng.normal(size=3))
        T_world_obj = se3.make_T(se3.exp_so3(rng.normal(size=3)), rng.normal(size=3))
        if i == 2:
            rows.append(None)
            expected.append(np.full((4, 4), np.nan))
            continue
        rows.append([v for T in (T_world_tcp, T_world_obj) for part in pq_from_pose(T)
                     for v in part])
        expected.append(se3.inv(T_world_tcp) @ T_world_obj)
    np.testing.assert_allclose(_tcp_held(rows), np.stack(expected), atol=1e-12)
    assert _tcp_held([]).shape == (0, 4, 4)
    assert _poses_from_pq(np.zeros((0, 7))).shape == (0, 4, 4)


def _resting_brick_path(params: Params) -> np.ndarray:
    """World z-poses of a brick resting far from the arm while the arm moves for 2 s."""
    panda = load_panda()
    brick = ObjectSpec("b", "brick", BRICK_M, se3.trans(0.0, 0.7, 0.0254), 0.5, 0.7)
    with SimWorld(WorldSpec((), (brick,), np.eye(4), panda.q_neutral), params) as w:
        tr = execute(w, np.array([0.0, 2.0]), np.stack([panda.q_neutral,
                                                        panda.q_neutral + 0.2]), [])
        return tr.T_world_objs[:, 0, :3, 3]


def test_objects_at_rest_sleep_during_a_motion():
    p = dataclasses.replace(Params(), sleep_after_settle=False)
    awake = _resting_brick_path(dataclasses.replace(p, sleep_check_s=0.0))
    asleep = _resting_brick_path(p)
    late = asleep[len(asleep) // 2:]
    # put to sleep after two checks at rest: from then on it does not move at all ...
    assert np.all(late == late[0])
    # ... while awake it keeps being integrated (resting-contact jitter), and sleeping does
    # not change where it rests
    assert np.any(awake[len(awake) // 2:] != awake[-1])
    np.testing.assert_allclose(asleep[-1], awake[-1], atol=1e-5)
