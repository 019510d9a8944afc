"""Frame conventions, units and the Unreal rotator convention."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stages.common import se3
from stages.ingest.frames import (
    FRAME_CONVENTIONS,
    axis_map_matrix,
    convert_positions,
    convert_quat_wxyz,
    quat_wxyz_to_unreal_rotator,
    unreal_rotator_to_quat_wxyz,
)

unit_quats = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.asarray(v) / np.linalg.norm(v))


@pytest.mark.parametrize("name", sorted(FRAME_CONVENTIONS))
def test_axis_maps_are_signed_permutations(name: str) -> None:
    C = axis_map_matrix(name)
    np.testing.assert_array_equal(C @ C.T, np.eye(3))
    handed = -1.0 if name in ("unity", "lh_y_up", "unreal", "lh_z_up") else 1.0
    assert np.linalg.det(C) == pytest.approx(handed)


def test_up_axis_becomes_z() -> None:
    up = {"unity": [0, 1, 0], "rh_y_up": [0, 1, 0], "unreal": [0, 0, 1], "rh_z_up": [0, 0, 1]}
    for name, v in up.items():
        np.testing.assert_array_equal(axis_map_matrix(name) @ np.array(v, float), [0, 0, 1])


@pytest.mark.parametrize("bad", ["x,y", "x,x,z", "a,b,c", "zup"])
def test_bad_axis_map(bad: str) -> None:
    with pytest.raises(ValueError, match="unknown frame convention"):
        axis_map_matrix(bad)


@settings(max_examples=60, deadline=None)
@given(q=unit_quats, name=st.sampled_from(sorted(FRAME_CONVENTIONS)))
def test_quaternion_map_equals_matrix_conjugation(q: np.ndarray, name: str) -> None:
    """q_c = (w, det(C) C v) must be the quaternion of C R C^T (a proper rotation)."""
    C = axis_map_matrix(name)
    R = se3.R_from_quat_wxyz(q)
    qc = convert_quat_wxyz(q[None, :] * 0.997, C)[0]   # any norm: it is preserved
    assert np.linalg.norm(qc) == pytest.approx(0.997)
    np.testing.assert_allclose(se3.R_from_quat_wxyz(qc), C @ R @ C.T, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(p=st.floats(-89.0, 89.0), y=st.floats(-179.0, 179.0), r=st.floats(-179.0, 179.0))
def test_unreal_rotator_is_rz_ry_rx_and_round_trips(p: float, y: float, r: float) -> None:
    q = unreal_rotator_to_quat_wxyz(np.array([p]), np.array([y]), np.array([r]))[0]
    expected = (se3.rot_z(np.radians(y)) @ se3.rot_y(-np.radians(p))
                @ se3.rot_x(-np.radians(r)))[:3, :3]
    np.testing.assert_allclose(se3.R_from_quat_wxyz(q), expected, atol=1e-12)
    back = [a[0] for a in quat_wxyz_to_unreal_rotator(q[None, :])]
    np.testing.assert_allclose(back, [p, y, r], atol=1e-7)


def test_positions_units() -> None:
    np.testing.assert_allclose(
        convert_positions(np.array([[10.0, 20.0, 30.0]]), axis_map_matrix("unity"), 0.001),
        [[0.01, 0.03, 0.02]])
