"""Grasps: the brick from above across its breadth; the tile by a pad near its trailing edge."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import grasp, se3

BRICK = (0.1016, 0.0508, 0.0508)
TILE = (0.302, 0.302, 0.014)
OPENING_M = 0.278  # CeilingFrameSpec: pitch 0.310 - face 0.032


def test_brick_grasp_points_down_with_fingers_across_the_breadth():
    T = grasp.T_obj_tcp("brick", BRICK)
    se3.check_pose(T)
    # TCP on the brick's vertical axis, just above its centre (clears the pile's neighbours)
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, grasp.BRICK_GRASP_HEIGHT_M])
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-15)  # tool z = -object z
    assert abs(T[:3, 1] @ [0, 1, 0]) == pytest.approx(1.0)  # fingers close along object y
    # the fingers' closing span is the 0.0508 m breadth
    assert np.abs(T[:3, 1]) @ np.asarray(BRICK) == pytest.approx(0.0508)


@pytest.mark.parametrize("edge", ["+x", "-x", "+y", "-y"])
def test_tile_pad_is_on_the_bottom_face_near_the_trailing_edge_inside_the_opening(edge):
    T = grasp.T_obj_tcp("tile", TILE, trailing_edge=edge)
    se3.check_pose(T)
    axis, sign = grasp.TILE_EDGES[edge]
    e = np.zeros(3)
    e[axis] = sign
    # the rod (tool z) leans the pad tilt from the tile normal, the TCP towards the edge
    assert np.degrees(np.arccos(T[2, 2])) == pytest.approx(np.degrees(grasp.TILE_PAD_TILT_RAD))
    assert T[:3, 2] @ e == pytest.approx(-np.sin(grasp.TILE_PAD_TILT_RAD))
    # the hand's wide axis (tool y) runs along the trailing edge
    assert abs(T[:3, 1] @ e) < 1e-12 and abs(T[2, 1]) < 1e-12
    pad = T[:3, 3] + grasp.TILE_PAD_EXTENSION_M * T[:3, 2]
    assert pad[2] == pytest.approx(-TILE[2] / 2)  # pad on the bottom face
    dist_to_edge = TILE[axis] / 2 - sign * pad[axis]
    assert dist_to_edge == pytest.approx(grasp.TILE_PAD_EDGE_INSET_M)
    # a seated tile overlaps each flange by (0.302 - 0.278)/2; the pad stays over the opening
    assert dist_to_edge > (TILE[axis] - OPENING_M) / 2 + 0.02
    # the pad face frame seen from the TCP agrees with T_obj_tcp
    T_pad = T @ grasp.T_tcp_pad(edge)
    np.testing.assert_allclose(T_pad, grasp.tile_pad_face(TILE, trailing_edge=edge), atol=1e-12)


def test_trailing_edge_is_the_lowest_edge_at_the_steepest_tilt():
    tilt_about_x = np.stack([np.eye(4), se3.rot_x(np.radians(70)), np.eye(4)])
    assert grasp.trailing_edge_of(tilt_about_x, TILE) == "-y"
    tilt_about_y = np.stack([se3.rot_y(np.radians(-65)), np.eye(4)])
    assert grasp.trailing_edge_of(tilt_about_y, TILE) == "-x"
    assert grasp.trailing_edge_of(se3.rot_y(np.radians(65))[None], TILE) == "+x"


def test_bad_grasp_arguments_raise():
    with pytest.raises(ValueError, match="kind"):
        grasp.T_obj_tcp("plank", BRICK)
    with pytest.raises(ValueError, match="trailing_edge"):
        grasp.T_obj_tcp("tile", TILE, trailing_edge="top")
    with pytest.raises(ValueError, match="object_size_m"):
        grasp.T_obj_tcp("brick", (0.1, np.nan, 0.05))
    with pytest.raises(ValueError, match="inset"):
        grasp.T_obj_tcp("tile", TILE, pad_edge_inset_m=0.2)
