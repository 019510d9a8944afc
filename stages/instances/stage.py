"""The instances stage shell: activity -> ``outputs/instances/<activity>.mcap`` + ``.rrd``.

One unit per activity of the selected suite. The unit's spec holds the activity's layout
table and base table (so editing a layout re-runs exactly the activities that use it); the
core (:func:`stages.instances.core.build_instances`) checks the layout before anything is
written, and the runner only renames outputs into place when ``run`` returns.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.instances.params import Params, parse_base, parse_layout

OUT_DIR = "outputs/instances"


def build_from_tables(activity: str, layout_name: str, layout: Mapping[str, Any],
                      base: Mapping[str, Any] | None, params: Params) -> Any:
    """Parse the tables and build the activity's instances (the robot is loaded for ``auto``)."""
    from stages.instances.base import panda_reach
    from stages.instances.core import build_instances

    spec = parse_layout(layout_name, layout, params)
    base_spec = parse_base(activity, base)
    reach = None
    if base_spec.policy == "auto":
        from stages.common.robot import load_panda

        reach = panda_reach(load_panda(), params.joint_margin_rad, params.ik_restarts)
    return build_instances(spec, base_spec, params, reach)


class InstancesStage(Stage):
    """Construction layouts -> task instances (O1', O2', base pose) per activity."""

    name = "instances"
    params_cls = Params
    code = ("stages.instances", "stages.common")
    upstream = ()

    def units(self, project: Project, params: Params) -> list[Unit]:
        layouts = project.config.get("layouts", {})
        units = []
        for act in project.activities:
            name = str(act["name"])
            spec = {"activity": name, "layout_name": act["layout"],
                    "layout": dict(layouts.get(act["layout"], {})),
                    "base": dict(act.get("base", {}))}
            if act.get("perturb"):  # a robustness copy (stages/instances/perturb.py)
                spec["perturb"] = dict(act["perturb"])
            units.append(Unit(
                unit_id=name, deps=(),
                outs=(f"{OUT_DIR}/{name}.mcap", f"{OUT_DIR}/{name}.rrd"),
                spec=spec, recording_id=name))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        from stages.instances.io import log_rerun, write_instances_mcap

        spec = unit.spec
        acts = build_from_tables(spec["activity"], spec["layout_name"], spec["layout"],
                                 spec["base"], params)
        if spec.get("perturb"):
            from stages.instances.perturb import perturb_instances

            acts = perturb_instances(acts, spec["perturb"])
        for idx, reason in acts.unreachable:
            io.log.warning("instance %d unreachable: %s", idx, reason)
        name = spec["activity"]
        write_instances_mcap(io.out(f"{OUT_DIR}/{name}.mcap"), acts,
                             {"layout": spec["layout"], "base": spec["base"]}, io.meta)
        log_rerun(io.out(f"{OUT_DIR}/{name}.rrd"), unit.recording_id, acts)
        return {"kind": acts.kind, "instances": len(acts.instances),
                "unreachable": len(acts.unreachable), "base_stops": len(acts.base_poses),
                "static_boxes": len(acts.static_boxes)}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        from pipeline.artifacts import McapReader
        from stages.instances.io import TOPIC_INSTANCES

        if path.suffix != ".mcap":
            return None
        rows = []
        for _t, r in McapReader(path).json(TOPIC_INSTANCES):
            o1, o2 = r["O1_xyz_yaw_deg"], r["O2_xyz_yaw_deg"]
            b = r["T_world_base"]
            rows.append({
                "index": r["index"], "i": r["i"], "j": r["j"], "k": r["k"],
                "O2 x,y,z [m]": ", ".join(f"{v:.3f}" for v in o2[:3]),
                "O2 yaw": f"{o2[3]:.1f}",
                "O1 x,y,z [m]": ", ".join(f"{v:.3f}" for v in o1[:3]),
                "base x,y": f"{b[0][3]:.3f}, {b[1][3]:.3f}",
                "source": r["source"], "unreachable": r["unreachable"] or "",
            })
        return {"instances": rows}
