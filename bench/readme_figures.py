"""Regenerate the README's "where it stands" figures from a real run, with the machine named.

Runs ``pipeline run all --suite S -j N`` on a fresh copy of the project (pipeline.toml and
recordings/ only, empty outputs), times it, and prints the block (results table from the
report's summary.csv, the machine, the library versions, the commit and the run time);
``--write`` puts it into README.md between its markers.

    python bench/readme_figures.py --suite default -j 2 --write
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stages.report import readme  # noqa: E402


def machine() -> str:
    """One line naming this machine: CPU model, cores, memory, OS, Python, numpy."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    libs = ", ".join(f"{n} {metadata.version(n)}" for n in ("numpy", "pin", "pybullet", "numba"))
    return (f"{cpu}, {os.cpu_count()} cores, {mem_gib:.0f} GiB, {platform.system()} "
            f"{platform.machine()}, Python {platform.python_version()}, {libs}")


def commit() -> str:
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "stages",
                            "pipeline", "pipeline.toml", "recordings"],
                           capture_output=True, text=True).stdout.strip()
    return (r.stdout.strip() or "unknown") + (" + local changes" if dirty else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="default")
    ap.add_argument("-j", "--jobs", type=int, default=2)
    ap.add_argument("--write", action="store_true", help="write the block into README.md")
    ap.add_argument("--from-project", type=Path, default=None,
                    help="use this already-run project's report (e.g. bench_suite.py --keep DIR)")
    ap.add_argument("--wall-min", type=float, default=None,
                    help="with --from-project: the run's wall time [min] to state")
    args = ap.parse_args()
    if args.from_project is not None:
        summary = pd.read_csv(args.from_project / "outputs" / "report" / args.suite
                              / "summary.csv")
        took = ("" if args.wall_min is None else
                f" `pipeline run all --suite {args.suite} -j {args.jobs}` from empty outputs "
                f"took {args.wall_min:.1f} min.")
        _emit(args, summary, took)
        return
    with tempfile.TemporaryDirectory() as tmp:
        proj = Path(tmp) / "project"
        proj.mkdir()
        shutil.copy(ROOT / "pipeline.toml", proj)
        shutil.copytree(ROOT / "recordings", proj / "recordings",
                        ignore=shutil.ignore_patterns("*.py", "__pycache__"))
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run",
                            "all", "--suite", args.suite, "-j", str(args.jobs), "--json"],
                           capture_output=True, text=True)
        wall_s = time.perf_counter() - t0
        if r.returncode != 0:
            sys.exit(f"the run failed ({r.returncode}):\n{r.stderr[-3000:]}")
        summary = pd.read_csv(proj / "outputs" / "report" / args.suite / "summary.csv")
    _emit(args, summary, f" `pipeline run all --suite {args.suite} -j {args.jobs}` from empty "
                         f"outputs took {wall_s / 60:.1f} min.")


def _emit(args: argparse.Namespace, summary: pd.DataFrame, took: str) -> None:
    block = "\n".join([
        readme.results_table(summary),
        "",
        f"Measured {dt.date.today().isoformat()} at commit {commit()} on: {machine()}.{took}",
    ])
    print(block)
    if args.write:
        path = ROOT / "README.md"
        path.write_text(readme.replace_block(path.read_text(), args.suite, block))
        print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
