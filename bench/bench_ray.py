"""Per-unit overhead of ``--executor ray`` (a local Ray instance) vs local processes (``-j 2``).

Runs the real CLI (``pipeline run all --force -j 2 --executor X``) on a temporary project of
trivial ``toy_a`` units (tests/toy_stages.py: read a text file, write one MCAP), once with
``--units`` recordings (1: what a user waits for, Ray's start-up included). Then in this
process, with Ray started once, ``runner.run`` on ``--small`` and ``--units`` units: the
per-unit cost is the slope of run time vs unit count, the fixed per-run cost the intercept
(process-pool start for local). A second series uses ``--payload-kb`` inputs (and so outputs
of about that size) to show what moving artifacts as bytes through Ray's object store costs.

    python bench/bench_ray.py [--units 50] [--small 10] [--repeat 3] [--payload-kb 1024]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_project(root: Path, n: int, payload_kb: int) -> None:
    if root.exists():
        shutil.rmtree(root)
    (root / "recordings").mkdir(parents=True)
    body = "x" * (payload_kb * 1024) if payload_kb else ""
    for i in range(n):
        (root / "recordings" / f"r{i:03d}.txt").write_text(f"unit {i} {body}")
    (root / "pipeline.toml").write_text('[project]\ndefault_suite = "default"\n'
                                        '[suites.default]\nactivities = []\n')


def run_once(root: Path, executor: str, jobs: int) -> tuple[float, float | None]:
    """Wall seconds of one cold CLI run, and Ray's start-up seconds from the run log."""
    env = dict(os.environ, PIPELINE_STAGES="tests.toy_stages:ToyA", PYTHONPATH=str(ROOT))
    env.pop("RAY_ADDRESS", None)
    cmd = [sys.executable, "-m", "pipeline.cli", "-v", "--root", str(root), "run", "all",
           "--force", "-j", str(jobs), "--executor", executor, "--json"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    out = json.loads(r.stdout)
    ray_s = None
    for line in (root / out["log"]).read_text().splitlines():
        rec = json.loads(line)
        if rec["message"].startswith("Ray ready in "):
            ray_s = float(rec["message"].split()[3])
    return wall, ray_s


def warm_series(tmp: Path, executor: str, jobs: int, counts: list[int], repeat: int,
                payload_kb: int) -> dict[int, float]:
    """Best-of-``repeat`` seconds of ``runner.run`` in this process (Ray already started)."""
    from pipeline import runner

    proj = tmp / f"warmup-{executor}"
    make_project(proj, jobs * 2, payload_kb)  # workers start and import the stage code
    runner.run(proj, ["all"], force=True, jobs=jobs, executor=executor)
    out = {}
    for n in counts:
        proj = tmp / f"warm-{executor}-{n}-{payload_kb}"
        make_project(proj, n, payload_kb)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            rep = runner.run(proj, ["all"], force=True, jobs=jobs, executor=executor)
            best = min(best, time.perf_counter() - t0)
            assert len(rep.ran) == n and not rep.failed, rep.failed[:1]
        out[n] = best
    return out


def fit(res: dict[int, float]) -> tuple[float, float]:
    """(fixed s, per-unit s) of the line through the two points."""
    (n0, w0), (n1, w1) = sorted(res.items())
    per_unit = (w1 - w0) / (n1 - n0)
    return w0 - per_unit * n0, per_unit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=50)
    ap.add_argument("--small", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--payload-kb", type=int, default=1024)
    args = ap.parse_args()
    os.environ["PIPELINE_STAGES"] = "tests.toy_stages:ToyA"  # before Ray starts: workers inherit
    os.environ["PYTHONPATH"] = str(ROOT)
    os.environ.pop("RAY_ADDRESS", None)
    sys.path.insert(0, str(ROOT))
    import ray

    from pipeline.ray_executor import _connect

    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}, "
          f"python {sys.version.split()[0]}, ray {ray.__version__}, -j {args.jobs}")
    counts = [args.small, args.units]
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as td:
        tmp = Path(td)
        print(f"\n1. cold CLI run of {args.units} trivial units (what a user waits for)")
        print(f"{'executor':<8} {'wall_s':>8} {'ray_start_s':>11}")
        for ex in ("local", "ray"):
            proj = tmp / f"cold-{ex}"
            make_project(proj, args.units, 0)
            wall, rs = run_once(proj, ex, args.jobs)
            print(f"{ex:<8} {wall:>8.2f} {rs if rs is not None else '-':>11}")

        t0 = time.perf_counter()
        _connect(None, args.jobs)
        print(f"\n2. warm runner.run, best of {args.repeat} (Ray started once: "
              f"{time.perf_counter() - t0:.2f} s); fit over n = {counts}")
        print(f"{'executor':<8} {'input_KiB':>9} {'n':>4} {'run_s':>7} {'fixed_s':>8} "
              f"{'per_unit_ms':>11}")
        try:
            for payload in (0, args.payload_kb):
                for ex in ("local", "ray"):
                    res = warm_series(tmp, ex, args.jobs, counts, args.repeat, payload)
                    fixed, per_unit = fit(res)
                    for n, w in sorted(res.items()):
                        print(f"{ex:<8} {payload:>9} {n:>4} {w:>7.2f} {fixed:>8.2f} "
                              f"{per_unit * 1e3:>11.1f}")
        finally:
            ray.shutdown()


if __name__ == "__main__":
    main()
