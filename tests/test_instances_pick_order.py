"""The pile's pick order within a layer: each transferred carry clears the bricks still in
the pile (stages.instances.sources.clear_pick_slots), with the real segmentation of brick
demo 3, whose transit descends from its lift-off towards a lower course."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from conftest import ROOT, recording_segmentation

from stages.instances.params import Params
from stages.instances.sources import carry_clearance_m
from stages.instances.stage import build_from_tables, carry_path

LAYOUT = "wall_l4_arc_120deg"  # 21 bricks, a 2 x 3 pile of 4 layers beside the arc


@pytest.fixture(scope="module")
def demo3_path():
    return carry_path(recording_segmentation("brick_demo_3"))


def _clearances(acts, path) -> list[float]:
    """Per pick, in build order: the carry's clearance [m] from the bricks still in the pile
    (the one it rests on left out)."""
    I = acts.instances
    out = []
    for k, t in enumerate(I):
        O1 = np.asarray(t.T_world_O1)
        rest = [np.asarray(u.T_world_O1) for u in I[k + 1:]]
        rest = [T for T in rest if not (np.allclose(T[:2, 3], O1[:2, 3], atol=1e-6)
                                        and T[2, 3] < O1[2, 3])]
        S = path(O1, np.asarray(t.T_world_O2))
        out.append(carry_clearance_m(S, rest, tuple(t.object_size_m)))
    return out


def test_each_carry_clears_the_bricks_left_in_the_pile(demo3_path) -> None:
    table = tomllib.loads((ROOT / "pipeline.toml").read_text())["layouts"][LAYOUT]
    params = Params()
    by_index = build_from_tables("a", LAYOUT, table, None, params)
    chosen = build_from_tables("a", LAYOUT, table, None, params, path=demo3_path)
    # by slot index the first carry (top layer, slot 0) goes through the brick two slots on
    old = _clearances(by_index, demo3_path)
    assert old[0] < -0.02, old[0]
    new = _clearances(chosen, demo3_path)
    enough = params.pile_carry_clear_m + 2.0 * params.pile_noise_pos_m
    assert min(new) >= enough, [round(c * 1000, 1) for c in new]
    # the same bricks, the same layers, top first; only the slots within a layer differ
    z_old = [t.T_world_O1[2, 3] for t in by_index.instances]
    z_new = [t.T_world_O1[2, 3] for t in chosen.instances]
    np.testing.assert_allclose(z_new, z_old)
    assert (sorted(t.source for t in chosen.instances)
            == sorted(t.source for t in by_index.instances))
    assert chosen.instances[0].source != by_index.instances[0].source
