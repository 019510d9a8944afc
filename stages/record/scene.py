"""The task scene a demonstrator sees: built from an activity's (or a layout's) first instance.

Everything is in the robot's world frame (right-handed, Z up, metres), the frame of
``recording.toml``'s ``[task]`` tables, so a take streamed in this frame ingests as recorded.

Brick: the pile brick ``O1`` (the first instance's pile top), the reference brick (the first
instance's goal, already laid) and the goal ``O2`` beside it (the second instance's goal when it
is in the same course, else the reference moved by one brick length plus the layout's gap along
its own x). Tile: the tile on its station (``O1``), its seat (``O2``) and the ceiling frame's
boxes. Both: the Panda base and its reach envelope.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import ConfigError, InputError
from stages.common import se3
from stages.common.task import task_kind

Array = NDArray[np.float64]

#: Panda shoulder height above link0 [m] and the reach radius from it [m] (Franka datasheet:
#: 855 mm maximum reach); drawn as the envelope the demonstrator should stay inside.
PANDA_SHOULDER_Z_M = 0.333
PANDA_REACH_M = 0.855
#: Roles of the static boxes the object must not pass through (penetration is recorded).
SOLID_ROLES = ("frame_runner", "frame_tee")


def pose_dict(T: Array) -> dict[str, list[float]]:
    """A pose as ``{"position_m", "quat_wxyz"}`` (the sidecar's keys), rounded to 1e-9."""
    q = se3.quat_wxyz_from_R(np.asarray(T)[:3, :3])
    return {"position_m": [round(float(v), 9) for v in np.asarray(T)[:3, 3]],
            "quat_wxyz": [round(float(v), 9) for v in q]}


def find_activity(cfg: Mapping[str, Any], activity: str | None, layout: str | None,
                  task: str | None) -> tuple[str, str, dict[str, Any]]:
    """Resolve the CLI's ``--activity | --layout | --task`` to (name, layout name, base table).

    ``--activity`` searches every suite; ``--layout`` uses a fixed base at the origin; with
    neither, the default suite's first activity of the task kind (brick by default).

    Raises:
        ConfigError: unknown activity or layout, or no activity of that kind.
    """
    from pipeline.config import expand_suite

    layouts = cfg.get("layouts", {})
    if layout is not None:
        if layout not in layouts:
            raise ConfigError(f"unknown layout {layout!r}; defined: {sorted(layouts)}")
        return layout, layout, {}
    acts: list[dict[str, Any]] = []
    for sname, suite in cfg.get("suites", {}).items():
        acts += expand_suite(suite, f"[suites.{sname}]")
    if activity is not None:
        for a in acts:
            if a["name"] == activity:
                return str(a["name"]), str(a["layout"]), dict(a.get("base", {}))
        raise ConfigError(f"unknown activity {activity!r}; defined: "
                          f"{sorted({a['name'] for a in acts})}")
    kind = task or "brick"
    default = cfg.get("project", {}).get("default_suite", "default")
    ordered = ([a for a in acts if a in expand_suite(cfg["suites"][default], default)]
               if default in cfg.get("suites", {}) else []) + acts
    for a in ordered:
        if layouts.get(a["layout"], {}).get("kind") == kind:
            return str(a["name"]), str(a["layout"]), dict(a.get("base", {}))
    raise ConfigError(f"no activity with a {kind} layout in pipeline.toml")


def _box(box_id: str, T: Array, size: Any, role: str) -> dict[str, Any]:
    return {"id": box_id, "role": role, "size_m": [float(v) for v in size], **pose_dict(T)}


def build_scene(cfg: Mapping[str, Any], activity: str | None = None, layout: str | None = None,
                task: str | None = None) -> dict[str, Any]:
    """The scene (JSON-able) of the activity's first instance.

    Returns:
        ``kind``, ``activity``, ``layout``, ``object_size_m``, ``O1``, ``O2``, ``reference``
        (``kind`` + pose), ``frame`` (tiles: the sidecar's ``[task.frame]``), ``boxes`` (static
        scene: pile, plinths, frame; ``solid`` marks those penetration is checked against),
        ``reference_box`` (bricks), ``base`` (pose) and ``reach`` (centre, radius).

    Raises:
        ConfigError / InputError: unknown names, a bad layout, a brick layout of one brick.
    """
    from pipeline.config import build_params
    from stages.instances.params import Params
    from stages.instances.stage import build_from_tables, joint_margin_rad

    name, layout_name, base = find_activity(cfg, activity, layout, task)
    if task is not None and cfg["layouts"][layout_name].get("kind") != task:
        raise ConfigError(f"layout {layout_name!r} is a {cfg['layouts'][layout_name].get('kind')}"
                          f" layout, not {task!r}")
    params = build_params(Params, cfg.get("stages", {}).get("instances"), "[stages.instances]")
    acts = build_from_tables(name, layout_name, cfg["layouts"][layout_name], base, params,
                             margin_rad=joint_margin_rad(cfg.get("stages", {}).get("plan")))
    first = acts.instances[0]
    size = [float(v) for v in first.object_size_m]
    boxes = [_box(b.id, b.T_world_box, b.size_m, b.role) | {"solid": b.role in SOLID_ROLES}
             for b in acts.static_boxes]
    # the other objects waiting at the sources (pile bricks, stacked tiles), drawn, not solid
    seen = {tuple(np.round(first.T_world_O1[:3, 3], 6))}
    for inst in acts.instances[1:]:
        key = tuple(np.round(inst.T_world_O1[:3, 3], 6))
        if key not in seen:
            seen.add(key)
            boxes.append(_box(f"source_{inst.index}", inst.T_world_O1, inst.object_size_m,
                              "source") | {"solid": False})
    T_base = first.T_world_base
    reach_c = T_base @ np.array([0.0, 0.0, PANDA_SHOULDER_Z_M, 1.0])
    scene: dict[str, Any] = {
        "kind": acts.kind, "activity": name, "layout": layout_name, "object_size_m": size,
        "base": pose_dict(T_base),
        "reach": {"centre_m": [float(v) for v in reach_c[:3]], "radius_m": PANDA_REACH_M},
        "boxes": boxes,
    }
    tk = task_kind(acts.kind)
    if tk.stacked:
        T_ref = first.T_world_O2
        nxt = acts.instances[1] if len(acts.instances) > 1 else None
        if nxt is not None and nxt.k == first.k:
            T_goal = nxt.T_world_O2
        else:
            gap = float(cfg["layouts"][layout_name].get("gap_l_m", 0.0))
            T_goal = T_ref @ se3.trans(size[0] + gap, 0.0, 0.0)
        scene.update(O1=pose_dict(first.T_world_O1), O2=pose_dict(T_goal),
                     reference={"kind": tk.reference, **pose_dict(T_ref)},
                     reference_box=_box("reference", T_ref, size, "reference")
                     | {"solid": True})
    else:
        fr = dict(acts.frame or {})
        T_frame = np.asarray(fr.pop("T_world_frame"), dtype=float)
        n, m = int(fr.pop("n")), int(fr.pop("m"))
        scene.update(O1=pose_dict(first.T_world_O1), O2=pose_dict(first.T_world_O2),
                     reference={"kind": tk.reference, **pose_dict(T_frame)},
                     frame={**fr, "grid": [n, m], "cell": [first.i - 1, first.j - 1]})
    if not np.isfinite(np.asarray(scene["O2"]["position_m"])).all():
        raise InputError("pipeline.toml", f"[layouts.{layout_name}]", "non-finite goal pose")
    return scene
