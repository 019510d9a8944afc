"""The ``pipeline`` command line (click).

stdout carries only results and ``--json``; progress bars and logs go to stderr. A user
error is one line on stderr and exit code 2 (the traceback only with ``-v``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import click

from pipeline.errors import EXIT_USER_ERROR, PipelineError


class _Ctx:
    def __init__(self, root: Path | None, verbose: int) -> None:
        self._root = root
        self.verbose = verbose

    @property
    def root(self) -> Path:
        from pipeline.config import find_root

        return self._root if self._root is not None else find_root()


def _console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


def _fail(exc: BaseException, verbose: int) -> None:
    if verbose:
        import traceback

        traceback.print_exception(exc, file=sys.stderr)
    msg = str(exc).replace("\n", " ")
    click.echo(f"error: {msg}", err=True)
    sys.exit(getattr(exc, "exit_code", EXIT_USER_ERROR))


class _Group(click.Group):
    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except PipelineError as exc:
            verbose = ctx.obj.verbose if isinstance(ctx.obj, _Ctx) else 0
            _fail(exc, verbose)
        except OSError as exc:  # the machine refused (read-only, full, permission): one line
            from pipeline.errors import os_fault

            verbose = ctx.obj.verbose if isinstance(ctx.obj, _Ctx) else 0
            _fail(os_fault(exc), verbose)


def _check_range(option: str, value: float | None, low: float, high: float = float("inf")
                 ) -> None:
    """Refuse an option value outside ``[low, high]`` (or not finite) with one line."""
    import math

    if value is not None and not (math.isfinite(value) or value == high == float("inf")) \
            or value is not None and not low <= value <= high:
        hi = "" if high == float("inf") else f" and <= {high:g}"
        raise PipelineError(f"{option}: {value!r} is out of range (must be >= {low:g}{hi})")


def _stage_names() -> str:
    """The registered stage names, without importing any stage (``--help`` stays instant)."""
    from pipeline.registry import STAGES

    return ", ".join(e.split(":")[0].split(".")[-2] for e in STAGES)


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("construction-demo-pipeline")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


_CONTEXT = {"max_content_width": 100, "help_option_names": ["-h", "--help"]}


@click.group(cls=_Group, context_settings=_CONTEXT,
             epilog="Start with `pipeline run all` (the default suite on the bundled recordings), "
                    "then open outputs/report/<suite>/index.html and run `pipeline audit`. "
                    "`pipeline COMMAND --help` shows each command's options and an example.")
@click.version_option(_version(), "--version", prog_name="pipeline",
                      message="%(prog)s %(version)s")
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Project root (default: the folder holding pipeline.toml above the cwd).")
@click.option("-v", "--verbose", count=True, help="More logging (-v info, -vv debug); tracebacks.")
@click.pass_context
def cli(ctx: click.Context, root: Path | None, verbose: int) -> None:
    """Turn one VR demonstration into robot motion for a whole construction activity."""
    ctx.obj = _Ctx(root, verbose)


@cli.command("run", short_help="Run the stale units of STAGES (or all) and what they need.",
             epilog="Stages: all, " + _stage_names() + ". Examples: `pipeline run all`; "
                    "`pipeline run plan --suite paper -j 2`; "
                    "`pipeline run all --dry-run`; `pipeline run simulate --force`.")
@click.argument("stages", nargs=-1)
@click.option("--force", is_flag=True, help="Rerun even up-to-date units.")
@click.option("--dry-run", is_flag=True, help="Only say what would run.")
@click.option("-j", "--jobs", type=int, default=1, show_default=True,
              help="Independent units run in this many worker processes.")
@click.option("--suite", default=None,
              help="Experiment suite from pipeline.toml (default: project.default_suite).")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="Where units run: local worker processes, or a Ray cluster (docs/ray.md).")
@click.option("--address", default=None, help="Ray cluster address (with --executor ray).")
@click.option("--wait", "wait_s", type=float, default=0.0,
              help="Wait up to this many seconds for another run's lock.")
@click.option("--json", "as_json", is_flag=True, help="Print the run report as JSON.")
@click.option("--robustness-k", "robustness_k", type=click.IntRange(min=0), default=None,
              help="Also run K seeded perturbations of every activity (default: the suite's "
                   "robustness_k, 0 if unset).")
@click.pass_obj
def run_cmd(obj: _Ctx, stages: tuple[str, ...], force: bool, dry_run: bool, jobs: int,
            suite: str | None, executor: str, address: str | None, wait_s: float,
            as_json: bool, robustness_k: int | None) -> None:
    """Run STAGES (or `all`) and everything upstream they need; only stale units run.

    STAGES are `all` or stage names (see the list below); a stage's units are its recordings,
    activities or activity/planner pairs of the selected suite.
    """
    from pipeline import logs, runner
    from pipeline.progress import RunProgress

    _check_range("-j/--jobs", jobs, 1, 4096)
    _check_range("--wait", wait_s, 0)
    root = obj.root
    console = _console()
    run_id = logs.new_run_id()
    log_file = root / "outputs" / "logs" / f"{run_id}.jsonl"
    logs.setup(None if dry_run else log_file, obj.verbose, console)
    t0 = time.perf_counter()
    with RunProgress(console, root, jobs) as prog:
        rep = runner.run(root, list(stages) or ["all"], suite=suite, force=force,
                         dry_run=dry_run, jobs=jobs, executor=executor, address=address,
                         verbose=obj.verbose, log_file=None if dry_run else log_file,
                         progress=None if dry_run else prog, wait_s=wait_s,
                         robustness_k=robustness_k)
    elapsed = time.perf_counter() - t0
    out = {
        "dry_run": dry_run,
        "ran": [{"unit": r.node_id, "ok": r.ok, "error": r.error,
                 "duration_s": round(r.duration_s, 3)} for r in rep.ran],
        "up_to_date": rep.skipped_fresh,
        ("would_run" if dry_run else "skipped_upstream_failed"): rep.blocked,
        **({"may_run": rep.pending} if dry_run else {}),
        "elapsed_s": round(elapsed, 3),
        "log": None if dry_run else str(log_file.relative_to(root)),
    }
    if as_json:
        click.echo(json.dumps(out, indent=1))
    elif dry_run:
        for n in rep.blocked:
            click.echo(f"would run  {n}")
        for n in rep.pending:
            click.echo(f"may run    {n}  (if an upstream unit's outputs change)")
        click.echo(f"{len(rep.blocked)} to run, {len(rep.pending)} pending upstream, "
                   f"{len(rep.skipped_fresh)} up to date")
    else:
        click.echo(_run_summary(root, suite, rep, elapsed, out["log"]))
    if rep.failed or rep.blocked and not dry_run:
        user = all(r.user_error for r in rep.failed)
        sys.exit(EXIT_USER_ERROR if user else 1)


def _run_summary(root: Path, suite: str | None, rep: Any, elapsed_s: float, log: str) -> str:
    """The end of a run: a table per stage (in pipeline order), the failures, where to look."""
    from pipeline.registry import STAGES

    order = {e.split(":")[0].split(".")[-2]: i for i, e in enumerate(STAGES)}
    rows: dict[str, list[float]] = {}
    for r in rep.ran:
        st = r.node_id.split("/", 1)[0]
        row = rows.setdefault(st, [0, 0, 0, 0.0])
        row[0 if r.ok else 1] += 1
        row[3] += r.duration_s
    for n in rep.skipped_fresh:
        rows.setdefault(n.split("/", 1)[0], [0, 0, 0, 0.0])[2] += 1
    lines = [f"{'stage':10s} {'ran':>5s} {'failed':>6s} {'fresh':>6s} {'unit time':>10s}"]
    for st in sorted(rows, key=lambda x: order.get(x, 99)):
        ran, failed, fresh, t = rows[st]
        lines.append(f"{st:10s} {ran:5d} {failed:6d} {fresh:6d} {t:9.1f}s")
    for r in sorted((r for r in rep.ran if not r.ok), key=lambda r: r.node_id):
        lines.append(f"FAILED {r.node_id}: {r.error}")
    for n in rep.blocked:
        lines.append(f"skipped {n} (upstream failed)")
    lines.append(f"{sum(r.ok for r in rep.ran)} ran, {len(rep.failed)} failed, "
                 f"{len(rep.skipped_fresh)} up to date in {elapsed_s:.1f} s; log {log}")
    try:
        from pipeline.project import load_project

        name = load_project(root, suite)[0].suite
    except Exception:  # noqa: BLE001 - the summary must not fail the run
        return "\n".join(lines)
    report = root / "outputs" / "report" / name / "index.html"
    if report.exists():
        opt = "" if suite is None else f" --suite {name}"
        lines.append(f"results: {report.relative_to(root)} (Table I: "
                     f"{report.with_name('table1.md').relative_to(root)}); failures: "
                     f"pipeline audit{opt}; recordings: pipeline view <activity>")
    return "\n".join(lines)


@cli.command("status", short_help="Every unit: up to date or stale, and why.",
             epilog="Example: `pipeline status --suite paper --json`.")
@click.option("--suite", default=None,
              help="Experiment suite from pipeline.toml (default: project.default_suite).")
@click.option("--json", "as_json", is_flag=True, help="Every unit with all its reasons, as JSON.")
@click.pass_obj
def status_cmd(obj: _Ctx, suite: str | None, as_json: bool) -> None:
    """Every unit: up to date or stale, and why."""
    from pipeline import runner
    from pipeline.project import load_project

    root = obj.root
    project, params = load_project(root, suite)
    graph = runner.build_graph(project, params)
    st = runner.evaluate(graph, list(graph.nodes), runner.load_hashcache(root))
    if as_json:
        rows = [{"unit": n, "stale": s.stale, "state": s.state, "reasons": s.reasons}
                for n, s in st.items()]
        click.echo(json.dumps(rows, indent=1))
        return
    for n, s in st.items():
        state = f"{s.state:10s}"
        click.echo(f"{state} {n}{_short_reasons(s.reasons)}")


def _short_reasons(reasons: list[str], width: int = 120) -> str:
    """Reasons on one short line: the first ones that fit, then how many more (all: --json).

    >>> _short_reasons(["params changed", "input " + "x" * 200 + " changed"], width=40)
    '  (params changed; +1 more, see --json)'
    """
    if not reasons:
        return ""
    shown: list[str] = []
    for r in reasons:
        r = r if len(r) <= width else r[: width - 3] + "..."
        if shown and len("; ".join([*shown, r])) > width:
            break
        shown.append(r)
    more = len(reasons) - len(shown)
    return f"  ({'; '.join(shown)}{f'; +{more} more, see --json' if more else ''})"


@cli.command("verify", short_help="Re-hash every output against its manifest.",
             epilog="Example: `pipeline verify` (exit 1 when anything is missing or modified).")
@click.option("--json", "as_json", is_flag=True, help="The problems as JSON.")
@click.pass_obj
def verify_cmd(obj: _Ctx, as_json: bool) -> None:
    """Re-hash every output against its manifest; non-zero exit if anything is off."""
    from pipeline import verify

    problems, checked = verify.verify(obj.root)
    if as_json:
        click.echo(json.dumps({"checked": checked, "problems": problems}, indent=1))
    else:
        for p in problems:
            click.echo(f"{p['kind']:9s} {p['path']}  {p['detail']}")
        click.echo(f"{checked} outputs checked, {len(problems)} problems")
    if problems:
        sys.exit(1)


@cli.command("params", short_help="Every effective stage parameter, its source, unit and doc.",
             epilog="Examples: `pipeline params plan`; `pipeline params --changed`; "
                    "`pipeline params simulate --json`.")
@click.argument("stage", required=False)
@click.option("--suite", default=None,
              help="Suite whose activity overrides to show (default: project.default_suite).")
@click.option("--changed", is_flag=True, help="Only values not at their default.")
@click.option("--json", "as_json", is_flag=True, help="Every row as JSON.")
@click.pass_obj
def params_cmd(obj: _Ctx, stage: str | None, suite: str | None, changed: bool,
               as_json: bool) -> None:
    """Every effective parameter of STAGE (default: all stages): value, source (default /
    pipeline.toml / suite), unit and documentation. The stage's Params dataclass is the one
    source of defaults; pipeline.toml holds only what the project changes."""
    from pipeline.project import effective_params, load_project

    project, params = load_project(obj.root, suite)
    rows = effective_params(project, params, stage)
    if changed:
        rows = [r for r in rows if r["source"] != "default"]
    if as_json:
        click.echo(json.dumps(rows, indent=1, default=str))
        return
    for r in rows:
        unit = f" [{r['unit']}]" if r["unit"] else ""
        click.echo(f"{r['stage']}.{r['key']} = {r['value']!r}{unit}  ({r['source']})\n"
                   f"    {r['doc']}")


@cli.command("show", short_help="A readable summary of any artifact the project writes.",
             epilog="Examples: `pipeline show outputs/simulate/<activity>/sclerp_sew.mcap`; "
                    "`pipeline show outputs/report/default/summary.csv`.")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="The summary as JSON.")
@click.pass_obj
def show_cmd(obj: _Ctx, path: Path, as_json: bool) -> None:
    """A readable summary of PATH: MCAP (channels, counts, time range, the stage's records),
    Rerun .rrd, manifests and JSON, CSV / Parquet tables, the HTML report, Markdown, PNG."""
    from pipeline import show

    info = show.describe(path)
    if as_json:
        click.echo(json.dumps(info, indent=1, default=str))
    else:
        click.echo(show.render(info))


@cli.command("view", short_help="Open a unit's Rerun recordings (all stages of its chain).",
             epilog="Examples: `pipeline view brick_demo_1` (a recording); `pipeline view "
                    "wall_l1-brick_demo_1 --timeline sim_time --at 12.5`; `--web` for a browser.")
@click.argument("unit", required=False)
@click.option("--suite", default=None,
              help="Suite whose units to search first (default: every suite, default first).")
@click.option("--web", is_flag=True, help="Serve the web viewer on 127.0.0.1 instead.")
@click.option("--open", "open_browser", is_flag=True, help="With --web: also open a browser.")
@click.option("--print-only", is_flag=True, help="Print the command instead of running it.")
@click.option("--timeline", default=None, help="Timeline to focus (e.g. sim_time, plan_step).")
@click.option("--at", type=float, default=None, help="Position on --timeline to open at.")
@click.pass_obj
def view_cmd(obj: _Ctx, unit: str | None, suite: str | None, web: bool, open_browser: bool,
             print_only: bool, timeline: str | None, at: float | None) -> None:
    """Open UNIT's Rerun recordings together (all stages of its chain).

    UNIT is a recording name (ingest, segment) or an activity name (instances, plan,
    simulate), as `pipeline status` lists them; without it, the first activity of the suite.
    Rerun's usage analytics are off for the viewer started here (see README, "Rerun").
    """
    from pipeline import view

    if at is not None:
        _check_range("--at", at, 0, view.MAX_AT_S)
        if timeline is None:
            raise PipelineError("--at needs --timeline (e.g. --timeline sim_time)")
    cmd = view.command(obj.root, unit, web, timeline, at, suite=suite, open_browser=open_browser)
    if print_only:
        click.echo(" ".join(cmd))
        return
    sys.exit(view.launch(cmd, obj.root))


def _add_registered_commands() -> None:
    """Commands that stages bring (:data:`pipeline.registry.COMMANDS`): ``pipeline`` knows
    none of them by name. Their modules are small click shells (heavy imports inside)."""
    import importlib

    from pipeline.registry import COMMANDS

    for entry in COMMANDS:
        mod_name, attr = entry.split(":")
        cli.add_command(getattr(importlib.import_module(mod_name), attr))


_add_registered_commands()


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="pipeline")


if __name__ == "__main__":
    main()
