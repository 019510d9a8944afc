"""Report figures as PNG (matplotlib, Agg backend; imported lazily)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 100, "font.size": 9, "svg.hashsalt": "fixed"})
    return plt


def bricks_per_layout(summary: pd.DataFrame, path: Path) -> None:
    """Bar chart: bricks placed before the first failure, per activity and planner."""
    plt = _plt()
    walls = summary[summary["kind"] == "brick"]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.5 * len(walls)), 3.2))
    if walls.empty:
        ax.text(0.5, 0.5, "no wall activities", ha="center", va="center")
    else:
        acts = sorted(walls["activity"].unique())
        planners = sorted(walls["planner"].unique())
        w = 0.8 / len(planners)
        x = np.arange(len(acts))
        for k, p in enumerate(planners):
            vals = [int(walls[(walls["activity"] == a) & (walls["planner"] == p)]
                        ["placed_before_first_failure"].sum()) for a in acts]
            ax.bar(x + k * w, vals, w, label=p)
        ax.set_xticks(x + 0.4 - w / 2, acts, rotation=45, ha="right")
        ax.set_ylabel("bricks placed before first failure")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def placement_errors(placements: pd.DataFrame, path: Path, pos_tol_m: float,
                     yaw_tol_deg: float) -> None:
    """Scatter of position vs yaw error for attempted brick placements, with thresholds."""
    plt = _plt()
    b = placements[(placements["kind"] == "brick") & placements["pos_err_m"].notna()]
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
            axes[0].plot(s["min_margin_rad"], lw=0.8, label=name)
        if "sew_rad" in s:
            axes[1].plot(s["sew_rad"], lw=0.8, label=name)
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
    for (a, p), g in placements.groupby(["activity", "planner"]):
        g = g.sort_values("instance")
        ax.plot(g["instance"], 1000 * g["plan_time_s"].astype(float), marker=".", lw=0.6,
                label=f"{a}/{p}")
    ax.set_xlabel("instance")
    ax.set_ylabel("plan time [ms]")
    if len(placements) and placements.groupby(["activity", "planner"]).ngroups <= 8:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
