"""stages.common.ceiling: the T-bar frame geometry and the seated tile poses."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common import se3
from stages.common.ceiling import (
    CeilingFrameSpec,
    cell_centres_frame,
    frame_boxes,
    seat_poses,
    tile_fit_problem,
)
from stages.instances import checks

TILE = (0.302, 0.302, 0.014)


def _boxes_arrays(boxes):
    return (np.stack([b.T_world_box for b in boxes]),
            np.asarray([b.size_m for b in boxes], dtype=float))


def test_default_spec_is_the_bundled_frame():
    s = CeilingFrameSpec()
    assert (s.pitch_m, s.face_width_m, s.flange_thickness_m, s.web_height_m,
            s.web_thickness_m) == (0.314, 0.036, 0.003, 0.035, 0.004)
    assert s.opening_m == pytest.approx(0.278)
    assert s.web_clear_m == pytest.approx(0.310)
    assert CeilingFrameSpec.from_dict(s.to_dict()) == s


@pytest.mark.parametrize("kw", [{"pitch_m": 0.0}, {"face_width_m": -0.01},
                                {"face_width_m": 0.4}, {"web_thickness_m": 0.05}])
def test_degenerate_spec_raises(kw):
    with pytest.raises(ValueError):
        CeilingFrameSpec(**kw)


def test_from_dict_rejects_unknown_key_and_lists_valid_ones():
    with pytest.raises(ValueError, match="pitch_m"):
        CeilingFrameSpec.from_dict({"pitch": 0.3})


@pytest.mark.parametrize("n,m", [(1, 1), (1, 2), (2, 2), (3, 2)])
def test_frame_boxes_count_and_no_overlap(n, m):
    boxes = frame_boxes(CeilingFrameSpec(), n, m, np.eye(4))
    assert len(boxes) == 2 * (m + 1) + 2 * (n + 1) * m
    assert len({b.id for b in boxes}) == len(boxes)
    T, S = _boxes_arrays(boxes)
    assert len(checks.find_overlaps(T, S, 1e-9)) == 0
    # flanges' bottom plane at z = 0, webs on top of the flanges
    bottoms = T[:, 2, 3] - S[:, 2] / 2
    assert np.min(bottoms) == pytest.approx(0.0)
    webs = [b for b in boxes if b.id.endswith("_web")]
    assert all(b.T_world_box[2, 3] - b.size_m[2] / 2 == pytest.approx(0.003) for b in webs)


def test_opening_between_flanges_of_a_1x1_frame():
    spec = CeilingFrameSpec()
    boxes = {b.id: b for b in frame_boxes(spec, 1, 1, np.eye(4))}
    lo = boxes["runner_j0_flange"].T_world_box[1, 3] + spec.face_width_m / 2
    hi = boxes["runner_j1_flange"].T_world_box[1, 3] - spec.face_width_m / 2
    assert hi - lo == pytest.approx(0.278)
    lo = boxes["tee_i0_j0_flange"].T_world_box[0, 3] + spec.face_width_m / 2
    hi = boxes["tee_i1_j0_flange"].T_world_box[0, 3] - spec.face_width_m / 2
    assert hi - lo == pytest.approx(0.278)


def test_cell_centres_hand_values_2x2():
    c = cell_centres_frame(CeilingFrameSpec(), 2, 2)
    np.testing.assert_allclose(c[:, :2], [[-0.157, -0.157], [-0.157, 0.157],
                                          [0.157, -0.157], [0.157, 0.157]])


def test_seat_poses_rest_on_the_flanges_and_clear_the_webs():
    spec = CeilingFrameSpec()
    T_world_frame = se3.trans(0.4, 0.1, 0.8) @ se3.rot_z(np.radians(30.0))
    seats = seat_poses(spec, 2, 2, T_world_frame, TILE)
    boxes = frame_boxes(spec, 2, 2, T_world_frame)
    T, S = _boxes_arrays(boxes)
    # tile bottom on the flange top: 0.8 + 0.003
    assert np.allclose(seats[:, 2, 3] - TILE[2] / 2, 0.803)
    # level, yawed like the frame
    assert np.allclose(seats[:, :3, :3], T_world_frame[:3, :3])
    allT = np.concatenate([T, seats])
    allS = np.concatenate([S, np.tile(TILE, (4, 1))])
    assert len(checks.find_overlaps(allT, allS, 1e-9)) == 0
    # each tile is supported by flanges (0.012 m overlap on each side)
    flange = np.array(["flange" in b.id for b in boxes] + [False] * 4)
    needs = np.array([False] * len(boxes) + [True] * 4)
    keep = flange | needs
    loose = checks.find_unsupported(allT[keep], allS[keep], needs[keep], 0.0, 0.011, 1e-9)
    assert len(loose) == 0


def test_seat_poses_equal_the_paper_recursion():
    """T_{i,1} = T_{i-1,1} Y(b + eps_b), T_{1,j} = T_{1,j-1} X(l + eps_l), eps = pitch - side
    (the paper's ceiling equation, with our i along x and j along y)."""
    spec = CeilingFrameSpec()
    T_world_frame = se3.trans(0.3, -0.2, 0.75) @ se3.rot_z(0.4)
    seats = seat_poses(spec, 2, 3, T_world_frame, TILE)
    eps = spec.pitch_m - TILE[0]
    T11 = seats[0]
    for i in range(2):
        for j in range(3):
            T = T11 @ se3.trans(i * (TILE[0] + eps), j * (TILE[1] + eps))
            np.testing.assert_allclose(seats[i * 3 + j], T, atol=1e-12)


def test_tile_fit():
    spec = CeilingFrameSpec()
    assert tile_fit_problem(spec, TILE) is None
    assert "fall through" in tile_fit_problem(spec, (0.278, 0.302, 0.014))
    assert "webs" in tile_fit_problem(spec, (0.302, 0.310, 0.014))
