"""``pipeline audit``: failed placements grouped by cause, with how to see each.

A click command the registry adds to ``pipeline`` (:data:`pipeline.registry.COMMANDS`)."""

from __future__ import annotations

import json
from typing import Any

import click


@click.command("audit", short_help="Failed placements grouped by cause, with how to see each.")
@click.option("--suite", default=None,
              help="Experiment suite from pipeline.toml (default: project.default_suite).")
@click.option("--all", "show_all", is_flag=True,
              help="Every failed placement on its own line (default: one line per cause).")
@click.option("--json", "as_json", is_flag=True, help="Every row as JSON.")
@click.pass_obj
def audit_cmd(obj: Any, suite: str | None, show_all: bool, as_json: bool) -> None:
    """Failed or skipped placements, grouped by cause, with the command to see each.

    Reads the report's audit.json when it is current (fast), else the plan and simulate
    outputs. Example: `pipeline audit --suite paper --all`.
    """
    from stages.report.audit import audit, group_rows

    rows = audit(obj.root, suite)
    if as_json:
        click.echo(json.dumps(rows, indent=1, default=str))
        return
    if show_all:
        for r in rows:
            click.echo(f"{r['activity']}/{r['planner']} #{r['instance']} "
                       f"{r.get('leg') or '-'}: {r['cause']}\n    {r['view']}")
    else:
        for g in group_rows(rows):
            f = g["first"]
            acts = ", ".join(g["activities"][:3]) + (
                f" and {len(g['activities']) - 3} more" if len(g["activities"]) > 3 else "")
            click.echo(f"{g['count']:4d} x {g['cause']}  ({acts})\n"
                       f"       first: {f['activity']}/{f['planner']} #{f['instance']}: "
                       f"{f['cause']}\n       see it: {f['view']}")
    click.echo(f"{len(rows)} failed or skipped placements"
               + ("" if show_all or not rows else "; every row: pipeline audit --all"))
