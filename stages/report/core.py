"""Pure core of the report stage: placements table -> per-activity summary -> Table I.

Input is the per-placement table (:data:`PLACEMENT_COLUMNS`, one row per instance of each
activity and planner, joined from the plan and simulate records by :mod:`stages.report.load`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pandas as pd

from stages.common.task import KINDS, names_where, task_kind
from stages.report import paper

#: Columns of the per-placement table (CSV / Parquet), in order.
PLACEMENT_COLUMNS = (
    "activity", "planner", "kind", "recording", "layout", "row", "column", "instance",
    "build_order", "i", "j", "k", "plan_status", "plan_failure_kind", "plan_failure_leg",
    "plan_failure_detail", "plan_repair",
    "plan_time_s", "plan_iterations", "mode2_episodes", "sim_status", "pos_err_m",
    "yaw_err_deg", "tilt_deg", "slip_m",
    "slip_rot_deg", "yaw_grasp_deg", "yaw_slip_deg", "yaw_tracking_deg", "yaw_release_deg",
    "disturbance_m", "collisions", "cause",
    "fail_timeline", "fail_time", "success",
)


def activity_summary(placements: pd.DataFrame) -> pd.DataFrame:
    """One row per (activity, planner): counts and the first failure.

    Two counts for walls, both in build order (the ``build_order`` column, else the
    instance index): ``placed_before_first_failure`` (ours): successful placements before
    the first placement that failed for any reason (plan or simulation);
    ``planned_before_first_plan_failure`` (the paper's count): instances before the first
    one the planner could not plan, whatever the simulator made of them.
    """
    rows: list[dict[str, Any]] = []
    for (act, planner), g in placements.groupby(["activity", "planner"], sort=True):
        g = g.sort_values("build_order" if "build_order" in g.columns else "instance")
        ok = g["success"].astype(bool).tolist()
        first_fail = next((i for i, v in enumerate(ok) if not v), None)
        placed = len(ok) if first_fail is None else first_fail
        planned_ok = (g["plan_status"] == "ok").tolist()
        first_plan_fail = next((i for i, v in enumerate(planned_ok) if not v), len(planned_ok))
        ff = g.iloc[first_fail] if first_fail is not None else None
        rows.append({
            "activity": act, "planner": planner, "kind": g["kind"].iloc[0],
            "recording": g["recording"].iloc[0], "layout": g["layout"].iloc[0],
            "row": g["row"].iloc[0], "column": g["column"].iloc[0],
            "instances": len(ok), "successes": int(sum(ok)),
            "placed_before_first_failure": placed,
            "planned_before_first_plan_failure": first_plan_fail,
            "all_succeeded": bool(all(ok)),
            "planned": int((g["plan_status"] == "ok").sum()),
            "infeasible": int((g["plan_status"] == "infeasible").sum()),
            "first_failure_instance": None if ff is None else int(ff["instance"]),
            "first_failure_cause": None if ff is None else str(ff["cause"]),
        })
    return pd.DataFrame(rows)


def _cell_value(s: pd.Series, kind: str) -> int | bool:
    return task_kind(kind).cell_value(s["placed_before_first_failure"], s["all_succeeded"])


def _cell_value_planner(s: pd.Series, kind: str) -> int | bool:
    """The paper's count: until the planner first fails (walls); every tile planned
    (ceilings)."""
    n = int(s.get("planned_before_first_plan_failure", s["placed_before_first_failure"]))
    return task_kind(kind).cell_value(n, n == int(s["instances"]))


def table1(summary: pd.DataFrame, planners: Sequence[str] = (paper.OURS, paper.BASELINE)
           ) -> pd.DataFrame:
    """Table I in long form: row, column, planner, ours (value), paper (value), kind."""
    out: list[dict[str, Any]] = []
    tagged = summary.dropna(subset=["row", "column"])
    for _, s in tagged.iterrows():
        if s["planner"] not in planners:
            continue
        out.append({
            "row": s["row"], "column": s["column"], "planner": s["planner"], "kind": s["kind"],
            "activity": s["activity"], "value": _cell_value(s, s["kind"]),
            "value_planner": _cell_value_planner(s, s["kind"]),
            "paper": paper.paper_cell(str(s["row"]), str(s["column"]), str(s["planner"])),
        })
    return pd.DataFrame(out, columns=["row", "column", "planner", "kind", "activity", "value",
                                      "value_planner", "paper"])


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and pd.isna(v)):
        return "-"
    if isinstance(v, (bool,)) or str(v) in ("True", "False"):
        return "✓" if str(v) == "True" else "✗"
    return str(v)


def table1_markdown(t1: pd.DataFrame) -> str:
    """Table I in the paper's arrangement: rows Demo 1-4; per column ours / baseline, each
    cell ``ours (paper)``; then the totals against the paper's."""
    if t1.empty:
        return "_No activity of this suite is tagged with a Table I cell._\n"
    cols = [c for c in (*paper.WALL_COLUMNS, *paper.CEILING_COLUMNS) if c in set(t1["column"])]
    cols += sorted(set(t1["column"]) - set(cols))
    rows = [r for r in paper.ROWS if r in set(t1["row"])] + sorted(set(t1["row"]) - set(paper.ROWS))
    head = ["Demonstration"] + [f"{c} {who}" for c in cols for who in ("Ours", "Baseline")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r]
        for c in cols:
            for planner in (paper.OURS, paper.BASELINE):
                m = t1[(t1["row"] == r) & (t1["column"] == c) & (t1["planner"] == planner)]
                if m.empty:
                    cells.append("")
                else:
                    cells.append(f"{_fmt(m['value'].iloc[0])} / "
                                 f"{_fmt(m['value_planner'].iloc[0])} "
                                 f"({_fmt(m['paper'].iloc[0])})")
        lines.append("| " + " | ".join(cells) + " |")
    tot = totals(t1)
    lines.append("")
    lines.append("Cells: any / planner (paper). *any*: bricks placed before the first "
                 "failure of any kind (plan or simulation); *planner*: the paper's count, "
                 "bricks until the planner first fails. Ceiling: every tile installed (✓) or "
                 "not (✗) / every tile planned.")
    lines.append("")
    lines.append("| total | ours: any failure | ours: planner's first failure | paper |")
    lines.append("|---|---|---|---|")
    for k, label in (("bricks_ours", "bricks, ScLERP+SEW"), ("bricks_baseline", "bricks, baseline"),
                     ("tiles_ours", "tiles, ScLERP+SEW"), ("tiles_baseline", "tiles, baseline")):
        lines.append(f"| {label} | {tot[k]['ours']} of {tot[k]['cells']} cells | "
                     f"{tot[k]['ours_planner']} | {tot[k]['paper']} |")
    return "\n".join(lines) + "\n"


def totals(t1: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """Our totals over the cells present, with the paper's over the same cells."""
    out: dict[str, dict[str, Any]] = {}
    for kind, unit in ((k.name, k.plural) for k in KINDS.values()):
        for planner, who in ((paper.OURS, "ours"), (paper.BASELINE, "baseline")):
            m = t1[(t1["kind"] == kind) & (t1["planner"] == planner)]
            ours = int(sum(int(v) for v in m["value"])) if not m.empty else 0
            col = "value_planner" if "value_planner" in m.columns else "value"
            ours_pl = int(sum(int(v) for v in m[col])) if not m.empty else 0
            pap = [p for p in m["paper"] if p is not None and not pd.isna(p)]
            out[f"{unit}_{who}"] = {"ours": ours, "ours_planner": ours_pl,
                                    "paper": int(sum(int(p) for p in pap)),
                                    "cells": int(len(m))}
    return out


def margin_markdown(placements: pd.DataFrame) -> str:
    """Brick placement margin per planner: |yaw error| median / p95 / max, slip in the
    fingers (position and rotation, median / max) and the median |part| of the yaw budget
    (``stages.simulate.metrics.yaw_budget``) over the attempted placements."""
    b = placements[placements["kind"].isin(names_where("fingers"))
                   & placements["yaw_err_deg"].notna()]
    if b.empty:
        return ""
    lines = ["| planner | placements | yaw median / p95 / max [deg] | slip median / max [mm] | "
             "slip rot. median / max [deg] | median yaw part [deg]: grasp, slip, tracking, "
             "release |", "|---|---|---|---|---|---|"]
    for planner, g in b.groupby("planner", sort=True):
        yaw = g["yaw_err_deg"].astype(float).abs()
        slip = 1e3 * g["slip_m"].astype(float)
        rot = g["slip_rot_deg"].astype(float)
        parts = ", ".join(f"{g[c].astype(float).abs().median():.2f}" for c in
                          ("yaw_grasp_deg", "yaw_slip_deg", "yaw_tracking_deg", "yaw_release_deg"))
        lines.append(f"| {planner} | {len(g)} | {yaw.median():.2f} / {yaw.quantile(0.95):.2f} / "
                     f"{yaw.max():.2f} | {slip.median():.2f} / {slip.max():.2f} | "
                     f"{rot.median():.2f} / {rot.max():.2f} | {parts} |")
    return "\n".join(lines) + "\n"
