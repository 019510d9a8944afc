"""Robustness runs: suite key / CLI flag -> seeded perturbed copies, their instances and
frictions, and the report's per-cell interval (real layouts and instances core)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline import config
from stages.instances.params import Params as InstancesParams
from stages.instances.perturb import perturb_instances
from stages.instances.stage import build_from_tables
from stages.report.robustness import robustness_markdown, robustness_table, wilson
from stages.simulate.params import PERTURBED_FRICTIONS, Params, perturbed

ROOT = Path(__file__).resolve().parents[1]
CFG = tomllib.loads((ROOT / "pipeline.toml").read_text())


def _inst_params() -> InstancesParams:
    names = set(InstancesParams.__dataclass_fields__)
    return InstancesParams(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in CFG["stages"]["instances"].items() if k in names})


def test_suite_key_and_override_make_k_seeded_copies() -> None:
    cfg = config.load(ROOT)
    _, plain = config.select_suite(cfg, "smoke")
    _, acts = config.select_suite(cfg, "smoke", robustness_k=3)
    assert len(acts) == 4 * len(plain)
    copies = [a for a in acts if a.get("perturb")]
    assert [a["name"] for a in copies[:3]] == [f"{plain[0]['name']}~r{k}" for k in (1, 2, 3)]
    assert len({a["perturb"]["seed"] for a in copies}) == len(copies)
    assert all("table" not in a and a["perturb"]["table"] for a in copies)  # not Table I cells
    # the same copy gets the same seed on every call (the cache key of its units)
    assert config.select_suite(cfg, "smoke", 3) == (config.select_suite(cfg, "smoke", 3))
    suites = {**cfg["suites"], "smoke": {**cfg["suites"]["smoke"], "robustness_k": 2,
                                         "robustness": {"pile_pos_m": 0.001}}}
    _, acts2 = config.select_suite({**cfg, "suites": suites}, "smoke")
    assert sum(bool(a.get("perturb")) for a in acts2) == 2 * len(plain)
    assert all(a["perturb"]["pile_pos_m"] == 0.001 for a in acts2 if a.get("perturb"))
    with pytest.raises(config.ConfigError, match="robustness_k"):
        config.select_suite(cfg, "smoke", robustness_k=-1)
    bad = {**cfg["suites"], "smoke": {**cfg["suites"]["smoke"], "robustness": {"nope": 1.0}}}
    with pytest.raises(config.ConfigError, match="nope"):
        config.select_suite({**cfg, "suites": bad}, "smoke")


def test_cli_flag_adds_the_copies_to_the_run() -> None:
    from pipeline.cli import cli

    res = CliRunner().invoke(cli, ["--root", str(ROOT), "run", "instances", "--suite", "smoke",
                                   "--robustness-k", "2", "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "would run  instances/smoke_wall-brick_demo_1~r2" in res.output
    assert "smoke_wall-brick_demo_1~r3" not in res.output


def test_instances_are_perturbed_within_the_bounds_and_deterministically() -> None:
    acts = build_from_tables("a", "wall_l1_straight_x", CFG["layouts"]["wall_l1_straight_x"],
                             None, _inst_params())
    bounds = dict(config.ROBUSTNESS_DEFAULTS)
    p1 = perturb_instances(acts, {"seed": 11, **bounds})
    assert [i.T_world_O1.tobytes() for i in p1.instances] == \
        [i.T_world_O1.tobytes() for i in perturb_instances(acts, {"seed": 11, **bounds}).instances]
    p2 = perturb_instances(acts, {"seed": 12, **bounds})
    assert not np.allclose(p1.instances[0].T_world_O1, p2.instances[0].T_world_O1)
    d_goal = []
    for a, b in zip(acts.instances, p1.instances, strict=True):
        d = b.T_world_O1[:2, 3] - a.T_world_O1[:2, 3]
        assert np.all(np.abs(d) <= bounds["pile_pos_m"] + 1e-12)
        yaw = math.atan2(*(a.T_world_O1[:3, :3].T @ b.T_world_O1[:3, :3])[[1, 0], 0])
        assert abs(yaw) <= math.radians(bounds["pile_yaw_deg"]) + 1e-12
        assert b.T_world_O1[2, 3] == pytest.approx(a.T_world_O1[2, 3], abs=1e-15)  # stacked
        assert b.T_world_O2[2, 3] == pytest.approx(a.T_world_O2[2, 3], abs=1e-15)
        d_goal.append(b.T_world_O2[:3, 3] - a.T_world_O2[:3, 3])
    # the wall moves as one rigid body: neighbours keep their joints
    g0 = np.array([i.T_world_O2[:3, 3] for i in acts.instances])
    g1 = np.array([i.T_world_O2[:3, 3] for i in p1.instances])
    assert np.allclose(np.linalg.norm(np.diff(g0, axis=0), axis=1),
                       np.linalg.norm(np.diff(g1, axis=0), axis=1), atol=1e-12)
    assert 0.0 < np.max(np.abs(d_goal)) < 0.02
    # 1-ULP noise only: poses differ in the last bits
    only_ulp = {k: 0.0 for k in bounds} | {"input_ulp": 1.0, "seed": 5}
    p3 = perturb_instances(acts, only_ulp)
    diff = [np.max(np.abs(b.T_world_O1 - a.T_world_O1) / np.maximum(np.spacing(
        np.abs(a.T_world_O1)), 1e-300)) for a, b in zip(acts.instances, p3.instances, strict=True)]
    assert max(diff) <= 1.0 + 1e-9 and max(diff) > 0.0


def test_tile_frame_moves_with_its_goals() -> None:
    acts = build_from_tables("c", "ceiling_1x2_p1", CFG["layouts"]["ceiling_1x2_p1"], None,
                             _inst_params())
    p = perturb_instances(acts, {"seed": 3, **config.ROBUSTNESS_DEFAULTS})
    frame0 = {b.id: b.T_world_box for b in acts.static_boxes if b.role.startswith("frame")}
    frame1 = {b.id: b.T_world_box for b in p.static_boxes if b.role.startswith("frame")}
    assert frame0
    for bid, T0 in frame0.items():  # the seat keeps its place in the frame
        rel0 = np.linalg.inv(T0) @ acts.instances[0].T_world_O2
        rel1 = np.linalg.inv(frame1[bid]) @ p.instances[0].T_world_O2
        assert np.allclose(rel0, rel1, atol=1e-9)
    assert not np.allclose(frame0[next(iter(frame0))], frame1[next(iter(frame0))])


def test_frictions_are_scaled_within_twenty_percent_per_copy() -> None:
    base = Params()
    a = perturbed(base, {"seed": 1, "friction_rel": 0.2})
    b = perturbed(base, {"seed": 2, "friction_rel": 0.2})
    for k in PERTURBED_FRICTIONS:
        assert 0.8 * getattr(base, k) <= getattr(a, k) <= 1.2 * getattr(base, k)
    assert a != b and a == perturbed(base, {"seed": 1, "friction_rel": 0.2})
    assert perturbed(base, {}) is base


def test_wilson_interval_matches_the_formula_and_covers() -> None:
    lo, hi = wilson(15, 20)
    p, n, z = 0.75, 20, 1.959963984540054
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert (lo, hi) == pytest.approx((c - h, c + h))
    assert wilson(20, 20)[1] == 1.0 and wilson(0, 20)[0] == 0.0
    # coverage of the 95 % interval on seeded binomial draws (sanity, not tuning)
    rng = np.random.default_rng(0)
    draws = rng.binomial(60, 0.8, size=2000)
    cover = np.mean([wilson(int(x), 60)[0] <= 0.8 <= wilson(int(x), 60)[1] for x in draws])
    assert 0.92 <= cover <= 0.98


def _rows(values: dict[str, tuple[int, int]]) -> list[dict]:
    return [{"activity": name, "planner": pl, "kind": "brick", "instances": 21,
             "placed_before_first_failure": v, "all_succeeded": v == 21}
            for name, (ours, base) in values.items()
            for pl, v in (("sclerp_sew", ours), ("sclerp", base))]


def _acts(k: int) -> list[dict]:
    acts = [{"name": "w", "planners": ["sclerp_sew", "sclerp"]}]
    return acts + [{"name": f"w~r{i}", "planners": ["sclerp_sew", "sclerp"],
                    "perturb": {"of": "w", "k": i, "table": {"row": "Demo 1",
                                                             "column": "Layout 1"}}}
                   for i in range(1, k + 1)]


def test_report_table_per_cell_and_totals() -> None:
    rt = robustness_table(pd.DataFrame(_rows({"w": (20, 10), "w~r1": (21, 9), "w~r2": (19, 11),
                                              "w~r3": (20, 10)})), _acts(3))
    assert len(rt) == 2
    ours = rt[rt["planner"] == "sclerp_sew"].iloc[0]
    assert ours["values"] == [21.0, 19.0, 20.0] and ours["deterministic"] == 20.0
    assert ours["runs"] == [1, 2, 3]
    assert ours["rate"] == pytest.approx(60 / 63)
    # Student-t over the 3 runs: mean 20, s = 1, t(0.975, 2) = 4.303
    assert ours["lo_count"] == pytest.approx(20 - 4.302652729 / math.sqrt(3), abs=1e-6)
    assert ours["hi_count"] == 21.0  # 20 + 2.48, clipped to the wall's 21 bricks
    assert ours["det_inside"]
    md = robustness_markdown(rt)
    assert "Demo 1 / Layout 1" in md and "do not overlap" in md
    assert "paired by run (K = 3): +10.0" in md


def test_run_to_run_spread_widens_the_wall_interval() -> None:
    """Bricks of one run are not independent trials: a wall that places 21 or 3 bricks per
    run has a wide interval (the run is the unit), so a deterministic 15 is inside it, and
    two planners whose runs overlap are not declared different."""
    rt = robustness_table(pd.DataFrame(_rows({"w": (15, 12), "w~r1": (21, 12), "w~r2": (3, 12),
                                              "w~r3": (21, 12), "w~r4": (3, 12),
                                              "w~r5": (21, 12)})), _acts(5))
    ours = rt[rt["planner"] == "sclerp_sew"].iloc[0]
    assert ours["lo_count"] < 5 and ours["hi_count"] == 21 and ours["det_inside"]
    base = rt[rt["planner"] == "sclerp"].iloc[0]  # no spread: a zero-width interval
    assert base["lo_count"] == base["hi_count"] == 12 and base["det_inside"]
    assert "**overlap**" in robustness_markdown(rt)


def test_activity_outside_table_i_is_named_not_nan() -> None:
    """A suite's activity that is not a Table I cell (the paper suite's moving-base long wall)
    is listed by its name, not as "nan / nan"."""
    acts = _acts(2) + [{"name": "long", "planners": ["sclerp_sew", "sclerp"]}] + [
        {"name": f"long~r{i}", "planners": ["sclerp_sew", "sclerp"],
         "perturb": {"of": "long", "k": i, "table": {}}} for i in (1, 2)]
    rt = robustness_table(pd.DataFrame(_rows({"w": (20, 10), "w~r1": (21, 9), "w~r2": (19, 11),
                                              "long": (30, 8), "long~r1": (31, 7),
                                              "long~r2": (29, 9)})), acts)
    assert rt["row"].isna().sum() == 2  # None becomes NaN in the table: not a label
    md = robustness_markdown(rt)
    assert "| long | sclerp_sew |" in md and "| Demo 1 / Layout 1 | sclerp_sew |" in md
    assert "nan /" not in md



def test_cells_outside_their_interval_say_what_ended_each_run() -> None:
    """A deterministic run that got further than every copy: the report lists what ended each
    run (planner or simulation), so a reader sees whether noise or a knife edge did it."""
    rows = _rows({"w": (21, 21), "w~r1": (21, 0), "w~r2": (21, 0), "w~r3": (21, 3)})
    for r in rows:
        if r["planner"] == "sclerp" and r["activity"] != "w":
            r["first_failure_cause"] = ("plan joint_limit (joint 4) in leg guide_3: joint(s) [4] "
                                        "at their limits" if r["placed_before_first_failure"] == 0
                                        else "sim: grasp missed: 0 of 2 fingers")
    rt = robustness_table(pd.DataFrame(rows), _acts(3))
    base = rt[rt["planner"] == "sclerp"].iloc[0]
    assert not base["det_inside"]
    assert base["ends"] == ["complete", "plan joint_limit (joint #) in leg guide_#",
                            "plan joint_limit (joint #) in leg guide_#", "sim grasp missed"]
    md = robustness_markdown(rt)
    assert ("- Demo 1 / Layout 1, sclerp: deterministic complete; copies plan joint_limit "
            "(joint #) in leg guide_# x 2, sim grasp missed x 1") in md
    assert "Layout 1, sclerp_sew:" not in md  # inside: not listed
