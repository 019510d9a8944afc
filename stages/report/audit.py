"""``pipeline audit``: every failed or skipped placement, its cause, and how to see it."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pandas as pd


def audit_rows(placements: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows for failed / not-attempted placements with the ``pipeline view`` command."""
    out: list[dict[str, Any]] = []
    bad = placements[~placements["success"].astype(bool)]
    for _, r in bad.sort_values(["activity", "planner", "instance"]).iterrows():
        tl, tt = r["fail_timeline"], r["fail_time"]
        view = f"pipeline view {r['activity']}/{r['planner']}"  # that planner's files only
        if isinstance(tl, str) and tt is not None and pd.notna(tt):
            view += f" --timeline {tl} --at {float(tt):.3f}"
        out.append({
            "activity": r["activity"], "planner": r["planner"], "instance": int(r["instance"]),
            "leg": r["plan_failure_leg"] if isinstance(r["plan_failure_leg"], str) else None,
            "plan_status": r["plan_status"], "sim_status": r["sim_status"],
            "cause": r["cause"], "view": view,
        })
    return out


def cause_group(cause: str) -> str:
    """The kind of a failure cause, for grouping: its text before the first ``:`` with the
    numbers taken out.

    >>> cause_group("plan joint_limit (joint 5) in leg guide_4: joint(s) [5] at their limits")
    'plan joint_limit (joint #) in leg guide_#'
    >>> cause_group("yaw error 2.25 deg")
    'yaw error # deg'
    """
    head = str(cause).split(":", 1)[0]
    return re.sub(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", "#", head).strip()


def group_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cause group, most frequent first: count, activities, the first row."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(cause_group(r["cause"]), []).append(r)
    out = [{"cause": k, "count": len(v),
            "activities": sorted({f"{r['activity']}/{r['planner']}" for r in v}),
            "first": v[0]} for k, v in groups.items()]
    return sorted(out, key=lambda g: (-g["count"], g["cause"]))


def _report_audit(root: Path, suite: str, activities: list[dict[str, Any]]
                  ) -> list[dict[str, Any]] | None:
    """The report stage's ``audit.json`` when it is newer than every plan and simulate output
    it was made from (None otherwise: the caller recomputes)."""
    from stages.report.paths import unit_paths

    path = root / "outputs" / "report" / suite / "audit.json"
    if not path.is_file():
        return None
    made = path.stat().st_mtime
    for a in activities:
        for pl in a["planners"]:
            for k, rel in unit_paths(a["name"], pl).items():
                p = root / rel
                if k in ("plan", "simulate") and (not p.exists() or p.stat().st_mtime > made):
                    return None
    try:
        rows = json.loads(path.read_text())
    except ValueError:
        return None
    return rows if isinstance(rows, list) else None


def audit(root: Path, suite: str | None = None) -> list[dict[str, Any]]:
    """Audit rows of a suite: the report's ``audit.json`` when it is current (fast), else
    recomputed from the plan and simulate outputs."""
    from pipeline.errors import PipelineError
    from pipeline.project import load_project
    from stages.report.load import load_placements
    from stages.report.paths import unit_paths

    project, _ = load_project(root, suite)
    rows = _report_audit(root, project.suite, list(project.activities))
    if rows is not None:
        return rows
    missing = [p for a in project.activities for pl in a["planners"]
               for k, p in unit_paths(a["name"], pl).items()
               if k in ("plan", "simulate") and not (root / p).exists()]
    if missing:
        raise PipelineError(f"{missing[0]} does not exist yet: run `pipeline run all"
                            f"{' --suite ' + suite if suite else ''}` first")
    df, _ = load_placements(root, project.activities)
    return audit_rows(df)
