"""Benchmark: random layouts a user might draw, through instances -> plan -> simulate.

A seeded generator draws ``--n`` activities around a random robot base pose (x, y in
+-0.3 m, any yaw), each written as a person writes a layout (``coordinates = "base"``,
vertices typed to 3 decimals, ``pile = "auto"``):

* polylines of 2-5 legs of 2-4 bricks at random turns (20-120 degrees either way), 1-2
  courses, around the robot (every vertex 0.30-0.75 m from the base);
* arcs of radius 0.35-0.8 m and span 60-300 degrees (either way) about a centre within
  0.15 m of the base, 1 course; more than :data:`ARC_MAX_BRICKS` bricks are spread out
  (open joints) to bound the run time;
* ceilings of 1 x 1 to 4 x 4 cells, the frame 0.78-0.85 m high and turned up to 45 degrees,
  base stops searched in the plane under the grid (``auto``, at most two neighbouring cells
  per stop), a station per stop chosen automatically and carried with the base.

Drawn layouts the geometry check refuses (overlaps, corners sharper than 135 degrees) are
redrawn and counted. The activities run with both planners and ``failure_policy = "skip"``
through the real pipeline (a project folder with this repository's ``pipeline.toml`` stage
parameters and recordings), and the script prints, per planner, the share of instances
declared infeasible before planning and, of the feasible ones, the shares planned and placed
in simulation, with the causes of the rest.

Walls get ``auto`` base stops searched in the floor plane around the drawn base pose
(``--wall-base auto``, the default; ``--wall-base fixed`` keeps the drawn pose, as measured
before base stops existed); ceilings get ``auto`` stops in the plane (:func:`ceiling`).

Seeds: 0-99 are the development seeds (used while building the feasibility analysis, the
symmetry rule, the automatic piles and the plane base stops: seed 0, ``--n 9``); report on
seeds 1000 and up (README).

    python bench/bench_generalization.py --n 20 --seed 1000 [--workdir DIR] [-j 1]
        [--wall-base auto|fixed] [--only polyline|arc|ceiling]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PLANNERS = ("sclerp_sew", "sclerp")
BRICK = (0.1016, 0.0508, 0.0508)
GAP_L_M = 0.002
ARC_MAX_BRICKS = 10
SUITE = "generalization"
#: Walls' base policy: "auto" (base stops searched in the plane around the drawn base pose,
#: ``search = "plane"``) or "fixed" (the drawn pose; the measurement before base stops).
WALL_BASE = "auto"


def _r3(v: float) -> float:
    return float(round(v, 3))


def polyline(rng: np.random.Generator) -> dict[str, Any]:
    """A polyline wall of 2-5 legs around the robot (base coordinates)."""
    pitch = BRICK[0] + GAP_L_M
    for _ in range(200):
        legs = int(rng.integers(2, 6))
        a0 = rng.uniform(-np.pi, np.pi)
        p = np.array([np.cos(a0), np.sin(a0)]) * rng.uniform(0.35, 0.5)
        heading = a0 + rng.choice([-1, 1]) * (np.pi / 2 + rng.uniform(-0.5, 0.5))
        V = [p]
        for leg in range(legs):
            if leg:
                heading += rng.choice([-1, 1]) * np.radians(rng.uniform(20, 120))
            L = int(rng.integers(2, 5)) * pitch + 0.03
            V.append(V[-1] + L * np.array([np.cos(heading), np.sin(heading)]))
        r = np.linalg.norm(np.asarray(V), axis=1)
        if r.min() >= 0.30 and r.max() <= 0.75:
            return {"kind": "brick", "shape": "polyline", "coordinates": "base",
                    "courses": int(rng.integers(1, 3)), "gap_l_m": GAP_L_M,
                    "stretcher_offset_m": 0.0259, "z_m": 0.0254,
                    "vertices_m": [[_r3(x), _r3(y)] for x, y in V], "pile": "auto"}
    raise RuntimeError("no polyline drawn within 0.30-0.75 m in 200 tries")


def arc(rng: np.random.Generator) -> dict[str, Any]:
    """An arc wall (centre, radius, start, span) near the robot (base coordinates)."""
    c = rng.uniform(0, 0.15) * np.array([np.cos(t := rng.uniform(-np.pi, np.pi)), np.sin(t)])
    r = rng.uniform(0.35, 0.8)
    span = float(rng.choice([-1, 1]) * rng.uniform(60, 300))
    theta_min = 2 * np.arctan((BRICK[0] / 2 + GAP_L_M / 2) / (r - BRICK[1] / 2))
    fit = int(np.floor(np.radians(abs(span)) / theta_min)) + 1
    table = {"kind": "brick", "shape": "arc", "coordinates": "base", "courses": 1,
             "gap_l_m": GAP_L_M, "stretcher_offset_m": 0.03,
             "centre": {"x": _r3(c[0]), "y": _r3(c[1]), "z": 0.0254}, "radius_m": _r3(r),
             "start_deg": _r3(rng.uniform(-180, 180)), "span_deg": _r3(span), "pile": "auto"}
    if fit > ARC_MAX_BRICKS:
        table["bricks_per_course"] = ARC_MAX_BRICKS
    return table


#: Ceilings: the base-stop search starts this far (per cell beyond the first, along the
#: frame's x) in front of the drawn base pose, under the grid [m].
CEILING_SEARCH_AHEAD_M = 0.157


def ceiling(rng: np.random.Generator) -> tuple[dict[str, Any], dict[str, Any]]:
    """A ceiling grid of 1x1..4x4 cells and its base rule (base coordinates).

    The frame's centre is ``0.40 + 0.157 (n - 1)`` m in front of the drawn base pose; the
    base stops are searched in the plane (``auto``, ``search = "plane"``, at most two
    neighbouring cells per stop: ``max_span_m``) around a point ``0.157 (n - 1)`` m ahead
    of the drawn pose (the layout is drawn relative to that start pose), and every stop gets
    its own station (``stack = "auto"``), which travels with the base.
    """
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 5))
    ahead = CEILING_SEARCH_AHEAD_M * (n - 1)
    table = {"kind": "tile", "shape": "ceiling", "coordinates": "base", "n": n, "m": m,
             "frame_pose": {"x": _r3(0.40 + 0.157 * (n - 1) - ahead), "y": 0.0,
                            "z": _r3(rng.uniform(0.78, 0.85)),
                            "yaw_deg": _r3(rng.uniform(-45, 45))},
             "stack": "auto"}
    return table, {"policy": "auto", "search": "plane", "range_m": [-0.6, 0.6],
                   "search_step_m": 0.2, "max_span_m": 0.35, "ahead_m": ahead}


def draw(rng: np.random.Generator, i: int) -> dict[str, Any]:
    """Activity ``i``: a layout table, a base table and the recording."""
    base = {"policy": "fixed", "x": _r3(rng.uniform(-0.3, 0.3)),
            "y": _r3(rng.uniform(-0.3, 0.3)), "yaw_deg": _r3(rng.uniform(-180, 180))}
    kind = ("polyline", "arc", "ceiling")[i % 3]
    if kind in ("polyline", "arc") and WALL_BASE == "auto":
        # the drawn pose is where the search starts: base stops where the wall's parts are
        wall_base = {**base, "policy": "auto", "search": "plane",
                     "line_yaw_deg": base["yaw_deg"], "range_m": [-0.4, 0.4],
                     "search_step_m": 0.1}
    else:
        wall_base = base
    if kind == "polyline":
        return {"layout": polyline(rng), "base": wall_base, "recording": "brick_demo_1"}
    if kind == "arc":
        return {"layout": arc(rng), "base": wall_base, "recording": "brick_demo_1"}
    table, policy = ceiling(rng)
    ahead = policy.pop("ahead_m")
    yaw = np.radians(base["yaw_deg"])
    policy.update(x=_r3(base["x"] + ahead * np.cos(yaw)), y=_r3(base["y"] + ahead * np.sin(yaw)),
                  yaw_deg=base["yaw_deg"], line_yaw_deg=base["yaw_deg"])
    return {"layout": table, "base": policy, "recording": "tile_demo_1"}


def geometry_ok(act: dict[str, Any]) -> str:
    """'' if the instances core accepts the drawn layout, else the refusal."""
    from pipeline.errors import InputError
    from stages.instances.params import Params
    from stages.instances.stage import build_from_tables

    base = act["base"]
    if act["layout"]["shape"] == "ceiling":  # the grid's geometry, without the stop search
        base = {k: base[k] for k in ("x", "y", "yaw_deg")}
    try:
        build_from_tables("probe", "probe", act["layout"], base, Params(feasibility=False))
    except InputError as exc:
        return str(exc)
    return ""


def generate(n: int, seed: int) -> tuple[list[dict[str, Any]], list[str]]:
    """``n`` accepted activities and the refusals of the redrawn ones."""
    rng = np.random.default_rng(seed)
    acts, refused = [], []
    while len(acts) < n:
        a = draw(rng, len(acts))
        why = geometry_ok(a)
        if why:
            refused.append(why)
            continue
        a["name"] = f"gen{seed}_{len(acts):02d}_{a['layout']['shape']}"
        acts.append(a)
    return acts, refused


def _toml_value(v: Any) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v)


def write_project(proj: Path, acts: list[dict[str, Any]]) -> None:
    """A project folder: this repo's stage parameters, the drawn layouts, one suite."""
    text = (ROOT / "pipeline.toml").read_text()
    blocks = re.split(r"(?m)^(?=\[)", text)
    keep = "".join(b for b in blocks if b.startswith(("[project]", "[stages.")))
    keep = keep.replace('default_suite = "default"', f'default_suite = "{SUITE}"')
    out = [keep, f'\n[suites.{SUITE}]\ndescription = "bench_generalization"\n']
    for a in acts:
        out.append(f"\n[layouts.{a['name']}]\n" + "".join(
            f"{k} = {_toml_value(v)}\n" for k, v in a["layout"].items()))
    for a in acts:
        out.append(f"\n[[suites.{SUITE}.activities]]\nname = \"{a['name']}\"\n"
                   f"recording = \"{a['recording']}\"\nlayout = \"{a['name']}\"\n"
                   f"base = {_toml_value(a['base'])}\nplanners = {_toml_value(PLANNERS)}\n"
                   f"failure_policy = \"skip\"\n")
    proj.mkdir(parents=True, exist_ok=True)
    (proj / "pipeline.toml").write_text("".join(out))
    if not (proj / "recordings").exists():
        shutil.copytree(ROOT / "recordings", proj / "recordings")


def _short(cause: str) -> str:
    cause = re.sub(r"\(left [^)]*\)", "", cause)
    cause = re.sub(r"[-+]?\d+\.\d+", "#", cause)
    return cause.strip()[:110]


def collect(proj: Path, acts: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per planner: counts and causes."""
    from stages.common.activity import read_instances
    from stages.plan.io import read_plan
    from stages.simulate.io import read_results

    out: dict[str, dict[str, Any]] = {p: {"instances": 0, "infeasible": 0, "planned": 0,
                                          "placed": 0, "infeasible_causes": Counter(),
                                          "plan_causes": Counter(), "sim_causes": Counter(),
                                          "per_activity": []} for p in PLANNERS}
    for a in acts:
        inst = read_instances(proj / f"outputs/instances/{a['name']}.mcap")
        bad = inst.infeasible()
        for p in PLANNERS:
            o = out[p]
            plan = read_plan(proj / f"outputs/plan/{a['name']}/{p}.mcap")
            sim = proj / f"outputs/simulate/{a['name']}/{p}.mcap"
            res = {r.index: r for r in read_results(sim)}
            planned = placed = 0
            for ip in plan.instances:
                o["instances"] += 1
                if ip.index in bad:
                    o["infeasible"] += 1
                    o["infeasible_causes"][_short(bad[ip.index].reason.split(": ", 1)[-1])] += 1
                    continue
                if ip.status != "success":
                    f = ip.failure
                    o["plan_causes"][f"{f.kind} in {re.sub(r'_[0-9]+', '_k', f.leg)}"
                                     if f else ip.status] += 1
                    continue
                planned += 1
                r = res.get(ip.index)
                if r is not None and r.status == "success":
                    placed += 1
                else:
                    o["sim_causes"][_short(r.reason if r else "no simulation record")] += 1
            o["planned"] += planned
            o["placed"] += placed
            o["per_activity"].append((a["name"], len(plan.instances), len(bad), planned, placed))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--workdir", type=Path, default=None, help="project folder (kept)")
    ap.add_argument("-j", "--jobs", type=int, default=1)
    ap.add_argument("--wall-base", choices=("auto", "fixed"), default=WALL_BASE,
                    help="walls' base policy: base stops searched in the plane (auto) or the "
                         "drawn pose (fixed)")
    ap.add_argument("--only", choices=("polyline", "arc", "ceiling"), default=None,
                    help="run only the drawn activities of this shape (the same draws as the "
                         "full run of the seed)")
    args = ap.parse_args()
    globals()["WALL_BASE"] = args.wall_base
    from pipeline import runner

    t0 = time.perf_counter()
    acts, refused = generate(args.n, args.seed)
    if args.only:
        acts = [a for a in acts if a["layout"]["shape"] == args.only]
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory()
        proj = Path(tmp.name) / "proj"
    else:
        proj = args.workdir
    write_project(proj, acts)
    # the bundled recordings' ingest + segment outputs are reused when fresh
    for d in ("outputs/ingest", "outputs/segment", "manifests/ingest", "manifests/segment"):
        if (ROOT / d).is_dir() and not (proj / d).exists():
            shutil.copytree(ROOT / d, proj / d)
    os.environ.setdefault("RERUN_TELEMETRY", "0")
    rep = runner.run(proj, ["simulate"], suite=SUITE, jobs=args.jobs)
    wall = time.perf_counter() - t0
    print(f"bench_generalization: seed {args.seed}, {len(acts)} activities "
          f"({Counter(a['layout']['shape'] for a in acts)}), {len(refused)} drawn layouts "
          f"refused by the geometry check and redrawn; {len(rep.ran)} units ran, "
          f"{len(rep.failed)} failed, {wall:.0f} s")
    for why in refused[:5]:
        print(f"  refused: {why}")
    stats = collect(proj, acts)
    for p in PLANNERS:
        o = stats[p]
        n, inf = o["instances"], o["infeasible"]
        feas = n - inf
        print(f"\n{p}: {n} instances; declared infeasible before planning: {inf} "
              f"({100 * inf / max(n, 1):.1f} %)")
        print(f"  of the {feas} feasible: planned {o['planned']} "
              f"({100 * o['planned'] / max(feas, 1):.1f} %), placed in simulation "
              f"{o['placed']} ({100 * o['placed'] / max(feas, 1):.1f} %)")
        for title, key in (("infeasible", "infeasible_causes"), ("not planned", "plan_causes"),
                           ("not placed", "sim_causes")):
            for cause, c in o[key].most_common(6):
                print(f"    {title}: {c} x {cause}")
        for name, total, bad, planned, placed in o["per_activity"]:
            print(f"    {name}: {total} instances, {bad} infeasible, {planned} planned, "
                  f"{placed} placed")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
