"""End to end: the reduced `smoke` suite (one short wall, one 1x1 ceiling, both planners)
through every real stage, then the cache, a parameter change, the report's numbers and the
failure audit checked against the records they came from."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner
from conftest import copy_project, run_suite_subprocess, smoke_reference_run

from pipeline.cli import cli

ROOT = Path(__file__).resolve().parents[1]
SUITE = "smoke"


@pytest.fixture(scope="module")
def project(smoke_reference: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the session's smoke run (a fresh `pipeline run all` in its own process), moved
    to another folder: the cache must still hold there, and this test may change it."""
    p = tmp_path_factory.mktemp("e2e") / "project"
    shutil.copytree(smoke_reference, p, symlinks=True)
    return p


def run(project: Path, *args: str) -> dict:
    r = CliRunner().invoke(cli, ["--root", str(project), "run", *args, "--suite", SUITE,
                                 "--json"], catch_exceptions=False)
    assert r.exit_code in (0, 1, 2), r.output
    return json.loads(r.stdout)


@pytest.mark.slow
def test_smoke_suite_end_to_end(project: Path, smoke_reference: Path) -> None:
    from stages.plan.io import read_plan
    from stages.simulate.io import read_results

    out = smoke_reference_run(smoke_reference)
    assert not [r for r in out["ran"] if not r["ok"]], out["ran"]
    stages_ran = {r["unit"].split("/")[0] for r in out["ran"]}
    assert stages_ran == {"ingest", "segment", "instances", "plan", "simulate", "report"}

    rep = project / "outputs" / "report" / SUITE
    placements = pd.read_parquet(rep / "placements.parquet")
    summary = pd.read_csv(rep / "summary.csv")
    cfg_acts = {"smoke_wall-brick_demo_1", "smoke_ceiling-tile_demo_1"}
    assert set(summary["activity"]) == cfg_acts
    # every number of the report comes from the simulate and plan records
    for act in cfg_acts:
        for planner in ("sclerp_sew", "sclerp"):
            results = read_results(project / f"outputs/simulate/{act}/{planner}.mcap")
            plan = read_plan(project / f"outputs/plan/{act}/{planner}.mcap")
            rows = placements[(placements["activity"] == act) & (placements["planner"] == planner)]
            assert len(rows) == len(plan.instances)
            by_index = {r.index: r for r in results}
            ok = [bool(ip.status == "success" and by_index[ip.index].status == "success")
                  for ip in plan.instances]
            assert rows.sort_values("instance")["success"].tolist() == ok
            first_fail = next((i for i, v in enumerate(ok) if not v), len(ok))
            s = summary[(summary["activity"] == act) & (summary["planner"] == planner)].iloc[0]
            assert s["placed_before_first_failure"] == first_fail
            assert s["successes"] == sum(ok)
            for _, row in rows.iterrows():
                r = by_index[int(row["instance"])]
                if "pos_err_m" in r.metrics and r.metrics["pos_err_m"] is not None:
                    assert row["pos_err_m"] == pytest.approx(r.metrics["pos_err_m"])
    # the bundled tile demonstration, transferred to the smoke ceiling, installs its tile:
    # inserted without a frame collision (robot, pad rod or tile) and stably supported
    tile = read_results(project / "outputs/simulate/smoke_ceiling-tile_demo_1/sclerp_sew.mcap")
    assert [r.status for r in tile] == ["success"], [r.reason for r in tile]
    m = tile[0].metrics
    assert m["supported"] is True and not m["collided"]
    assert not [c for c in m["frame_contacts"] if c["collision"]]
    assert m["pos_err_m"] < 0.01
    t1 = pd.read_csv(rep / "table1.csv")
    assert set(t1["planner"]) == {"sclerp_sew", "sclerp"}
    t1md = (rep / "table1.md").read_text()
    assert "Demo 1" in t1md
    # the per-activity results table is there whether or not the suite has Table I tags
    assert "## Results per activity" in t1md and "`smoke_wall-brick_demo_1`" in t1md
    # what the site is: every activity's base stops (and its piles) in the report
    site = t1md.split("## Site: base stops and piles", 1)[1].split("\n## ", 1)[0]
    assert "| smoke_wall-brick_demo_1 | 1: (" in site
    html = (rep / "index.html").read_text()
    assert "data:image/png;base64," in html and "Failure audit" in html
    audit = json.loads((rep / "audit.json").read_text())
    assert len(audit) == int((~placements["success"].astype(bool)).sum())
    for a in audit:
        assert a["view"].startswith(f"pipeline view {a['activity']}")

    # nothing changed: nothing runs
    again = run(project, "all")
    assert again["ran"] == [] and len(again["up_to_date"]) == len(out["ran"])

    # one simulate parameter: only simulate and report rerun
    from stages.simulate.params import Params as SimParams

    cfg = project / "pipeline.toml"
    text = cfg.read_text()
    assert "\n[stages.simulate]\n" in text and "\nsettle_s =" not in text  # at its default
    cfg.write_text(text.replace("\n[stages.simulate]\n", "\n[stages.simulate]\nsettle_s = "
                                f"{SimParams().settle_s + 0.2}\n"))
    third = run(project, "all")
    assert {r["unit"].split("/")[0] for r in third["ran"]} <= {"simulate", "report"}
    assert {r["unit"].split("/")[0] for r in third["ran"]} >= {"simulate"}

    v = CliRunner().invoke(cli, ["--root", str(project), "verify"])
    assert v.exit_code == 0, v.output


#: The Ray test's suite: one activity of the smoke suite, as the smoke suite defines it.
RAY_SUITE, RAY_ACTIVITY = "ray_one", "smoke_wall-brick_demo_1"


def one_activity_project(dst: Path, suite: str, activity: str) -> tuple[Path, dict]:
    """A fresh project at ``dst`` whose suite ``suite`` is the smoke suite's ``activity`` alone,
    with only that activity's recording: every unit it runs is a unit of the smoke run (same
    id, same spec, same parameters), so its outputs must be the smoke reference's bytes."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    act = next(a for a in cfg["suites"][SUITE]["activities"] if a["name"] == activity)

    def toml(v: object) -> str:
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {toml(x)}" for k, x in v.items()) + " }"
        return json.dumps(v)  # strings and lists of strings: JSON is TOML here

    copy_project(dst, (act["recording"],))
    with (dst / "pipeline.toml").open("a") as f:
        f.write(f'\n[suites.{suite}]\ndescription = "{activity} alone"\n'
                f"[[suites.{suite}.activities]]\n"
                + "".join(f"{k} = {toml(v)}\n" for k, v in act.items()))
    return dst, act


@pytest.mark.slow(seconds=130)
def test_smoke_suite_through_ray_is_byte_identical(smoke_reference: Path,
                                                   tmp_path: Path) -> None:
    """One activity of the reduced suite (the short wall, both planners: every stage, two
    plan and two simulate units side by side) on a local Ray instance (2 CPUs) gives the
    local executor's bytes (same machine: byte identity is the claim here), and its report
    the reference's rows.

    Slimmed in session 6: it ran the whole smoke suite (27 units, 8 recordings) through Ray
    for the same claim; it now runs the 8 units of one activity (its recording only, so 1
    ingest and 1 segment unit instead of 8 + 8) and compares each with the same unit of the
    session's smoke reference; the report (its own suite here) is compared by its rows for
    the activity. Every stage still runs on Ray; the Ray executor's failures (task error,
    worker death, other code) are tests/test_ray_executor.py's. Cost: 267 s wall in session
    5's --durations of the suite (loaded machine) for 27 units; now 8 (1 ingest, 1 segment,
    1 instances, 2 plan, 2 simulate, 1 report: half the smoke run's plan and simulate units,
    1 of its 8 recordings). How to measure it:
    CPU seconds (user + sys, children included) of ``pytest -n 0 --timeout 0`` of this test
    (Ray's raylet and workers are children of the CLI process it starts)."""
    pytest.importorskip("ray")
    remote, act = one_activity_project(tmp_path / "ray", RAY_SUITE, RAY_ACTIVITY)
    run_suite_subprocess(remote, RAY_SUITE, "--executor", "ray", "-j", "2")

    def mcaps(p: Path) -> dict[str, bytes]:
        return {f.relative_to(p).as_posix(): f.read_bytes()
                for f in sorted((p / "outputs").rglob("*.mcap"))}

    rec, planners = act["recording"], act["planners"]
    a, b = mcaps(smoke_reference), mcaps(remote)
    units = {f"outputs/ingest/{rec}.mcap", f"outputs/segment/{rec}.mcap",
             f"outputs/instances/{RAY_ACTIVITY}.mcap",
             *(f"outputs/{s}/{RAY_ACTIVITY}/{p}.mcap" for s in ("plan", "simulate")
               for p in planners)}
    assert b.keys() == units | {f"outputs/report/{RAY_SUITE}/report.mcap"}
    assert len(planners) == 2 and units <= a.keys()
    assert [k for k in sorted(units) if a[k] != b[k]] == []
    for name, read in (("summary.csv", pd.read_csv), ("placements.parquet", pd.read_parquet)):
        ref = read(smoke_reference / "outputs/report" / SUITE / name)
        ref = ref[ref["activity"] == RAY_ACTIVITY].reset_index(drop=True)
        got = read(remote / "outputs/report" / RAY_SUITE / name)
        assert len(ref) >= len(planners), name
        # by value: a column empty in this activity's rows (no failure cause) reads back as
        # float NaN alone but as text beside the other activity's causes
        pd.testing.assert_frame_equal(report_values(got), report_values(ref), check_exact=True)


def report_values(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` as Python values, every missing one None (dtypes left out of the comparison)."""
    return df.astype(object).where(df.notna(), None)
