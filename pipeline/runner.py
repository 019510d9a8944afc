"""The runner: unit graph, staleness, execution (local processes), atomic outputs, the lock.

Order of events for one stale unit:
    1. the old manifest is removed (a half-replaced unit must never look complete);
    2. the stage writes every output to ``<out>.tmp-<pid>``;
    3. the driver renames each temporary into place (``os.replace``, atomic per file);
    4. the driver hashes the outputs and writes the manifest (temporary + rename), last.
A SIGKILL at any point leaves the unit either complete with its manifest or without one;
the next run cleans stray temporaries and redoes the unit.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline import cache, config, logs
from pipeline.errors import (
    ConfigError,
    EnvironmentFaultError,
    PipelineError,
    ProjectBusyError,
    no_space_message,
    os_fault,
)
from pipeline.executors import (
    TMP_MARK,
    Executor,
    InlineExecutor,
    ProcessExecutor,
    UnitResult,
    discard_temporaries,
    run_unit_work,
)
from pipeline.project import load_project
from pipeline.registry import load_stages
from pipeline.stage import Project, Stage, Unit

log = logging.getLogger("pipeline.runner")

LOCK_NAME = ".pipeline.lock"
HASHCACHE_NAME = ".hashcache.json"


# ----------------------------------------------------------------------------- graph
@dataclass(frozen=True)
class Node:
    """A unit of one stage, with its parameters."""

    stage: Stage
    unit: Unit
    params: Any

    @property
    def id(self) -> str:
        return f"{self.stage.name}/{self.unit.unit_id}"


@dataclass
class Graph:
    project: Project
    nodes: dict[str, Node]
    producer: dict[str, str]  # output path -> node id
    code: dict[str, dict[str, str]]  # stage name -> per-file code hashes

    def upstream_of(self, node_id: str) -> list[str]:
        node = self.nodes[node_id]
        return sorted({self.producer[d] for d in node.unit.deps if d in self.producer})

    def closure(self, targets: Sequence[str]) -> list[str]:
        """Target node ids plus everything upstream, in topological (registry) order."""
        seen: set[str] = set()
        stack = list(targets)
        while stack:
            n = stack.pop()
            if n in seen:
                continue
            seen.add(n)
            stack.extend(self.upstream_of(n))
        return [n for n in self.nodes if n in seen]


def build_graph(project: Project, params: Mapping[str, Any]) -> Graph:
    nodes: dict[str, Node] = {}
    producer: dict[str, str] = {}
    code: dict[str, dict[str, str]] = {}
    stages = load_stages()
    for st in stages:  # the whole configuration is checked before anything is touched
        st.validate(project, params[st.name])
    for st in stages:
        code[st.name] = cache.stage_code_hashes(st)
        for u in st.units(project, params[st.name]):
            n = Node(st, u, params[st.name])
            leaf_deps = [d for d in u.deps if cache.is_leaf(d)]
            if leaf_deps:
                raise RuntimeError(f"{n.id}: {leaf_deps[0]} is a leaf artifact, never an input")
            if n.id in nodes:
                raise ConfigError(f"two units named {n.id!r}")
            nodes[n.id] = n
            for o in u.outs:
                if o in producer:
                    raise ConfigError(f"{o} is written by both {producer[o]} and {n.id}")
                producer[o] = n.id
    for n in nodes.values():  # an input nobody writes must exist now, not fail mid-run
        for d in n.unit.deps:
            if d not in producer and not project.path(d).exists():
                raise ConfigError(f"{project.root / config.CONFIG_NAME}: unit {n.id} reads {d}, "
                                  "which no unit writes and which does not exist (a misspelled "
                                  "recording or activity?)")
    return Graph(project, nodes, producer, code)


def select(graph: Graph, stages: Sequence[str]) -> list[str]:
    """Node ids for ``all`` or a list of stage names, with their upstream closure."""
    known = [s.name for s in load_stages()]
    if not stages or list(stages) == ["all"]:
        return list(graph.nodes)
    for s in stages:
        if s not in known:
            raise ConfigError(f"unknown stage {s!r}; stages: {', '.join(known)} (or 'all')")
    return graph.closure([nid for nid, n in graph.nodes.items() if n.stage.name in stages])


# ----------------------------------------------------------------------------- staleness
#: A unit's state: it will run / it runs only if an upstream unit's outputs change / nothing.
STALE, PENDING, FRESH = "stale", "pending", "up-to-date"


@dataclass
class Status:
    """What ``run`` would do with a unit.

    ``state`` is :data:`STALE` (it runs: its own inputs, code, parameters or outputs differ
    from its manifest, or the manifest is missing or malformed), :data:`PENDING` (it is up to
    date against the current files but an upstream unit re-runs first; it runs only if that
    changes the bytes it reads) or :data:`FRESH`.
    """

    node_id: str
    stale: bool
    reasons: list[str] = field(default_factory=list)
    state: str = ""

    def __post_init__(self) -> None:
        if not self.state:
            self.state = STALE if self.stale else FRESH


def key_parts(graph: Graph, node: Node, hashes: cache.HashCache,
              known: Mapping[str, str] | None = None) -> cache.KeyParts | None:
    """The unit's cache key parts; ``known`` supplies input hashes without reading the files
    (None when an input is missing)."""
    deps = {}
    for d in node.unit.deps:
        if known is not None and d in known:
            deps[d] = known[d]
            continue
        p = graph.project.path(d)
        if not p.exists():
            return None
        deps[d] = hashes.sha(p)
    return cache.KeyParts(
        stage=node.stage.name, unit_id=node.unit.unit_id, code=graph.code[node.stage.name],
        params=config.params_dict(node.params), spec=dict(node.unit.spec), deps=deps,
        versions=cache.library_versions(),
    )


def evaluate(graph: Graph, node_ids: Sequence[str], hashes: cache.HashCache,
             deep: bool = False) -> dict[str, Status]:
    """What ``run`` would do with each node (reads only: nothing is written or removed).

    An input produced by an upstream unit that re-runs is compared as the manifest recorded
    it: the unit is :data:`PENDING` when everything else matches, because ``run`` keys it on
    the bytes that upstream writes (a comment-only code edit upstream re-runs only that unit).
    """
    out: dict[str, Status] = {}
    for nid in node_ids:
        node = graph.nodes[nid]
        ups = [u for u in graph.upstream_of(nid) if u in out and out[u].state != FRESH]
        mpath = cache.manifest_path(graph.project.root, node.stage.name, node.unit.unit_id)
        manifest = cache.read_manifest(mpath, node.stage.name, node.unit.unit_id)
        redo = {d for d in node.unit.deps if graph.producer.get(d) in ups}
        # "" for an input the manifest does not list: never equal, so the unit is stale
        known = ({d: manifest["deps"].get(d, {}).get("sha256", "") for d in redo}
                 if manifest is not None else {})
        missing = [d for d in node.unit.deps
                   if d not in redo and not graph.project.path(d).exists()]
        if missing:
            reasons = [f"input {d} missing" for d in missing]
            if manifest is None:
                reasons.insert(0, "no manifest (never run, interrupted, or malformed)")
        else:
            parts = key_parts(graph, node, hashes, known)
            reasons = cache.explain(manifest, parts, graph.project.root, node.unit.outs,
                                    hashes, deep=deep)
        if reasons:
            out[nid] = Status(nid, True, reasons, STALE)
        elif ups:
            out[nid] = Status(nid, False, [f"upstream {u} re-runs; this unit runs only if "
                                           "that changes its inputs" for u in ups], PENDING)
        else:
            out[nid] = Status(nid, False, [], FRESH)
    return out


# ----------------------------------------------------------------------------- lock
@contextlib.contextmanager
def project_lock(root: Path, wait_s: float = 0.0) -> Iterator[None]:
    """Exclusive project lock: a second ``pipeline run`` waits up to ``wait_s``, then refuses."""
    path = root / "outputs" / LOCK_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + wait_s
    try:
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    try:
                        holder = os.pread(fd, 64, 0).decode().strip() or "another process"
                    except OSError:
                        holder = "another process"
                    raise ProjectBusyError(
                        f"another pipeline run holds {path} (pid {holder}); wait for it to "
                        "finish or pass --wait SECONDS") from None
                time.sleep(0.2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)


def preflight(root: Path) -> None:
    """Check ``outputs/`` and ``manifests/`` (and their stage folders) take new files, before
    anything is removed: a read-only or foreign-owned tree is one line, and nothing changed.

    Raises:
        EnvironmentFaultError: naming the folder and the problem.
    """
    for top in ("outputs", "manifests"):
        d = root / top
        if not d.is_dir():  # created when first needed; its parent must take it
            if not os.access(root, os.W_OK | os.X_OK):
                ro = os.statvfs(root).f_flag & os.ST_RDONLY
                raise os_fault(OSError(errno.EROFS if ro else errno.EACCES, "", str(d)), d)
            continue
        for folder in (d, *sorted(p for p in d.iterdir() if p.is_dir())):
            probe = folder / f".probe{TMP_MARK}{os.getpid()}"
            try:
                probe.write_bytes(b"")
                probe.unlink()
            except OSError as exc:
                raise os_fault(exc, folder) from None


def clean_temporaries(root: Path) -> int:
    """Remove temporaries left by a killed run (outputs/ and manifests/)."""
    n = 0
    for top in ("outputs", "manifests"):
        d = root / top
        if not d.exists():
            continue
        for p in d.rglob(f"*{TMP_MARK}*"):
            if p.is_file():
                p.unlink(missing_ok=True)
                n += 1
    return n


# ----------------------------------------------------------------------------- execution
def make_executor(kind: str, jobs: int, address: str | None = None) -> Executor:
    if kind == "local":
        return InlineExecutor() if jobs <= 1 else ProcessExecutor(jobs)
    if kind == "ray":
        try:
            from pipeline.ray_executor import RayExecutor
        except ImportError as exc:
            raise PipelineError(
                f"--executor ray needs Ray: pip install -e '.[ray]' ({exc})") from None
        return RayExecutor(address=address, jobs=jobs)
    raise PipelineError(f"unknown executor {kind!r}; choose local or ray")


@dataclass
class RunReport:
    ran: list[UnitResult] = field(default_factory=list)
    skipped_fresh: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    #: ``--dry-run``: units that run only if an upstream unit's outputs change.
    pending: list[str] = field(default_factory=list)
    cleaned: int = 0

    @property
    def failed(self) -> list[UnitResult]:
        return [r for r in self.ran if not r.ok]


def load_hashcache(root: Path) -> cache.HashCache:
    """The project's file-hash cache (``outputs/<HASHCACHE_NAME>``; empty when missing or
    unreadable): what a run or ``pipeline status`` reuses to skip re-hashing files."""
    hc = cache.HashCache()
    p = root / "outputs" / HASHCACHE_NAME
    try:
        for path, (size, mtime, sha) in json.loads(p.read_text()).items():
            hc.remember(Path(path), size, mtime, sha)
    except (OSError, ValueError, TypeError):
        pass
    return hc


def _save_hashcache(root: Path, hc: cache.HashCache) -> None:
    p = root / "outputs" / HASHCACHE_NAME
    with contextlib.suppress(OSError):
        cache.write_json_atomic(p, {k: list(v) for k, v in hc._known.items()})


def run(root: Path, stages: Sequence[str], *, suite: str | None = None, force: bool = False,
        dry_run: bool = False, jobs: int = 1, executor: str = "local", address: str | None = None,
        verbose: int = 0, log_file: Path | None = None, progress: Any = None,
        wait_s: float = 0.0, robustness_k: int | None = None) -> RunReport:
    """Run the stale units of ``stages`` (and their upstream). See the module docstring."""
    project, params = load_project(root, suite, robustness_k)
    graph = build_graph(project, params)
    targets = select(graph, stages)
    report = RunReport()
    hashes = load_hashcache(root)
    if dry_run:
        st = evaluate(graph, targets, hashes)
        report.skipped_fresh = [n for n in targets if st[n].state == FRESH]
        report.blocked = [n for n in targets if st[n].state == STALE]
        report.pending = [n for n in targets if st[n].state == PENDING]
        return report
    try:
        with project_lock(root, wait_s):
            preflight(root)
            report.cleaned = clean_temporaries(root)
            ex = make_executor(executor, jobs, address)
            try:
                _execute(graph, targets, params, hashes, ex, force, report, log_file, verbose,
                         progress)
            finally:
                ex.shutdown()
                _save_hashcache(root, hashes)
    except OSError as exc:  # the driver's own reads and writes (lock, inputs, renames)
        raise os_fault(exc) from None
    return report


def _execute(graph: Graph, targets: list[str], params: Mapping[str, Any],
             hashes: cache.HashCache, ex: Executor, force: bool, report: RunReport,
             log_file: Path | None, verbose: int, progress: Any) -> None:
    root = graph.project.root
    pending = list(targets)
    done: set[str] = set()
    failed: set[str] = set()
    running: dict[Future, tuple[str, cache.KeyParts]] = {}
    needed: dict[str, int] = {}  # bytes a unit's outputs took at its last run
    fault = ""
    tick = progress.add(len(targets)) if progress is not None else (lambda n=1: None)
    _notify(progress, "plan", list(targets))
    while pending or running:
        launched = False
        if fault:  # the machine refused: finish what runs, start nothing more
            for nid in pending:
                report.blocked.append(nid)
                tick()
            pending.clear()
        for nid in list(pending):
            ups = [u for u in graph.upstream_of(nid) if u in set(targets)]
            if any(u in failed for u in ups):
                pending.remove(nid)
                failed.add(nid)
                report.blocked.append(nid)
                log.warning("%s skipped: an upstream unit failed", nid)
                _notify(progress, "skipped", nid)
                tick()
                continue
            if not all(u in done for u in ups):
                continue
            pending.remove(nid)
            node = graph.nodes[nid]
            parts = key_parts(graph, node, hashes)
            if parts is None:
                missing = [d for d in node.unit.deps if not graph.project.path(d).exists()]
                res = UnitResult(nid, False, error=f"missing input(s): {', '.join(missing)}",
                                 user_error=True)
                report.ran.append(res)
                failed.add(nid)
                log.error("%s: %s", nid, res.error)
                _notify(progress, "finished", nid, False, 0.0)
                tick()
                continue
            mpath = cache.manifest_path(root, node.stage.name, node.unit.unit_id)
            manifest = cache.read_manifest(mpath, node.stage.name, node.unit.unit_id)
            if manifest is not None:
                recs = (*manifest["outs"].values(), *manifest["stats"].get("leaves", {}).values())
                needed[nid] = sum(r["size"] for r in recs)
            reasons = ["--force"] if force else cache.explain(
                manifest, parts, root, node.unit.outs, hashes)
            if not reasons:
                report.skipped_fresh.append(nid)
                done.add(nid)
                _notify(progress, "skipped", nid)
                tick()
                continue
            log.info("running %s (%s)", nid, "; ".join(reasons))
            try:
                mpath.unlink(missing_ok=True)
            except OSError as exc:
                raise os_fault(exc, mpath) from None
            # provenance (code hash, library versions) goes to the manifest only: the bytes
            # of an artifact change only when its content does
            meta = {"stage": node.stage.name, "unit": node.unit.unit_id,
                    "params": json.dumps(config.params_dict(node.params), sort_keys=True,
                                         default=str)}
            # before submit: the in-process executor runs the unit inside submit
            _notify(progress, "started", nid)
            fut = ex.submit(run_unit_work, node.stage.name, node.unit, node.params,
                            graph.project, meta, str(log_file) if log_file else None, verbose)
            running[fut] = (nid, parts)
            launched = True
            if isinstance(ex, InlineExecutor):
                break  # it ran inside submit: settle (and report) it before the next starts
        if not running:
            if pending and not launched:
                raise RuntimeError(f"cannot schedule {pending}: dependency cycle?")
            continue
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for fut in [f for f in running if f in finished]:  # in submission order
            nid, parts = running.pop(fut)
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died
                res = UnitResult(nid, False, error=f"worker failed: {type(exc).__name__}: {exc}")
            if res.ok:
                try:
                    _commit(graph, graph.nodes[nid], parts, res, hashes, needed.get(nid))
                except EnvironmentFaultError as exc:
                    res.ok, res.error, res.fault = False, str(exc), "os"
            if res.ok:
                done.add(nid)
            else:
                if res.fault == "nospace":
                    res.error = no_space_message(res.fault_path, needed.get(nid) or None)
                if res.fault and not fault:
                    fault = res.error
                failed.add(nid)
                log.error("%s failed: %s", nid, res.error,
                          extra={logs.REPORTED: True} if res.fault else None)
            report.ran.append(res)
            _notify(progress, "finished", nid, res.ok, res.duration_s)
            tick()
    if fault:
        raise EnvironmentFaultError(fault)


def _notify(progress: Any, event: str, *args: Any) -> None:
    """Call the progress view's optional ``event`` hook (see :mod:`pipeline.progress`)."""
    fn = getattr(progress, event, None)
    if fn is not None:
        fn(*args)


def _commit(graph: Graph, node: Node, parts: cache.KeyParts, res: UnitResult,
            hashes: cache.HashCache, needed: int | None = None) -> None:
    """Rename temporaries into place, then write the manifest (last).

    Raises:
        EnvironmentFaultError: a rename or the manifest write failed (read-only, full disk);
            the unit is left without a manifest (a miss) and its temporaries are removed.
    """
    root = graph.project.root
    outs: dict[str, tuple[str, int]] = {}
    mpath = cache.manifest_path(root, node.stage.name, node.unit.unit_id)
    current = mpath.parent
    try:
        for rel in node.unit.outs:
            src = Path(res.tmp[rel])
            current = root / rel
            sha = cache.sha256_file(src)
            size = src.stat().st_size
            final = root / rel
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, final)
            st = final.stat()
            hashes.remember(final, st.st_size, st.st_mtime_ns, sha)
            outs[rel] = (sha, size)
        summary = {k: v for k, v in res.summary.items() if k != "traceback"}
        manifest = cache.build_manifest(parts, outs, summary, res.duration_s)
        current = mpath
        cache.write_json_atomic(mpath, manifest)
    except OSError as exc:
        discard_temporaries({k: Path(v) for k, v in res.tmp.items()})
        raise os_fault(exc, exc.filename or current, needed_bytes=needed) from None
