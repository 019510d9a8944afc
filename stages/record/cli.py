"""``pipeline record``: record a demonstration in VR from the browser.

A click command the registry adds to ``pipeline`` (:data:`pipeline.registry.COMMANDS`)."""

from __future__ import annotations

from typing import Any

import click

from stages.common.task import TASK_KINDS


@click.command("record", short_help="Record a demonstration in VR from the browser (WebXR).",
             epilog="Examples: `pipeline record` (brick, the default suite's first wall); "
                    "`pipeline record --task tile`; `pipeline record --layout wall_l1_straight_x "
                    "--name my_take`; open the printed URL with `&emulate=quest` without a "
                    "headset; `--lan` for a headset on the network (docs/record.md).")
@click.option("--activity", default=None, help="Scene from this activity (any suite).")
@click.option("--layout", default=None, help="Scene from this layout (fixed base at the origin).")
@click.option("--task", type=click.Choice(list(TASK_KINDS)), default=None,
              help="Task kind (default brick): the default suite's first activity of it.")
@click.option("--name", default=None, help="Folder name of the first saved take in recordings/.")
@click.option("--port", type=int, default=8765, show_default=True, help="TCP port (0: any).")
@click.option("--lan", is_flag=True,
              help="Listen on the network with HTTPS (self-signed) instead of 127.0.0.1 only.")
@click.pass_obj
def record_cmd(obj: Any, activity: str | None, layout: str | None, task: str | None,
               name: str | None, port: int, lan: bool) -> None:
    """Serve the WebXR recording page for one task scene until Ctrl-C; print its URL."""
    from stages.record.server import run_cli

    if activity and layout:
        raise click.UsageError("give --activity or --layout, not both")
    run_cli(obj.root, activity, layout, task, name, port, lan)
