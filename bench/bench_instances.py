"""Benchmark: a 10,000-brick floor plan generates (and is checked) in < 1 s.

The floor plan is a serpentine of right-angle runs (4.0 m long, 0.6 m apart), 10 courses of
bricks 0.1016 x 0.0508 x 0.0508 m with 2 mm joints and a half-brick stretcher offset at the
open start. Timed, best of 5 after one warm-up run:

* ``goals``: the goal poses (stages.instances.layouts.polyline_wall);
* ``goals + checks``: plus the layout checks (level, overlaps, support of every brick in
  course k > 1), i.e. :func:`stages.instances.core.goals_of` + ``check_goals``;
* ``build_instances``: the whole core: goals, checks, fixed base, a 10 x 20 pile (picked top
  first), the scene overlap check (goals vs pile vs static boxes) and the TaskInstance list;
* ``write_instances_mcap``: the MCAP artifact (one record per instance + the all-in-one
  message + scene updates), for scale.

Run: ``python bench/bench_instances.py``
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from stages.instances.core import build_instances, check_goals, goals_of
from stages.instances.io import write_instances_mcap
from stages.instances.params import Params, parse_base, parse_layout

TARGET_BRICKS = 10_000
BUDGET_S = 1.0


def serpentine(n_long: int, length_m: float = 4.0, spacing_m: float = 0.6) -> list[list[float]]:
    """Vertices of a serpentine floor plan with ``n_long`` long runs."""
    v = [[0.0, 0.0]]
    for r in range(n_long):
        x = length_m if r % 2 == 0 else 0.0
        v.append([x, v[-1][1]])
        if r < n_long - 1:
            v.append([x, v[-1][1] + spacing_m])
    return v


def layout_table(n_long: int, courses: int) -> dict:
    return {"kind": "brick", "shape": "polyline", "courses": courses,
            "vertices_m": serpentine(n_long), "z_m": 0.0254, "gap_l_m": 0.002,
            "stretcher_offset_m": 0.0518,
            "pile": {"pose": {"x": -3.0, "y": -3.0, "z": 0.0254}, "rows": 10, "cols": 20}}


def best_of(fn, repeat: int = 5) -> tuple[float, object]:
    fn()
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    params = Params()
    courses = 10
    n_long = 1
    while True:  # the smallest serpentine with at least TARGET_BRICKS bricks
        spec = parse_layout("floorplan_10k", layout_table(n_long, courses), params)
        n = len(goals_of(spec).ijk)
        if n >= TARGET_BRICKS:
            break
        n_long += 1
    base = parse_base("bench", None)
    print(f"floor plan: {n_long} long runs ({2 * n_long - 1} runs), {courses} courses, "
          f"{n} bricks")
    t_goals, _ = best_of(lambda: goals_of(spec))

    def goals_and_checks():
        g = goals_of(spec)
        check_goals(spec, g, params)
        return g

    t_checks, _ = best_of(goals_and_checks)
    t_build, acts = best_of(lambda: build_instances(spec, base, params))
    with tempfile.TemporaryDirectory() as d:
        t_mcap, _ = best_of(lambda: write_instances_mcap(Path(d) / "x.mcap", acts, {}, None),
                            repeat=1)
        size_mb = (Path(d) / "x.mcap").stat().st_size / 1e6
    per_course = np.bincount(acts_k := np.array([i.k for i in acts.instances]))[1:]
    print(f"bricks per course: {per_course.tolist()} (total {len(acts_k)})")
    print(f"goals                 {t_goals * 1e3:8.1f} ms")
    print(f"goals + checks        {t_checks * 1e3:8.1f} ms")
    print(f"build_instances       {t_build * 1e3:8.1f} ms   (budget {BUDGET_S * 1e3:.0f} ms: "
          f"{'PASS' if t_build < BUDGET_S else 'FAIL'})")
    print(f"write_instances_mcap  {t_mcap * 1e3:8.1f} ms   ({size_mb:.1f} MB)")


if __name__ == "__main__":
    main()
