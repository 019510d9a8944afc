"""Ray executor: units fan out as Ray tasks; artifacts travel as bytes through the object store.

``pipeline run ... --executor ray [--address ADDR]`` hands each ready unit to a Ray task on a
running cluster (``ADDR``, or ``$RAY_ADDRESS``) or on a local Ray instance started for the run.
Everything that makes the local run safe stays on the driver: cache decisions, removing the old
manifest, the final rename and the manifest. A task only computes:

    driver                                         Ray worker (any node)
    read the unit's dependency files  --bytes-->   write them under a private temporary root
                                                   check the stage's code hash and library
                                                     versions equal the driver's
                                                   run_unit_work(...) on the temporary root
    write <out>.tmp-<pid> next to the  <--bytes--  read back the outputs and the unit's log
      final path; the runner's _commit
      renames them and writes the manifest

No shared filesystem is needed (or used: a worker never sees the driver's paths). A task that
raises, a worker that dies and a lost node are each reported for their unit only
(``UnitResult(ok=False)``); the other units go on. Nothing is written on the driver before the
whole result has arrived, so a failed unit leaves no manifest and no half-written artifact,
and the next run redoes it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import queue
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import ray  # ImportError here: make_executor says how to install Ray
import ray.exceptions

from pipeline import cache, logs
from pipeline.errors import PipelineError
from pipeline.executors import Executor, UnitResult, run_unit_work, tmp_name
from pipeline.registry import ENV_OVERRIDE, load_stages

log = logging.getLogger("pipeline.ray")

#: Environment variables of the driver starting with this prefix are set in each task while it
#: runs (e.g. ``PIPELINE_STAGES``, which decides which stages exist).
FORWARD_ENV_PREFIX = "PIPELINE_"
#: The start of the one-line error for a worker whose code or libraries are not the driver's.
CODE_MISMATCH = "worker code differs from the driver's: install the same commit on every node"
#: Seconds to wait for a TCP connection to ``--address`` before calling it unreachable.
CONNECT_TIMEOUT_S = 5.0
_UNIT_LOG = "unit-log.jsonl"
#: Prefix of a task's private temporary project root.
_TASK_ROOT_PREFIX = "pipeline-unit-"


# ----------------------------------------------------------------------------- environment
def code_fingerprint(modules: Iterable[str]) -> str:
    """Hash of the source files of ``modules``, independent of where they are installed.

    The files are those of the cache's code hash (:func:`pipeline.cache.code_hashes`: the
    modules, whole packages for package names, and their project imports); each is keyed by its
    path inside its top-level package, so a checkout at ``/opt/x`` and one at ``/home/y`` of the
    same commit agree.

    Args:
        modules: importable packages/modules, e.g. ``Stage.code``.

    Returns:
        Hex sha256 over the sorted ``{"pkg/sub/file.py": sha256}`` mapping.

    Raises:
        ModuleNotFoundError: a module cannot be found.

    Example:
        >>> code_fingerprint(["pipeline.errors"]) == code_fingerprint(("pipeline.errors",))
        True
    """
    return cache.code_hash(cache.code_hashes(modules))


def environment(stage_name: str) -> dict[str, Any]:
    """What must be equal on the driver and a worker for a unit's outputs to be the same.

    Returns:
        ``{"code": fingerprint of the stage's code, "python": "3.11", "libs": {dist: version}}``.

    Raises:
        KeyError: ``stage_name`` is not registered here.
        ModuleNotFoundError: one of the stage's code modules is missing.
    """
    stages = {s.name: s for s in load_stages()}
    if stage_name not in stages:
        raise KeyError(f"stage {stage_name!r} is not registered (stages: {sorted(stages)})")
    return {"code": cache.code_hash(cache.stage_code_hashes(stages[stage_name])),
            "python": f"{sys.version_info[0]}.{sys.version_info[1]}",
            "libs": dict(cache.library_versions())}


def environment_difference(here: Mapping[str, Any], driver: Mapping[str, Any]) -> str:
    """A short description of how a worker's :func:`environment` differs ("" if equal).

    Example:
        >>> environment_difference({"code": "ab12", "python": "3.11", "libs": {"numpy": "2.1"}},
        ...                        {"code": "ab12", "python": "3.11", "libs": {"numpy": "2.2"}})
        'numpy 2.1 here, 2.2 on the driver'
    """
    diffs = []
    if here["code"] != driver["code"]:
        diffs.append(f"code hash {here['code'][:12]} here, {driver['code'][:12]} on the driver")
    if here["python"] != driver["python"]:
        diffs.append(f"Python {here['python']} here, {driver['python']} on the driver")
    for lib in sorted(set(here["libs"]) | set(driver["libs"])):
        a, b = here["libs"].get(lib, "absent"), driver["libs"].get(lib, "absent")
        if a != b:
            diffs.append(f"{lib} {a} here, {b} on the driver")
    return "; ".join(diffs)


@contextlib.contextmanager
def _env_applied(env: Mapping[str, str]) -> Iterator[None]:
    """Make this process's ``PIPELINE_*`` variables exactly ``env`` for the duration (Ray runs
    one task at a time per worker)."""
    ours = {k for k in os.environ if k.startswith(FORWARD_ENV_PREFIX)}
    old = {k: os.environ.get(k) for k in ours | set(env)}
    for k in ours - set(env):
        del os.environ[k]
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# ----------------------------------------------------------------------------- the task
_fingerprints: dict[tuple[str, tuple[str, ...]], dict[str, Any]] = {}


def _worker_environment(stage_name: str) -> dict[str, Any]:
    """:func:`environment`, once per worker process (what it imported is what it runs)."""
    key = (stage_name, tuple(os.environ.get(ENV_OVERRIDE, "").split(",")))
    if key not in _fingerprints:
        _fingerprints[key] = environment(stage_name)
    return _fingerprints[key]


def _unit_task(payload: bytes, driver_env: Mapping[str, Any], env: Mapping[str, str],
               dep_rels: tuple[str, ...], *dep_bytes: bytes
               ) -> tuple[UnitResult, dict[str, bytes], bytes]:
    """The body of a Ray task: one unit on a private temporary project root.

    Args:
        payload: pickled ``(stage_name, unit, params, project, meta, verbose)``.
        driver_env: the driver's :func:`environment` for the stage.
        env: the driver's ``PIPELINE_*`` variables.
        dep_rels: the unit's dependencies (project-relative), in the order of ``dep_bytes``.
        *dep_bytes: their contents.

    Returns:
        ``(result, {output rel: bytes}, the unit's JSON-lines log)``; ``result.tmp`` is empty.
    """
    host = socket.gethostname()
    with _env_applied(env):
        try:
            here = _worker_environment(str(driver_env["stage"]))
            diff = environment_difference(here, driver_env)
            stage_name, unit, params, project, meta, verbose = pickle.loads(payload)
        except (ImportError, KeyError, AttributeError) as exc:
            diff = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        if diff:
            nid = f"{driver_env['stage']}/{driver_env['unit']}"
            return (UnitResult(nid, False, error=f"{CODE_MISMATCH} (node {host}: {diff})",
                               user_error=True), {}, b"")
        owner = os.environ.get(FATE_ENV)  # set in a local instance's workers: the sentinel's
        root = Path(tempfile.mkdtemp(prefix=f"{_TASK_ROOT_PREFIX}{owner}-" if owner else
                                     _TASK_ROOT_PREFIX))
        try:
            for rel, data in zip(dep_rels, dep_bytes, strict=True):
                p = root / rel
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_bytes(data)
            logs.setup(root / _UNIT_LOG, verbose)
            try:
                res = run_unit_work(stage_name, unit, params, replace(project, root=root),
                                    meta, None, verbose)
            finally:
                logs.setup(None, verbose)  # closes the unit log
            outs = {rel: Path(p).read_bytes() for rel, p in res.tmp.items()} if res.ok else {}
            res.tmp = {}
            return res, outs, (root / _UNIT_LOG).read_bytes()
        finally:
            shutil.rmtree(root, ignore_errors=True)


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    """The body of a Ray task for a plain ``submit(fn, *args)``."""
    return fn(*args)


# ----------------------------------------------------------------------------- the executor
@dataclass
class _Job:
    """One submitted unit: what to launch and where its result goes."""

    future: Future
    node_id: str
    root: Path
    log_file: str | None
    launch: Callable[[], Any]
    unit: bool = True
    dep_keys: list[tuple[str, int, int]] = field(default_factory=list)


def _reachable(address: str) -> None:
    """Fail fast on ``host:port`` nobody listens on (Ray itself retries for minutes)."""
    if "://" in address or address in ("auto", "local") or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except (OSError, ValueError) as exc:
        raise PipelineError(f"cannot reach the Ray cluster at {address} ({exc}); start it with "
                            "`ray start --head` or fix --address") from None


def _ray_messages_to_stderr() -> None:
    """Ray prints worker output and raylet errors ("A worker died ...") on the driver's stdout,
    which carries ``--json``: send them to stderr (Ray >= 2.40 ``print_to_stdstream``)."""
    w = getattr(getattr(ray, "_private", None), "worker", None)
    orig = getattr(w, "print_to_stdstream", None)
    if orig is None or getattr(orig, "_to_stderr", False):
        return

    def to_stderr(data: dict, ignore_prefix: bool) -> None:
        orig({**data, "is_err": True}, ignore_prefix)

    to_stderr._to_stderr = True  # type: ignore[attr-defined]
    w.print_to_stdstream = to_stderr  # type: ignore[union-attr]


def _connect(address: str | None, jobs: int) -> None:
    quiet: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": True}
    addr = address or os.environ.get("RAY_ADDRESS")
    try:
        if addr:
            _reachable(addr)
            ray.init(address=addr, **quiet)
        else:
            ray.init(address="local", num_cpus=jobs if jobs > 1 else None,
                     include_dashboard=False, **quiet)
    except PipelineError:
        raise
    except Exception as exc:  # noqa: BLE001 - Ray raises many kinds; one line for the user
        where = f"the Ray cluster at {addr}" if addr else "a local Ray instance"
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PipelineError(f"cannot start or join {where}: {msg}") from None


# ----------------------------------------------------------------------------- fate sharing
#: Environment variable marking every process of a local Ray instance a driver starts (Ray
#: passes its environment on to the head processes, agents and workers).
FATE_ENV = "CONSTRUCTION_PIPELINE_RAY_OWNER"
#: The sentinel: while its driver lives it records, twice a second, the processes carrying the
#: driver's :data:`FATE_ENV` token and their descendants (Ray's agents rename themselves, which
#: hides their environment, but they are the raylet's children). On EOF on stdin (the driver
#: gone, however it died) it SIGKILLs every recorded process still alive (same start time, so
#: never a reused pid) and every current token holder. ``stop`` on stdin first means a clean
#: shutdown (``ray.shutdown`` did the work): it exits without killing anything.
_SENTINEL = r"""
import os, select, signal, sys
from pathlib import Path

mark = sys.argv[1].encode()

def scan():
    stat, kids, marked = {}, {}, []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            pid = int(d.name)
            stat[pid] = f[19]
            kids.setdefault(int(f[1]), []).append(pid)
            if mark in (d / "environ").read_bytes().split(b"\0"):
                marked.append(pid)
        except (OSError, IndexError, ValueError):
            continue
    out, stack = {}, list(marked)
    while stack:
        p = stack.pop()
        if p in stat and p not in out:
            out[p] = stat[p]
            stack.extend(kids.get(p, []))
    return out, stat

seen, data = {}, b""
while True:
    ready, _, _ = select.select([sys.stdin], [], [], 0.5)
    if ready:
        chunk = os.read(sys.stdin.fileno(), 64)
        data += chunk
        if not chunk:
            break
    seen.update(scan()[0])
if data.strip() != b"stop":
    for _ in range(3):  # again, for anything forked meanwhile
        now, stat = scan()
        for pid, start in {**seen, **now}.items():
            if stat.get(pid) == start:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
    import glob, shutil
    for d in glob.glob(sys.argv[2]):  # the killed tasks' private roots
        shutil.rmtree(d, ignore_errors=True)
"""


def _start_sentinel() -> subprocess.Popen | None:
    """Mark this process's environment and start the sentinel, before ``ray.init`` (Linux).

    Ray's processes started by ``ray.init`` outlived a driver killed with SIGKILL (the
    dashboard and runtime-env agents kept running for minutes); the sentinel, in its own
    session, kills every process carrying this driver's token when the driver's end of its
    stdin pipe closes, a kill in the middle of ``ray.init`` included.
    """
    if not sys.platform.startswith("linux"):
        return None
    token = f"{os.getpid()}-{os.urandom(8).hex()}"
    roots = os.path.join(tempfile.gettempdir(), f"{_TASK_ROOT_PREFIX}{token}-*")
    try:
        proc = subprocess.Popen([sys.executable, "-c", _SENTINEL, f"{FATE_ENV}={token}", roots],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True,
                                close_fds=True, env={k: v for k, v in os.environ.items()
                                                     if k != FATE_ENV})
    except OSError as exc:
        log.warning("no sentinel for the local Ray instance (%s): a killed driver may "
                    "leave Ray processes behind", exc)
        return None
    os.environ[FATE_ENV] = token
    return proc


def _failure(node_id: str, exc: BaseException) -> UnitResult:
    """A per-unit failure for an exception ``ray.get`` raised."""
    rerun = "; rerun to finish it"
    if isinstance(exc, ray.exceptions.WorkerCrashedError):
        why = "the Ray worker died while running the unit" + rerun
    elif isinstance(exc, ray.exceptions.NodeDiedError | ray.exceptions.OwnerDiedError
                    | ray.exceptions.ObjectLostError | ray.exceptions.LocalRayletDiedError):
        why = f"the Ray node running the unit was lost ({type(exc).__name__})" + rerun
    elif isinstance(exc, ray.exceptions.TaskCancelledError):
        why = "the Ray task was cancelled" + rerun
    elif isinstance(exc, ray.exceptions.RayTaskError):
        cause = exc.cause if isinstance(getattr(exc, "cause", None), BaseException) else exc
        first = (str(cause).strip().splitlines() or [""])[0]
        why = f"the Ray task raised {type(cause).__name__}: {first}"
    else:
        first = (str(exc).strip().splitlines() or [""])[0]
        why = f"Ray failed: {type(exc).__name__}: {first}" + rerun
    return UnitResult(node_id, False, error=why)


class RayExecutor(Executor):
    """Runs units as Ray tasks (see the module docstring).

    Args:
        address: a running cluster (``host:port``, ``auto``, ``ray://...``); ``None`` uses
            ``$RAY_ADDRESS`` or starts a local instance (with ``jobs`` CPUs when ``jobs > 1``).
            If Ray is already initialised in this process (tests, notebooks) it is used as is.
        jobs: ``> 1``: at most this many units in flight; otherwise the cluster's CPUs decide.
        max_retries: Ray's retries of a task whose worker died (0: report it; rerun finishes).

    Example:
        >>> ex = RayExecutor(jobs=2)  # doctest: +SKIP
        >>> ex.submit(run_unit_work, "toy_a", unit, params, project, meta,
        ...           None, 0).result().ok  # doctest: +SKIP
        True
    """

    def __init__(self, address: str | None = None, jobs: int = 1, *,
                 max_retries: int = 0) -> None:
        _ray_messages_to_stderr()
        self._owns_ray = not ray.is_initialized()
        self._sentinel: subprocess.Popen | None = None
        if self._owns_ray:
            t0 = time.perf_counter()
            if not (address or os.environ.get("RAY_ADDRESS")):  # a local instance of ours
                self._sentinel = _start_sentinel()
            try:
                _connect(address, jobs)
            except BaseException:
                self._stop_sentinel()
                raise
            log.info("Ray ready in %.1f s: %s", time.perf_counter() - t0,
                     ray.cluster_resources())
        self._cap = jobs if jobs > 1 else None
        self._task = ray.remote(_unit_task)
        self._call = ray.remote(_call)
        self._opts = {"num_cpus": 1, "max_retries": max_retries, "retry_exceptions": False}
        self._env_cache: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()
        self._waiting: list[_Job] = []
        self._inflight: dict[Any, _Job] = {}
        self._deps: dict[tuple[str, int, int], list[Any]] = {}  # key -> [ref, users]
        self._done: queue.Queue = queue.Queue()
        self._closed = False
        self._collector = threading.Thread(target=self._collect, name="ray-collector",
                                           daemon=True)
        self._collector.start()

    # -- submission
    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` on Ray; for :func:`run_unit_work` the bytes protocol applies."""
        fut: Future = Future()
        if fn is run_unit_work:
            job = self._unit_job(fut, *args)
        else:
            job = _Job(fut, getattr(fn, "__name__", "task"), Path("."), None,
                       lambda: self._call.options(**self._opts).remote(fn, *args), unit=False)
        with self._lock:
            if self._closed:
                raise RuntimeError("RayExecutor is shut down")
            self._waiting.append(job)
            self._launch_ready()
        return fut

    def _unit_job(self, fut: Future, stage_name: str, unit: Any, params: Any, project: Any,
                  meta: Mapping[str, str], log_file: str | None, verbose: int) -> _Job:
        nid = f"{stage_name}/{unit.unit_id}"
        if stage_name not in self._env_cache:
            self._env_cache[stage_name] = environment(stage_name)
        driver_env = {**self._env_cache[stage_name], "stage": stage_name, "unit": unit.unit_id}
        env = {k: v for k, v in os.environ.items() if k.startswith(FORWARD_ENV_PREFIX)}
        payload = pickle.dumps((stage_name, unit, params, project, dict(meta), verbose))
        job = _Job(fut, nid, Path(project.root), log_file, lambda: None)

        def launch() -> Any:
            refs = [self._dep_ref(project.path(rel), job) for rel in unit.deps]
            return self._task.options(name=f"pipeline:{nid}", **self._opts).remote(
                payload, driver_env, env, tuple(unit.deps), *refs)

        job.launch = launch
        return job

    def _dep_ref(self, path: Path, job: _Job) -> Any:
        """One object-store copy per dependency file while any in-flight unit needs it."""
        st = path.stat()
        key = (str(path), st.st_size, st.st_mtime_ns)
        entry = self._deps.get(key)
        if entry is None:
            entry = self._deps[key] = [ray.put(path.read_bytes()), 0]
        entry[1] += 1
        job.dep_keys.append(key)
        return entry[0]

    def _launch_ready(self) -> None:
        """Launch waiting jobs up to the cap (caller holds the lock)."""
        while self._waiting and (self._cap is None or len(self._inflight) < self._cap):
            job = self._waiting.pop(0)
            try:
                ref = job.launch()
            except Exception as exc:  # noqa: BLE001 - e.g. a dependency vanished
                self._release(job)
                job.future.set_result(UnitResult(
                    job.node_id, False, error=f"could not start the Ray task: "
                    f"{type(exc).__name__}: {exc}"))
                continue
            self._inflight[ref] = job
            ref.future().add_done_callback(lambda _f, r=ref: self._done.put(r))

    def _release(self, job: _Job) -> None:
        for key in job.dep_keys:
            entry = self._deps.get(key)
            if entry is not None:
                entry[1] -= 1
                if entry[1] <= 0:
                    del self._deps[key]
        job.dep_keys.clear()

    # -- completion
    def _collect(self) -> None:
        """Collector thread: turns finished tasks into results, then launches more."""
        while True:
            ref = self._done.get()
            if ref is None:
                return
            with self._lock:
                job = self._inflight.pop(ref, None)
            if job is None:
                continue
            res: Any = None
            err: BaseException | None = None
            try:
                res = self._finish(job, ref) if job.unit else ray.get(ref)
            except BaseException as exc:  # noqa: BLE001 - the collector must not die
                if job.unit:
                    res = UnitResult(job.node_id, False,
                                     error=f"driver could not take the result: {exc}")
                else:
                    err = exc
            with self._lock:
                self._release(job)
                if not job.future.done():
                    if err is None:
                        job.future.set_result(res)
                    else:
                        job.future.set_exception(err)
                if not self._closed:
                    self._launch_ready()

    def _finish(self, job: _Job, ref: Any) -> Any:
        try:
            value = ray.get(ref)
        except ray.exceptions.RayError as exc:
            return _failure(job.node_id, exc)
        res, outs, log_bytes = value
        if log_bytes and job.log_file:
            fd = os.open(job.log_file, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            try:
                os.write(fd, log_bytes)
            finally:
                os.close(fd)
        if not res.ok:
            return res
        written: dict[str, str] = {}
        try:
            for rel, data in outs.items():
                tmp = tmp_name(job.root, rel)
                tmp.parent.mkdir(parents=True, exist_ok=True)
                tmp.write_bytes(data)
                written[rel] = str(tmp)
        except OSError as exc:
            for p in written.values():
                with contextlib.suppress(OSError):
                    os.unlink(p)
            return UnitResult(job.node_id, False, error=f"could not write the outputs: {exc}")
        res.tmp = written
        return res

    # -- shutdown
    def shutdown(self) -> None:
        """Cancel what has not finished, stop the collector, and stop Ray if we started it."""
        with self._lock:
            self._closed = True
            waiting, self._waiting = self._waiting, []
            inflight = list(self._inflight)
        for job in waiting:
            job.future.cancel()
        for ref in inflight:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        self._done.put(None)
        self._collector.join(timeout=30)
        with self._lock:
            for job in self._inflight.values():
                job.future.cancel()
            self._inflight.clear()
            self._deps.clear()
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._stop_sentinel()

    def _stop_sentinel(self) -> None:
        """A clean end: tell the sentinel not to kill anything; unmark the environment."""
        if self._sentinel is not None:
            with contextlib.suppress(OSError, ValueError, subprocess.SubprocessError):
                self._sentinel.communicate(b"stop", timeout=10)
            self._sentinel = None
            os.environ.pop(FATE_ENV, None)
