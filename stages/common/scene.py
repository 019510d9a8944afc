"""The scene every stage draws: one box type, time conversion, Foxglove and Rerun writers.

* :class:`Box` is the static box of a scene (frame flange / web, pile, tile stack, plinth,
  ground). The instances stage produces them, the simulate stage builds its collision world
  from them, every view draws them.
* Boxes that travel with the base (a tile station on the mobile base, ``Box.stop``): in a
  scene only while the base stands at their stop (:func:`same_base`, :func:`stop_index`);
  :func:`carried_scene` says for a view when each stop's boxes appear and go, and
  :func:`write_carried` / :func:`rr_log_carried` draw them so (MCAP scene channel, Rerun
  entity ``<root>/stop<k>``), as the planner and the simulator see them.
* :func:`ns` / :func:`ns_array`: seconds -> integer nanoseconds (MCAP log times, Foxglove
  timestamps, Rerun duration columns).
* Foxglove message builders (:func:`pose_msg`, :func:`frame_transforms_msg`,
  :func:`scene_update_msg`, :func:`timestamp`) and :class:`SceneWriter`, the generic
  ``pipeline.artifacts.McapWriter`` with pose / transform / box / joint-state channels.
* Foxglove robot (:func:`write_robot_description`): :func:`robot_description_urdf` (the
  Panda URDF with its meshes embedded so Foxglove resolves them without a ROS workspace),
  :func:`robot_model_scene` (one mesh per link in its frame) and :func:`robot_tf_messages`
  (every link's transform, parent link -> child link, for the ``tf`` channel; batched by
  :class:`RobotLinks`).
* Rerun helpers: :func:`rr_boxes` (one ``Boxes3D`` of many boxes, labels on hover),
  :class:`RerunRobot` (the Panda through Rerun's URDF loader: meshes, base and joint
  transforms as columns), the views' look (colours, dark background) and blueprint parts
  (:func:`eye_on`, :func:`demo_blueprint`).
"""

from __future__ import annotations

import base64
import functools
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.artifacts import McapWriter as _McapWriter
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
        stop: the base stop (index into the activity's ``base_poses``) the box travels with
            (a tile station mounted on the mobile base: it is in the scene only while the
            base stands at that stop); -1: fixed in the world.
    """

    id: str
    T_world_box: Array
    size_m: tuple[float, float, float]
    role: str
    stop: int = -1

    def __post_init__(self) -> None:
        if self.role not in BOX_ROLES:
            raise ValueError(f"box {self.id!r}: role {self.role!r} is not one of {BOX_ROLES}")


#: Two base poses are the same stop when no entry differs by more than this (the stops are
#: copies of the same computed poses, so exact up to rounding).
SAME_BASE_TOL = 1e-9


def same_base(T_a: Any, T_b: Any) -> bool:
    """The base poses ``T_a`` and ``T_b`` (4 x 4) are the same stop."""
    return bool(np.max(np.abs(np.asarray(T_a, dtype=float) - np.asarray(T_b, dtype=float)))
                <= SAME_BASE_TOL)


def stop_index(stop_poses: Sequence[Any], T_world_base: Any) -> int:
    """The index of the stop among ``stop_poses`` where the base stands at ``T_world_base``
    (-1: none)."""
    return next((s for s, T in enumerate(stop_poses) if same_base(T, T_world_base)), -1)


@dataclass(frozen=True)
class CarriedScene:
    """A view's static boxes split by when they are in the scene.

    Attributes:
        fixed: the boxes always in the scene (fixed in the world, or carried to the one stop
            the base never leaves in this view: drawn once, for the whole view).
        carried: stop index -> the boxes that travel with the base to that stop.
        changes: ``(time, stop left, stop reached)`` in time order, each -1 for none: the
            boxes of the stop left go, those of the stop reached appear (at their poses).
    """

    fixed: tuple[Box, ...]
    carried: Mapping[int, tuple[Box, ...]]
    changes: tuple[tuple[Any, int, int], ...]


def carried_scene(boxes: Sequence[Box], stop_poses: Sequence[Any],
                  moments: Sequence[tuple[Any, Any]]) -> CarriedScene:
    """When each stop's carried boxes are in a view.

    Args:
        boxes: the static boxes (``stop >= 0``: travels with the base to ``stop_poses[stop]``).
        stop_poses: the activity's base stops.
        moments: ``(time, T_world_base)`` in time order, every moment the view's base may
            move (the first: where it stands at the start), on the view's own timeline; of
            moments at the same time the last holds.

    Returns:
        No change when the view's base visits at most one stop: the boxes fixed in the world
        and those carried to that stop are then ``fixed``, the other stops' are left out (an
        activity of one stop keeps every box).
    """
    moments = [m for k, m in enumerate(moments)
               if k + 1 == len(moments) or moments[k + 1][0] != m[0]]
    stops = [stop_index(stop_poses, T) for _t, T in moments]
    if len(set(stops)) <= 1:
        return CarriedScene(tuple(b for b in boxes if b.stop < 0 or b.stop in stops), {}, ())
    carried: dict[int, tuple[Box, ...]] = {}
    for b in boxes:
        if b.stop >= 0:
            carried[b.stop] = (*carried.get(b.stop, ()), b)
    changes = [(t, a if a in carried else -1, s if s in carried else -1)
               for k, ((t, _T), s) in enumerate(zip(moments, stops, strict=True))
               for a in [-1 if k == 0 else stops[k - 1]] if k == 0 or s != a]
    return CarriedScene(tuple(b for b in boxes if b.stop < 0), carried,
                        tuple(c for c in changes if c[1] >= 0 or c[2] >= 0))


def sources_travel(boxes: Sequence[Box]) -> bool:
    """The objects' sources travel with the base (some static box is carried to a stop: a
    tile station on the mobile base), as the planner's scene has it
    (``stages.plan.inputs``)."""
    return any(b.stop >= 0 for b in boxes)


def waiting_at_sources(T_world_base: Sequence[Any], travel: bool) -> list[list[int]]:
    """Per object in build order, the later objects still at their sources while it is
    worked on (positions in the same order): every later one, or, when the sources travel
    with the base (:func:`sources_travel`), only those picked at the same stop - another
    stop's station, and the objects on it, stand there only while the base does."""
    n = len(T_world_base)
    return [[j for j in range(k + 1, n)
             if not travel or same_base(T_world_base[j], T_world_base[k])] for k in range(n)]


# ------------------------------------------------------------------------------ time
NS_PER_S = 1_000_000_000
#: Rerun timelines of a demonstration (ingest and segment recordings): its time and sample.
DEMO_TIMELINE = "demo_time"
SAMPLE_TIMELINE = "sample"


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


def frame_transform_items(log_time_ns: int,
                          transforms: Sequence[tuple[str, str, Any]]) -> list[Any]:
    """``foxglove.messages.FrameTransform`` list of ``(parent, child, T_parent_child)``."""
    if not transforms:
        return []
    P, Q = _positions_quats([t[2] for t in transforms])
    return _transform_items(timestamp(log_time_ns), transforms, P, Q)


def _positions_quats(Ts: Sequence[Any]) -> tuple[list[list[float]], list[list[float]]]:
    """Positions and ``quat_xyzw`` (as lists) of 4x4 transforms, in one batched conversion
    (row by row the same numbers as one at a time: the conversion is elementwise)."""
    T = np.asarray(Ts, dtype=float).reshape(-1, 4, 4)
    return T[:, :3, 3].tolist(), se3.quat_xyzw_from_R(T[:, :3, :3]).reshape(-1, 4).tolist()


def _transform_items(ts: Any, transforms: Sequence[tuple[str, str, Any]], P: Sequence[Any],
                     Q: Sequence[Any]) -> list[Any]:
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    return [FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                           translation=Vector3(x=p[0], y=p[1], z=p[2]),
                           rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
            for (parent, child, _T), p, q in zip(transforms, P, Q, strict=True)]


def frame_transforms_msg(log_time_ns: int,
                         transforms: Sequence[tuple[str, str, Any]]) -> Any:
    """A ``foxglove.messages.FrameTransforms`` of ``(parent, child, T_parent_child)`` triples."""
    from foxglove.messages import FrameTransforms

    return FrameTransforms(transforms=frame_transform_items(log_time_ns, transforms))


def scene_update_msg(log_time_ns: int, frame_id: str, boxes: Sequence[Any],
                     deleted_ids: Sequence[str] = ()) -> Any:
    """A ``foxglove.messages.SceneUpdate`` with one cube entity per box.

    Each box is a mapping with ``id`` (str), ``T`` (4x4 pose of the centre in ``frame_id``),
    ``size_m`` (x, y, z) and optional ``rgba`` (four floats in [0, 1]). ``deleted_ids``: the
    entities (box ids) an earlier update drew that leave the scene now.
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
    if not deleted_ids:
        return SceneUpdate(entities=ents)
    from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType

    return SceneUpdate(entities=ents, deletions=[
        SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id=str(i))
        for i in deleted_ids])


def box_records(boxes: Sequence[Box], rgba: Any) -> list[dict[str, Any]]:
    """:class:`Box` list -> the mappings :func:`scene_update_msg` takes (one colour or a
    ``role -> rgba`` mapping)."""
    out = []
    for b in boxes:
        c = rgba.get(b.role, (0.5, 0.5, 0.5, 1.0)) if isinstance(rgba, dict) else rgba
        out.append({"id": b.id, "T": b.T_world_box, "size_m": b.size_m, "rgba": c})
    return out


def write_carried(w: Any, topic: str, frame_id: str, cs: CarriedScene, rgba: Any,
                  log_time_ns: Any) -> None:
    """The carried boxes of ``cs`` on the scene channel ``topic`` of a :class:`SceneWriter`:
    at each change the stop left's boxes are deleted and the stop reached's drawn
    (``log_time_ns(time)``: the view's time -> MCAP log time)."""
    for t, left, reached in cs.changes:
        w.boxes(topic, log_time_ns(t), frame_id,
                box_records(cs.carried[reached], rgba) if reached >= 0 else [],
                [b.id for b in cs.carried[left]] if left >= 0 else ())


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


class RobotLinks:
    """Every link of the Panda URDF as ``parent link -> child link`` transforms, batched.

    Built from the full pinocchio model (9 joints: 7 arm + 2 fingers), so the names are the
    URDF's; :meth:`transforms` gives what a ``tf`` channel needs for Foxglove to place each
    link's mesh.
    """

    def __init__(self) -> None:
        import pinocchio as pin

        from stages.common import panda_assets

        self.model = pin.buildModelFromUrdf(str(panda_assets.urdf_path()))
        self.data = self.model.createData()
        frames = self.model.frames
        pairs = []
        for fid, f in enumerate(frames):
            if f.type != pin.FrameType.BODY:
                continue
            p = frames[f.parentFrame]
            while p.type != pin.FrameType.BODY and p.name != "universe":
                p = frames[p.parentFrame]
            if p.name == "universe":
                continue
            pairs.append((p.name, f.name, self.model.getFrameId(p.name), fid))
        #: (parent link, child link) per transform, parents before children.
        self.pairs = [(a, b) for a, b, _, _ in pairs]
        used = sorted({i for *_, a, b in pairs for i in (a, b)})
        self._slot = {fid: k for k, fid in enumerate(used)}
        self._used = used
        self._pi = [self._slot[a] for *_, a, _b in pairs]
        self._ci = [self._slot[b] for *_, b in pairs]
        self.nq = self.model.nq
        # each URDF joint moves its child link about / along one axis of the child's frame:
        # T_parent_child(q) = T_parent_child(0) @ exp(axis * q_j). Found once by probing.
        q0 = np.zeros(self.nq)
        T0 = self._pinocchio(q0[None])[0]
        self._T0 = T0
        self._joint = np.full(len(self.pairs), -1)
        self._axis = np.zeros((len(self.pairs), 3))
        self._revolute = np.zeros(len(self.pairs), dtype=bool)
        for j in range(self.nq):
            q1 = q0.copy()
            q1[j] = 1.0
            T1 = self._pinocchio(q1[None])[0]
            for k in range(len(self.pairs)):
                M = np.linalg.solve(T0[k], T1[k])
                if np.allclose(M, np.eye(4), atol=1e-12):
                    continue
                if self._joint[k] >= 0:  # pragma: no cover - not a URDF tree
                    raise ValueError(f"link {self.pairs[k][1]} moves with two joints")
                self._joint[k] = j
                if np.linalg.norm(M[:3, 3]) < 1e-9:  # pure rotation by 1 rad
                    R = M[:3, :3]
                    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
                    self._axis[k] = w / np.sin(1.0)
                    self._revolute[k] = True
                else:  # pure translation by 1 m
                    self._axis[k] = M[:3, 3]

    def _pinocchio(self, Q: Array) -> Array:
        import pinocchio as pin

        O = np.empty((len(Q), len(self._used), 4, 4))
        m, d = self.model, self.data
        for k, q in enumerate(Q):
            pin.framesForwardKinematics(m, d, q)
            for j, fid in enumerate(self._used):
                O[k, j] = d.oMf[fid].homogeneous
        return se3.inv(O[:, self._pi]) @ O[:, self._ci]

    def transforms(self, q_full: Any) -> Array:
        """(N, L, 4, 4) ``T_parent_child`` for (N, 9) configurations (arm + finger joints)."""
        Q = np.atleast_2d(np.asarray(q_full, dtype=float))
        N = len(Q)
        out = np.broadcast_to(self._T0, (N, *self._T0.shape)).copy()
        for k in np.flatnonzero(self._joint >= 0):
            v = Q[:, self._joint[k]]
            M = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
            a = self._axis[k]
            if self._revolute[k]:  # Rodrigues
                K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                s, c = np.sin(v)[:, None, None], np.cos(v)[:, None, None]
                M[:, :3, :3] = np.eye(3) + s * K + (1 - c) * (K @ K)
            else:
                M[:, :3, 3] = v[:, None] * a
            out[:, k] = self._T0[k] @ M
        return out


@functools.cache
def robot_links() -> RobotLinks:
    """The (cached) :class:`RobotLinks` of the Panda."""
    return RobotLinks()


def robot_tf_messages(log_time_ns: Sequence[int], q_full: Any, T_world_base: Any,
                      world_frame: str = "world",
                      extra: Sequence[Sequence[tuple[str, str, Any]]] | None = None
                      ) -> list[Any]:
    """One ``FrameTransforms`` per sample: ``world -> panda_link0`` and every link.

    Args:
        log_time_ns: (N,) integer nanoseconds.
        q_full: (N, 9) joint values (7 arm, 2 finger) [rad, m].
        T_world_base: (4, 4) or (N, 4, 4) base pose(s).
        extra: per sample, more ``(parent, child, T)`` triples to put in the same message.
    """
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    links = robot_links()
    L = links.transforms(q_full)
    N = len(L)
    B = np.asarray(T_world_base, dtype=float)
    B = np.broadcast_to(B, (N, 4, 4)) if B.ndim == 2 else B
    allT = np.concatenate([B[:, None], L], axis=1)  # (N, 1 + L, 4, 4)
    P = allT[..., :3, 3].tolist()
    Qx = se3.quat_xyzw_from_R(allT[..., :3, :3].reshape(-1, 3, 3)).reshape(N, -1, 4).tolist()
    names = [(world_frame, "panda_link0"), *links.pairs]
    # the extra transforms of every sample converted in one batch, then split per sample
    flat = [] if extra is None else [t for e in extra for t in e]
    EP, EQ = _positions_quats([t[2] for t in flat]) if flat else ([], [])
    start = 0
    out = []
    for k in range(N):
        ts = timestamp(log_time_ns[k])
        items = [FrameTransform(timestamp=ts, parent_frame_id=a, child_frame_id=b,
                                translation=Vector3(x=p[0], y=p[1], z=p[2]),
                                rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
                 for (a, b), p, q in zip(names, P[k], Qx[k], strict=True)]
        if extra is not None and extra[k]:
            end = start + len(extra[k])
            items += _transform_items(ts, extra[k], EP[start:end], EQ[start:end])
            start = end
        out.append(FrameTransforms(transforms=items))
    return out


def robot_model_scene(log_time_ns: int = 0) -> Any:
    """A ``SceneUpdate`` with one mesh (``ModelPrimitive``, embedded STL) per link, each in its
    link's frame: with the link transforms on a ``tf`` channel, Foxglove's 3D panel draws the
    arm with no URDF layer to configure."""
    import xml.etree.ElementTree as ET

    from foxglove.messages import Color, ModelPrimitive, SceneEntity, SceneUpdate, Vector3

    from stages.common import panda_assets

    pkg = panda_assets.package_dir() / "robots" / "panda_description" / "meshes" / "collision"
    ts = timestamp(log_time_ns)
    ents = []
    for link in ET.fromstring(panda_assets.urdf_path().read_text()).iter("link"):
        prims = []
        for vis in link.iter("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            stl = pkg / f"{Path(mesh.get('filename', '')).stem}.stl"
            if not stl.is_file():
                continue
            org = vis.find("origin")
            xyz = [float(v) for v in (org.get("xyz", "0 0 0") if org is not None
                                      else "0 0 0").split()]
            rpy = [float(v) for v in (org.get("rpy", "0 0 0") if org is not None
                                      else "0 0 0").split()]
            T = se3.make_T(se3.rot_z(rpy[2])[:3, :3] @ se3.rot_y(rpy[1])[:3, :3]
                           @ se3.rot_x(rpy[0])[:3, :3], np.asarray(xyz))
            prims.append(ModelPrimitive(pose=pose_msg(T), scale=Vector3(x=1.0, y=1.0, z=1.0),
                                        color=Color(r=0.85, g=0.85, b=0.88, a=1.0),
                                        override_color=True, media_type="model/stl",
                                        data=stl.read_bytes()))
        if prims:
            ents.append(SceneEntity(timestamp=ts, frame_id=link.get("name"),
                                    id=f"panda/{link.get('name')}", models=prims))
    return SceneUpdate(entities=ents)


class SceneWriter(_McapWriter):
    """``pipeline.artifacts.McapWriter`` plus the scene's Foxglove messages: poses in frames,
    frame transforms, boxes and joint states (the generic writer knows no robotics)."""

    def pose(self, topic: str, log_time_ns: int, frame_id: str, T: np.ndarray) -> None:
        """A ``foxglove.PoseInFrame``: pose ``T`` of something in frame ``frame_id``."""
        from foxglove.messages import PoseInFrame

        msg = PoseInFrame(timestamp=timestamp(log_time_ns), frame_id=frame_id, pose=pose_msg(T))
        self.message(topic, "PoseInFrameChannel", msg, log_time_ns)

    def frame_transforms(self, topic: str, log_time_ns: int,
                         transforms: Sequence[tuple[str, str, np.ndarray]]) -> None:
        """A ``foxglove.FrameTransforms`` of ``(parent_frame, child_frame, T_parent_child)``."""
        self.message(topic, "FrameTransformsChannel",
                     frame_transforms_msg(log_time_ns, transforms), log_time_ns)

    def boxes(self, topic: str, log_time_ns: int, frame_id: str,
              boxes: Sequence[Mapping[str, Any]], deleted_ids: Sequence[str] = ()) -> None:
        """A ``foxglove.SceneUpdate`` with one entity per box, deleting ``deleted_ids`` (see
        :func:`scene_update_msg`)."""
        self.message(topic, "SceneUpdateChannel",
                     scene_update_msg(log_time_ns, frame_id, boxes, deleted_ids), log_time_ns)

    def joint_states(self, topic: str, log_time_ns: int, names: Sequence[str],
                     positions: Sequence[float]) -> None:
        """A ``foxglove.JointStates`` message (positions in rad or m)."""
        from foxglove.messages import JointState, JointStates

        js = [JointState(name=n, position=float(p)) for n, p in zip(names, positions, strict=True)]
        self.message(topic, "JointStatesChannel",
                     JointStates(timestamp=timestamp(log_time_ns), joints=js), log_time_ns)


#: Topics of the robot on every MCAP that shows it.
TOPIC_ROBOT_MODEL = "/robot/model"


def write_robot_description(w: Any) -> None:
    """Put the Panda on an MCAP (``pipeline.artifacts.McapWriter``) for Foxglove, at t = 0:
    the URDF (meshes embedded) as the attachment :data:`URDF_ATTACHMENT` and on
    :data:`TOPIC_ROBOT_DESCRIPTION` (``std_msgs/String``-shaped JSON, for the URDF layer),
    and the link meshes on :data:`TOPIC_ROBOT_MODEL` (a ``SceneUpdate`` in the link frames)."""
    urdf = robot_description_urdf()
    w.attach(URDF_ATTACHMENT, urdf.encode(), "application/xml", 0)
    w.json(TOPIC_ROBOT_DESCRIPTION, {"data": urdf}, 0, "std_msgs/String",
           {"type": "object", "properties": {"data": {"type": "string"}}})
    w.message(TOPIC_ROBOT_MODEL, "SceneUpdateChannel", robot_model_scene(0), 0)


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


def rr_log_carried(rec: Any, root: str, cs: CarriedScene, rgba: Any, at: Any,
                   solid: bool = True) -> None:
    """The carried boxes of ``cs`` in a Rerun recording: stop ``k``'s boxes on
    ``<root>/stop<k>``, logged at their poses when the base reaches the stop and cleared
    when it leaves (``at(time)`` sets the view's timeline, the robot's)."""
    import rerun as rr

    for t, left, reached in cs.changes:
        at(t)
        if left >= 0:
            rec.log(f"{root}/stop{left}", rr.Clear(recursive=False))
        if reached >= 0:
            rec.log(f"{root}/stop{reached}", rr_scene_boxes(cs.carried[reached], rgba, solid))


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
        """One configuration at the recording's current time (set it first)."""
        import rerun as rr

        B = np.asarray(T_world_base, dtype=float)
        self.rec.log(f"{self.root}/robot_base", rr.Transform3D(
            translation=B[:3, 3], quaternion=rr.Quaternion(xyzw=se3.quat_xyzw_from_R(B[:3, :3])),
            parent_frame="tf#/", child_frame=f"{self.frame_prefix}panda_link0"))
        for c, name in enumerate(joint_names):
            self.rec.log(f"{self.root}/robot_tf/{name}",
                         self.joints[name].compute_transform(float(q[c]), clamp=False))


# ------------------------------------------------------------------------------ the cell
#: Height of the ground plane in the world [m]: the simulator's plane and the planner's
#: collision half-space (one value, so the two cannot disagree).
GROUND_Z_M = 0.0
#: Each Franka Hand finger's opening while the gripper is open [m]: the simulator's finger
#: target and the planner's collision model of the open hand. 0.035 (URDF upper limit 0.04)
#: = a 70 mm opening (brick breadth + 9.6 mm a side), as a Franka Hand is commanded to a
#: width: fully open (80 mm) the finger mounts stick out 66 mm from the TCP and catch the
#: neighbours in a pile with 40 mm gaps.
FINGER_OPEN_M = 0.035


# ------------------------------------------------------------------------------ look
#: Colours (RGBA in [0, 1]) every view uses for the static boxes, by role (the objects' and
#: goals' colours are their kind's: ``stages.common.task.TaskKind.look``).
ROLE_RGBA = {"frame_runner": (0.6, 0.6, 0.65, 1.0), "frame_tee": (0.7, 0.7, 0.75, 1.0),
             "pile": (0.55, 0.45, 0.35, 1.0), "tile_stack": (0.45, 0.45, 0.5, 1.0),
             "ground": (0.35, 0.35, 0.35, 1.0), "table": (0.5, 0.4, 0.3, 1.0)}


# ------------------------------------------------------------------------------ blueprints
#: Background of every stage's 3D view: plain and dark, so the white robot, the bricks and the
#: tiles stand out whatever the viewer's theme (and a screenshot can tell them apart).
VIEW_BACKGROUND_RGB = (24, 24, 28)


def view_background() -> Any:
    """The ``rerun.blueprint.Background`` of :data:`VIEW_BACKGROUND_RGB`."""
    import rerun.blueprint as rrb

    return rrb.Background(color=list(VIEW_BACKGROUND_RGB))


def eye_on(points_m: Any, distance_factor: float = 2.4) -> Any:
    """A ``rerun.blueprint.EyeControls3D`` that frames ``points_m`` (N, 3) (z up): the camera
    is set by what matters, not by whatever large helper geometry (ROI spheres) is logged."""
    import rerun.blueprint as rrb

    P = np.asarray(points_m, dtype=float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) == 0:
        return None
    lo, hi = P.min(axis=0), P.max(axis=0)
    c = 0.5 * (lo + hi)
    r = max(0.15, 0.5 * float(np.linalg.norm(hi - lo)))
    d = np.array([1.0, -1.2, 0.9]) / np.linalg.norm([1.0, -1.2, 0.9])
    return rrb.EyeControls3D(position=(c + distance_factor * 2.0 * r * d).tolist(),
                             look_target=c.tolist(), eye_up=[0.0, 0.0, 1.0])


def scene_view(name: str, points_m: Any = None, contents: Sequence[str] | None = None,
               origin: str = "/") -> Any:
    """The 3D view of every stage's layout: named ``name``, rooted at ``origin``, on the
    views' background, the eye on ``points_m`` (None: Rerun's own framing), showing
    ``contents`` (None: everything under ``origin``)."""
    import rerun.blueprint as rrb

    kw: dict[str, Any] = {} if contents is None else {"contents": list(contents)}
    return rrb.Spatial3DView(name=name, origin=origin, background=view_background(),
                             eye_controls=None if points_m is None else eye_on(points_m), **kw)


def demo_blueprint(name: str, points_m: Any, timeline: str, contents: Sequence[str],
                   plots_origin: str, log_origin: str) -> Any:
    """The ingest / segment layout: a large 3D view framed on the demonstration path, the
    stage's plots and its text log stacked beside it, ``timeline`` selected."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            scene_view(name, points_m, contents, origin="/world"),
            rrb.Vertical(rrb.TimeSeriesView(name="plots", origin=plots_origin),
                         rrb.TextLogView(name="log", origin=log_origin), row_shares=[2, 1]),
            column_shares=[3, 1]),
        rrb.TimePanel(timeline=timeline), collapse_panels=True)
