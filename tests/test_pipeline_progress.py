"""The run's live view: per-stage counts, running units, an ETA from earlier runs' durations;
one line per finished unit without a terminal."""

from __future__ import annotations

import io
import json
from pathlib import Path

from rich.console import Console

from pipeline.progress import RunProgress, expected_durations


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
