"""The run's live view: per-stage counts, running units, an ETA from earlier runs' durations;
one line per finished unit without a terminal."""

from __future__ import annotations

import io
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from rich.console import Console

from pipeline.progress import (
    RunProgress,
    UnitProgressFile,
    expected_durations,
    progress_path,
    progress_text,
    read_unit_progress,
)
from pipeline.stage import Stage, Unit


def _manifest(root: Path, node: str, duration_s: float) -> None:
    stage, unit = node.split("/", 1)
    p = root / "manifests" / stage / f"{unit}.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps({"stats": {"duration_s": duration_s}}))


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_expected_durations_from_manifests_and_stage_medians(tmp_path: Path) -> None:
    _manifest(tmp_path, "plan/a/sclerp", 10.0)
    _manifest(tmp_path, "plan/b/sclerp", 30.0)
    (tmp_path / "manifests" / "plan" / "c").mkdir(parents=True)
    (tmp_path / "manifests" / "plan" / "c" / "sclerp.json").write_text("{not json")
    nodes = ["plan/a/sclerp", "plan/b/sclerp", "plan/c/sclerp", "report/s"]
    exp = expected_durations(tmp_path, nodes)
    assert exp == {"plan/a/sclerp": 10.0, "plan/b/sclerp": 30.0, "plan/c/sclerp": 20.0}


def test_plain_output_and_eta(tmp_path: Path) -> None:
    for n, d in (("plan/a", 10.0), ("plan/b", 20.0), ("simulate/a", 40.0)):
        _manifest(tmp_path, n, d)
    buf = io.StringIO()
    clock = _Clock()
    prog = RunProgress(Console(file=buf, force_terminal=False, width=200), tmp_path, jobs=2,
                       clock=clock)
    with prog:
        prog.plan(["plan/a", "plan/b", "simulate/a"])
        tick = prog.add(3)
        prog.started("plan/a")
        prog.started("plan/b")
        clock.t = 5.0
        assert prog.eta_s() == (5.0 + 15.0 + 40.0) / 2
        prog.finished("plan/a", True, 5.0)
        tick()
        text = prog.console.export_text() if prog.console.record else buf.getvalue()
        assert "[1/3] ok     plan/a (5.0 s), about" in text
        prog.finished("plan/b", False, 6.0)
        assert "[2/3] FAILED plan/b" in buf.getvalue()
    # the live table: one row per stage, the running units, elapsed and left
    prog.running = {"simulate/a": 5.0}
    out = io.StringIO()
    Console(file=out, width=120).print(prog.render())
    table = out.getvalue()
    assert "plan" in table and "simulate" in table
    assert "running simulate/a: 0 s of about 40 s" in table
    assert "2/3 units" in table


def test_only_as_many_units_run_as_there_are_workers(tmp_path: Path) -> None:
    prog = RunProgress(Console(file=io.StringIO()), tmp_path, jobs=2, clock=_Clock())
    prog.plan(["a/1", "a/2", "a/3"])
    prog.add(3)
    for n in ("a/1", "a/2", "a/3"):
        prog.started(n)
    assert list(prog.running) == ["a/1", "a/2"] and prog.waiting == ["a/3"]
    prog.finished("a/1", True, 1.0)
    assert list(prog.running) == ["a/2", "a/3"] and prog.waiting == []


# -- a unit's own progress, from the stage (io.progress) to the driver's view
@dataclass(frozen=True)
class StepsParams:
    steps: int = 3
    sleep_s: float = 0.15


class StepsStage(Stage):
    """A real stage (registered through PIPELINE_STAGES) that reports its own progress."""

    name = "steps"
    params_cls = StepsParams
    code = ("tests.test_pipeline_progress",)

    def units(self, project, params):
        return [Unit(p.stem, deps=(f"recordings/{p.name}",), outs=(f"outputs/steps/{p.stem}.txt",))
                for p in sorted((project.root / "recordings").glob("*.txt"))]

    def run(self, unit, params, io):
        with io.progress(params.steps, "steps done") as bar:
            for i in range(params.steps):
                time.sleep(params.sleep_s)
                bar.note(f"step {i + 1}")
                bar.advance()
        io.out(unit.outs[0]).write_text(io.dep(unit.deps[0]).read_text())
        return {}


def test_unit_progress_file_round_trip_and_leftovers(tmp_path: Path) -> None:
    writer = UnitProgressFile(tmp_path, "plan/wall/sclerp", min_interval_s=0.0)
    with writer(21, "instances planned") as bar:
        for _ in range(7):
            bar.advance()
        bar.note("instance 8")
        rec = read_unit_progress(tmp_path, "plan/wall/sclerp")
    assert rec == {"what": "instances planned", "done": 7, "total": 21, "note": "instance 8"}
    assert progress_text(rec) == "7/21 instances planned, instance 8"
    assert progress_path(tmp_path, "plan/wall/sclerp").name.endswith(".tmp-progress.json")
    # a killed run's file is not taken for the progress of a unit started later
    assert read_unit_progress(tmp_path, "plan/wall/sclerp", since_wall=time.time() + 60) is None
    assert read_unit_progress(tmp_path, "plan/other") is None


@pytest.mark.parametrize("jobs", [1, 2])  # in-process, and a spawned worker process
def test_running_units_show_their_own_progress_without_a_terminal(
        tmp_path: Path, monkeypatch, jobs: int) -> None:
    from pipeline import runner

    monkeypatch.setenv("PIPELINE_STAGES", "tests.test_pipeline_progress:StepsStage")
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    root = tmp_path / "proj"
    (root / "recordings").mkdir(parents=True)
    (root / "recordings" / "a.txt").write_text("a")
    (root / "pipeline.toml").write_text(
        '[project]\ndefault_suite = "default"\n[stages.steps]\nsteps = 4\nsleep_s = 0.3\n'
        '[suites.default]\nactivities = []\n')
    buf = io.StringIO()
    prog = RunProgress(Console(file=buf, force_terminal=False, width=200), root, jobs=jobs,
                       heartbeat_s=0.25)
    with prog:
        rep = runner.run(root, ["all"], progress=prog, jobs=jobs)
    assert [r.ok for r in rep.ran] == [True]
    text = buf.getvalue()
    beats = re.findall(r"\[0/1\] running steps/a: [^\n]*", text)
    assert beats, text
    assert any(re.search(r", [1-4]/4 steps done, step [1-4]$", b) for b in beats), beats
    assert "[1/1] ok     steps/a" in text
    assert not list((root / "outputs").rglob("*.tmp-*"))  # the driver removed the file


def test_live_table_shows_unit_progress_and_extrapolates_eta(tmp_path: Path) -> None:
    _manifest(tmp_path, "plan/a", 10.0)
    clock = _Clock()
    prog = RunProgress(Console(file=io.StringIO()), tmp_path, jobs=1, clock=clock)
    prog.plan(["plan/a"])
    prog.add(1)
    prog.started("plan/a")
    with UnitProgressFile(tmp_path, "plan/a", min_interval_s=0.0)(4, "instances planned") as b:
        b.advance()
    clock.t = 20.0  # over its earlier 10 s, 1 of 4 done: 3 x 20 s to go
    assert prog.eta_s() == 60.0
    out = io.StringIO()
    Console(file=out, width=120).print(prog.render())
    assert "running plan/a: 20 s of about 10 s, 1/4 instances planned" in out.getvalue()


def test_in_process_units_are_reported_one_by_one(tmp_path: Path, monkeypatch) -> None:
    """-j 1 runs units inside the executor's submit: each is settled (its line printed)
    before the next starts, so the view never shows a finished unit as running."""
    from pipeline import runner

    monkeypatch.setenv("PIPELINE_STAGES", "tests.test_pipeline_progress:StepsStage")
    root = tmp_path / "proj"
    (root / "recordings").mkdir(parents=True)
    for n in ("a", "b", "c"):
        (root / "recordings" / f"{n}.txt").write_text(n)
    (root / "pipeline.toml").write_text(
        '[project]\ndefault_suite = "default"\n[stages.steps]\nsteps = 1\nsleep_s = 0.0\n'
        '[suites.default]\nactivities = []\n')
    seen: list[tuple[str, str, list[str]]] = []

    class Spy:
        def add(self, total):
            return lambda n=1: None

        def started(self, nid):
            seen.append(("started", nid, list(running)))
            running.append(nid)

        def finished(self, nid, ok, duration_s):
            running.remove(nid)
            seen.append(("finished", nid, list(running)))

    running: list[str] = []
    runner.run(root, ["all"], progress=Spy())
    assert [(e, n) for e, n, _ in seen] == [
        (e, f"steps/{n}") for n in "abc" for e in ("started", "finished")]
    assert all(not others for e, _, others in seen if e == "started")
