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


@click.group(cls=_Group)
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Project root (default: the folder holding pipeline.toml above the cwd).")
@click.option("-v", "--verbose", count=True, help="More logging (-v info, -vv debug); tracebacks.")
@click.pass_context
def cli(ctx: click.Context, root: Path | None, verbose: int) -> None:
    """Turn one VR demonstration into robot motion for a whole construction activity."""
    ctx.obj = _Ctx(root, verbose)


class _Bar:
    """Adapter from the runner's progress protocol to a rich Progress."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress

    def add(self, total: int) -> Any:
        task = self.progress.add_task("units", total=total)
        return lambda n=1: self.progress.advance(task, n)


@cli.command("run")
@click.argument("stages", nargs=-1)
@click.option("--force", is_flag=True, help="Rerun even up-to-date units.")
@click.option("--dry-run", is_flag=True, help="Only say what would run.")
@click.option("-j", "--jobs", type=int, default=1, show_default=True,
              help="Independent units run in this many worker processes.")
@click.option("--suite", default=None,
              help="Experiment suite from pipeline.toml (default: project.default_suite).")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True)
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
    """Run STAGES (or `all`) and everything upstream they need; only stale units run."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from pipeline import logs, runner

    root = obj.root
    console = _console()
    run_id = logs.new_run_id()
    log_file = root / "outputs" / "logs" / f"{run_id}.jsonl"
    logs.setup(None if dry_run else log_file, obj.verbose, console)
    t0 = time.perf_counter()
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console,
                  disable=not console.is_terminal) as prog:
        rep = runner.run(root, list(stages) or ["all"], suite=suite, force=force,
                         dry_run=dry_run, jobs=jobs, executor=executor, address=address,
                         verbose=obj.verbose, log_file=None if dry_run else log_file,
                         progress=_Bar(prog), wait_s=wait_s, robustness_k=robustness_k)
    elapsed = time.perf_counter() - t0
    out = {
        "dry_run": dry_run,
        "ran": [{"unit": r.node_id, "ok": r.ok, "error": r.error,
                 "duration_s": round(r.duration_s, 3)} for r in rep.ran],
        "up_to_date": rep.skipped_fresh,
        ("would_run" if dry_run else "skipped_upstream_failed"): rep.blocked,
        "elapsed_s": round(elapsed, 3),
        "log": None if dry_run else str(log_file.relative_to(root)),
    }
    if as_json:
        click.echo(json.dumps(out, indent=1))
    elif dry_run:
        for n in rep.blocked:
            click.echo(f"would run  {n}")
        click.echo(f"{len(rep.blocked)} to run, {len(rep.skipped_fresh)} up to date")
    else:
        for r in rep.ran:
            click.echo(f"{'ran   ' if r.ok else 'FAILED'} {r.node_id}"
                       f"  ({r.duration_s:.2f} s){'  ' + r.error if r.error else ''}")
        for n in rep.blocked:
            click.echo(f"skipped {n} (upstream failed)")
        click.echo(f"{sum(r.ok for r in rep.ran)} ran, {len(rep.failed)} failed, "
                   f"{len(rep.skipped_fresh)} up to date, {elapsed:.2f} s; log {out['log']}")
    if rep.failed or rep.blocked and not dry_run:
        user = all(r.user_error for r in rep.failed)
        sys.exit(EXIT_USER_ERROR if user else 1)


@cli.command("status")
@click.option("--suite", default=None)
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def status_cmd(obj: _Ctx, suite: str | None, as_json: bool) -> None:
    """Every unit: up to date or stale, and why."""
    from pipeline import runner

    root = obj.root
    project, params = runner.load_project(root, suite)
    graph = runner.build_graph(project, params)
    st = runner.evaluate(graph, list(graph.nodes), runner._load_hashcache(root))
    if as_json:
        rows = [{"unit": n, "stale": s.stale, "reasons": s.reasons} for n, s in st.items()]
        click.echo(json.dumps(rows, indent=1))
        return
    for n, s in st.items():
        state = "stale     " if s.stale else "up-to-date"
        why = f"  ({'; '.join(s.reasons)})" if s.reasons else ""
        click.echo(f"{state} {n}{why}")


@cli.command("verify")
@click.option("--json", "as_json", is_flag=True)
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


@cli.command("show")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def show_cmd(obj: _Ctx, path: Path, as_json: bool) -> None:
    """A readable summary of an artifact (MCAP channels, counts, time range, records)."""
    from pipeline import show

    info = show.describe(path)
    if as_json:
        click.echo(json.dumps(info, indent=1, default=str))
    else:
        click.echo(show.render(info))


@cli.command("ingest")
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also convert: write the canonical MCAP here.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def ingest_cmd(obj: _Ctx, path: Path, out: Path | None, as_json: bool) -> None:
    """Check (and with --out, convert) one recording folder, anywhere on disk."""
    from stages.ingest.stage import check_recording

    report = check_recording(path, out)
    if as_json:
        click.echo(json.dumps(report.to_dict() if hasattr(report, "to_dict") else report,
                              indent=1, default=str))
    else:
        click.echo(str(report))


@cli.command("view")
@click.argument("unit", required=False)
@click.option("--web", is_flag=True, help="Serve the web viewer on 127.0.0.1 instead.")
@click.option("--print-only", is_flag=True, help="Print the command instead of running it.")
@click.option("--timeline", default=None, help="Timeline to focus (e.g. sim_time, plan_step).")
@click.option("--at", type=float, default=None, help="Position on --timeline to open at.")
@click.pass_obj
def view_cmd(obj: _Ctx, unit: str | None, web: bool, print_only: bool, timeline: str | None,
             at: float | None) -> None:
    """Open a unit's Rerun recordings together (all stages of its chain)."""
    from pipeline import view

    cmd = view.command(obj.root, unit, web, timeline, at)
    if print_only:
        click.echo(" ".join(cmd))
        return
    view.launch(cmd)


@cli.command("audit")
@click.option("--suite", default=None)
@click.option("--json", "as_json", is_flag=True)
@click.pass_obj
def audit_cmd(obj: _Ctx, suite: str | None, as_json: bool) -> None:
    """Every failed or skipped placement with its cause and the command to see it."""
    from stages.report.audit import audit

    rows = audit(obj.root, suite)
    if as_json:
        click.echo(json.dumps(rows, indent=1, default=str))
        return
    for r in rows:
        click.echo(f"{r['activity']}/{r['planner']} #{r['instance']} {r.get('leg') or '-'}: "
                   f"{r['cause']}\n    {r['view']}")
    click.echo(f"{len(rows)} failed or skipped placements")


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="pipeline")


if __name__ == "__main__":
    main()
