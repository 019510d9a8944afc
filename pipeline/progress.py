"""What a run shows while it works: per-stage counts, the units running now, an ETA.

The runner reports through a small protocol (every method optional except ``add``):
``plan(node_ids)`` once with the units it will consider, ``add(total)`` returning a ``tick``
callable (one tick per unit settled: ran, failed, up to date or skipped), ``started(node_id)``
when a unit is handed to a worker, ``finished(node_id, ok, duration_s)`` when it is back and
``skipped(node_id)`` for a unit that is up to date or blocked by a failed upstream unit.

:class:`RunProgress` draws that as a live rich table on a terminal (stage, done / running /
queued, the running units with their elapsed and expected time, an ETA from the durations the
manifests recorded for the same units in earlier runs) and, without a terminal, prints one
line per finished unit, so a CI log or a ``nohup`` run still shows where it is.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Sequence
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


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "-"
    s = max(0.0, s)
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.1f} min"


class RunProgress:
    """Live view of a run (see the module docstring)."""

    def __init__(self, console: Any, root: Path, jobs: int = 1,
                 clock: Callable[[], float] = time.monotonic) -> None:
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
        self._live: Any = None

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
            self.running[self.waiting.pop(0)] = self.clock()

    def finished(self, node_id: str, ok: bool, duration_s: float) -> None:
        self.running.pop(node_id, None)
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
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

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
        left += sum(max(0.0, self.expected[n] - (now - t)) for n, t in self.running.items())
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
        for n, started in sorted(self.running.items(), key=lambda kv: kv[1]):
            exp = self.expected.get(n)
            lines.append(f"  running {n}: {_fmt_s(now - started)}"
                         + (f" of about {_fmt_s(exp)}" if exp is not None else ""))
        eta = self.eta_s()
        lines.append(f"{len(self.settled)}/{self.total} units, {_fmt_s(now - self.t0)} elapsed"
                     + ("" if eta is None else f", about {_fmt_s(eta)} left"))
        return Group(*lines)
