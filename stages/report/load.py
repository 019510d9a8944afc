"""I/O side of the report: join plan, simulate and instances records into one table.

Wall-clock planning times are measurements, not data: the plan stage keeps them out of its
deterministic MCAP and writes them to a leaf file ``<plan>.timing.json`` (never a cache
input); the report reads it when present (otherwise ``plan_time_s`` is empty).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from stages.report.core import PLACEMENT_COLUMNS
from stages.report.paths import unit_paths


def _timings(path: Path) -> dict[int, float]:
    try:
        data = json.loads(path.read_text())
        return {int(k): float(v) for k, v in data.get("instance_time_s", {}).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def _deg(v: Any) -> float | None:
    return None if v is None else float(np.degrees(v))


def _plan_cause(failure: Any) -> str:
    if failure is None:
        return ""
    joints = f" (joint{'s' if len(failure.joints) > 1 else ''} " \
             f"{', '.join(str(j) for j in failure.joints)})" if failure.joints else ""
    return f"plan {failure.kind}{joints} in leg {failure.leg}: {failure.message}"


def placements_for(root: Path, activity: Mapping[str, Any], planner: str
                   ) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    """Placement rows of one activity/planner, and its joint-margin / SEW series."""
    from stages.common.activity import read_instances
    from stages.plan.io import read_plan
    from stages.simulate.io import read_results

    paths = unit_paths(activity["name"], planner)
    inst = read_instances(root / paths["instances"])
    plan = read_plan(root / paths["plan"])
    results = {r.index: r for r in read_results(root / paths["simulate"])}
    timing = _timings(root / paths["plan_timing"])
    table = activity.get("table") or {}
    rows: list[dict[str, Any]] = []
    # the plan .rrd puts every planned row of every leg on one plan_step counter
    step_end: dict[int, int] = {}
    step = 0
    for ip in plan.instances:
        step += sum(len(leg.q) for leg in ip.legs)
        step_end[ip.index] = step - 1
    # the plan's order is the build order (a plan repair may have changed the instances')
    by_index = {int(ti.index): ti for ti in inst.instances}
    stopped_at: int | None = None  # the failure that stopped the plan (failure_policy stop)
    for order, ip in enumerate(plan.instances):
        if stopped_at is None and ip.status == "failed":
            stopped_at = int(ip.index)
        ti = by_index.get(int(ip.index))
        if ti is None:
            continue
        r = results.get(ti.index)
        fail_leg = ip.failure.leg if ip.failure is not None else None
        m = r.metrics if r is not None else {}
        sim_status = r.status if r is not None else "not_attempted"
        if ip.status != "success":
            cause = _plan_cause(ip.failure) or (
                f"not planned: the planner stopped at instance {stopped_at}"
                if stopped_at is not None and ip.status == "not_planned"
                else f"not planned ({ip.status})")
            tl, tt = "plan_step", float(max(step_end.get(ip.index, 0), 0))
        elif r is not None and r.status != "success":
            cause = f"sim: {r.reason}"
            tl, tt = "sim_time", float(r.t_event_s)
        else:
            cause, tl, tt = "", None, None
        yaw = m.get("yaw_err_deg")
        rows.append({
            "activity": activity["name"], "planner": planner, "kind": plan.kind,
            "recording": activity["recording"], "layout": activity["layout"],
            "row": table.get("row"), "column": table.get("column"),
            "instance": int(ti.index), "build_order": order,
            "i": int(ti.i), "j": int(ti.j), "k": int(ti.k),
            "plan_status": "ok" if ip.status == "success" else ip.status,
            "plan_failure_kind": ip.failure.kind if ip.failure is not None else None,
            "plan_failure_leg": fail_leg,
            "plan_failure_detail": ip.failure.message if ip.failure is not None else None,
            "plan_repair": plan.repairs.get(int(ip.index)),
            "plan_time_s": timing.get(int(ti.index)),
            "plan_iterations": int(sum(leg.iterations for leg in ip.legs)),
            "mode2_episodes": int(sum(len(leg.episodes) for leg in ip.legs)),
            "sim_status": sim_status,
            "pos_err_m": m.get("pos_err_m"),
            "yaw_err_deg": yaw,
            "tilt_deg": float(np.degrees(m["tilt_rad"])) if "tilt_rad" in m else None,
            "slip_m": m.get("slip_pos_m"),
            "slip_rot_deg": _deg(m.get("slip_rot_rad")),
            **{f"yaw_{part}_deg": _deg(m.get(f"yaw_{part}_rad"))
               for part in ("grasp", "slip", "tracking", "release")},
            "disturbance_m": m.get("max_prev_disp_m"),
            "collisions": m.get("n_collisions", m.get("arm_contacts_wall")),
            "cause": cause, "fail_timeline": tl, "fail_time": tt,
            "success": bool(ip.status == "success" and r is not None and r.status == "success"),
        })
    series = _margin_series(plan)
    return rows, series


def _margin_series(plan: Any) -> dict[str, np.ndarray]:
    from stages.common.robot import load_panda
    from stages.common.sew import sew_psi

    model = load_panda()
    qs = [leg.q for ip in plan.instances for leg in ip.legs if len(leg.q)]
    if not qs:
        return {}
    q = np.concatenate(qs)
    margin = np.minimum(q - model.lower, model.upper - q).min(axis=1)
    step = max(1, len(q) // 2000)  # at most ~2000 SEW evaluations per unit
    return {"min_margin_rad": margin,
            "sew_rad": np.array([sew_psi(model, qi) for qi in q[::step]]),
            "sew_step": np.arange(0, len(q), step)}


def load_placements(root: Path, activities: Sequence[Mapping[str, Any]]
                    ) -> tuple[pd.DataFrame, dict[str, dict[str, np.ndarray]]]:
    """The per-placement table of a suite and the per-unit margin series."""
    rows: list[dict[str, Any]] = []
    series: dict[str, dict[str, np.ndarray]] = {}
    for a in activities:
        for p in a["planners"]:
            r, s = placements_for(root, a, p)
            rows += r
            series[f"{a['name']}/{p}"] = s
    df = pd.DataFrame(rows, columns=list(PLACEMENT_COLUMNS))
    return df, series
