"""``pipeline audit``: every failed or skipped placement, its cause, and how to see it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd


def audit_rows(placements: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows for failed / not-attempted placements with the ``pipeline view`` command."""
    out: list[dict[str, Any]] = []
    bad = placements[~placements["success"].astype(bool)]
    for _, r in bad.sort_values(["activity", "planner", "instance"]).iterrows():
        tl, tt = r["fail_timeline"], r["fail_time"]
        view = f"pipeline view {r['activity']}"
        if isinstance(tl, str) and tt is not None and pd.notna(tt):
            view += f" --timeline {tl} --at {float(tt):.3f}"
        out.append({
            "activity": r["activity"], "planner": r["planner"], "instance": int(r["instance"]),
            "leg": r["plan_failure_leg"] if isinstance(r["plan_failure_leg"], str) else None,
            "plan_status": r["plan_status"], "sim_status": r["sim_status"],
            "cause": r["cause"], "view": view,
        })
    return out


def audit(root: Path, suite: str | None = None) -> list[dict[str, Any]]:
    """Audit rows of a suite from the current outputs (needs plan and simulate outputs)."""
    from pipeline import runner
    from pipeline.errors import PipelineError
    from stages.report.load import load_placements
    from stages.report.paths import unit_paths

    project, _ = runner.load_project(root, suite)
    missing = [p for a in project.activities for pl in a["planners"]
               for k, p in unit_paths(a["name"], pl).items()
               if k in ("plan", "simulate") and not (root / p).exists()]
    if missing:
        raise PipelineError(f"{missing[0]} does not exist yet: run `pipeline run all"
                            f"{' --suite ' + suite if suite else ''}` first")
    df, _ = load_placements(root, project.activities)
    return audit_rows(df)
