"""Robustness runs in the report: per Table I cell, the deterministic figure against K runs.

A suite run with ``robustness_k = K`` (``pipeline run --robustness-k K``) holds, next to each
activity ``a``, K perturbed copies ``a~r1 .. a~rK`` (``pipeline.config.robustness_copies``;
their ``perturb`` table names ``a`` and its Table I cell). For each cell and planner this
module gives the deterministic value, the K values, and the success rate over the K runs
with a 95 % **Wilson score interval**:

* walls: the rate is bricks placed before the first failure over the bricks of the layout,
  pooled over the K runs (``n = K x instances``); the interval is scaled to bricks;
* ceilings: the rate is activities with every tile installed over the K runs (``n = K``).

The pooled Wilson interval treats the placements as independent trials; they are not (a
failure ends the count), so it is narrower than the run-to-run spread would suggest when K is
small: the K values are shown next to it, and the plot shows their distribution. Totals pool
every cell of a kind and planner the same way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from stages.common.task import task_kind
from stages.report import paper

#: z of the two-sided 95 % interval.
Z95 = 1.959963984540054
COLUMNS = ("row", "column", "planner", "kind", "activity", "instances", "deterministic",
           "k", "values", "rate", "lo", "hi", "lo_count", "hi_count", "det_inside")


def wilson(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``.

    Example:
        >>> [round(v, 4) for v in wilson(8, 10)]
        [0.4902, 0.9433]
        >>> wilson(0, 0)
        (0.0, 1.0)
    """
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _value(s: pd.Series) -> float:
    return float(task_kind(str(s["kind"])).cell_value(s["placed_before_first_failure"],
                                                      s["all_succeeded"]))


def robustness_table(summary: pd.DataFrame, activities: Sequence[Mapping[str, Any]]
                     ) -> pd.DataFrame:
    """One row per (Table I cell, planner) that has robustness copies (see module docstring).

    Args:
        summary: :func:`stages.report.core.activity_summary` of the suite (copies included).
        activities: the suite's activities (copies carry ``perturb = {of, k, table, ...}``).

    Returns:
        Columns :data:`COLUMNS`; empty when the suite has no copies.
    """
    copies: dict[str, list[str]] = {}
    cell: dict[str, Mapping[str, Any]] = {}
    for a in activities:
        p = a.get("perturb")
        if p:
            copies.setdefault(str(p["of"]), []).append(str(a["name"]))
            cell[str(p["of"])] = p.get("table") or {}
    rows: list[dict[str, Any]] = []
    by = {(r["activity"], r["planner"]): r for _, r in summary.iterrows()}
    for base, names in copies.items():
        planners = sorted({pl for (act, pl) in by if act == base})
        for pl in planners:
            det = by[(base, pl)]
            runs = [by[(n, pl)] for n in names if (n, pl) in by]
            kind = str(det["kind"])
            n_inst = int(det["instances"]) if task_kind(kind).counts_objects else 1
            vals = [_value(r) for r in runs]
            n = len(vals) * n_inst
            lo, hi = wilson(sum(vals), n)
            d = _value(det)
            rows.append({
                "row": cell[base].get("row"), "column": cell[base].get("column"),
                "planner": pl, "kind": kind, "activity": base, "instances": n_inst,
                "deterministic": d, "k": len(vals), "values": vals,
                "rate": sum(vals) / n if n else float("nan"), "lo": lo, "hi": hi,
                "lo_count": lo * n_inst, "hi_count": hi * n_inst,
                "det_inside": bool(lo - 1e-12 <= d / n_inst <= hi + 1e-12),
            })
    return pd.DataFrame(rows, columns=list(COLUMNS))


def robustness_totals(rt: pd.DataFrame) -> pd.DataFrame:
    """Per kind and planner: deterministic total, mean total over the runs, pooled interval
    scaled to the total, and whether the deterministic total is inside."""
    out: list[dict[str, Any]] = []
    for (kind, pl), g in rt.groupby(["kind", "planner"], sort=True):
        n_tot = int(g["instances"].sum())
        succ = float(sum(sum(v) for v in g["values"]))
        n = int(sum(len(v) * i for v, i in zip(g["values"], g["instances"], strict=True)))
        lo, hi = wilson(succ, n)
        det = float(g["deterministic"].sum())
        out.append({"kind": kind, "planner": pl, "cells": len(g), "out_of": n_tot,
                    "deterministic": det, "mean": succ / n * n_tot if n else float("nan"),
                    "lo": lo * n_tot, "hi": hi * n_tot,
                    "det_inside": bool(lo * n_tot - 1e-9 <= det <= hi * n_tot + 1e-9)})
    return pd.DataFrame(out, columns=["kind", "planner", "cells", "out_of", "deterministic",
                                      "mean", "lo", "hi", "det_inside"])


def _separated(tot: pd.DataFrame, kind: str) -> bool | None:
    a = tot[(tot["kind"] == kind) & (tot["planner"] == paper.OURS)]
    b = tot[(tot["kind"] == kind) & (tot["planner"] == paper.BASELINE)]
    if a.empty or b.empty:
        return None
    a, b = a.iloc[0], b.iloc[0]
    return bool(a["lo"] > b["hi"] or b["lo"] > a["hi"])


def robustness_markdown(rt: pd.DataFrame) -> str:
    """The robustness section: per cell and planner, then totals."""
    if rt.empty:
        return "_No robustness runs in this suite (`robustness_k` = 0)._\n"
    k = sorted(set(rt["k"]))
    lines = [f"K = {', '.join(str(v) for v in k)} seeded perturbations per activity "
             "(pile poses, frictions, goal pose, 1-ULP input noise; "
             "`pipeline.config.ROBUSTNESS_DEFAULTS`). 95 % Wilson score interval, pooled "
             "over the runs (stages/report/robustness.py).", "",
             "| cell | planner | deterministic | K runs | rate | 95 % interval | inside |",
             "|---|---|---|---|---|---|---|"]
    for _, r in rt.sort_values(["kind", "column", "row", "planner"]).iterrows():
        name = f"{r['row']} / {r['column']}" if r["row"] else str(r["activity"])
        if r["kind"] == "brick":
            det = f"{int(r['deterministic'])} of {r['instances']}"
            runs = ", ".join(str(int(v)) for v in r["values"])
            ci = f"{r['lo_count']:.1f} - {r['hi_count']:.1f} bricks"
        else:
            det = "✓" if r["deterministic"] else "✗"
            runs = " ".join("✓" if v else "✗" for v in r["values"])
            ci = f"{r['lo']:.2f} - {r['hi']:.2f}"
        lines.append(f"| {name} | {r['planner']} | {det} | {runs} | {r['rate']:.2f} | {ci} | "
                     f"{'yes' if r['det_inside'] else '**no**'} |")
    tot = robustness_totals(rt)
    lines += ["", "| total | planner | deterministic | mean over runs | 95 % interval | inside |",
              "|---|---|---|---|---|---|"]
    for _, t in tot.iterrows():
        tk = task_kind(str(t["kind"]))
        unit = tk.plural if tk.counts_objects else f"{tk.name} activities"
        lines.append(f"| {unit} ({t['cells']} cells, of {t['out_of']}) | {t['planner']} | "
                     f"{t['deterministic']:g} | {t['mean']:.1f} | {t['lo']:.1f} - {t['hi']:.1f}"
                     f" | {'yes' if t['det_inside'] else '**no**'} |")
    for kind, unit in (("brick", "bricks"), ("tile", "tiles")):
        sep = _separated(tot, kind)
        if sep is not None:
            lines.append("")
            lines.append(f"{unit}: the ScLERP+SEW and baseline total intervals "
                         f"{'do not overlap' if sep else '**overlap**'}.")
    return "\n".join(lines) + "\n"


def robustness_plot(rt: pd.DataFrame, path: Path) -> None:
    """Per cell and planner: the K run values (dots), their 95 % interval (bar) and the
    deterministic value (cross), as a fraction of the cell's instances."""
    from stages.report.figures import _plt

    plt = _plt()
    rt = rt.sort_values(["kind", "column", "row", "planner"]).reset_index(drop=True)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.35 * len(rt) + 2), 3.6))
    if rt.empty:
        ax.text(0.5, 0.5, "no robustness runs", ha="center", va="center")
    colors = {paper.OURS: "tab:blue", paper.BASELINE: "tab:orange"}
    for x, r in rt.iterrows():
        c = colors.get(r["planner"], "tab:gray")
        ax.plot([x, x], [r["lo"], r["hi"]], color=c, lw=3, alpha=0.4)
        ax.scatter([x] * len(r["values"]), [v / r["instances"] for v in r["values"]], s=10,
                   color=c, zorder=3)
        ax.scatter([x], [r["deterministic"] / r["instances"]], marker="x", s=40, color="k",
                   zorder=4)
    ax.set_xticks(range(len(rt)), [f"{r['row'] or ''} {r['column'] or r['activity']} "
                                   f"{'S' if r['planner'] == paper.OURS else 'B'}"
                                   for _, r in rt.iterrows()], rotation=60, ha="right",
                  fontsize=6)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("fraction placed / installed")
    ax.set_title("K perturbed runs (dots), 95 % Wilson interval (bar), deterministic (x)\n"
                 "S = ScLERP+SEW, B = baseline", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
