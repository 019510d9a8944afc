"""Guiding-pose transfer: identity instance, rigid invariance, a brick 1 m away."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import se3
from stages.segment.core import segment_demonstration
from stages.segment.params import Params
from stages.segment.synthetic import screw_chain
from stages.segment.transfer import transfer


def _brick_demo() -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Pick from a pile, lift, carry, lower onto the wall: O1 = first pose, O2 = last."""
    c = screw_chain(21, 4, kinds=("translation", "general", "rotation", "translation"))
    T = c.T_world_obj
    return c.t_s, T, {"O1": T[0], "O2": T[-1]}


T_S, T_DEMO, OBJS = _brick_demo()


@pytest.fixture(scope="module")
def seg():
    """The demo's segmentation; a fixture, not a module constant: at import time it ran the
    segment kernels in every xdist worker's collection (a fresh clone compiled them there,
    once per worker, ~20 s of CPU each)."""
    return segment_demonstration("demo", "brick", T_S, T_DEMO, OBJS, Params())


def test_transfer_to_own_instance_reproduces_the_sparse_poses(seg) -> None:
    T_world_G, ids = transfer(seg.groups, OBJS)
    idx = np.concatenate([g.sample_index for g in seg.groups])
    np.testing.assert_allclose(T_world_G, T_DEMO[idx], atol=1e-12)
    assert ids == tuple(g.object_id for g in seg.groups for _ in range(len(g.sample_index)))
    assert set(idx).issubset(set(seg.sparse_index.tolist()))


def test_groups_pair_with_objects_by_id_not_position(seg) -> None:
    shuffled = {"O2": OBJS["O2"] @ se3.trans(0.5, 0, 0), "O1": OBJS["O1"]}
    T_world_G, ids = transfer(seg.groups, shuffled)
    k = ids.index("O2")
    np.testing.assert_allclose(T_world_G[k], shuffled["O2"] @ seg.groups[1].T_obj_G[0])


@st.composite
def rigid(draw: st.DrawFn) -> np.ndarray:
    v = draw(st.lists(st.floats(-2, 2), min_size=3, max_size=3))
    w = draw(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
    return se3.exp6(np.r_[v, w])


@settings(max_examples=15, deadline=None)
@given(rigid())
def test_rigid_motion_of_demo_and_instance_moves_the_result_only(seg,
                                                                 X: np.ndarray) -> None:
    moved = segment_demonstration("demo", "brick", T_S, X @ T_DEMO,
                                  {j: X @ T for j, T in OBJS.items()}, Params())
    # same segments, same groups, same relative poses
    np.testing.assert_array_equal(moved.boundaries, seg.boundaries)
    for a, b in zip(moved.groups, seg.groups, strict=True):
        assert a.object_id == b.object_id
        np.testing.assert_array_equal(a.sample_index, b.sample_index)
        np.testing.assert_allclose(a.T_obj_G, b.T_obj_G, atol=1e-9)
    for a, b in zip(moved.segments, seg.segments, strict=True):
        assert a.kind == b.kind and np.isclose(a.theta, b.theta)
        np.testing.assert_allclose(a.w, X[:3, :3] @ b.w, atol=1e-9)
    # and the transfer to a moved instance is the moved transfer
    T1, _ = transfer(moved.groups, {j: X @ T for j, T in OBJS.items()})
    T0, _ = transfer(seg.groups, OBJS)
    np.testing.assert_allclose(T1, X @ T0, atol=1e-9)


def test_brick_one_metre_away_keeps_its_approach_direction(seg) -> None:
    # the wall brick moves 1 m along y and turns 30 degrees; the pile stays
    O2_new = se3.trans(0.0, 1.0, 0.0) @ OBJS["O2"] @ se3.rot_z(np.radians(30))
    T_world_G, ids = transfer(seg.groups, {"O1": OBJS["O1"], "O2": O2_new})
    g2 = [k for k, j in enumerate(ids) if j == "O2"]
    assert len(g2) >= 2
    # the approach: the last leg onto the brick, seen from the brick, is the demo's
    approach_demo = seg.groups[-1].T_obj_G[-1, :3, 3] - seg.groups[-1].T_obj_G[-2, :3, 3]
    rel = se3.inv(O2_new) @ T_world_G[g2]
    approach_new = rel[-1, :3, 3] - rel[-2, :3, 3]
    np.testing.assert_allclose(approach_new, approach_demo, atol=1e-12)
    np.testing.assert_allclose(T_world_G[g2[-1]], O2_new, atol=1e-12)  # ends on the brick
    # in the world the approach direction turned with the brick
    world_dir = T_world_G[g2[-1], :3, 3] - T_world_G[g2[-2], :3, 3]
    np.testing.assert_allclose(world_dir, O2_new[:3, :3] @ approach_demo, atol=1e-12)
