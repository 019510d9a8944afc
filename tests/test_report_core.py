"""Every Table I rule of the report core on small hand-made result sets: the two cell values
(any failure / the planner's first failure) for walls and ceilings, the paper's figure per
cell, the totals over the cells present, the ticks, the infeasible counts, which activities
and planners are cells at all, and the Markdown arrangement."""

from __future__ import annotations

import pandas as pd
import pytest

from stages.report import core, paper


def _activity(name: str, planner: str, kind: str, outcomes: str, row: str | None = "Demo 1",
              column: str | None = "Layout 1", order: list[int] | None = None) -> list[dict]:
    """One activity's placements from a string, one letter per instance in build order:
    ``s`` success, ``p`` planned but failed in simulation, ``f`` plan failed, ``i`` declared
    infeasible (not planned). ``order``: instance index of each build position."""
    order = list(range(len(outcomes))) if order is None else order
    status = {"s": "ok", "p": "ok", "f": "failed", "i": "infeasible"}
    rows = []
    for pos, (inst, o) in enumerate(zip(order, outcomes, strict=True)):
        rows.append({c: None for c in core.PLACEMENT_COLUMNS} | {
            "activity": name, "planner": planner, "kind": kind, "recording": "rec",
            "layout": "lay", "row": row, "column": column, "instance": inst,
            "build_order": pos, "plan_status": status[o], "success": o == "s",
            "cause": {"s": "", "p": "fell over", "f": "joint limit", "i": "unreachable"}[o]})
    return rows


def _df(*acts: list[dict]) -> pd.DataFrame:
    return pd.DataFrame([r for a in acts for r in a], columns=list(core.PLACEMENT_COLUMNS))


def test_wall_cells_count_in_build_order_until_the_first_failure_of_each_kind() -> None:
    # built out of index order: instance 3 is built second and fails in simulation
    df = _df(_activity("w", "sclerp_sew", "brick", "spsssf", order=[0, 3, 1, 2, 4, 5]))
    s = core.activity_summary(df).iloc[0]
    assert s["placed_before_first_failure"] == 1          # any failure: the 2nd placement
    assert s["planned_before_first_plan_failure"] == 5    # the planner first fails at the 6th
    assert s["first_failure_instance"] == 3 and s["first_failure_cause"] == "fell over"
    assert (s["instances"], s["successes"], s["planned"], s["infeasible"]) == (6, 4, 5, 0)
    assert not s["all_succeeded"]
    (cell,) = core.table1(core.activity_summary(df)).to_dict("records")
    assert (cell["value"], cell["value_planner"]) == (1, 5)
    assert cell["paper"] == paper.WALL["Demo 1"][0][0] == 15


def test_an_infeasible_instance_ends_both_counts_and_is_counted() -> None:
    df = _df(_activity("w", "sclerp", "brick", "ssisf"))
    s = core.activity_summary(df).iloc[0]
    assert s["placed_before_first_failure"] == 2
    assert s["planned_before_first_plan_failure"] == 2
    assert (s["infeasible"], s["planned"], s["successes"]) == (1, 3, 3)
    assert s["first_failure_cause"] == "unreachable"


def test_a_wall_with_no_failure_counts_every_brick() -> None:
    s = core.activity_summary(_df(_activity("w", "sclerp", "brick", "sss"))).iloc[0]
    assert s["placed_before_first_failure"] == s["planned_before_first_plan_failure"] == 3
    assert s["all_succeeded"] and s["first_failure_instance"] is None


@pytest.mark.parametrize(("outcomes", "any_ok", "planner_ok"), [
    ("ss", True, True),     # installed
    ("sp", False, True),    # every tile planned, one fell in simulation
    ("sf", False, False),   # the planner failed one
    ("is", False, False),   # one declared infeasible: not planned
])
def test_ceiling_cells_are_all_or_nothing(outcomes: str, any_ok: bool, planner_ok: bool) -> None:
    df = _df(_activity("c", "sclerp_sew", "tile", outcomes, column="Position 2", row="Demo 3"))
    (cell,) = core.table1(core.activity_summary(df)).to_dict("records")
    assert cell["value"] is any_ok and cell["value_planner"] is planner_ok
    assert cell["paper"] is paper.CEILING["Demo 3"][1][0] is False


def test_only_tagged_activities_of_the_two_planners_are_cells() -> None:
    df = _df(_activity("w", "sclerp_sew", "brick", "ss"),
             _activity("untagged", "sclerp_sew", "brick", "ss", row=None, column=None),
             _activity("w", "other_planner", "brick", "ss"))
    t1 = core.table1(core.activity_summary(df))
    assert t1[["activity", "planner"]].values.tolist() == [["w", "sclerp_sew"]]
    assert paper.paper_cell("Demo 1", "Layout 1", "other_planner") is None
    assert paper.paper_cell("Demo 9", "Layout 1", "sclerp") is None
    assert paper.paper_cell("Demo 1", "Layout 9", "sclerp") is None


def _suite() -> pd.DataFrame:
    return _df(
        _activity("w11", "sclerp_sew", "brick", "sssf", "Demo 1", "Layout 1"),
        _activity("w11", "sclerp", "brick", "spsf", "Demo 1", "Layout 1"),
        _activity("w22", "sclerp_sew", "brick", "ss", "Demo 2", "Layout 2"),
        _activity("w22", "sclerp", "brick", "f", "Demo 2", "Layout 2"),
        _activity("c11", "sclerp_sew", "tile", "ss", "Demo 1", "Position 1"),
        _activity("c11", "sclerp", "tile", "sp", "Demo 1", "Position 1"),
        _activity("c32", "sclerp_sew", "tile", "s", "Demo 3", "Position 2"),
        _activity("c32", "sclerp", "tile", "f", "Demo 3", "Position 2"),
    )


def test_totals_sum_the_cells_present_against_the_papers_same_cells() -> None:
    tot = core.totals(core.table1(core.activity_summary(_suite())))
    # paper: Demo 1 / Layout 1 = (15, 0), Demo 2 / Layout 2 = (15, 12)
    assert tot["bricks_ours"] == {"ours": 3 + 2, "ours_planner": 3 + 2, "paper": 15 + 15,
                                  "cells": 2}
    assert tot["bricks_baseline"] == {"ours": 1 + 0, "ours_planner": 3 + 0, "paper": 0 + 12,
                                      "cells": 2}
    # paper: Demo 1 / Position 1 = (True, False), Demo 3 / Position 2 = (False, False)
    assert tot["tiles_ours"] == {"ours": 2, "ours_planner": 2, "paper": 1, "cells": 2}
    assert tot["tiles_baseline"] == {"ours": 0, "ours_planner": 1, "paper": 0, "cells": 2}


def test_markdown_arranges_rows_columns_cells_ticks_and_totals() -> None:
    md = core.table1_markdown(core.table1(core.activity_summary(_suite())))
    lines = md.splitlines()
    assert lines[0] == ("| Demonstration | Layout 1 Ours | Layout 1 Baseline | Layout 2 Ours | "
                        "Layout 2 Baseline | Position 1 Ours | Position 1 Baseline | "
                        "Position 2 Ours | Position 2 Baseline |")
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines[2:5]]
    rows = {r[0]: r[1:] for r in cells}
    assert list(rows) == ["Demo 1", "Demo 2", "Demo 3"]
    assert rows["Demo 1"] == ["3 / 3 (15)", "1 / 3 (0)", "", "", "✓ / ✓ (✓)",
                              "✗ / ✓ (✗)", "", ""]
    assert rows["Demo 2"] == ["", "", "2 / 2 (15)", "0 / 0 (12)", "", "", "", ""]
    assert rows["Demo 3"] == ["", "", "", "", "", "", "✓ / ✓ (✗)", "✗ / ✗ (✗)"]
    assert "| bricks, ScLERP+SEW | 5 of 2 cells | 5 | 30 |" in lines
    assert "| tiles, baseline | 0 of 2 cells | 1 | 0 |" in lines


def test_ticks_and_missing_values() -> None:
    assert [core._fmt(v) for v in (True, False, None, float("nan"), 7)] == \
        ["✓", "✗", "-", "-", "7"]
    assert core.table1_markdown(core.table1(core.activity_summary(_df(
        _activity("u", "sclerp", "brick", "s", row=None, column=None))))).startswith(
        "_No activity of this suite is tagged")
