"""Table I's two counts: the paper's (until the planner first fails) and ours (until the
first failure of any kind), in build order."""

from __future__ import annotations

import pandas as pd

from stages.report import core


def _rows(planner: str, plan_ok: list[bool], sim_ok: list[bool], order: list[int]):
    rows = []
    for pos, i in enumerate(order):
        rows.append({c: None for c in core.PLACEMENT_COLUMNS} | {
            "activity": "wall", "planner": planner, "kind": "brick", "recording": "r",
            "layout": "l", "row": "Demo 1", "column": "Layout 5", "instance": i,
            "build_order": pos, "plan_status": "ok" if plan_ok[pos] else "failed",
            "success": bool(plan_ok[pos] and sim_ok[pos])})
    return rows


def test_both_counts_in_build_order():
    # built 0 1 2 4 3 5: a physics failure at the 3rd, the planner's first failure at the 6th
    order = [0, 1, 2, 4, 3, 5]
    ours = _rows("sclerp_sew", [True] * 5 + [False], [True, True, False, True, True, True],
                 order)
    # the baseline: the planner fails at the 2nd placement, nothing fails before
    base = _rows("sclerp", [True, False, False, False, False, False], [True] * 6, order)
    df = pd.DataFrame(ours + base, columns=list(core.PLACEMENT_COLUMNS))
    s = core.activity_summary(df).set_index("planner")
    assert s.loc["sclerp_sew", "placed_before_first_failure"] == 2
    assert s.loc["sclerp_sew", "planned_before_first_plan_failure"] == 5
    assert s.loc["sclerp_sew", "first_failure_instance"] == 2
    assert s.loc["sclerp", "placed_before_first_failure"] == 1
    assert s.loc["sclerp", "planned_before_first_plan_failure"] == 1
    t1 = core.table1(core.activity_summary(df))
    tot = core.totals(t1)
    assert tot["bricks_ours"]["ours"] == 2 and tot["bricks_ours"]["ours_planner"] == 5
    assert tot["bricks_baseline"]["ours"] == 1 and tot["bricks_baseline"]["ours_planner"] == 1
    md = core.table1_markdown(t1)
    assert "| 2 / 5 (" in md and "| 1 / 1 (" in md
    assert "planner's first failure" in md
