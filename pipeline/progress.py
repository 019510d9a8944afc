"""What a run shows while it works: per-stage counts, the units running now, an ETA.

The runner reports through a small protocol (every method optional except ``add``):
``plan(node_ids)`` once with the units it will consider, ``add(total)`` returning a ``tick``
callable (one tick per unit settled: ran, failed, up to date or skipped), ``started(node_id)``
when a unit is handed to a worker, ``finished(node_id, ok, duration_s)`` when it is back and
``skipped(node_id)`` for a unit that is up to date or blocked by a failed upstream unit.

:class:`RunProgress` draws that as a live rich table on a terminal (stage, done / running /
queued, the running units with their elapsed and expected time, an ETA from the durations the
manifests recorded for the same units in earlier runs) and, without a terminal, prints one
line per finished unit, so a CI log or a ``nohup`` run still shows where it is, and a line
every ``heartbeat_s`` for each unit still running.

A unit's own progress (plan: the instances planned so far; simulate: the placements judged
and the simulated time) comes from the stage through ``io.progress(total, what)`` (a
:class:`pipeline.stage.Progress`: ``advance()``, ``note(text)``). In the worker,
:class:`UnitProgressFile` writes it to ``outputs/.progress/<stage>/<unit>.tmp-progress.json``
(at most every ``min_interval_s``; a temporary by name, so a killed run's leftovers are
cleaned by the next run); the driver reads the files of the units it knows are running and
removes each when its unit is back. Files, not a pipe, so the same works for the in-process
executor, the process pool and (on a shared file system) remote workers; when a file cannot
be written the unit runs on without it.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any


def _stage(node_id: str) -> str:
    return node_id.split("/", 1)[0]


def expected_durations(root: Path, node_ids: Sequence[str]) -> dict[str, float]:
    """Seconds each unit took when it last ran (from its manifest, fresh or stale); units
    never run get their stage's median, or nothing when the stage has no record yet."""
    known: dict[str, float] = {}
    for nid in node_ids:
        stage, unit = nid.split("/", 1)
        path = root / "manifests" / stage / f"{unit}.json"
        try:
            d = json.loads(path.read_text())["stats"]["duration_s"]
            known[nid] = float(d)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    by_stage: dict[str, list[float]] = {}
    for nid, d in known.items():
        by_stage.setdefault(_stage(nid), []).append(d)
    out = dict(known)
    for nid in node_ids:
        if nid not in out and _stage(nid) in by_stage:
            out[nid] = statistics.median(by_stage[_stage(nid)])
    return out


PROGRESS_DIR = ".progress"


def progress_path(root: Path, node_id: str) -> Path:
    """Where a running unit's own progress is written (see the module docstring)."""
    return root / "outputs" / PROGRESS_DIR / f"{node_id}.tmp-progress.json"


class UnitProgressFile:
    """Worker side: the ``progress_factory`` of a unit's :class:`pipeline.stage.UnitIO`.

    ``factory(total, what)`` is a context manager yielding a :class:`pipeline.stage.Progress`
    whose ``advance`` / ``note`` rewrite the unit's progress file (atomically, throttled to
    one write per ``min_interval_s`` but for the first and the last).
    """

    def __init__(self, root: Path, node_id: str, min_interval_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = progress_path(root, node_id)
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._last = -float("inf")

    def _write(self, state: dict[str, Any], force: bool = False) -> None:
        now = self.clock()
        if not force and now - self._last < self.min_interval_s:
            return
        self._last = now
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}")
        with contextlib.suppress(OSError):  # progress is a courtesy: never fail a unit on it
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({**state, "wall_time": time.time()}))
            os.replace(tmp, self.path)

    @contextlib.contextmanager
    def __call__(self, total: int, what: str) -> Iterator[Any]:
        from pipeline.stage import Progress

        state: dict[str, Any] = {"what": what, "done": 0, "total": int(total), "note": ""}

        def advance(n: int = 1) -> None:
            state["done"] += n
            self._write(state, force=state["done"] >= state["total"])

        def note(text: str) -> None:
            state["note"] = str(text)
            self._write(state)

        self._write(state, force=True)
        yield Progress(advance, note)


def read_unit_progress(root: Path, node_id: str, since_wall: float = 0.0
                       ) -> dict[str, Any] | None:
    """A running unit's last progress record, or None (none yet, unreadable, or older than
    ``since_wall``, the ``time.time()`` the unit was started: a killed run's leftover)."""
    try:
        rec = json.loads(progress_path(root, node_id).read_text())
        if float(rec.get("wall_time", 0.0)) < since_wall - 1.0:
            return None
        return {"what": str(rec["what"]), "done": int(rec["done"]),
                "total": int(rec["total"]), "note": str(rec.get("note", ""))}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def progress_text(rec: dict[str, Any] | None) -> str:
    """``"7/21 placements simulated, sim 42.1 s"`` for a unit's progress record ("" for
    none)."""
    if rec is None:
        return ""
    text = f"{rec['done']}/{rec['total']} {rec['what']}".strip() if rec["total"] > 0 else ""
    return ", ".join(x for x in (text, rec["note"]) if x)


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "-"
    s = max(0.0, s)
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.1f} min"


class RunProgress:
    """Live view of a run (see the module docstring)."""

    def __init__(self, console: Any, root: Path, jobs: int = 1,
                 clock: Callable[[], float] = time.monotonic, heartbeat_s: float = 30.0
                 ) -> None:
        self.console = console
        self.root = root
        self.jobs = max(1, jobs)
        self.clock = clock
        self.live_mode = bool(getattr(console, "is_terminal", False))
        self.nodes: list[str] = []
        self.expected: dict[str, float] = {}
        self.running: dict[str, float] = {}
        self.waiting: list[str] = []
        self.settled: set[str] = set()
        self.failed: set[str] = set()
        self.total = 0
        self.t0 = clock()
        self.heartbeat_s = heartbeat_s
        self._live: Any = None
        self._started_wall: dict[str, float] = {}
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None

    # -- the runner's protocol
    def plan(self, node_ids: Sequence[str]) -> None:
        self.nodes = list(node_ids)
        self.expected = expected_durations(self.root, self.nodes)

    def add(self, total: int) -> Callable[..., None]:
        self.total = total
        return self._tick

    def started(self, node_id: str) -> None:
        self.waiting.append(node_id)
        self._promote()
        self._refresh()

    def _promote(self) -> None:
        """Units handed over wait in the executor's queue (first in, first out) until one of
        the ``jobs`` workers is free; only those count as running."""
        while self.waiting and len(self.running) < self.jobs:
            n = self.waiting.pop(0)
            self.running[n] = self.clock()
            self._started_wall[n] = time.time()

    def finished(self, node_id: str, ok: bool, duration_s: float) -> None:
        self.running.pop(node_id, None)
        self._started_wall.pop(node_id, None)
        with contextlib.suppress(OSError):
            progress_path(self.root, node_id).unlink(missing_ok=True)
        if node_id in self.waiting:
            self.waiting.remove(node_id)
        self._promote()
        if not ok:
            self.failed.add(node_id)
        self.settled.add(node_id)
        if not self.live_mode:
            n = len(self.settled)
            self.console.print(f"[{n}/{self.total}] {'ok    ' if ok else 'FAILED'} {node_id} "
                               f"({duration_s:.1f} s){self._eta_text()}", highlight=False)
        self._refresh()

    def skipped(self, node_id: str) -> None:
        """Up to date, or not run because an upstream unit failed."""
        self.settled.add(node_id)

    def _tick(self, n: int = 1) -> None:
        self._refresh()

    # -- display
    def __enter__(self) -> RunProgress:
        if self.live_mode:
            from rich.live import Live

            self._live = Live(self.render(), console=self.console, refresh_per_second=2,
                              transient=True, get_renderable=self.render)
            self._live.__enter__()
        elif self.heartbeat_s > 0:
            self._beat = threading.Thread(target=self._heartbeat, name="progress-heartbeat",
                                          daemon=True)
            self._beat.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        if self._beat is not None:
            self._beat.join(timeout=5)
            self._beat = None
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            for line in self.heartbeat_lines():
                self.console.print(line, highlight=False)

    def unit_progress(self, node_id: str) -> dict[str, Any] | None:
        """The running unit's own progress (from its worker), or None."""
        return read_unit_progress(self.root, node_id, self._started_wall.get(node_id, 0.0))

    def _running_text(self, node_id: str, started: float, now: float) -> str:
        exp = self.expected.get(node_id)
        own = progress_text(self.unit_progress(node_id))
        return (f"{node_id}: {_fmt_s(now - started)}"
                + (f" of about {_fmt_s(exp)}" if exp is not None else "")
                + (f", {own}" if own else ""))

    def heartbeat_lines(self) -> list[str]:
        """Without a terminal: one line per unit running for at least ``heartbeat_s``, as
        ``[k/n] running plan/a/sclerp: 45 s of about 2.0 min, 7/21``."""
        now = self.clock()
        return [f"[{len(self.settled)}/{self.total}] running "
                + self._running_text(n, t, now) + self._eta_text()
                for n, t in sorted(list(self.running.items()), key=lambda kv: kv[1])
                if now - t >= self.heartbeat_s]

    def _refresh(self) -> None:
        if self._live is not None:
            self._live.refresh()

    def eta_s(self) -> float | None:
        """Seconds left: expected time of the queued units plus what the running ones still
        need, spread over the workers (None when nothing is known about the queued ones)."""
        now = self.clock()
        queued = [n for n in self.nodes if n not in self.settled and n not in self.running]
        if any(n not in self.expected for n in queued + list(self.running)):
            return None
        left = sum(self.expected[n] for n in queued)
        for n, t in list(self.running.items()):
            elapsed = now - t
            left_n = self.expected[n] - elapsed
            rec = self.unit_progress(n)
            if left_n <= 0 and rec is not None and 0 < rec["done"] < rec["total"]:
                # over its earlier time: extrapolate from its own count instead
                left_n = elapsed * (rec["total"] - rec["done"]) / rec["done"]
            left += max(0.0, left_n)
        return left / self.jobs

    def _eta_text(self) -> str:
        eta = self.eta_s()
        return "" if eta is None or eta < 0.5 else f", about {_fmt_s(eta)} left"

    def render(self) -> Any:
        from rich.console import Group
        from rich.table import Table

        now = self.clock()
        t = Table(box=None, pad_edge=False, show_edge=False)
        for col in ("stage", "done", "running", "queued", "failed"):
            t.add_column(col, justify="right" if col != "stage" else "left")
        stages: list[str] = []
        for n in self.nodes:
            if _stage(n) not in stages:
                stages.append(_stage(n))
        for st in stages:
            ns = [n for n in self.nodes if _stage(n) == st]
            done = sum(n in self.settled for n in ns)
            run = sum(n in self.running for n in ns)
            t.add_row(st, str(done), str(run), str(len(ns) - done - run),
                      str(sum(n in self.failed for n in ns)))
        lines = [t]
        for n, started in sorted(list(self.running.items()), key=lambda kv: kv[1]):
            lines.append("  running " + self._running_text(n, started, now))
        eta = self.eta_s()
        lines.append(f"{len(self.settled)}/{self.total} units, {_fmt_s(now - self.t0)} elapsed"
                     + ("" if eta is None else f", about {_fmt_s(eta)} left"))
        return Group(*lines)
