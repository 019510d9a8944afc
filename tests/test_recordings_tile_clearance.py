"""Each bundled tile demonstration passes up through its frame's opening without touching it.

The tile (an oriented box) is tested against every flange and web box of the frame named in
its sidecar, at every cleaned sample, with an exact box-vs-box separating-axis test (15 axes).
The seated tile rests on the flanges: contact (zero separation) is allowed, penetration is not.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.ceiling import CeilingFrameSpec, frame_boxes
from stages.ingest.params import Params
from stages.ingest.stage import _run_core

ROOT = Path(__file__).resolve().parents[1]
TILES = sorted(p.name for p in (ROOT / "recordings").glob("tile_demo_*") if p.is_dir())
#: Penetration deeper than this counts as touching [m] (the seated tile rests *on* flanges).
TOUCH_TOL_M = 1e-5
#: The tool holding the tile, as boxes in the TCP frame (panda_hand_tcp = panda_hand + 0.1034 m
#: along z): name -> (T_tcp_box, size_m, least clearance to any frame box [m]). The hand and
#: panda_link7 boxes bound their collision meshes (hand.stl: x +-0.0316, y -0.104 .. 0.1004,
#: z -0.0259 .. 0.066 in panda_hand; link7.stl within 0.115 m of the flange axis, 0.052 ..
#: 0.1068 m along it, i.e. 0.1036 .. 0.1584 m below the TCP); the open fingers (0.035 m each)
#: reach 0.065 m from the axis, from 0.045 m below the TCP to 0.0092 m above it; the pad rod is
#: the simulator's 30 mm square rod from the TCP to the pad.
TOOL_BOXES = {
    "pad rod": (se3.trans(0.0, 0.0, grasp.TILE_PAD_EXTENSION_M / 2.0),
                (0.03, 0.03, grasp.TILE_PAD_EXTENSION_M), 0.005),
    "fingers": (se3.trans(0.0, 0.0, (-0.045 + 0.0092) / 2.0), (0.022, 0.13, 0.0542), 0.015),
    "hand": (se3.trans(0.0, -0.0018, (-0.1293 - 0.0374) / 2.0), (0.0632, 0.2044, 0.0919), 0.03),
    "panda_link7": (se3.trans(0.0, 0.0, (-0.1584 - 0.1036) / 2.0), (0.23, 0.23, 0.0548), 0.03),
}


def separation(T_a: np.ndarray, size_a, T_b: np.ndarray, size_b) -> np.ndarray:
    """Largest separating-axis gap [m] between boxes A (batch N) and B (one box).

    Positive: separated (by at least this along the best axis); <= 0: overlapping or touching.
    """
    Ra, Rb = T_a[:, :3, :3], T_b[:3, :3]
    ha, hb = np.asarray(size_a) / 2.0, np.asarray(size_b) / 2.0
    d = T_b[:3, 3][None, :] - T_a[:, :3, 3]
    axes = [Ra[:, :, i] for i in range(3)] + [np.broadcast_to(Rb[:, j], (len(T_a), 3))
                                              for j in range(3)]
    for i in range(3):
        for j in range(3):
            c = np.cross(Ra[:, :, i], Rb[:, j][None, :])
            n = np.linalg.norm(c, axis=1, keepdims=True)
            axes.append(np.where(n > 1e-9, c / np.maximum(n, 1e-12), 0.0))
    best = np.full(len(T_a), -np.inf)
    for ax in axes:
        ok = np.linalg.norm(ax, axis=1) > 0.5
        ra = np.einsum("nij,ni->nj", Ra, ax)
        ra = np.abs(ra) @ ha
        rb = np.abs(ax @ Rb) @ hb
        gap = np.abs(np.einsum("ni,ni->n", d, ax)) - ra - rb
        best = np.where(ok, np.maximum(best, gap), best)
    return best


def frame_for(name: str):
    sidecar, result, _ = _run_core(ROOT / "recordings" / name, Params())
    spec = CeilingFrameSpec.from_dict(sidecar.frame)
    n, m = sidecar.frame_grid
    return sidecar, result.demo, spec, frame_boxes(spec, n, m, sidecar.T_world_ref)


def test_separation_matches_the_simulators_sat_and_detects_a_level_tile() -> None:
    from stages.simulate.world import boxes_overlap

    spec = CeilingFrameSpec()
    boxes = frame_boxes(spec, 1, 1, np.eye(4))
    size = (0.302, 0.302, 0.014)
    # A level tile pushed straight up cannot pass (it is larger than the opening).
    T = np.stack([se3.trans(0.0, 0.0, z) for z in np.linspace(-0.05, 0.06, 45)])
    gaps = np.array([separation(T, size, b.T_world_box, b.size_m) for b in boxes])
    assert np.any(gaps < -TOUCH_TOL_M)
    # Same verdict as the simulate stage's boolean SAT on random poses.
    rng = np.random.default_rng(3)
    Tr = np.stack([se3.make_T(se3.exp_so3(rng.normal(0, 1.0, 3)), rng.normal(0, 0.15, 3))
                   for _ in range(300)])
    for b in boxes[:4]:
        g = separation(Tr, size, b.T_world_box, b.size_m)
        ov = np.array([boxes_overlap(Tk, size, b.T_world_box, b.size_m) for Tk in Tr])
        clear = np.abs(g) > 1e-9
        np.testing.assert_array_equal((g <= 0)[clear], ov[clear])


@pytest.mark.parametrize("name", TILES)
def test_tile_passes_through_the_opening_without_touching(name: str) -> None:
    sidecar, demo, spec, boxes = frame_for(name)
    size = tuple(demo.object_size_m)
    T = demo.T_world_obj
    gaps = np.array([separation(T, size, b.T_world_box, b.size_m) for b in boxes])  # (B, N)
    worst = gaps.min(axis=0)
    k = int(np.argmin(worst))
    assert worst.min() >= -TOUCH_TOL_M, (
        f"{name}: tile touches {boxes[int(np.argmin(gaps[:, k]))].id} at sample {k} "
        f"(t = {demo.t_s[k]:.2f} s, penetration {-worst.min() * 1e3:.2f} mm)")
    webs = np.array(["web" in b.id for b in boxes])
    assert gaps[webs].min() > 0.0                   # never even touches a web
    # Not vacuous: the tile really crosses the grid plane, tilted, from below to above.
    T_F_obj = se3.inv(sidecar.T_world_ref) @ T
    z = T_F_obj[:, 2, 3]
    tilt = np.degrees(np.arccos(np.clip(T_F_obj[:, 2, 2], -1.0, 1.0)))
    assert z[0] < -0.2 and z.max() > spec.flange_thickness_m + spec.web_height_m + 0.1
    crossing = (np.abs(z - spec.flange_thickness_m / 2) < 0.02) & (
        np.arange(len(z)) < int(np.argmax(z)))       # on the way up, not the final descent
    assert crossing.any() and tilt[crossing].min() > 30.0
    yaw = np.degrees(np.arctan2(T_F_obj[crossing, 1, 0], T_F_obj[crossing, 0, 0]))
    assert 35.0 < abs(float(np.median(yaw))) < 55.0
    # It ends seated: on the flanges (contact), level, within a millimetre of the seat.
    flanges = ~webs
    assert abs(gaps[flanges, -1].max(initial=-1.0)) < 1e-3
    assert np.any(np.abs(gaps[flanges, -1]) <= TOUCH_TOL_M)
    assert tilt[-1] < 0.05
    assert se3.position_distance(T[-1], demo.T_world_O2) < 1e-3


@pytest.mark.parametrize("name", TILES)
def test_the_whole_tool_stays_clear_of_the_frame(name: str) -> None:
    """Not only the tile: the pad rod, fingers, hand and wrist of the tile grasp
    (stages.common.grasp) never come near a flange or a web, at any sample."""
    sidecar, demo, spec, boxes = frame_for(name)
    size = tuple(demo.object_size_m)
    edge = grasp.trailing_edge_of(demo.T_world_obj, size)
    T_tcp = demo.T_world_obj @ grasp.T_obj_tcp("tile", size, trailing_edge=edge)
    for part, (T_tcp_box, box_size, clearance_m) in TOOL_BOXES.items():
        gaps = np.array([separation(T_tcp @ T_tcp_box, box_size, b.T_world_box, b.size_m)
                         for b in boxes])
        k = int(np.argmin(gaps.min(axis=0)))
        assert gaps.min() >= clearance_m, (
            f"{name}: {part} comes within {gaps.min() * 1e3:.1f} mm of "
            f"{boxes[int(np.argmin(gaps[:, k]))].id} at t = {demo.t_s[k]:.2f} s")
    # not vacuous: the pad rod does cross the grid plane (the pad ends up above it)
    T_F_pad = se3.inv(sidecar.T_world_ref) @ T_tcp @ grasp.T_tcp_pad(edge)
    assert T_F_pad[:, 2, 3].max() > spec.flange_thickness_m + spec.web_height_m
