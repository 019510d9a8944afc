"""Shared fixtures. Rerun's CLI/SDK write analytics config under HOME: point it at a temp dir."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def lift_carry_lower(T_world_O1=None, T_world_O2=None):
    """A minimal segmentation of a pick-and-place demonstration: lift 0.12 m off the source,
    carry, come down 0.08 m onto the goal (two guiding poses per object; the demonstration's
    O1 / O2 poses default to the identity)."""
    import numpy as np

    from stages.common import se3
    from stages.segment.model import GuidingGroup, Segmentation

    groups = [GuidingGroup("O1", np.stack([np.eye(4), se3.trans(0, 0, 0.12)]), np.array([0, 5])),
              GuidingGroup("O2", np.stack([se3.trans(0, 0, 0.08), np.eye(4)]),
                           np.array([9, 12]))]
    T1 = np.eye(4) if T_world_O1 is None else T_world_O1
    T2 = np.eye(4) if T_world_O2 is None else T_world_O2
    return Segmentation("rec", [], groups, [], {"O1": T1, "O2": T2},
                        np.zeros(0, dtype=np.int64))


def recording_segmentation(name: str):
    """The segmentation of bundled recording ``name`` (the real ingest and segment cores,
    the stages' default parameters), in process."""
    from stages.ingest.core import ingest
    from stages.ingest.params import Params as IngestParams
    from stages.ingest.readers import read_stream
    from stages.ingest.sidecar import read_sidecar
    from stages.segment.core import segment_demonstration
    from stages.segment.params import Params as SegmentParams

    sc = read_sidecar(ROOT / "recordings" / name)
    d = ingest(sc, read_stream(sc.source), IngestParams()).demo
    return segment_demonstration(d.name, d.task_kind, d.t_s, d.T_world_obj,
                                 {"O1": d.T_world_O1, "O2": d.T_world_O2}, SegmentParams())


@pytest.fixture(autouse=True, scope="session")
def _quiet_home(tmp_path_factory: pytest.TempPathFactory) -> None:
    home = tmp_path_factory.mktemp("home")
    os.environ.setdefault("RERUN_TELEMETRY", "0")
    os.environ["XDG_CONFIG_HOME"] = str(home / ".config")
    os.environ["XDG_CACHE_HOME"] = str(home / ".cache")
    os.environ["XDG_DATA_HOME"] = str(home / ".local" / "share")


def suite_recordings(suite: str) -> tuple[str, ...]:
    """The recordings the activities of this checkout's suite ``suite`` name."""
    from pipeline import config

    _, acts = config.select_suite(config.load(ROOT), suite)
    return tuple(sorted({a["recording"] for a in acts}))


def copy_project(dst: Path, recordings: tuple[str, ...] | None = None) -> Path:
    """A fresh project at ``dst``: this checkout's pipeline.toml and recordings (no outputs);
    with ``recordings``, only those folders. A suite's run needs only the recordings its
    activities name (``suite_recordings``): ingest and segment make a unit per recording in
    the folder, and nothing downstream of the others reaches the suite's report, so leaving
    them out saves 2 units per recording (about 5 s of CPU each) and changes no output of the
    suite's units (same ids, specs and parameters: tests/test_e2e_smoke.py's Ray test
    compares such a run with the smoke reference byte for byte)."""
    import shutil

    dst.mkdir(parents=True)
    shutil.copy(ROOT / "pipeline.toml", dst / "pipeline.toml")
    ignore = shutil.ignore_patterns("*.py", "__pycache__")
    if recordings is None:
        shutil.copytree(ROOT / "recordings", dst / "recordings", ignore=ignore)
    else:
        for rec in recordings:
            shutil.copytree(ROOT / "recordings" / rec, dst / "recordings" / rec, ignore=ignore)
    return dst


def run_suite_subprocess(project: Path, suite: str, *extra: str,
                         env: dict[str, str] | None = None) -> dict:
    """``pipeline run all --suite SUITE --json`` in a fresh process; its JSON summary."""
    import json
    import subprocess

    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "--root", str(project), "run",
                        "all", "--suite", suite, "--json", *extra],
                       capture_output=True, text=True, timeout=1200,
                       env=None if env is None else {**os.environ, **env})
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert all(u["ok"] for u in out["ran"]), [u for u in out["ran"] if not u["ok"]]
    return out


def shared_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A temp folder every pytest-xdist worker of this session sees (the session's base temp
    without xdist)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def _compile_segment_kernels() -> None:
    recording_segmentation("brick_demo_1")


def _compile_plan_kernels() -> None:
    import numpy as np

    from stages.common import se3
    from stages.common.robot import load_panda
    from stages.plan.params import RmrcParams
    from stages.plan.rmrc import RmrcPlanner, screw_deviation

    panda = load_panda()
    pl = RmrcPlanner(panda, RmrcParams())
    q0 = np.array([0.1, -0.4, 0.1, -2.2, 0.05, 1.9, 0.8])
    T_goal = panda.fk(q0) @ se3.trans(0.0, 0.0, -0.05)
    r = pl.plan(q0, T_goal)
    pl.sew_angles(r.q)
    screw_deviation(pl.tool_poses(r.q), panda.fk(q0), T_goal)  # the planner's screw check


#: The numba kernel sets, each compiled by one entry point's first call (everything a kernel
#: calls is compiled with it).
KERNEL_SETS = {"segment": _compile_segment_kernels, "plan": _compile_plan_kernels}


@pytest.fixture(scope="session")
def compiled_kernels(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Every numba kernel compiled into numba's on-disk cache (next to the kernel modules),
    once per session, before the suite runs that need it start: each process that meets a
    cold kernel compiles it itself, so the first suite runs on both xdist workers (one with
    ``-j 2``: two more processes) compiled the same kernels three or four times at once
    (about 120 s of CPU each time in a fresh clone). A worker takes the first set no one has
    taken (a file lock each), so the two workers compile the two sets side by side, then
    waits for the other; on a warm cache each set costs its entry point's call (a few s)."""
    import fcntl

    root = shared_tmp(tmp_path_factory) / "compiled_kernels"
    root.mkdir(exist_ok=True)
    for blocking in (False, True):  # first the sets no one holds, then wait for the rest
        for name, compile_set in KERNEL_SETS.items():
            with open(root / f"{name}.lock", "w") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
                except BlockingIOError:
                    continue  # another worker is compiling it: wait for it in the second pass
                if not (root / f"{name}.done").exists():
                    compile_set()
                    (root / f"{name}.done").touch()


@pytest.fixture(scope="session")
def smoke_reference(tmp_path_factory: pytest.TempPathFactory, compiled_kernels: None) -> Path:
    """The ``smoke`` suite run once per session in a fresh process (local executor, this
    machine's defaults; a whole project, every recording): the reference that other
    executors and "other machines" must match.
    Run once for all xdist workers: the first to ask runs it under a file lock, the others
    wait for it and then only read it."""
    import fcntl
    import json
    import shutil

    root = shared_tmp(tmp_path_factory) / "smoke_ref"
    root.mkdir(exist_ok=True)
    proj, done = root / "project", root / "done"
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if proj.exists():  # a worker that failed half-way left it
                shutil.rmtree(proj)
            copy_project(proj)  # every recording: tests view and audit it, and those
            # commands check every suite's recordings (a two-recording copy fails them)
            out = run_suite_subprocess(proj, "smoke")
            (root / "run.json").write_text(json.dumps(out))
            done.touch()
    return proj


def smoke_reference_run(smoke_reference: Path) -> dict:
    """The JSON summary ``pipeline run all --json`` printed for the smoke reference."""
    import json

    return json.loads((smoke_reference.parent / "run.json").read_text())


# Property tests: in CI, a fixed seed and no example database, so every run draws the same
# examples (a failure found locally is then reproduced by the seed, not by luck).
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    _hyp_settings.load_profile("ci")
