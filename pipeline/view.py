"""``pipeline view``: open a unit's Rerun recordings together.

The viewer runs with Rerun's usage analytics off: its config and data folders are a
project-local pair under ``outputs/.rerun-home/`` where ``rerun analytics disable`` has been
run, so the user's own Rerun config is never touched. ``PIPELINE_RERUN_ANALYTICS=1`` starts it
with the user's environment instead (their own analytics setting applies). The pipeline's own
Rerun SDK use only writes ``.rrd`` files (no network sink).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from pipeline.errors import PipelineError

#: Largest ``--at`` accepted [s]: Rerun's duration timelines are int64 nanoseconds.
MAX_AT_S = 9.0e9
#: Environment variable that lets the viewer use the user's Rerun config (analytics as set
#: there) instead of the project-local one with analytics off.
ANALYTICS_ENV = "PIPELINE_RERUN_ANALYTICS"
#: Seconds to wait for the viewer after each of SIGINT, SIGTERM before the next signal.
STOP_GRACE_S = 3.0
#: Seconds between checks whether the viewer has exited (the command's wait for it).
WAIT_POLL_S = 0.2


def _graphs(root: Path, suite: str | None) -> list[object]:
    """The unit graphs to search: ``suite`` only, or the default suite then every other."""
    from pipeline import config, runner

    if suite is not None:
        names = [suite]
    else:
        cfg = config.load(root)
        default = cfg.get("project", {}).get("default_suite", "default")
        names = [default, *sorted(n for n in cfg.get("suites", {}) if n != default)]
    out = []
    for name in names:
        project, params = runner.load_project(root, name)
        out.append(runner.build_graph(project, params))
    return out


def rrd_files(root: Path, unit: str | None, suite: str | None = None) -> list[Path]:
    """The existing ``.rrd`` outputs of ``unit``'s chain (all of them when ``unit`` is None).

    Without ``suite`` the unit is looked up in the default suite, then in every other suite
    (activity names map to one output folder whichever suite names them), so the commands
    ``pipeline audit`` prints work for any suite.
    """
    graphs = _graphs(root, suite)
    graph = graphs[0]
    if unit is None:
        ids = list(graph.nodes)  # type: ignore[attr-defined]
    else:
        hits: list[str] = []
        for graph in graphs:
            hits = [n for n, node in graph.nodes.items()  # type: ignore[attr-defined]
                    if node.unit.unit_id == unit or node.unit.unit_id.startswith(unit + "/")
                    or n == unit]
            if hits:
                break
        if not hits:
            units = sorted({node.unit.unit_id for g in graphs
                            for node in g.nodes.values()})  # type: ignore[attr-defined]
            where = f"suite {suite!r}" if suite else "any suite"
            raise PipelineError(f"unknown unit {unit!r} in {where}; units: "
                                f"{', '.join(units[:30])}")
        ids = graph.closure(hits)  # type: ignore[attr-defined]
    # most downstream first: the viewer shows the first recording it opens, so the activity's
    # own (plan / simulate, with their timelines) comes before the demonstration's
    files = [root / o for n in reversed(ids)
             for o in graph.nodes[n].unit.outs  # type: ignore[attr-defined]
             if o.endswith(".rrd")]
    files = [f for f in files if f.exists()]
    if not files:
        raise PipelineError(f"no Rerun recordings for {unit or 'this project'} yet: "
                            "run `pipeline run all` first")
    return files


#: Timelines of an activity/planner unit's own recording: the stage that writes it.
FOCUS_STAGES = {"plan_step": "plan", "sim_time": "simulate"}


def focus_time_panel(timeline: str, at_s: float, window_s: float = 2.0,
                     at_end: bool = False) -> object:
    """A time panel on ``timeline`` with the window around ``at_s`` selected.

    ``at_end`` (``at_s`` is the recording's last time on ``timeline``): "following", which
    puts the cursor on the last time, i.e. at the moment. Otherwise the selection loops while
    playing: rerun 0.41 has no time-cursor field in a blueprint, ignores a ``#when=`` fragment
    on the proxy URL and its web viewer refuses ``ViewerClient.set_time``, so the cursor
    starts at the timeline's start and loops in the selection once it gets there.
    """
    import rerun.blueprint as rrb
    from rerun.encodings import AbsoluteTimeRange

    is_seq = timeline.endswith("step") or timeline == "instance"
    if is_seq and timeline != "instance":
        window_s = 50.0  # steps, not seconds: a few dozen planner rows around the moment
    lo, hi = max(0.0, at_s - window_s / 2), at_s + window_s / 2
    # sequence timelines count steps; duration timelines are integer nanoseconds
    rng = (AbsoluteTimeRange(min=int(lo), max=int(hi) + 1) if is_seq else
           AbsoluteTimeRange(min=int(lo * 1e9), max=int(hi * 1e9)))
    if at_end:
        return rrb.TimePanel(timeline=timeline, time_selection=rng,  # type: ignore[arg-type]
                             play_state="following")
    return rrb.TimePanel(timeline=timeline, time_selection=rng,  # type: ignore[arg-type]
                         loop_mode="selection", play_state="playing")


def stage_focus(root: Path, stage: str, activity: str, planner: str
                ) -> tuple[object | None, float | None]:
    """The ``stage``'s own layout of ``activity/planner`` and the last time on its timeline
    (:meth:`pipeline.stage.Stage.focus_layout`); (None, None) for an unknown stage."""
    from pipeline.registry import load_stages

    for st in load_stages():
        if st.name == stage:
            return st.focus_layout(root, activity, planner)
    return None, None


def focus_blueprint(root: Path, timeline: str, at_s: float, window_s: float = 2.0,
                    layout: object = None, at_end: bool = False) -> Path:
    """A blueprint file that opens at ``at_s`` on ``timeline`` (:func:`focus_time_panel`).

    ``layout`` is the recording's own blueprint (:func:`stage_focus`), kept whole with
    only its time panel replaced: a blueprint file loaded with the recordings becomes the
    viewer's active blueprint, and one holding only a time panel would hand the layout to
    Rerun's automatic one. None: only the time panel (recordings without a known layout).
    """
    import rerun.blueprint as rrb

    from pipeline.artifacts import RERUN_APP_ID

    out = root / "outputs" / "view" / f"focus_{timeline}_{at_s:.3f}.rbl"
    out.parent.mkdir(parents=True, exist_ok=True)
    panel = focus_time_panel(timeline, at_s, window_s, at_end)
    if layout is None:
        bp = rrb.Blueprint(panel)  # type: ignore[arg-type]
    else:
        bp = layout  # type: ignore[assignment]
        bp.time_panel = panel  # type: ignore[attr-defined]
    bp.save(RERUN_APP_ID, str(out))  # type: ignore[attr-defined]
    return out


def focus_files(root: Path, unit: str | None, timeline: str, at_s: float,
                suite: str | None = None) -> list[Path]:
    """The files that open ``unit`` at ``at_s`` on ``timeline``.

    For an ``activity/planner`` unit and its own timelines (:data:`FOCUS_STAGES`: plan
    failures on ``plan_step``, simulation failures on ``sim_time``) that is the one stage
    recording carrying the timeline, with its layout and the focused time panel; the other
    recordings of the chain would add their robots on other timelines to the same view.
    Any other unit or timeline: every recording of the chain and a focused time panel.
    """
    stage = FOCUS_STAGES.get(timeline)
    files = rrd_files(root, unit, suite)
    if stage is not None and unit is not None and unit.count("/") == 1:
        activity, planner = unit.split("/")
        own = root / "outputs" / stage / activity / f"{planner}.rrd"
        if own in files:
            layout, last = stage_focus(root, stage, activity, planner)
            # a plan stopped by its failure ends there (failure_policy "stop")
            at_end = last is not None and round(at_s) >= last
            return [own, focus_blueprint(root, timeline, at_s, layout=layout, at_end=at_end)]
    return [*files, focus_blueprint(root, timeline, at_s)]


def command(root: Path, unit: str | None, web: bool, timeline: str | None = None,
            at: float | None = None, *, suite: str | None = None,
            open_browser: bool = False) -> list[str]:
    """The ``rerun`` command line that opens the files.

    ``web`` serves the web viewer on 127.0.0.1 (``--serve-web``: no browser is opened unless
    ``open_browser``, which uses ``--web-viewer``).
    """
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if timeline is not None and at is not None:
        files = [str(f) for f in focus_files(root, unit, timeline, at, suite)]
    else:
        files = [str(f) for f in rrd_files(root, unit, suite)]
    if web:
        return [exe, "--web-viewer" if open_browser else "--serve-web", "--bind", "127.0.0.1",
                *files]
    return [exe, *files]


def viewer_env(root: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment the viewer runs in: Rerun analytics off (see the module docstring)."""
    env = dict(os.environ if base is None else base)
    if env.get(ANALYTICS_ENV, "") not in ("", "0"):
        return env
    home = root / "outputs" / ".rerun-home"
    try:
        home.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only project: a private folder elsewhere does the same
        import tempfile

        home = Path(tempfile.mkdtemp(prefix="pipeline-rerun-home-"))
    env["XDG_CONFIG_HOME"] = str(home / "config")
    env["XDG_DATA_HOME"] = str(home / "data")
    cfg = home / "config" / "rerun" / "analytics.json"
    if not _analytics_off(cfg):
        exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
        try:
            subprocess.run([exe, "analytics", "disable"], env=env, check=False, timeout=30,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        except (OSError, subprocess.SubprocessError):
            pass
        if not _analytics_off(cfg):  # no CLI: write the file it would have written
            cfg.parent.mkdir(parents=True, exist_ok=True)
            cfg.write_text(json.dumps({"analytics_enabled": False, "analytics_id": "",
                                       "metadata": {}}))
    return env


def _analytics_off(cfg: Path) -> bool:
    try:
        return json.loads(cfg.read_text()).get("analytics_enabled") is False
    except (OSError, ValueError, AttributeError):
        return False


def launch(cmd: list[str], root: Path | None = None) -> int:
    """Run the viewer in the foreground; Ctrl-C (SIGINT) or SIGTERM stops it.

    The viewer gets SIGINT, then SIGTERM, then SIGKILL, :data:`STOP_GRACE_S` apart, so it
    never outlives the command. Ctrl-C ends the command however it was started: SIGINT
    raises :class:`KeyboardInterrupt` here even when the command inherited it ignored or
    blocked (a background job of a non-interactive shell starts with SIGINT ignored, and
    Python then installs no handler of its own: the command used to wait for the viewer
    forever), and the wait polls (:data:`WAIT_POLL_S`), so a signal that the kernel hands
    to another of the process's threads (OpenBLAS starts one) is still acted on.

    Returns:
        The exit code for the command (130 after Ctrl-C).
    """
    env = viewer_env(root) if root is not None else dict(os.environ)
    try:  # what the stages' recordings need (e.g. robot meshes), from the stages themselves
        from pipeline.registry import load_stages

        for st in load_stages():
            env.update(st.viewer_env())
    except Exception:  # noqa: BLE001 - meshes are optional for viewing
        pass
    stop_signals = {signal.SIGINT, signal.SIGTERM}
    old: dict[signal.Signals, object] = {}
    masks = hasattr(signal, "pthread_sigmask")  # POSIX only
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, []) if masks else None  # unchanged
    proc: subprocess.Popen | None = None
    try:
        for sig in stop_signals:
            old[sig] = signal.signal(sig, _raise_interrupt)
        if masks:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, stop_signals)
        # the viewer starts with SIGINT and SIGTERM at their defaults (a handled signal is
        # reset by exec, and they are unblocked here), so it can be stopped as well
        proc = subprocess.Popen(cmd, env=env)
        while True:
            try:
                return proc.wait(timeout=WAIT_POLL_S)
            except subprocess.TimeoutExpired:
                continue
    except FileNotFoundError:
        raise PipelineError("the `rerun` viewer is not installed: pip install -e .") from None
    except KeyboardInterrupt:
        return 130
    finally:
        if proc is not None and proc.poll() is None:
            _stop(proc)
        for sig, handler in old.items():
            if handler is not None:  # None: set outside Python, nothing to put back
                signal.signal(sig, handler)  # type: ignore[arg-type]
        if old_mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT, SIGTERM, SIGKILL to the viewer, :data:`STOP_GRACE_S` apart, until it has
    exited; another Ctrl-C meanwhile moves on to the next signal at once."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        try:
            proc.send_signal(sig)
            proc.wait(timeout=STOP_GRACE_S)
        except (subprocess.TimeoutExpired, KeyboardInterrupt):
            continue
        except OSError:
            return
