"""``pipeline ingest``: check (and convert) one recording folder anywhere on disk.

A click command the registry adds to ``pipeline`` (:data:`pipeline.registry.COMMANDS`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click


@click.command("ingest", short_help="Check (and convert) one recording folder, anywhere on disk.",
             epilog="Examples: `pipeline ingest ~/takes/brick_01 --init` (draft its "
                    "recording.toml), then `pipeline ingest ~/takes/brick_01 --out b.mcap`.")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also convert: write the canonical MCAP here.")
@click.option("--init", "init", is_flag=True,
              help="Draft PATH/recording.toml from the stream file (guesses commented).")
@click.option("--json", "as_json", is_flag=True, help="The validation report as JSON.")
@click.pass_obj
def ingest_cmd(obj: Any, path: Path, out: Path | None, init: bool, as_json: bool) -> None:
    """Check (and with --out, convert) one recording folder, anywhere on disk.

    Uses the project's pipeline.toml [stages.ingest] (found from --root or the current folder;
    built-in defaults when there is none).
    """
    from pipeline.errors import ConfigError
    from stages.ingest.stage import check_recording, init_recording, project_params

    try:
        root: Path | None = obj.root
    except ConfigError:
        root = None                      # no project: the built-in defaults
    params, where = project_params(root)
    if init:
        text = init_recording(path, params)
        click.echo(text)
        click.echo(f"written {Path(path) / 'recording.toml'}; check it with "
                   f"`pipeline ingest {path}`", err=True)
        return
    report = check_recording(path, out, params)
    report["params"] = where
    if as_json:
        click.echo(json.dumps(report, indent=1, default=str))
    else:
        click.echo(str(report))
