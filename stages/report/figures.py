"""Report figures as PNG (matplotlib, Agg backend; imported lazily)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from stages.common.task import names_where

#: One caption per figure file: what is plotted and how to read it.
CAPTIONS = {
    "bricks_per_layout.png": (
        "Bricks placed before the first failure, per wall activity: solid bars are this run "
        "(one per planner), hatched bars beside them the paper's Table I figure for the same "
        "demonstration and layout (only for activities tagged with a Table I cell)."),
    "placement_errors.png": (
        "Position vs |yaw| error of every attempted brick placement; the dashed and dotted "
        "lines are the success thresholds."),
    "joint_margins.png": (
        "Top: the smallest distance of any joint to its limit over every planned row (all "
        "instances back to back on the plan_step counter of the Rerun view); dashed: the "
        "SEW switch margin, dotted: the stop margin. Bottom: the SEW angle on the same steps "
        "(sampled)."),
    "plan_time.png": (
        "Wall-clock planning time per instance (log scale; a measurement on this machine, "
        "not part of the cached results)."),
}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 100, "font.size": 9, "svg.hashsalt": "fixed"})
    return plt


def bricks_per_layout(summary: pd.DataFrame, path: Path) -> None:
    """Bar chart: bricks placed before the first failure, per activity and planner, with the
    paper's figure beside ours where the activity is tagged with a Table I cell."""
    from stages.report.paper import paper_cell

    plt = _plt()
    walls = summary[summary["kind"].isin(names_where("counts_objects"))]
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * len(walls)), 3.4))
    if walls.empty:
        ax.text(0.5, 0.5, "no wall activities", ha="center", va="center")
    else:
        acts = sorted(walls["activity"].unique())
        planners = sorted(walls["planner"].unique())
        w = 0.8 / (2 * len(planners))
        x = np.arange(len(acts))
        for k, p in enumerate(planners):
            color = f"C{k}"
            ours, theirs = [], []
            for a in acts:
                g = walls[(walls["activity"] == a) & (walls["planner"] == p)]
                ours.append(int(g["placed_before_first_failure"].sum()))
                cell = None
                if len(g) and pd.notna(g["row"].iloc[0]) and pd.notna(g["column"].iloc[0]):
                    cell = paper_cell(str(g["row"].iloc[0]), str(g["column"].iloc[0]), p)
                theirs.append(np.nan if cell is None else float(cell))
            bars = ax.bar(x + 2 * k * w, ours, w, color=color, label=f"{p} (this run)")
            ax.bar_label(bars, fontsize=7)
            if np.isfinite(theirs).any():
                bars = ax.bar(x + (2 * k + 1) * w, theirs, w, color="white", edgecolor=color,
                              hatch="//", label=f"{p} (paper)")
                ax.bar_label(bars, labels=["" if not np.isfinite(v) else f"{v:.0f}"
                                           for v in theirs], fontsize=7)
        ax.set_xticks(x + 0.4 - w / 2, acts, rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("bricks placed before first failure")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def placement_errors(placements: pd.DataFrame, path: Path, pos_tol_m: float,
                     yaw_tol_deg: float) -> None:
    """Scatter of position vs yaw error for attempted brick placements, with thresholds."""
    plt = _plt()
    b = placements[placements["kind"].isin(names_where("fingers"))
                   & placements["pos_err_m"].notna()]
    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    for p, g in b.groupby("planner"):
        ax.scatter(1000 * g["pos_err_m"].astype(float), g["yaw_err_deg"].astype(float).abs(),
                   s=12, label=str(p))
    ax.axvline(1000 * pos_tol_m, color="k", ls="--", lw=0.8)
    ax.axhline(yaw_tol_deg, color="k", ls=":", lw=0.8)
    ax.set_xlabel("position error [mm]")
    ax.set_ylabel("|yaw error| [deg]")
    ax.set_title(f"thresholds {1000 * pos_tol_m:.1f} mm / {yaw_tol_deg:.0f} deg")
    if not b.empty:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def joint_margins(series: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Per planner: the smallest joint margin to a limit and the SEW angle over plan steps."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
    for name, s in sorted(series.items()):
        if "min_margin_rad" in s:
            axes[0].plot(np.arange(len(s["min_margin_rad"])), s["min_margin_rad"], lw=0.8,
                         label=name)
        if "sew_rad" in s:
            x = s.get("sew_step", np.arange(len(s["sew_rad"])))
            axes[1].plot(x, s["sew_rad"], lw=0.8, label=name)
    axes[0].set_ylabel("min joint margin [rad]")
    axes[0].axhline(0.2, color="k", ls="--", lw=0.6)
    axes[0].axhline(0.01, color="r", ls=":", lw=0.6)
    axes[1].set_ylabel("SEW angle [rad]")
    axes[1].set_xlabel("plan step")
    if series:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def plan_time(placements: pd.DataFrame, path: Path) -> None:
    """Plan time per instance, per planner."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3))
    any_pos = False
    for (a, p), g in placements.groupby(["activity", "planner"]):
        g = g.sort_values("instance")
        ms = 1000 * g["plan_time_s"].astype(float)
        ok = ms > 0
        any_pos |= bool(ok.any())
        ax.plot(g["instance"][ok], ms[ok], marker=".", lw=0.6, label=f"{a}/{p}")
    if any_pos:
        ax.set_yscale("log")
    ax.set_xlabel("instance")
    ax.set_ylabel("plan time [ms] (log)")
    if len(placements) and placements.groupby(["activity", "planner"]).ngroups <= 8:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
