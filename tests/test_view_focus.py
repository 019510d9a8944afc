"""``pipeline audit``'s view commands open the failure: read back what the viewer would load.

On the smoke suite's real outputs, for the first audit row of each failure kind: the command
names the planner, the files it opens are the stage recording that carries the row's
timeline (``plan_step``: the plan's, ``sim_time``: the simulation's), that recording has the
failure's own event at the row's time on that timeline, and the blueprint file opened with it
is the stage's whole layout (a 3D view and the event log) with the time panel on that
timeline and a selection around the time (a blueprint of only a time panel would hand the
layout to Rerun's automatic one), following to the end when the plan stopped there.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

STAGE_OF = {"plan_step": "plan", "sim_time": "simulate"}
ROOT_OF = {"plan_step": "plan", "sim_time": "sim"}


def _events(rrd: Path, entity: str, timeline: str) -> list[tuple[int, str]]:
    """``(time, text)`` of every text-log row of ``entity`` on ``timeline``."""
    from rerun.chunk import RrdReader

    out: list[tuple[int, str]] = []
    for chunk in RrdReader(rrd).store().stream():
        if str(chunk.entity_path) != entity:
            continue
        for row in chunk.to_record_batch().to_pylist():
            t = row.get(timeline)
            if t is not None and row.get("TextLog:text"):
                out.append((int(t.value if hasattr(t, "value") else t), row["TextLog:text"][0]))
    return out


def _blueprint_rows(rbl: Path) -> dict[str, list[dict]]:
    from rerun.chunk import RrdReader

    reader = RrdReader(rbl)
    (entry,) = reader.blueprints()
    rows: dict[str, list[dict]] = {}
    for chunk in reader.store(store=entry).stream():
        rows.setdefault(str(chunk.entity_path), []).extend(chunk.to_record_batch().to_pylist())
    return rows


def _as_int(t: object) -> int:
    return int(t.value) if hasattr(t, "value") else int(t)  # type: ignore[arg-type,attr-defined]


@pytest.mark.slow  # the smoke suite's outputs (shared with the other end-to-end tests)
def test_audit_view_commands_open_the_failure_on_its_timeline(smoke_reference: Path) -> None:
    from pipeline import view
    from stages.report.audit import audit

    root = smoke_reference
    rows = audit(root, "smoke")
    firsts = {}
    for r in rows:
        words = shlex.split(r["view"])
        if "--timeline" in words:
            firsts.setdefault(words[words.index("--timeline") + 1], r)
    assert firsts, f"the smoke suite has no failure with a view command: {rows}"
    for timeline, r in firsts.items():
        words = shlex.split(r["view"])
        unit = words[2]
        at = float(words[words.index("--at") + 1])
        assert unit == f"{r['activity']}/{r['planner']}"  # names the planner
        files = view.command(root, unit, False, timeline, at)[1:]
        stage = STAGE_OF[timeline]
        own = root / "outputs" / stage / r["activity"] / f"{r['planner']}.rrd"
        assert [Path(f) for f in files[:-1]] == [own], files
        # the recording has the failure's event at that time on that timeline
        events = _events(own, f"/{r['planner']}/{ROOT_OF[timeline]}/events", timeline)
        t_at = round(at) if timeline == "plan_step" else round(at * 1e9)
        tol = 0 if timeline == "plan_step" else 2_000_000  # 2 ms: --at is printed to 1 ms
        hits = [text for t, text in events if abs(t - t_at) <= tol
                and f"instance {r['instance']}" in text]
        assert hits, (timeline, at, events[:20])
        # the blueprint: the stage's layout, the time panel on the timeline around the time
        bp = _blueprint_rows(Path(files[-1]))
        panel = {k: v for row in bp["/time_panel"] for k, v in row.items() if v is not None}
        assert panel["TimePanelBlueprint:timeline"] == [timeline]
        (sel,) = panel["TimePanelBlueprint:time_selection"]
        assert _as_int(sel["min"]) <= t_at <= _as_int(sel["max"])
        # a plan stopped by its failure ends there: the view follows to the end (the cursor
        # at the failure); otherwise the selection loops while playing
        stopped = timeline == "plan_step" and t_at >= view.stage_focus(
            root, "plan", r["activity"], r["planner"])[1]
        assert panel["TimePanelBlueprint:play_state"] == [3 if stopped else 2], panel
        classes = {row.get("ViewBlueprint:class_identifier", [None])[0]
                   for path, rs in bp.items() if path.startswith("/view/") for row in rs
                   if row.get("ViewBlueprint:class_identifier")}
        assert {"3D", "TextLog"} <= classes, classes
        assert any(row.get("ViewportBlueprint:root_container") for row in bp["/viewport"])
