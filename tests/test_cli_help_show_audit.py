"""What a newcomer meets first: help on every option, --version, `show` on every artifact type
the project writes, `audit` grouped and fast (from the report's audit.json), short `status`."""

from __future__ import annotations

import doctest
import importlib
import json
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import cli


@pytest.mark.parametrize("name", ["pipeline.cli", "stages.report.audit", "stages.report.readme"])
def test_docstring_examples(name: str) -> None:
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0


def test_every_option_of_every_command_has_help() -> None:
    import click

    missing = []
    for name, cmd in cli.commands.items():
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.help:
                missing.append(f"{name} {p.opts[0]}")
        assert cmd.epilog and "xample" in cmd.epilog or name == "audit", name
    assert missing == []


def test_version_and_stage_names_in_run_help() -> None:
    r = CliRunner().invoke(cli, ["--version"])
    assert r.exit_code == 0 and r.output.startswith("pipeline ")
    r = CliRunner().invoke(cli, ["run", "--help"])
    for stage in ("ingest", "segment", "instances", "plan", "simulate", "report"):
        assert stage in r.output
    r = CliRunner().invoke(cli, ["--help"])
    listing = r.output.split("Commands:", 1)[1]
    assert "..." not in listing  # no cut descriptions in the command list


def test_show_reads_the_reports_own_files(tmp_path: Path) -> None:
    df = pd.DataFrame({"activity": ["a", "b"], "successes": [3, 1]})
    df.to_csv(tmp_path / "summary.csv", index=False)
    df.to_parquet(tmp_path / "placements.parquet")
    (tmp_path / "index.html").write_text(
        "<html><head><title>Results</title></head><body><h1>Table I</h1><table></table>"
        "<img src='data:image/png;base64,AA'></body></html>")
    (tmp_path / "table1.md").write_text("# Table I\n| a | b |\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(2, 1), dpi=100)
    fig.savefig(tmp_path / "fig.png")
    plt.close(fig)
    for name, needle in (("summary.csv", "2 rows, 2 columns"),
                         ("placements.parquet", "successes"),
                         ("index.html", "title 'Results'"),
                         ("table1.md", "Table I"),
                         ("fig.png", "200 x 100 px")):
        r = CliRunner().invoke(cli, ["show", str(tmp_path / name)])
        assert r.exit_code == 0, (name, r.output)
        assert needle in r.output, (name, r.output)
    (tmp_path / "bad.csv").write_bytes(b'a,b\n"unterminated\n')
    r = CliRunner().invoke(cli, ["show", str(tmp_path / "bad.csv")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "bad.csv" in r.output


def test_audit_groups_causes_and_reads_the_report(tmp_path: Path) -> None:
    from stages.report.audit import _report_audit, group_rows

    rows = [{"activity": "w", "planner": p, "instance": i, "leg": None, "plan_status": "ok",
             "sim_status": "failed", "cause": f"yaw error {2 + i / 10:.2f} deg",
             "view": f"pipeline view w --timeline sim_time --at {i}.0"}
            for p in ("sclerp", "sclerp_sew") for i in range(3)]
    rows.append({**rows[0], "cause": "plan joint_limit (joint 5) in leg guide_4: at limits"})
    groups = group_rows(rows)
    assert [(g["cause"], g["count"]) for g in groups] == [
        ("yaw error # deg", 6), ("plan joint_limit (joint #) in leg guide_#", 1)]
    assert groups[0]["activities"] == ["w/sclerp", "w/sclerp_sew"]

    # the report's audit.json is used only while it is newer than the outputs it came from
    rep = tmp_path / "outputs" / "report" / "s"
    rep.mkdir(parents=True)
    acts = [{"name": "w", "planners": ["sclerp"]}]
    from stages.report.paths import unit_paths

    for k, rel in unit_paths("w", "sclerp").items():
        if k in ("plan", "simulate"):
            (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / rel).write_bytes(b"x")
    import os
    import time

    (rep / "audit.json").write_text(json.dumps(rows))
    assert _report_audit(tmp_path, "s", acts) == rows
    later = time.time() + 10
    sim = tmp_path / unit_paths("w", "sclerp")["simulate"]
    os.utime(sim, (later, later))
    assert _report_audit(tmp_path, "s", acts) is None
