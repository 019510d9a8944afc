"""Benchmark: a second `pipeline run all` with nothing changed (target < 1 s, no stage work).

Copies the project (pipeline.toml + recordings/) to a temporary folder, runs the default suite
once (or `--suite NAME`), then times `pipeline run all` again N times as a fresh process, the
way a user runs it, and checks that it ran no unit.

    python bench/bench_noop_run.py [--suite smoke] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="default")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        proj = Path(d) / "proj"
        proj.mkdir()
        shutil.copy(ROOT / "pipeline.toml", proj)
        shutil.copytree(ROOT / "recordings", proj / "recordings")
        cmd = [sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run", "all",
               "--suite", args.suite, "--json"]
        t0 = time.perf_counter()
        first = subprocess.run(cmd, capture_output=True, text=True, check=False)
        t_first = time.perf_counter() - t0
        rep = json.loads(first.stdout)
        print(f"first run: {len(rep['ran'])} units in {t_first:.1f} s "
              f"({sum(not r['ok'] for r in rep['ran'])} failed)")
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, text=True, check=True)
            times.append(time.perf_counter() - t0)
            again = json.loads(r.stdout)
            assert again["ran"] == [], again["ran"]
        print(f"no-op run ({len(again['up_to_date'])} units up to date, none ran): "
              f"median {statistics.median(times):.3f} s, min {min(times):.3f} s, "
              f"max {max(times):.3f} s over {args.repeats} fresh processes "
              f"(in-process time {again['elapsed_s']:.3f} s) [target < 1 s]")


if __name__ == "__main__":
    main()
