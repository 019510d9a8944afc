"""The report stage: Table I, per-placement tables, figures, HTML page, failure audit.

Unit = the selected suite. Outputs under ``outputs/report/<suite>/``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.report.params import Params

FIGURES = ("bricks_per_layout.png", "placement_errors.png", "joint_margins.png")
#: Wall-clock planning times (from the plan stage's ``.timing.json`` leaves): leaf outputs
#: (``.timing.`` in the name: recorded under the manifest's stats, never hashed into a key),
#: kept out of every deterministic output (tables, HTML, MCAP).
TIMING = ("plan_time.timing.png", "plan_time.timing.csv")
#: Columns that hold wall-clock measurements (only in :data:`TIMING` files).
WALL_CLOCK_COLUMNS = ("plan_time_s",)
TABLES = ("table1.md", "table1.csv", "summary.csv", "placements.csv", "placements.parquet",
          "audit.json", "index.html", "report.mcap", "report.rrd")
#: Written only when the suite has robustness copies (``robustness_k`` > 0).
ROBUSTNESS = ("robustness.md", "robustness.csv", "robustness.png")


class ReportStage(Stage):
    name = "report"
    params_cls = Params
    upstream = ("instances", "plan", "simulate")

    def units(self, project: Project, params: Params) -> list[Unit]:
        from stages.report.paths import unit_paths

        if not project.activities:
            return []
        deps: list[str] = []
        for a in project.activities:
            for p in a["planners"]:
                up = unit_paths(a["name"], p)
                for k in ("instances", "plan", "simulate"):
                    if up[k] not in deps:
                        deps.append(up[k])
        base = f"outputs/report/{project.suite}"
        spec = {"suite": project.suite, "activities": [dict(a) for a in project.activities]}
        extra = ROBUSTNESS if any(a.get("perturb") for a in project.activities) else ()
        return [Unit(project.suite, deps=tuple(deps),
                     outs=tuple(f"{base}/{n}" for n in (*TABLES, *FIGURES, *TIMING, *extra)),
                     spec=spec,
                     recording_id=f"report_{project.suite}")]

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        from stages.report import core, figures, html, readme, robustness
        from stages.report.audit import audit_rows
        from stages.report.load import load_placements

        base = f"outputs/report/{unit.unit_id}"
        out = {n: io.out(f"{base}/{n}") for n in (*TABLES, *FIGURES, *TIMING)}
        activities = unit.spec["activities"]
        df, series = load_placements(io.project.root, activities)
        summary = core.activity_summary(df)
        t1 = core.table1(summary)
        md = core.table1_markdown(t1)
        # every suite's report has a results table, tagged with Table I cells or not
        md += "\n## Results per activity\n\n" + readme.results_table(summary) + "\n"
        md += "\n## Site: base stops and piles\n\n" + _site_markdown(io, activities)
        margin = core.margin_markdown(df)
        if margin:
            md += "\n## Placement margin (bricks)\n\n" + margin
        if any(a.get("perturb") for a in activities):
            rt = robustness.robustness_table(summary, activities)
            rob_md = robustness.robustness_markdown(rt)
            md += "\n## Robustness runs\n\n" + rob_md
            io.out(f"{base}/robustness.md").write_text(f"# Robustness runs\n\n{rob_md}")
            rt.to_csv(io.out(f"{base}/robustness.csv"), index=False)
            robustness.robustness_plot(rt, io.out(f"{base}/robustness.png"))
            out["robustness.png"] = io.out(f"{base}/robustness.png")
        diffs = list(params.differences)
        md_full = (f"# {params.title}\n\nSuite `{unit.unit_id}`.\n\n## Table I\n\n{md}\n"
                   "## What differs from the paper's setup\n\n"
                   + "".join(f"- {d}\n" for d in diffs))
        out["table1.md"].write_text(md_full)
        t1.to_csv(out["table1.csv"], index=False)
        summary.to_csv(out["summary.csv"], index=False)
        data = df.drop(columns=[c for c in WALL_CLOCK_COLUMNS if c in df.columns])
        data.to_csv(out["placements.csv"], index=False)
        data.to_parquet(out["placements.parquet"], index=False)
        keys = [c for c in ("activity", "planner", "instance") if c in df.columns]
        df[[*keys, *WALL_CLOCK_COLUMNS]].to_csv(out["plan_time.timing.csv"], index=False)
        rows = audit_rows(df)
        out["audit.json"].write_text(json.dumps(rows, indent=1, default=str) + "\n")
        figures.bricks_per_layout(summary, out["bricks_per_layout.png"])
        figures.placement_errors(df, out["placement_errors.png"], params.pos_tol_m,
                                 params.yaw_tol_deg)
        figures.joint_margins(series, out["joint_margins.png"])
        figures.plan_time(df, out["plan_time.timing.png"])
        figs = {n: out[n] for n in (*FIGURES, "robustness.png") if n in out}
        out["index.html"].write_text(html.page(params.title, md, diffs, figs, summary, rows,
                                               figures.CAPTIONS))
        _write_mcap(out["report.mcap"], io.meta, summary, t1, rows)
        _write_rrd(out["report.rrd"], unit.recording_id, summary, rows)
        tot = core.totals(t1)
        return {"activities": len(activities), "placements": len(df),
                "successes": int(df["success"].sum()) if len(df) else 0,
                "failures": len(rows), "totals": tot}

    def summarize(self, path: Path) -> dict[str, Any] | None:
        from pipeline.artifacts import McapReader

        r = McapReader(path)
        try:
            return {"activities": r.one_json("/report/summary")["rows"],
                    "table I": r.one_json("/report/table1")["rows"]}
        except Exception:  # noqa: BLE001
            return None


def _site_markdown(io: UnitIO, activities: list[dict[str, Any]]) -> str:
    """Each activity's base stops and automatically placed piles (its instances artifact)."""
    from stages.common.activity import read_instances
    from stages.instances.site import site_markdown
    from stages.report.paths import unit_paths

    rows = []
    for a in activities:
        acts = read_instances(io.dep(unit_paths(a["name"], a["planners"][0])["instances"]))
        rows.append((a["name"], acts.base_poses, acts.site))
    return site_markdown(rows)


def _write_mcap(path: Path, meta: dict[str, str], summary: Any, t1: Any,
                rows: list[dict[str, Any]]) -> None:
    from pipeline.artifacts import McapWriter

    with McapWriter(path, meta=meta) as w:
        w.json("/report/summary", {"rows": json.loads(summary.to_json(orient="records"))}, 0,
               "construction_pipeline.ReportSummary")
        w.json("/report/table1", {"rows": json.loads(t1.to_json(orient="records"))}, 0,
               "construction_pipeline.TableI")
        w.json("/report/audit", {"rows": rows}, 0, "construction_pipeline.Audit")


def _write_rrd(path: Path, recording_id: str, summary: Any, rows: list[dict[str, Any]]) -> None:
    import numpy as np
    import rerun as rr

    from pipeline.artifacts import open_rrd

    with open_rrd(path, recording_id) as rec:
        for planner, g in summary.groupby("planner"):
            rec.log(f"/report/{planner}/placed_before_first_failure",
                    rr.BarChart(np.asarray(g["placed_before_first_failure"], dtype=float)),
                    static=True)
        for k, r in enumerate(rows):
            rec.set_time("failure", sequence=k)
            rec.log("/report/audit", rr.TextLog(f"{r['activity']}/{r['planner']} "
                                                f"#{r['instance']}: {r['cause']}",
                                                level="WARN"))
