"""Running one unit's work, and the executors that run it (in-process, a process pool).

The public API the runner and other executors (``pipeline.ray_executor``) build on:
:class:`UnitResult`, :func:`tmp_name` (where a unit writes an output before the driver renames
it into place), :func:`run_unit_work` (one unit's stage code, writing temporaries) and the
:class:`Executor` interface with :class:`InlineExecutor` / :class:`ProcessExecutor`.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline import logs
from pipeline.errors import PipelineError, no_space_message, os_fault
from pipeline.progress import UnitProgressFile
from pipeline.registry import load_stages
from pipeline.stage import Project, Unit, UnitIO

#: Marks a temporary output (``<stem>.tmp-<pid><suffix>``); stray ones are removed by the runner.
TMP_MARK = ".tmp-"


@dataclass
class UnitResult:
    node_id: str
    ok: bool
    summary: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    user_error: bool = False
    duration_s: float = 0.0
    tmp: dict[str, str] = field(default_factory=dict)
    #: An environment fault ("nospace", "os"; "" for none): the run stops scheduling units.
    fault: str = ""
    fault_path: str = ""
    #: Bytes the unit had written when it failed.
    written: int = 0


def tmp_name(root: Path, rel: str) -> Path:
    """The temporary path a unit writes output ``rel`` to before the driver renames it."""
    final = root / rel
    # keep the suffix last: some writers pick the format from it (matplotlib, pandas)
    return final.with_name(f"{final.stem}{TMP_MARK}{os.getpid()}{final.suffix}")


def run_unit_work(stage_name: str, unit: Unit, params: Any, project: Project,
                  meta: Mapping[str, str], log_file: str | None, verbose: int) -> UnitResult:
    """Run one unit's stage code, writing temporaries. Runs in a worker or in-process."""
    if log_file is not None and not logging.getLogger("stages").handlers:
        with contextlib.suppress(OSError):  # no log file: the failure is still reported
            logs.setup(Path(log_file), verbose)
    stage = next(s for s in load_stages() if s.name == stage_name)
    nid = f"{stage_name}/{unit.unit_id}"
    tmp = {rel: tmp_name(project.root, rel) for rel in unit.outs}
    io = UnitIO(project, unit, meta, tmp, logs.unit_logger(stage_name, unit.unit_id),
                progress_factory=UnitProgressFile(project.root, nid))
    t0 = time.perf_counter()
    try:
        for p in tmp.values():
            p.parent.mkdir(parents=True, exist_ok=True)
        summary = dict(stage.run(unit, params, io) or {})
        missing = [rel for rel, p in tmp.items() if not p.exists()]
        if missing:
            raise RuntimeError(f"stage {stage_name} did not write declared outputs {missing}")
        return UnitResult(nid, True, summary, duration_s=time.perf_counter() - t0,
                          tmp={k: str(v) for k, v in tmp.items()})
    except PipelineError as exc:
        discard_temporaries(tmp)
        io.log.error("%s", exc)
        return UnitResult(nid, False, error=str(exc), user_error=True,
                          duration_s=time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a bug in a stage: report, keep the others going
        fault = _environment_fault(exc, tmp)
        written = _written(tmp)
        discard_temporaries(tmp)
        if fault is not None:
            kind, path, msg = fault
            io.log.error("%s", msg, extra={logs.REPORTED: True})
            return UnitResult(nid, False, error=msg, duration_s=time.perf_counter() - t0,
                              fault=kind, fault_path=path, written=written)
        io.log.error("unit failed: %s", exc, exc_info=True)
        return UnitResult(nid, False, error=f"{type(exc).__name__}: {exc}",
                          duration_s=time.perf_counter() - t0,
                          summary={"traceback": traceback.format_exc()})


#: errno values that are the machine's fault, not the stage's.
_ENV_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)
#: Free space below which a failed write is taken for a full disk (writers in other languages,
#: e.g. the MCAP writer's thread, report it in their own words).
LOW_SPACE_BYTES = 1 << 20


def _written(tmp: Mapping[str, Path]) -> int:
    n = 0
    for p in tmp.values():
        with contextlib.suppress(OSError):
            n += p.stat().st_size
    return n


def _environment_fault(exc: BaseException, tmp: Mapping[str, Path]
                       ) -> tuple[str, str, str] | None:
    """``(kind, path, one-line message)`` when a unit failed because of the machine."""
    from pipeline.errors import free_bytes

    if isinstance(exc, OSError) and exc.errno in _ENV_ERRNOS:
        path = exc.filename or (str(next(iter(tmp.values())).parent) if tmp else "?")
        kind = "nospace" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "os"
        return kind, str(path), str(os_fault(exc, path))
    for d in sorted({p.parent for p in tmp.values()}):
        free = free_bytes(d)
        if free is not None and free < LOW_SPACE_BYTES:
            return "nospace", str(d), no_space_message(d)
    return None


def discard_temporaries(tmp: Mapping[str, Path]) -> None:
    """Remove a unit's temporary outputs (missing ones are fine)."""
    for p in tmp.values():
        with contextlib.suppress(OSError):
            p.unlink()


class Executor:
    """Runs unit work; ``submit`` returns a Future. Local in-process or a process pool."""

    def submit(self, fn: Callable[..., UnitResult], *args: Any) -> Future:
        raise NotImplementedError

    def shutdown(self) -> None:
        pass


class InlineExecutor(Executor):
    def submit(self, fn: Callable[..., UnitResult], *args: Any) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args))
        except BaseException as exc:  # noqa: BLE001
            f.set_exception(exc)
        return f


def die_with_parent(parent_pid: int) -> None:
    """Make this process die (SIGKILL) when its parent does: ``PR_SET_PDEATHSIG`` via
    ``prctl`` (Linux), then exit at once if the parent is already gone (the race between
    ``fork`` and ``prctl``). Elsewhere a no-op. Workers call it first thing."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


class ProcessExecutor(Executor):
    """A process pool whose workers die with the driver (:func:`die_with_parent`): a killed
    ``pipeline run`` leaves no worker computing and writing temporaries behind."""

    def __init__(self, jobs: int) -> None:
        import multiprocessing as mp

        self._pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                         initializer=die_with_parent,
                                         initargs=(os.getpid(),))

    def submit(self, fn: Callable[..., UnitResult], *args: Any) -> Future:
        return self._pool.submit(fn, *args)

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
