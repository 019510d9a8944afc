"""``pipeline view``: open a unit's Rerun recordings together."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from pipeline.errors import PipelineError


def rrd_files(root: Path, unit: str | None) -> list[Path]:
    """The existing ``.rrd`` outputs of ``unit``'s chain (all of them when ``unit`` is None)."""
    from pipeline import runner

    project, params = runner.load_project(root)
    graph = runner.build_graph(project, params)
    if unit is None:
        ids = list(graph.nodes)
    else:
        hits = [n for n, node in graph.nodes.items()
                if node.unit.unit_id == unit or node.unit.unit_id.startswith(unit + "/")
                or n == unit]
        if not hits:
            units = sorted({node.unit.unit_id for node in graph.nodes.values()})
            raise PipelineError(f"unknown unit {unit!r}; units: {', '.join(units[:30])}")
        ids = graph.closure(hits)
    # most downstream first: the viewer shows the first recording it opens, so the activity's
    # own (plan / simulate, with their timelines) comes before the demonstration's
    files = [root / o for n in reversed(ids) for o in graph.nodes[n].unit.outs
             if o.endswith(".rrd")]
    files = [f for f in files if f.exists()]
    if not files:
        raise PipelineError(f"no Rerun recordings for {unit or 'this project'} yet: "
                            "run `pipeline run all` first")
    return files


def focus_blueprint(root: Path, timeline: str, at_s: float, window_s: float = 2.0) -> Path:
    """A blueprint file that shows ``timeline`` with the window around ``at_s`` selected and
    looping, so the viewer opens at the moment something went wrong."""
    import rerun.blueprint as rrb
    from rerun.encodings import AbsoluteTimeRange

    from pipeline.artifacts import RERUN_APP_ID

    out = root / "outputs" / "view" / f"focus_{timeline}_{at_s:.3f}.rbl"
    out.parent.mkdir(parents=True, exist_ok=True)
    is_seq = timeline.endswith("step") or timeline == "instance"
    if is_seq and timeline != "instance":
        window_s = 50.0  # steps, not seconds: a few dozen planner rows around the moment
    lo, hi = max(0.0, at_s - window_s / 2), at_s + window_s / 2
    # sequence timelines count steps; duration timelines are integer nanoseconds
    rng = (AbsoluteTimeRange(min=int(lo), max=int(hi) + 1) if is_seq else
           AbsoluteTimeRange(min=int(lo * 1e9), max=int(hi * 1e9)))
    bp = rrb.Blueprint(rrb.TimePanel(timeline=timeline, time_selection=rng,  # type: ignore[arg-type]
                                     loop_mode="selection", play_state="playing"))
    bp.save(RERUN_APP_ID, str(out))
    return out


def command(root: Path, unit: str | None, web: bool, timeline: str | None = None,
            at: float | None = None) -> list[str]:
    """The ``rerun`` command line that opens the files (web viewer bound to 127.0.0.1)."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    files = [str(f) for f in rrd_files(root, unit)]
    if timeline is not None and at is not None:
        files.append(str(focus_blueprint(root, timeline, at)))
    if web:
        return [exe, "--web-viewer", "--bind", "127.0.0.1", *files]
    return [exe, *files]


def launch(cmd: list[str]) -> None:
    """Run the viewer in the foreground (Ctrl-C ends it)."""
    env = dict(os.environ)
    try:
        from stages.common.panda_assets import ros_package_path

        env["ROS_PACKAGE_PATH"] = ros_package_path()
    except Exception:  # noqa: BLE001 - meshes are optional for viewing
        pass
    try:
        subprocess.run(cmd, env=env, check=False)
    except FileNotFoundError:
        raise PipelineError("the `rerun` viewer is not installed: pip install -e .") from None
