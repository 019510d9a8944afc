"""Robustness runs in the report: per Table I cell, the deterministic figure against K runs.

A suite run with ``robustness_k = K`` (``pipeline run --robustness-k K``) holds, next to each
activity ``a``, K perturbed copies ``a~r1 .. a~rK`` (``pipeline.config.robustness_copies``;
their ``perturb`` table names ``a`` and its Table I cell). For each cell and planner this
module gives the deterministic value, the K values, and a 95 % interval over the K runs:

* walls: the value of a run is the bricks placed before the first failure; the interval is
  the **Student-t interval of the mean over the K runs** (``mean +- t(0.975, K-1) s / sqrt(K)``,
  clipped to 0 .. the layout's bricks). The run is the independent unit: within a run the
  placements are not independent trials (one failure ends the count; the bricks of a wall
  share the pile, the frictions and the goal offset of their copy), so a binomial interval
  pooled over bricks (``K x instances`` trials) would be far too narrow. The arc wall of the
  default suite at K = 5 (14, 16, 16, 6, 6 bricks, deterministic 15) shows it: pooled Wilson
  9.6 - 13.5 bricks, t interval 5.2 - 18.0.
* ceilings: the value of a run is 1 when every tile is installed, else 0; the runs are
  independent Bernoulli trials, so the interval is the **Wilson score interval** with ``n = K``.

Totals: walls, per run ``r`` the sum over the cells of a planner of copy ``r``'s bricks (each
copy of each activity has its own seed, so the K totals are independent draws), and the t
interval over those K totals; ceilings, the Wilson interval of the share installed pooled
over cells and runs (every (cell, run) is its own independent 0 / 1 trial), scaled to the
cells.
Both planners of copy ``r`` see the same perturbation, so the report also gives the paired
difference (ScLERP+SEW minus baseline) per run with its t interval: the comparison the
robustness runs are for. With K = 1 no interval is given (0 .. all).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from stages.common.task import KINDS, task_kind
from stages.report import paper
from stages.report.audit import cause_group

#: z of the two-sided 95 % interval.
Z95 = 1.959963984540054
COLUMNS = ("row", "column", "planner", "kind", "activity", "instances", "deterministic",
           "k", "values", "runs", "rate", "lo", "hi", "lo_count", "hi_count", "det_inside",
           "ends")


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


def t_interval(values: Sequence[float], lo_bound: float = -math.inf,
               hi_bound: float = math.inf, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean of ``values`` (independent runs), clipped to the bounds.

    Fewer than two values give the bounds (nothing is known about the spread).

    Example:
        >>> [round(v, 2) for v in t_interval([14, 16, 16, 6, 6], 0, 21)]
        [5.17, 18.03]
        >>> t_interval([3.0], 0, 21)
        (0, 21)
    """
    from scipy import stats

    v = [float(x) for x in values]
    if len(v) < 2:
        return lo_bound, hi_bound
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))
    half = float(stats.t.ppf(0.5 + level / 2.0, len(v) - 1)) * sd / math.sqrt(len(v))
    return max(lo_bound, m - half), min(hi_bound, m + half)


def _value(s: pd.Series) -> float:
    return float(task_kind(str(s["kind"])).cell_value(s["placed_before_first_failure"],
                                                      s["all_succeeded"]))


def _end(r: Mapping[str, Any]) -> str:
    """What ended one run of a cell: its first failure's cause group, or "complete"."""
    cause = r.get("first_failure_cause")
    if cause is None or (isinstance(cause, float) and math.isnan(cause)):
        return "complete"
    text = str(cause)
    return ("sim " + cause_group(text[5:]) if text.startswith("sim: ") else cause_group(text))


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
    kof: dict[str, int] = {}
    for a in activities:
        p = a.get("perturb")
        if p:
            copies.setdefault(str(p["of"]), []).append(str(a["name"]))
            kof[str(a["name"])] = int(p.get("k", len(copies[str(p["of"])])))
            cell[str(p["of"])] = p.get("table") or {}
    rows: list[dict[str, Any]] = []
    by = {(r["activity"], r["planner"]): r for _, r in summary.iterrows()}
    for base, names in copies.items():
        planners = sorted({pl for (act, pl) in by if act == base})
        for pl in planners:
            det = by[(base, pl)]
            have = [n for n in names if (n, pl) in by]
            runs = [by[(n, pl)] for n in have]
            run_k = [int(kof[n]) for n in have]
            kind = str(det["kind"])
            n_inst = int(det["instances"]) if task_kind(kind).counts_objects else 1
            vals = [_value(r) for r in runs]
            d = _value(det)
            if task_kind(kind).counts_objects:
                lo_c, hi_c = t_interval(vals, 0.0, float(n_inst))
                lo, hi = lo_c / n_inst, hi_c / n_inst
            else:
                lo, hi = wilson(sum(vals), len(vals))
                lo_c, hi_c = lo, hi
            rows.append({
                "row": cell[base].get("row"), "column": cell[base].get("column"),
                "planner": pl, "kind": kind, "activity": base, "instances": n_inst,
                "deterministic": d, "k": len(vals), "values": vals, "runs": run_k,
                "rate": sum(vals) / (len(vals) * n_inst) if vals else float("nan"),
                "lo": lo, "hi": hi, "lo_count": lo_c, "hi_count": hi_c,
                "det_inside": bool(lo - 1e-12 <= d / n_inst <= hi + 1e-12),
                "ends": [_end(det), *(_end(r) for r in runs)],
            })
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _run_totals(g: pd.DataFrame) -> dict[int, float]:
    """Per run index ``k``: the sum of the cells' values of copy ``k`` (only runs that every
    cell of ``g`` has, so the totals compare like with like)."""
    per = [dict(zip(r["runs"], r["values"], strict=True)) for _, r in g.iterrows()]
    common = set(per[0]) if per else set()
    for d in per[1:]:
        common &= set(d)
    return {k: float(sum(d[k] for d in per)) for k in sorted(common)}


def robustness_totals(rt: pd.DataFrame) -> pd.DataFrame:
    """Per kind and planner: deterministic total, the K run totals, their mean and 95 %
    interval (see the module docstring), and whether the deterministic total is inside."""
    out: list[dict[str, Any]] = []
    for (kind, pl), g in rt.groupby(["kind", "planner"], sort=True):
        n_tot = int(g["instances"].sum())
        tots = _run_totals(g)
        vals = list(tots.values())
        if task_kind(kind).counts_objects:
            lo, hi = t_interval(vals, 0.0, float(n_tot))
        else:
            lo, hi = (n_tot * x for x in wilson(sum(vals), len(vals) * n_tot))
        det = float(g["deterministic"].sum())
        out.append({"kind": kind, "planner": pl, "cells": len(g), "out_of": n_tot,
                    "deterministic": det, "totals": vals, "runs": list(tots),
                    "mean": sum(vals) / len(vals) if vals else float("nan"),
                    "lo": lo, "hi": hi,
                    "det_inside": bool(lo - 1e-9 <= det <= hi + 1e-9)})
    return pd.DataFrame(out, columns=["kind", "planner", "cells", "out_of", "deterministic",
                                      "totals", "runs", "mean", "lo", "hi", "det_inside"])


def paired_difference(tot: pd.DataFrame, kind: str) -> tuple[float, float, float, int] | None:
    """ScLERP+SEW minus baseline total, paired by run: (mean, lo, hi, K) or None."""
    a = tot[(tot["kind"] == kind) & (tot["planner"] == paper.OURS)]
    b = tot[(tot["kind"] == kind) & (tot["planner"] == paper.BASELINE)]
    if a.empty or b.empty:
        return None
    da = dict(zip(a.iloc[0]["runs"], a.iloc[0]["totals"], strict=True))
    db = dict(zip(b.iloc[0]["runs"], b.iloc[0]["totals"], strict=True))
    diff = [da[k] - db[k] for k in sorted(set(da) & set(db))]
    if not diff:
        return None
    lo, hi = t_interval(diff)
    return sum(diff) / len(diff), lo, hi, len(diff)


def _separated(tot: pd.DataFrame, kind: str) -> bool | None:
    a = tot[(tot["kind"] == kind) & (tot["planner"] == paper.OURS)]
    b = tot[(tot["kind"] == kind) & (tot["planner"] == paper.BASELINE)]
    if a.empty or b.empty:
        return None
    a, b = a.iloc[0], b.iloc[0]
    return bool(a["lo"] > b["hi"] or b["lo"] > a["hi"])


def _cell_label(r: pd.Series) -> str | None:
    """``"Demo 1 / Layout 1"`` for a Table I cell; None for an activity outside the table (its
    row and column are None in the activity's table, NaN in :func:`robustness_table`'s)."""
    row, col = r["row"], r["column"]
    if isinstance(row, str) and row and isinstance(col, str) and col:
        return f"{row} / {col}"
    return None


def robustness_markdown(rt: pd.DataFrame) -> str:
    """The robustness section: per cell and planner, then totals."""
    if rt.empty:
        return "_No robustness runs in this suite (`robustness_k` = 0)._\n"
    k = sorted(set(rt["k"]))
    lines = [f"K = {', '.join(str(v) for v in k)} seeded perturbations per activity "
             "(pile poses, frictions, goal pose, 1-ULP input noise; "
             "`pipeline.config.ROBUSTNESS_DEFAULTS`). 95 % intervals over the K runs: walls "
             "Student-t of the mean bricks, ceilings Wilson of the share of runs with every "
             "tile installed; totals: walls Student-t of the per-run totals, ceilings Wilson "
             "pooled over cells and runs "
             "(stages/report/robustness.py says why).", "",
             "| cell | planner | deterministic | K runs | rate | 95 % interval | inside |",
             "|---|---|---|---|---|---|---|"]
    for _, r in rt.sort_values(["kind", "column", "row", "planner"]).iterrows():
        name = _cell_label(r) or str(r["activity"])
        if task_kind(r["kind"]).counts_objects:
            det = f"{int(r['deterministic'])} of {r['instances']}"
            runs = ", ".join(str(int(v)) for v in r["values"])
            ci = f"{r['lo_count']:.1f} - {r['hi_count']:.1f} bricks"
        else:
            det = "✓" if r["deterministic"] else "✗"
            runs = " ".join("✓" if v else "✗" for v in r["values"])
            ci = f"{r['lo']:.2f} - {r['hi']:.2f}"
        lines.append(f"| {name} | {r['planner']} | {det} | {runs} | {r['rate']:.2f} | {ci} | "
                     f"{'yes' if r['det_inside'] else '**no**'} |")
    out = rt[~rt["det_inside"].astype(bool)]
    if len(out):
        lines += ["", "Cells whose deterministic count is outside its interval, and what ended "
                  "each run (the first failure's cause; the deterministic run first):", ""]
        for _, r in out.sort_values(["kind", "column", "row", "planner"]).iterrows():
            ends = list(r["ends"])
            copies = ", ".join(f"{c} x {ends[1:].count(c)}" for c in dict.fromkeys(ends[1:]))
            lines.append(f"- {_cell_label(r) or r['activity']}, {r['planner']}: deterministic "
                         f"{ends[0]}; copies {copies}")
    tot = robustness_totals(rt)
    lines += ["", "| total | planner | deterministic | mean over runs | 95 % interval | inside |",
              "|---|---|---|---|---|---|"]
    for _, t in tot.iterrows():
        tk = task_kind(str(t["kind"]))
        unit = tk.plural if tk.counts_objects else f"{tk.name} activities"
        lines.append(f"| {unit} ({t['cells']} cells, of {t['out_of']}) | {t['planner']} | "
                     f"{t['deterministic']:g} | {t['mean']:.1f} | {t['lo']:.1f} - {t['hi']:.1f}"
                     f" | {'yes' if t['det_inside'] else '**no**'} |")
    for kind, unit in ((k.name, k.plural) for k in KINDS.values()):
        sep = _separated(tot, kind)
        if sep is not None:
            lines.append("")
            lines.append(f"{unit}: the ScLERP+SEW and baseline total intervals "
                         f"{'do not overlap' if sep else '**overlap**'}.")
        pd_ = paired_difference(tot, kind)
        if pd_ is not None and pd_[3] >= 2:
            m, lo, hi, n_runs = pd_
            lines.append(f"{unit}: ScLERP+SEW minus baseline, paired by run (K = {n_runs}): "
                         f"{m:+.1f} (95 % t interval {lo:+.1f} .. {hi:+.1f}).")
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
    ax.set_xticks(range(len(rt)), [f"{_cell_label(r) or r['activity']} "
                                   f"{'S' if r['planner'] == paper.OURS else 'B'}"
                                   for _, r in rt.iterrows()], rotation=60, ha="right",
                  fontsize=6)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("fraction placed / installed")
    ax.set_title("K perturbed runs (dots), 95 % interval (bar; walls t, ceilings Wilson), "
                 "deterministic (x)\n"
                 "S = ScLERP+SEW, B = baseline", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
