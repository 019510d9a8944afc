"""Benchmark: ingest a 10-minute 90 Hz recording (54,000 samples): < 1 s, < 300 MB peak.

For each format (generic CSV, Unity/Quest log, Unreal CSV) the script writes a synthetic
10-minute recording (smooth motion, tremor, noise, dropped frames) into a temporary folder and
ingests it in a fresh subprocess, after warming up the imports. It prints the wall time (best
of 3) of the ingest core (read, validate, convert, clean: ``check_recording(folder)``; the
< 1 s budget) and of the ingest with the MCAP written (``check_recording(folder, out)``), and
the peak memory: ``ru_maxrss`` of the subprocess (the whole process: interpreter, numpy,
pandas, mcap, foxglove; the figure the 300 MB budget applies to) and the tracemalloc peak of
one ingest with the MCAP written.

Run: ``python bench/bench_ingest.py`` (add ``--samples N`` to change the size).

``--memory-mb M`` (issue 16, item 9) instead writes a generic CSV of about M MB and measures,
in a fresh subprocess, the peak RSS of ``check_recording(folder)`` (read, validate, clean)
and of ``check_recording(folder, out)`` (also the MCAP) above the RSS after the imports, as a
multiple of the file size. Target: at most ~2x the file size plus a fixed overhead.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

TIME_LIMIT_S = 1.0
MEMORY_LIMIT_MB = 300.0

CHILD = r"""
import json, resource, sys, time, tracemalloc
from pathlib import Path
import numpy, pandas, mcap, foxglove, scipy.ndimage  # warm imports (not part of the ingest)
from stages.ingest.stage import check_recording
import stages.ingest.readers.tables, stages.ingest.readers.mcap_poses, stages.common.ceiling
folder, out = Path(sys.argv[1]), Path(sys.argv[2])
full, core = [], []
for _ in range(3):
    t0 = time.perf_counter()
    rep = check_recording(folder, out)
    full.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    check_recording(folder, None)
    core.append(time.perf_counter() - t0)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
tracemalloc.start()
check_recording(folder, out)
peak = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
print(json.dumps({"time_s": min(full), "core_time_s": min(core),
                  "tracemalloc_peak_mb": peak / 2**20, "maxrss_mb": rss,
                  "samples_read": rep["samples_read"],
                  "samples_out": rep["samples_out"], "mcap_mb": out.stat().st_size / 2**20}))
"""


MEMORY_CHILD = r"""
import json, resource, sys
from pathlib import Path
import numpy, pandas, mcap, foxglove, scipy.ndimage, scipy.spatial  # warm imports
from stages.ingest.stage import check_recording
import stages.ingest.readers.tables, stages.common.ceiling
def rss_mb():
    with open("/proc/self/status") as f:
        for ln in f:
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024
base = rss_mb()
folder, out, mode = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
rep = check_recording(folder, out if mode == "mcap" else None)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"base_mb": base, "peak_mb": peak, "samples": rep["samples_read"]}))
"""


def memory_check(size_mb: float, root: Path) -> bool:
    """Peak ingest memory for a CSV of about ``size_mb`` MB, as a multiple of its size."""
    n = int(size_mb * 2**20 / 83)           # ~83 bytes per row of make_recording's CSV
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "big_csv"
        make_recording(folder, "csv", n, rate_hz=300.0)
        size = (folder / "poses.csv").stat().st_size / 2**20
        for mode in ("core", "mcap"):
            res = subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(folder),
                                  str(Path(tmp) / "big.mcap"), mode], capture_output=True,
                                 text=True, cwd=root, check=False)
            if res.returncode != 0:
                print(res.stderr[-2000:])
                return False
            r = json.loads(res.stdout.strip().splitlines()[-1])
            extra = r["peak_mb"] - r["base_mb"]
            good = extra <= 2.0 * size + 100.0
            ok &= good
            print(f"{mode:4s} file {size:.0f} MB ({r['samples']} rows): peak RSS {r['peak_mb']:.0f}"
                  f" MB, {extra:.0f} MB above the imports ({extra / size:.2f} x the file) "
                  f"{'OK' if good else 'OVER 2x + 100 MB'}")
    return ok


def make_recording(folder: Path, fmt: str, n: int, rate_hz: float = 90.0, seed: int = 7) -> None:
    """A long synthetic take in ``fmt`` with its sidecar (O1/O2 = first/last pose)."""
    from stages.common import se3
    from stages.ingest.frames import axis_map_matrix, convert_positions, convert_quat_wxyz

    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz + rng.normal(0, 4e-4, n)
    t[0] = 0.0
    keep = rng.random(n) > 0.004
    keep[[0, -1]] = True
    t = t[keep]
    w = 2 * np.pi * np.array([0.05, 0.07, 0.03])
    p = np.stack([0.45 + 0.2 * np.sin(w[0] * t), 0.3 * np.sin(w[1] * t),
                  0.4 + 0.15 * np.sin(w[2] * t)], axis=1)
    p += 0.0007 * np.sin(2 * np.pi * 10.0 * t)[:, None] + rng.normal(0, 1e-4, p.shape)
    ang = np.stack([0.3 * np.sin(0.11 * t), 0.2 * np.sin(0.05 * t), 1.5 * np.sin(0.02 * t)], 1)
    q = se3.quat_wxyz_from_R(se3.exp_so3(ang))
    R = se3.R_from_quat_wxyz(q)
    T0, T1 = se3.make_T(R[0], p[0]), se3.make_T(R[-1], p[-1])
    lines: list[str] = []
    if fmt == "csv":
        fname, src = "poses.csv", 'file = "poses.csv"\nformat = "csv"\n'
        lines.append("t,x,y,z,qx,qy,qz,qw")
        lines += [f"{t[k]:.6f},{p[k, 0]:.7f},{p[k, 1]:.7f},{p[k, 2]:.7f},{q[k, 1]:.9f},"
                  f"{q[k, 2]:.9f},{q[k, 3]:.9f},{q[k, 0]:.9f}" for k in range(len(t))]
    elif fmt == "unity_log":
        C = axis_map_matrix("unity")
        ps, qs = convert_positions(p, C.T, 1.0), convert_quat_wxyz(q, C.T)
        fname, src = "log.txt", 'file = "log.txt"\nformat = "unity_log"\n'
        t0 = 638423032246286760
        lines += [f"{t0 + int(t[k] * 1e7) + 20},{t0 + int(t[k] * 1e7)},2024,1,31,13,7,4,628,"
                  f"{ps[k, 0]:.7G},{ps[k, 1]:.7G},{ps[k, 2]:.7G},{qs[k, 1]:.7G},{qs[k, 2]:.7G},"
                  f"{qs[k, 3]:.7G},{qs[k, 0]:.7G}" for k in range(len(t))]
    elif fmt == "unreal_csv":
        C = axis_map_matrix("unreal")
        ps, qs = convert_positions(p, C.T, 100.0), convert_quat_wxyz(q, C.T)
        fname, src = "take.csv", 'file = "take.csv"\nformat = "unreal_csv"\n'
        lines.append("Frame,Time,LocX,LocY,LocZ,QuatX,QuatY,QuatZ,QuatW")
        lines += [f"{k},{t[k]:.5f},{ps[k, 0]:.4f},{ps[k, 1]:.4f},{ps[k, 2]:.4f},"
                  f"{qs[k, 1]:.7f},{qs[k, 2]:.7f},{qs[k, 3]:.7f},{qs[k, 0]:.7f}"
                  for k in range(len(t))]
    else:
        raise ValueError(fmt)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / fname).write_text("\n".join(lines) + "\n")

    def pose(T: np.ndarray) -> str:
        qq = se3.quat_wxyz_from_R(T[:3, :3])
        return (f"position_m = {[round(float(v), 7) for v in T[:3, 3]]}\n"
                f"quat_wxyz = {[round(float(v), 9) for v in qq]}\n")

    (folder / "recording.toml").write_text(
        'task_kind = "brick"\nobject_size_m = [0.1016, 0.0508, 0.0508]\n\n[source]\n' + src
        + "\n[task.O1]\n" + pose(T0) + "\n[task.O2]\n" + pose(T1)
        + '\n[task.reference]\nkind = "brick"\n' + pose(T1 @ se3.trans(-0.11, 0, 0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=54_000)
    ap.add_argument("--memory-mb", type=float, default=0.0,
                    help="measure peak memory on a generated CSV of this size instead")
    args = ap.parse_args()
    ok = True
    root = Path(__file__).resolve().parents[1]
    if args.memory_mb > 0:
        return 0 if memory_check(args.memory_mb, root) else 1
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"ingest benchmark: {args.samples} samples at 90 Hz "
          f"({args.samples / 90 / 60:.1f} min); limits {TIME_LIMIT_S} s, {MEMORY_LIMIT_MB} MB")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in ("csv", "unity_log", "unreal_csv"):
            folder = Path(tmp) / f"long_{fmt}"
            make_recording(folder, fmt, args.samples)
            res = subprocess.run([sys.executable, "-c", CHILD, str(folder),
                                  str(Path(tmp) / f"{fmt}.mcap")], capture_output=True,
                                 text=True, cwd=root, check=False)
            if res.returncode != 0:
                print(res.stderr)
                return 1
            r = json.loads(res.stdout.strip().splitlines()[-1])
            good = r["core_time_s"] < TIME_LIMIT_S and r["maxrss_mb"] < MEMORY_LIMIT_MB
            ok &= good
            print(f"{fmt:11s} {r['samples_read']:6d} samples  ingest (read, validate, clean) "
                  f"{r['core_time_s']:.3f} s  with MCAP writing {r['time_s']:.3f} s  "
                  f"peak RSS {r['maxrss_mb']:.0f} MB"
                  f"  tracemalloc peak {r['tracemalloc_peak_mb']:.0f} MB  MCAP "
                  f"{r['mcap_mb']:.1f} MB  {'OK' if good else 'OVER LIMIT'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
