"""The configured layouts are in the Panda's workspace: every pick (O1') and place (O2') grasp
is reachable with every joint >= eps_in = 0.2 rad inside its limits (real pinocchio IK), so
the count of objects placed measures the planner, not the layout."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from stages.common import grasp, se3
from stages.common.robot import load_panda
from stages.instances.base import Q_HAND_UP, panda_reach
from stages.instances.core import build_instances
from stages.instances.params import Params, parse_base, parse_layout

CONFIG = Path(__file__).resolve().parents[1] / "pipeline.toml"
#: The activities' base tables for the layouts that move the base (the rest: fixed at 0).
BASES = {
    "wall_long_36": {"policy": "every_k", "k": 3, "x": 0.0, "y": -0.4662,
                     "line_yaw_deg": 90.0, "step_m": 0.3108},
    "ceiling_2x2": {"policy": "every_k", "k": 1, "x": 0.0, "y": 0.0, "line_yaw_deg": 90.0,
                    "step_m": 0.31},
}


def test_hand_up_seed_points_up_with_margin():
    panda = load_panda()
    T = panda.fk(Q_HAND_UP)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=2e-3)
    np.testing.assert_allclose(T[:3, 3], [0.45, -0.091, 0.6 - 0.057], atol=2e-3)
    assert np.min(np.minimum(Q_HAND_UP - panda.lower, panda.upper - Q_HAND_UP)) > 0.6


@pytest.mark.slow
def test_configured_layouts_are_reachable_with_margin():
    cfg = tomllib.loads(CONFIG.read_text())
    params = Params(ik_restarts=cfg["stages"]["instances"]["ik_restarts"])
    reach = panda_reach(load_panda(), params.joint_margin_rad, params.ik_restarts)
    bad = []
    for name, table in cfg["layouts"].items():
        spec = parse_layout(name, table, params)
        acts = build_instances(spec, parse_base(name, BASES.get(name)), params)
        T_obj_tcp = grasp.T_obj_tcp(spec.kind, spec.object_size_m)
        for inst in acts.instances:
            for label, T in (("O1", inst.T_world_O1), ("O2", inst.T_world_O2)):
                r = reach(se3.inv(inst.T_world_base) @ T @ T_obj_tcp)
                if not r.ok:
                    bad.append((name, inst.index, label, r.reason))
    assert bad == []
