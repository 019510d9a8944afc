"""The scene every stage draws: one box type, time conversion, Foxglove and Rerun writers.

* :class:`Box` is the static box of a scene (frame flange / web, pile, tile stack, plinth,
  ground). The instances stage produces them, the simulate stage builds its collision world
  from them, every view draws them.
* :func:`ns` / :func:`ns_array`: seconds -> integer nanoseconds (MCAP log times, Foxglove
  timestamps, Rerun duration columns).
* Foxglove message builders (:func:`pose_msg`, :func:`frame_transforms_msg`,
  :func:`scene_update_msg`, :func:`timestamp`) that ``pipeline.artifacts.McapWriter`` logs.
* Foxglove robot: :func:`robot_description_urdf` (the Panda URDF with its meshes embedded so
  Foxglove resolves them without a ROS workspace) and :func:`link_transforms` (every link's
  transform, parent link -> child link, for the ``tf`` channel).
* Rerun helpers: :func:`rr_boxes` (one ``Boxes3D`` of many boxes, labels on hover),
  :class:`RerunRobot` (the Panda through Rerun's URDF loader: meshes, base and joint
  transforms as columns).
"""

from __future__ import annotations

import base64
import functools
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]

#: Roles a static box can have (the simulate stage builds its collision world from them).
BOX_ROLES = ("frame_runner", "frame_tee", "pile", "tile_stack", "ground", "table")


@dataclass(frozen=True, eq=False)
class Box:
    """A static, axis-aligned-in-its-own-frame box of the scene.

    Attributes:
        id: unique name, e.g. ``"runner_y0_flange"``.
        T_world_box: (4, 4) pose of the box centre in the world frame.
        size_m: full extents (x, y, z) along the box frame's axes [m].
        role: one of :data:`BOX_ROLES`.
    """

    id: str
    T_world_box: Array
    size_m: tuple[float, float, float]
    role: str


# ------------------------------------------------------------------------------ time
NS_PER_S = 1_000_000_000


def ns(t_s: float) -> int:
    """Seconds -> integer nanoseconds (rounded to the nearest).

    Example:
        >>> ns(1.5)
        1500000000
    """
    return int(round(float(t_s) * 1e9))


def ns_array(t_s: Any) -> NDArray[np.int64]:
    """Seconds (array) -> integer nanoseconds (rounded to the nearest), dtype int64.

    Example:
        >>> ns_array([0.0, 0.25]).tolist()
        [0, 250000000]
    """
    return np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)


# ------------------------------------------------------------------------------ Foxglove
def timestamp(log_time_ns: int) -> Any:
    """A ``foxglove.messages.Timestamp`` of integer nanoseconds."""
    from foxglove.messages import Timestamp

    t = int(log_time_ns)
    return Timestamp(sec=t // NS_PER_S, nsec=t % NS_PER_S)


def pose_msg(T: Any, q_xyzw: Any = None) -> Any:
    """A ``foxglove.messages.Pose`` of a (4, 4) transform (quaternion computed unless given)."""
    from foxglove.messages import Pose, Quaternion, Vector3

    T = np.asarray(T, dtype=float)
    q = se3.quat_xyzw_from_R(T[:3, :3]) if q_xyzw is None else np.asarray(q_xyzw, float)
    return Pose(
        position=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def frame_transforms_msg(log_time_ns: int,
                         transforms: Sequence[tuple[str, str, Any]]) -> Any:
    """A ``foxglove.messages.FrameTransforms`` of ``(parent, child, T_parent_child)`` triples."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    ts = timestamp(log_time_ns)
    items = []
    if transforms:
        Ts = np.asarray([t[2] for t in transforms], dtype=float).reshape(-1, 4, 4)
        Q = se3.quat_xyzw_from_R(Ts[:, :3, :3]).reshape(-1, 4).tolist()
        P = Ts[:, :3, 3].tolist()
        for (parent, child, _T), p, q in zip(transforms, P, Q, strict=True):
            items.append(FrameTransform(
                timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                translation=Vector3(x=p[0], y=p[1], z=p[2]),
                rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))
    return FrameTransforms(transforms=items)


def scene_update_msg(log_time_ns: int, frame_id: str, boxes: Sequence[Any]) -> Any:
    """A ``foxglove.messages.SceneUpdate`` with one cube entity per box.

    Each box is a mapping with ``id`` (str), ``T`` (4x4 pose of the centre in ``frame_id``),
    ``size_m`` (x, y, z) and optional ``rgba`` (four floats in [0, 1]).
    """
    from foxglove.messages import Color, CubePrimitive, SceneEntity, SceneUpdate, Vector3

    ts = timestamp(log_time_ns)
    ents = []
    Ts = np.asarray([b["T"] for b in boxes], dtype=float).reshape(-1, 4, 4)
    quats = se3.quat_xyzw_from_R(Ts[:, :3, :3]).reshape(-1, 4) if len(Ts) else np.zeros((0, 4))
    for b, T, q in zip(boxes, Ts, quats, strict=True):
        sx, sy, sz = (float(v) for v in b["size_m"])
        r, g, bl, a = (float(v) for v in b.get("rgba", (0.7, 0.3, 0.2, 1.0)))
        ents.append(SceneEntity(
            timestamp=ts, frame_id=frame_id, id=str(b["id"]),
            cubes=[CubePrimitive(pose=pose_msg(T, q), size=Vector3(x=sx, y=sy, z=sz),
                                 color=Color(r=r, g=g, b=bl, a=a))]))
    return SceneUpdate(entities=ents)


def box_records(boxes: Sequence[Box], rgba: Any) -> list[dict[str, Any]]:
    """:class:`Box` list -> the mappings :func:`scene_update_msg` takes (one colour or a
    ``role -> rgba`` mapping)."""
    out = []
    for b in boxes:
        c = rgba.get(b.role, (0.5, 0.5, 0.5, 1.0)) if isinstance(rgba, dict) else rgba
        out.append({"id": b.id, "T": b.T_world_box, "size_m": b.size_m, "rgba": c})
    return out


#: Topic of the robot description (one JSON message ``{"data": <URDF text>}``, the shape of
#: ``std_msgs/String``, which Foxglove's URDF layer reads with "Topic" as the source).
TOPIC_ROBOT_DESCRIPTION = "/robot_description"
#: Name of the MCAP attachment that carries the same URDF.
URDF_ATTACHMENT = "panda.urdf"


@functools.cache
def robot_description_urdf() -> str:
    """The Panda URDF with every mesh embedded as a ``data:`` URI (Foxglove resolves them
    with no ROS workspace and no network). The collision STL meshes (136 KB in all) stand in
    for the 11 MB visual meshes: same shapes, plain grey; deterministic text."""
    from stages.common import panda_assets

    text = panda_assets.urdf_path().read_text()
    pkg = panda_assets.package_dir()

    def visual_block(m: re.Match[str]) -> str:
        block = m.group(0)

        def embed(mm: re.Match[str]) -> str:
            rel = mm.group(1)
            stem = Path(rel).stem
            stl = pkg / "robots" / "panda_description" / "meshes" / "collision" / f"{stem}.stl"
            if not stl.is_file():
                stl = pkg / rel.split("example-robot-data/", 1)[-1]
            data = base64.b64encode(stl.read_bytes()).decode("ascii")
            return f'filename="data:model/stl;base64,{data}"'

        return re.sub(r'filename="package://example-robot-data/([^"]+)"', embed, block)

    text = re.sub(r"<visual>.*?</visual>", visual_block, text, flags=re.S)
    # collision geometry is not drawn by Foxglove: drop its (unresolvable) mesh references
    text = re.sub(r"\s*<collision>.*?</collision>", "", text, flags=re.S)
    return text


def link_transforms(model: Any, data: Any, q_full: Any) -> list[tuple[str, str, Array]]:
    """Every joint's placement ``(parent link, child link, T_parent_child)`` at ``q_full``.

    Args:
        model: the full pinocchio model of the URDF (all joints, fingers included) built with
            ``pin.buildModelFromUrdf``; its frames carry the URDF's link names.
        data: ``model.createData()``.
        q_full: (model.nq,) configuration.
    """
    import pinocchio as pin

    pin.forwardKinematics(model, data, np.asarray(q_full, dtype=float))
    pin.updateFramePlacements(model, data)
    out = []
    for f in model.frames:
        if f.type != pin.FrameType.BODY:
            continue
        parent = model.frames[f.parentFrame]
        while parent.type != pin.FrameType.BODY and parent.parentFrame != 0 \
                and parent.name != "universe":
            parent = model.frames[parent.parentFrame]
        if parent.name == "universe" or f.name == parent.name:
            continue
        T_w_p = data.oMf[model.getFrameId(parent.name)].homogeneous
        T_w_c = data.oMf[model.getFrameId(f.name)].homogeneous
        out.append((parent.name, f.name, np.linalg.solve(T_w_p, T_w_c)))
    return out


@functools.cache
def full_panda_model() -> tuple[Any, Any]:
    """The Panda URDF as a full pinocchio model (9 joints) and its data, for link transforms."""
    import pinocchio as pin

    from stages.common import panda_assets

    model = pin.buildModelFromUrdf(str(panda_assets.urdf_path()))
    return model, model.createData()


# ------------------------------------------------------------------------------ Rerun
def rgba8(rgba: Sequence[float]) -> tuple[int, int, int, int]:
    """Colour as four 0-255 ints (floats in [0, 1] are scaled; ints pass through)."""
    v = list(rgba) + [1.0] * (4 - len(rgba))
    if all(isinstance(c, (int, np.integer)) for c in v[:3]) and max(v[:3]) > 1:
        return (int(v[0]), int(v[1]), int(v[2]), int(v[3]) if v[3] > 1 else 255)
    return tuple(int(round(255 * float(c))) for c in v)  # type: ignore[return-value]


def rr_boxes(T_world_box: Any, size_m: Any, rgba: Any, labels: Sequence[str] | None = None,
             solid: bool = False) -> Any:
    """One ``rerun.Boxes3D`` of many boxes (poses (N, 4, 4), full sizes (N, 3)); labels are
    shown on hover only, so a wall of 42 boxes is not a wall of text.

    Args:
        rgba: one colour (0-1 floats or 0-255 ints) or one per box.
    """
    import rerun as rr

    T = np.asarray(T_world_box, dtype=float).reshape(-1, 4, 4)
    size = np.broadcast_to(np.asarray(size_m, dtype=float), (len(T), 3))
    cols = np.asarray(rgba, dtype=float)
    colors = ([rgba8(c) for c in cols] if cols.ndim == 2 else [rgba8(cols)] * len(T))
    kw: dict[str, Any] = {}
    if labels is not None:
        kw["labels"] = list(labels)
        kw["show_labels"] = False
    return rr.Boxes3D(centers=T[:, :3, 3], half_sizes=size / 2.0,
                      quaternions=[rr.Quaternion(xyzw=q) for q in
                                   se3.quat_xyzw_from_R(T[:, :3, :3]).reshape(-1, 4)],
                      colors=colors, fill_mode="solid" if solid else "majorwireframe", **kw)


def rr_scene_boxes(boxes: Sequence[Box], rgba: Any, solid: bool = True) -> Any:
    """:func:`rr_boxes` of :class:`Box` objects (``rgba``: one colour or ``role -> rgba``)."""
    cols = [rgba.get(b.role, (0.5, 0.5, 0.5, 1.0)) if isinstance(rgba, dict) else rgba
            for b in boxes]
    return rr_boxes(np.stack([b.T_world_box for b in boxes]),
                    np.asarray([b.size_m for b in boxes]), cols,
                    labels=[f"{b.role} {b.id}" for b in boxes], solid=solid)


def _ensure_ros_package_path() -> None:
    from stages.common.panda_assets import ros_package_path

    share, cur = ros_package_path(), os.environ.get("ROS_PACKAGE_PATH", "")
    if share not in cur.split(os.pathsep):  # Rerun resolves package:// meshes through it
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(p for p in (cur, share) if p)


class RerunRobot:
    """The Panda in a Rerun recording, under ``/<prefix>/<stage>`` (e.g. ``/sclerp/plan``).

    The meshes come from Rerun's URDF loader (robot renamed ``panda_<stage>`` so the robots of
    two stages do not share entity paths when their recordings merge); the base transform
    goes on ``<root>/robot_base``, each joint's on ``<root>/robot_tf/<joint>``.

    Args:
        rec: the ``rerun.RecordingStream``.
        prefix: first path component (the planner).
        stage: second path component and robot-name suffix (``plan``, ``sim``).
    """

    def __init__(self, rec: Any, prefix: str, stage: str) -> None:
        import rerun.urdf as ru

        from stages.common.panda_assets import urdf_copy

        _ensure_ros_package_path()
        self.rec = rec
        self.root = f"/{prefix}/{stage}"
        self.frame_prefix = f"{prefix}/{stage}/"
        self.tree = ru.UrdfTree.from_file_path(
            urdf_copy(f"panda_{stage}", absolute_meshes=False), entity_path_prefix=prefix,
            frame_prefix=self.frame_prefix,
            static_transform_entity_path=f"{self.root}/robot_tf_static")
        self.tree.log_urdf_to_recording(rec)
        self.joints = {j.name: j for j in self.tree.joints()}

    def send(self, indexes: Sequence[Any], T_world_base: Any, q: Any,
             joint_names: Sequence[str]) -> None:
        """Base poses (N, 4, 4) and joint values (N, len(joint_names)) on ``indexes``."""
        import rerun as rr

        B = np.asarray(T_world_base, dtype=float).reshape(-1, 4, 4)
        Q = np.asarray(q, dtype=float)
        n = len(Q)
        if len(B) == 1 and n > 1:
            B = np.repeat(B, n, axis=0)
        self.rec.send_columns(
            f"{self.root}/robot_base", indexes=list(indexes), columns=rr.Transform3D.columns(
                translation=B[:, :3, 3], quaternion=se3.quat_xyzw_from_R(B[:, :3, :3]),
                parent_frame=["tf#/"] * n, child_frame=[f"{self.frame_prefix}panda_link0"] * n))
        for c, name in enumerate(joint_names):
            self.rec.send_columns(f"{self.root}/robot_tf/{name}", indexes=list(indexes),
                                  columns=self.joints[name].compute_transform_columns(
                                      Q[:, c].tolist(), clamp=False))

    def pose(self, T_world_base: Any, q: Any, joint_names: Sequence[str]) -> None:
        """One configuration at the recording's current time (or static if none is set)."""
        import rerun as rr

        B = np.asarray(T_world_base, dtype=float)
        self.rec.log(f"{self.root}/robot_base", rr.Transform3D(
            translation=B[:3, 3], quaternion=rr.Quaternion(xyzw=se3.quat_xyzw_from_R(B[:3, :3])),
            parent_frame="tf#/", child_frame=f"{self.frame_prefix}panda_link0"))
        for c, name in enumerate(joint_names):
            self.rec.log(f"{self.root}/robot_tf/{name}",
                         self.joints[name].compute_transform(float(q[c]), clamp=False))
