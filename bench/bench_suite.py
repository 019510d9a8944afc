"""Benchmark: a whole suite from scratch, wall time, peak memory and where the time goes.

Copies the project (pipeline.toml + recordings/) to a temporary folder and runs
`pipeline run all --suite S -j N` in a fresh process; reports the wall time, the peak
resident memory of the run (driver + largest worker, from getrusage), and the summed unit
time per stage (from the manifests' stats.duration_s).

    python bench/bench_suite.py --suite paper -j 2 [--executor ray] [--robustness-k 5]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="default")
    ap.add_argument("-j", "--jobs", type=int, default=1)
    ap.add_argument("--executor", default="local")
    ap.add_argument("--keep", type=Path, default=None, help="run in this folder and keep it")
    ap.add_argument("--robustness-k", type=int, default=None,
                    help="perturbed runs per activity (default: the suite's robustness_k)")
    args = ap.parse_args()
    tmp = None
    if args.keep is None:
        tmp = tempfile.TemporaryDirectory()
        proj = Path(tmp.name) / "proj"
    else:
        proj = args.keep
    proj.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "pipeline.toml", proj)
    if not (proj / "recordings").exists():
        shutil.copytree(ROOT / "recordings", proj / "recordings")
    cmd = [sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run", "all", "--suite",
           args.suite, "-j", str(args.jobs), "--executor", args.executor, "--json"]
    if args.robustness_k is not None:
        cmd += ["--robustness-k", str(args.robustness_k)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    if r.returncode not in (0, 1, 2):
        print(r.stderr[-3000:])
        raise SystemExit(r.returncode)
    rep = json.loads(r.stdout)
    per_stage: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    for m in (proj / "manifests").rglob("*.json"):
        d = json.loads(m.read_text())
        per_stage[d["stage"]] += d["stats"]["duration_s"]
        count[d["stage"]] += 1
    failed = [u["unit"] for u in rep["ran"] if not u["ok"]]
    print(f"suite {args.suite}, -j {args.jobs}, executor {args.executor}: {len(rep['ran'])} units "
          f"in {wall:.1f} s wall, peak RSS of one process {peak_mb:.0f} MB, "
          f"{len(failed)} failed {failed[:5]}")
    for st, t in sorted(per_stage.items(), key=lambda kv: -kv[1]):
        print(f"  {st:10s} {count[st]:4d} units  {t:8.1f} s unit time")
    table = proj / "outputs" / "report" / args.suite / "table1.md"
    if table.exists():
        print(table.read_text())
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
