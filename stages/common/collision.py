"""Collision checking of Panda motions against a static scene (pinocchio GeometryModel + coal).

The robot: example-robot-data's URDF loaded with ``pin.buildModelsFromUrdf`` (collision
geometry; the finger joints kept so the fingers can be set open or closed). The link meshes
(``link1.stl`` ... ``hand.stl``, 102-152 vertices, already convex) are replaced by their convex
hulls (``coal.Convex``: GJK instead of a BVH walk, ~4x faster here); the fingers are the
URDF's boxes. ``panda_link0`` is not checked (it is bolted to the ground and never moves).
What the robot carries is attached to the tool frame ``panda_hand_tcp``: the held brick or
tile (a box, shrunk by ``clearance_m`` on every side, see below) and, for tiles, the vacuum
pad rod (:func:`tile_tool_parts`).

The scene: the ground (a half-space ``z <= ground_z_m``) and boxes (pile or stack bricks,
bricks or tiles already placed, ceiling-frame flanges and webs, stations), all in the world
frame; :class:`CollisionChecker` brings them into the robot base frame once.

Allowed contacts (the task needs them): the hand and the fingers are never checked against
what the robot carries (fingers on the held brick, rod on the tile), but the arm's links
(:data:`ARM_LINKS`) are (issue 14: a held tile swung 72 mm deep into ``panda_link4`` in a
plan that passed, and in simulation the elbow pushed the arm 45 mm off its path and the tile
into a flange); the held object is shrunk by
``clearance_m`` so that setting it on its supporting course, beside its neighbours (2 mm
joints) or on the ceiling flanges is not a collision; pairs named in ``allowed`` (e.g. the
fingers and the brick being picked, before the gripper closes) are skipped.

Speed: a broad phase (the bounding sphere of every robot part against every box, exact
sphere-box distance, vectorised with numpy) leaves a few pairs per configuration for coal;
see :meth:`CollisionChecker.stats` for the counters the plan stage reports.

Example:
    >>> geo = robot_geometry()
    >>> chk = CollisionChecker(geo, np.eye(4), [Body("wall", se3.trans(0.3, 0.0, 0.3),
    ...                        (0.05, 0.5, 0.6))], finger_m=0.035)
    >>> from stages.common.robot import Q_NEUTRAL
    >>> chk.first_hit(Q_NEUTRAL)
    ('panda_link7', 'wall')
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from stages.common import panda_assets, se3

Array = NDArray[np.float64]

#: Name of the ground half-space in contact reports.
GROUND = "ground"
#: Robot links a carried part is checked against (the hand and the fingers hold it).
ARM_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))
#: Cross-section [m] of the tile tool's pad rod (the simulator's ``PAD_EXTENSION_SECTION_M``).
PAD_ROD_SECTION_M = 0.03


@dataclass(frozen=True, eq=False)
class Body:
    """A static box of the scene (world frame).

    Attributes:
        name: reported in contacts, e.g. ``"brick 3 (placed)"``.
        T_world_body: (4, 4) pose of the box centre.
        size_m: full extents along the box axes [m].
    """

    name: str
    T_world_body: Array
    size_m: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class Part:
    """A box carried by the robot, fixed in the tool frame.

    Attributes:
        name: reported in contacts, e.g. ``"held brick 4"`` or ``"pad rod"``.
        T_tcp_part: (4, 4) pose of the box centre in ``panda_hand_tcp``.
        size_m: full extents [m].
    """

    name: str
    T_tcp_part: Array
    size_m: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class RobotGeometry:
    """The Panda's collision geometry (see the module docstring); build with
    :func:`robot_geometry` (cached: loading the URDF takes ~0.1 s)."""

    model: object
    geom_model: object
    shapes: tuple
    names: tuple[str, ...]
    parent_joint: NDArray[np.int64]
    sphere_c: Array  # (P, 3) bounding-sphere centres in the geometry frame
    sphere_r: Array  # (P,)
    finger_q_idx: tuple[int, int]
    tcp_frame: int
    T_j7_tcp: Array
    placements: Array  # (7, 4, 4) T_parent_joint of the arm joints at q = 0
    axes: Array  # (7, 3) joint axes in their own frames


@functools.lru_cache(maxsize=1)
def robot_geometry() -> RobotGeometry:
    """Load the Panda's collision geometry (convex link hulls, finger boxes)."""
    import coal
    import pinocchio as pin

    model, cmodel, _ = pin.buildModelsFromUrdf(str(panda_assets.urdf_path()),
                                               package_dirs=[str(panda_assets.share_dir())])
    shapes, names, parents, centres, radii = [], [], [], [], []
    for g in cmodel.geometryObjects:
        link = g.name.rsplit("_", 1)[0]
        if link == "panda_link0":
            continue
        geom = g.geometry
        if isinstance(geom, coal.BVHModelBase):
            geom.buildConvexHull(True, "Qt")
            geom = geom.convex
            pts = np.asarray(geom.points(), dtype=float)
        elif isinstance(geom, coal.Box):
            h = np.asarray(geom.halfSide, dtype=float)
            pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                            for sz in (-1, 1)]) * h
        else:  # pragma: no cover - the URDF has meshes and boxes only
            raise ValueError(f"unexpected collision geometry {type(geom).__name__} in {g.name}")
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c = (lo + hi) / 2.0
        shapes.append(geom)
        names.append(link)
        parents.append(g.parentJoint)
        # the sphere is about the geometry frame: placement @ c
        M = g.placement.homogeneous
        centres.append(M[:3, :3] @ c + M[:3, 3])
        radii.append(float(np.linalg.norm(pts - c, axis=1).max()))
        # keep the placement in the joint frame with the shape
        shapes[-1] = (geom, M.copy())
    fidx = tuple(int(model.joints[model.getJointId(n)].idx_q)
                 for n in panda_assets.FINGER_JOINTS)
    tcp = model.getFrameId(panda_assets.TOOL_FRAME)
    fr = model.frames[tcp]
    j7 = model.getJointId("panda_joint7")
    if fr.parentJoint != j7:  # pragma: no cover - the URDF's tool hangs on joint 7
        raise ValueError("panda_hand_tcp is not on panda_joint7")
    placements = np.stack([model.jointPlacements[i].homogeneous for i in range(1, 8)])
    axes = np.zeros((7, 3))
    for k in range(7):
        name = model.joints[k + 1].shortname()
        axes[k, "XYZ".index(name[-1])] = 1.0
    return RobotGeometry(model, cmodel, tuple(shapes), tuple(names),
                         np.asarray(parents, dtype=np.int64), np.asarray(centres),
                         np.asarray(radii), fidx, tcp, fr.placement.homogeneous.copy(),
                         placements, axes)


def arm_joint_poses(geo: RobotGeometry, Q: Array) -> Array:
    """(N, 7, 4, 4) poses of the joint frames of ``panda_joint1..7`` in the base frame
    (vectorised product of exponentials; the same as pinocchio's ``oMi[1:8]``)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    n = len(Q)
    out = np.empty((n, 7, 4, 4))
    T = np.broadcast_to(np.eye(4), (n, 4, 4))
    for k in range(7):
        a = geo.axes[k]
        c, s_ = np.cos(Q[:, k]), np.sin(Q[:, k])
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        R = (np.eye(3)[None] + s_[:, None, None] * K[None]
             + (1.0 - c)[:, None, None] * (K @ K)[None])
        J = np.zeros((n, 4, 4))
        J[:, :3, :3] = geo.placements[k][:3, :3] @ R
        J[:, :3, 3] = geo.placements[k][:3, 3]
        J[:, 3, 3] = 1.0
        T = T @ J
        out[:, k] = T
    return out


def tile_tool_parts(T_tcp_pad: Array, cup_m: float = 0.0) -> list[Part]:
    """The tile tool's pad rod: a :data:`PAD_ROD_SECTION_M` square box along tool z from the
    TCP to ``cup_m`` short of the pad face (as the simulator builds it)."""
    length = float(np.asarray(T_tcp_pad)[2, 3]) - cup_m
    if not length > 0.0:
        raise ValueError(f"pad rod length {length} m must be > 0")
    return [Part("pad rod", se3.trans(0.0, 0.0, length / 2.0),
                 (PAD_ROD_SECTION_M, PAD_ROD_SECTION_M, length))]


def held_part(name: str, T_obj_tcp: Array, size_m: Sequence[float], clearance_m: float) -> Part:
    """The held object as a :class:`Part`, shrunk by ``clearance_m`` on every side."""
    s = tuple(max(float(x) - 2.0 * clearance_m, 1e-4) for x in size_m)
    return Part(name, se3.inv(np.asarray(T_obj_tcp, dtype=float)), s)  # type: ignore[arg-type]


@dataclass
class CheckStats:
    """Counters of a checker: configurations checked, narrow-phase pairs, seconds spent."""

    configs: int = 0
    pairs: int = 0
    seconds: float = 0.0

    def add(self, other: CheckStats) -> None:
        self.configs += other.configs
        self.pairs += other.pairs
        self.seconds += other.seconds


@dataclass(frozen=True)
class Hit:
    """The first contact found along a path.

    Attributes:
        robot_body: robot link or carried part, e.g. ``"panda_leftfinger"``.
        scene_body: the scene body it touches.
        row: (fractional) index into the checked path of the colliding configuration.
        s: fraction of the path (0..1) where it happens.
        q: (7,) the colliding configuration [rad].
    """

    robot_body: str
    scene_body: str
    row: float
    s: float
    q: Array = field(default_factory=lambda: np.full(7, np.nan))


class CollisionChecker:
    """The robot (fingers at ``finger_m``, carrying ``parts``) against a static scene.

    Args:
        geo: :func:`robot_geometry`.
        T_world_base: (4, 4) robot base pose.
        bodies: scene boxes (world frame).
        parts: boxes carried in the tool frame (held object, tile tool).
        finger_m: opening of each finger [m] (0.035 open; half the brick breadth closed).
        ground_z_m: ground height (None: no ground).
        allowed: ``(robot body, scene body)`` pairs that are not checked.
        margin_m: boxes closer than this count as touching (coal's security margin; not
            applied to the ground, on which the robot stands). The checks are at discrete
            configurations; a margin covers what moves between two of them (used for free
            transits, where no contact is ever needed).
    """

    def __init__(self, geo: RobotGeometry, T_world_base: Array, bodies: Sequence[Body],
                 parts: Sequence[Part] = (), finger_m: float = 0.035,
                 ground_z_m: float | None = 0.0,
                 allowed: Iterable[tuple[str, str]] = (), margin_m: float = 0.0) -> None:
        import coal
        import pinocchio as pin

        self.geo = geo
        self.data = geo.model.createData()
        self.q_full = pin.neutral(geo.model)
        for i in geo.finger_q_idx:
            self.q_full[i] = float(finger_m)
        T_base_world = se3.inv(np.asarray(T_world_base, dtype=float))
        self.body_names = [b.name for b in bodies]
        n = len(bodies)
        self.box_T = np.stack([T_base_world @ np.asarray(b.T_world_body, dtype=float)
                               for b in bodies]) if n else np.zeros((0, 4, 4))
        self.box_h = np.array([np.asarray(b.size_m, dtype=float) / 2.0 for b in bodies]
                              ).reshape(n, 3)
        self.box_shapes = [coal.Box(*(2.0 * h)) for h in self.box_h]
        self.box_tf = [coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy()) for T in self.box_T]
        # axis-aligned bounds (base frame) of every box, for the broad phase
        self.aabb_c = self.box_T[:, :3, 3].copy()
        self.aabb_h = np.einsum("bij,bj->bi", np.abs(self.box_T[:, :3, :3]), self.box_h)
        if n:
            lo = (self.aabb_c - self.aabb_h).min(axis=0)
            hi = (self.aabb_c + self.aabb_h).max(axis=0)
            self.scene_c, self.scene_h = (lo + hi) / 2.0, (hi - lo) / 2.0
        self.ground = None
        if ground_z_m is not None:
            nb = T_base_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
            pb = T_base_world[:3, :3] @ np.array([0.0, 0.0, ground_z_m]) + T_base_world[:3, 3]
            self.ground = (nb, float(nb @ pb))
            self.ground_shape = coal.Halfspace(nb, float(nb @ pb))
            self.ground_tf = coal.Transform3s()
        # robot parts: URDF shapes on their joints, then the carried boxes on joint 7
        j7 = int(geo.model.getJointId("panda_joint7"))
        pin.forwardKinematics(geo.model, self.data, self.q_full)
        oMi = [np.asarray(M.homogeneous) for M in self.data.oMi]
        T_j7_inv = se3.inv(oMi[j7])
        self.part_names = list(geo.names)
        self.part_shapes = [s for s, _ in geo.shapes]
        self.part_M, self.part_joint, self.part_c = [], [], []
        for (_, M), jp, c in zip(geo.shapes, geo.parent_joint, geo.sphere_c, strict=True):
            if jp > j7:  # a finger: fixed on joint 7 for this opening
                F = T_j7_inv @ oMi[int(jp)]
                M, c, jp = F @ M, F[:3, :3] @ c + F[:3, 3], j7
            self.part_M.append(M)
            self.part_joint.append(int(jp))
            self.part_c.append(c)
        self.part_r = list(geo.sphere_r)
        self.part_half_arr = np.zeros((len(self.part_names) + len(parts), 3))  # carried boxes
        for p in parts:
            h = np.asarray(p.size_m, dtype=float) / 2.0
            self.part_half_arr[len(self.part_names)] = h
            self.part_names.append(p.name)
            self.part_shapes.append(coal.Box(*(2.0 * h)))
            M = geo.T_j7_tcp @ np.asarray(p.T_tcp_part, dtype=float)
            self.part_M.append(M)
            self.part_joint.append(j7)
            self.part_c.append(M[:3, 3])
            self.part_r.append(float(np.linalg.norm(h)))
        # what the robot carries against its own arm links (not the hand or the fingers,
        # which hold it): a held tile swung into the elbow pushes the arm off its path
        carried = range(len(geo.names), len(self.part_names))
        arm = [i for i, nm in enumerate(geo.names) if nm in ARM_LINKS]
        self.self_pairs = np.array([(a, b) for a in carried for b in arm],
                                   dtype=np.int64).reshape(-1, 2)
        self.part_M_arr = np.stack(self.part_M)
        self.part_c_arr = np.asarray(self.part_c)
        self.part_r_arr = np.asarray(self.part_r)
        self.part_joint_arr = np.asarray(self.part_joint)
        allowed = set(allowed)
        P = len(self.part_names)
        self.mask = np.ones((P, n), dtype=bool)
        for a in range(P):
            for b in range(n):
                if (self.part_names[a], self.body_names[b]) in allowed:
                    self.mask[a, b] = False
        self.ground_mask = np.array([(nm, GROUND) not in allowed for nm in self.part_names])
        self.part_r_ground = self.part_r_arr.copy()
        self.part_r_arr = self.part_r_arr + float(margin_m)  # broad phase
        self.req = coal.CollisionRequest()
        self.req.security_margin = float(margin_m)
        self.req_ground = coal.CollisionRequest()
        self.res = coal.CollisionResult()
        self._coal = coal
        self.stats = CheckStats()

    def first_hit(self, q7: Array) -> tuple[str, str] | None:
        """``(robot body, scene body)`` of a contact at ``q7`` (the first found), or None."""
        h = self.check_path(np.asarray(q7, dtype=float)[None])
        return None if h is None else (h.robot_body, h.scene_body)

    def check_path(self, Q: Array) -> Hit | None:
        """The first colliding row of ``Q`` (rows at the check resolution), or None.

        Broad phase for all rows at once (bounding sphere of every robot part against the
        axis-aligned bounds of every box and the ground), then coal on the candidate pairs,
        row after row, until the first contact.
        """
        t0 = time.perf_counter()
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        n = len(Q)
        try:
            return self._check_path(Q)
        finally:
            self.stats.configs += n
            self.stats.seconds += time.perf_counter() - t0

    def _check_path(self, Q: Array) -> Hit | None:
        if len(Q) == 0:
            return None
        Tj = arm_joint_poses(self.geo, Q)[:, self.part_joint_arr - 1]  # (N, P, 4, 4)
        h = self._check_poses(Tj, np.arange(len(self.part_names)))
        if h is None:
            return None
        return Hit(h.robot_body, h.scene_body, h.row, h.s, Q[int(h.row)].copy())

    def check_tool_at(self, T_base_tcp: Array) -> tuple[str, str] | None:
        """The hand, fingers and carried parts alone (no arm, no IK) with the tool at
        ``T_base_tcp``: ``(robot body, scene body)`` of a contact, or None."""
        T7 = np.asarray(T_base_tcp, dtype=float) @ se3.inv(self.geo.T_j7_tcp)
        idx = np.nonzero(self.part_joint_arr == 7)[0]
        Tj = np.broadcast_to(T7, (1, len(self.part_names), 4, 4))
        h = self._check_poses(Tj, idx)
        return None if h is None else (h.robot_body, h.scene_body)

    def _check_poses(self, Tj: Array, parts: NDArray[np.int64]) -> Hit | None:
        coal = self._coal
        n = len(Tj)
        Tj = Tj[:, parts]
        centres = (np.einsum("npij,pj->npi", Tj[..., :3, :3], self.part_c_arr[parts])
                   + Tj[..., :3, 3])  # (N, P, 3)
        r = self.part_r_arr[parts]
        r_g = self.part_r_ground[parts]
        gmask = self.ground_mask[parts]
        mask = self.mask[parts]
        rows: dict[int, list[tuple[int, int]]] = {}
        if self.ground is not None:
            nb, d = self.ground
            near_g = ((centres @ nb - d) < r_g[None]) & gmask[None]
            for k, a in zip(*np.nonzero(near_g), strict=True):
                rows.setdefault(int(k), []).append((int(a), -1))
        if len(self.box_T):
            # first against the bounds of the whole scene, then box by box
            o = np.maximum(np.abs(centres - self.scene_c) - self.scene_h, 0.0)
            ks, As = np.nonzero((o * o).sum(axis=-1) < (r * r)[None])
            if len(ks):
                out = np.maximum(np.abs(centres[ks, As][:, None, :] - self.aabb_c[None])
                                 - self.aabb_h[None], 0.0)  # (M, B, 3)
                near = (out * out).sum(axis=-1) < (r[As] ** 2)[:, None]
                near &= mask[As]
                for m, b in zip(*np.nonzero(near), strict=True):
                    rows.setdefault(int(ks[m]), []).append((int(As[m]), int(b)))
        if len(self.self_pairs):
            at = np.full(len(self.part_names), -1)  # part index -> position in ``parts``
            at[parts] = np.arange(len(parts))
            ia, ib = at[self.self_pairs].T
            keep = (ia >= 0) & (ib >= 0)
            ia, ib = ia[keep], ib[keep]
            if len(ia):  # the link's bounding sphere against the carried box itself
                M = Tj[:, ia] @ self.part_M_arr[parts[ia]]
                local = np.einsum("nmji,nmj->nmi", M[..., :3, :3],
                                  centres[:, ib] - M[..., :3, 3])
                out = np.maximum(np.abs(local) - self.part_half_arr[parts[ia]][None], 0.0)
                near = (out * out).sum(axis=-1) < (r[ib] ** 2)[None]
                for k, m in zip(*np.nonzero(near), strict=True):
                    rows.setdefault(int(k), []).append((int(ia[m]), -2 - int(ib[m])))
        for k in sorted(rows):
            for a, b in rows[k]:
                pa = int(parts[a])
                M = Tj[k, a] @ self.part_M[pa]
                tf = coal.Transform3s(M[:3, :3].copy(), M[:3, 3].copy())
                self.res.clear()
                self.stats.pairs += 1
                if b <= -2:  # a carried part against an arm link of the robot
                    a2 = -2 - b
                    pb = int(parts[a2])
                    Mb = Tj[k, a2] @ self.part_M[pb]
                    coal.collide(self.part_shapes[pa], tf, self.part_shapes[pb],
                                 coal.Transform3s(Mb[:3, :3].copy(), Mb[:3, 3].copy()),
                                 self.req, self.res)
                    if self.res.isCollision():
                        return Hit(self.part_names[pa], self.part_names[pb], float(k),
                                   k / max(n - 1, 1))
                    continue
                if b < 0:
                    coal.collide(self.part_shapes[pa], tf, self.ground_shape, self.ground_tf,
                                 self.req_ground, self.res)
                else:
                    coal.collide(self.part_shapes[pa], tf, self.box_shapes[b], self.box_tf[b],
                                 self.req, self.res)
                if self.res.isCollision():
                    return Hit(self.part_names[pa], GROUND if b < 0 else self.body_names[b],
                               float(k), k / max(n - 1, 1))
        return None

    def tool_poses(self, Q: Array) -> Array:
        """(N, 4, 4) ``T_base_tcp`` of the rows of ``Q``."""
        return arm_joint_poses(self.geo, Q)[:, 6] @ self.geo.T_j7_tcp

    def check_motion(self, Q: Array, step_m: float, step_rad: float) -> Hit | None:
        """The first contact along the joint-linear path through the rows of ``Q``, checked
        every ``step_m`` of tool travel / ``step_rad`` of tool or joint rotation
        (:func:`densify`); ``Hit.row`` and ``Hit.s`` refer to ``Q``."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        Qf, src = densify(Q, self.tool_poses(Q), step_m, step_rad)
        h = self.check_path(Qf)
        if h is None:
            return None
        r = float(src[int(h.row)])
        return Hit(h.robot_body, h.scene_body, r, r / max(len(Q) - 1, 1), h.q)


def tool_reach_in_obj(T_obj_tcp: Array, finger_m: float, size_m: Sequence[float],
                      tol_m: float = 1e-4) -> Array:
    """How far the open hand reaches sideways around a grasped object, within the object's
    height: the distance from the object's centre, along its x and y, of the nearest face
    of a neighbour (an object of the same size, level with it) that the hand and fingers
    (open by ``finger_m``) at the grasp do not touch. A vertical approach only lowers the
    tool onto this pose, so it brings nothing nearer the neighbour. Found by bisection with
    the collision model itself (the finger pads are not boxes aligned with the object).

    Args:
        T_obj_tcp: (4, 4) the grasp.
        finger_m: opening of each finger [m].
        size_m: the object's (l, b, h) [m].
        tol_m: bisection tolerance [m].

    Returns:
        (2,) reach along the object's x and y [m] (half the object's size where the tool
        stays within it).

    Example:
        >>> from stages.common import grasp
        >>> size = (0.1016, 0.0508, 0.0508)
        >>> r = tool_reach_in_obj(grasp.T_obj_tcp("brick", size), 0.035, size)
        >>> bool(size[1] / 2 + 0.02 < r[1] < size[1] / 2 + 0.04), float(r[0]) == size[0] / 2
        (True, True)
    """
    geo = robot_geometry()
    size = np.asarray(size_m, dtype=float)
    T_tcp = np.asarray(T_obj_tcp, dtype=float)  # the object at the origin
    reach = size[:2] / 2.0
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            d = np.zeros(3)
            d[axis] = sign * size[axis]  # the neighbour touching the object
            chk = CollisionChecker(geo, np.eye(4), [Body("n", se3.trans(*d), size)],
                                   finger_m=finger_m, ground_z_m=None)

            def hits(face: float, axis: int = axis, sign: float = sign,
                     chk: CollisionChecker = chk) -> bool:
                back = np.zeros(3)  # the neighbour's face at ``face``: move the tool back
                back[axis] = -sign * (face - size[axis] / 2.0)
                return chk.check_tool_at(se3.trans(*back) @ T_tcp) is not None

            lo, hi = size[axis] / 2.0, size[axis] / 2.0 + 0.15
            if not hits(lo):
                continue
            while hi - lo > tol_m:
                mid = (lo + hi) / 2.0
                lo, hi = (mid, hi) if hits(mid) else (lo, mid)
            reach[axis] = max(reach[axis], hi)
    return reach


def densify(Q: Array, T_tool: Array, step_m: float, step_rad: float) -> tuple[Array, Array]:
    """Joint path ``Q`` refined so that between rows the tool moves at most ``step_m`` and
    turns at most ``step_rad`` and no joint moves more than ``step_rad``.

    Args:
        Q: (M, 7) joint rows.
        T_tool: (M, 4, 4) tool poses at the rows.
        step_m: largest tool translation between checked configurations [m].
        step_rad: largest tool rotation and joint step between checked configurations [rad].

    Returns:
        ``(Q_fine, src)``: the refined rows (joint-linear between the given rows; the given
        rows included) and, per refined row, the fractional index into ``Q``.

    Example:
        >>> Q = np.array([[0.0] * 7, [0.1] + [0.0] * 6])
        >>> T = np.stack([np.eye(4), se3.trans(0.012, 0, 0)])
        >>> densify(Q, T, 0.005, 0.02)[0].shape
        (6, 7)
    """
    Q = np.asarray(Q, dtype=float)
    if len(Q) < 2:
        return Q.copy(), np.zeros(len(Q))
    T = np.asarray(T_tool, dtype=float)
    dp = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    R_rel = np.einsum("kji,kjl->kil", T[:-1, :3, :3], T[1:, :3, :3])
    tr = np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    dth = np.arccos(tr)
    dq = np.abs(np.diff(Q, axis=0)).max(axis=1)
    n = np.maximum(1, np.ceil(np.maximum.reduce([dp / step_m, dth / step_rad, dq / step_rad])
                              - 1e-9)).astype(np.int64)
    rows = [Q[:1]]
    src = [np.zeros(1)]
    for k in range(len(Q) - 1):
        s = np.arange(1, n[k] + 1) / n[k]
        rows.append(Q[k] + s[:, None] * (Q[k + 1] - Q[k]))
        src.append(k + s)
    return np.concatenate(rows), np.concatenate(src)


#: The robot link that stands on the floor and moves only with the base (between stops).
BASE_LINK = "panda_link0"


@functools.lru_cache(maxsize=1)
def base_link_box() -> tuple[Array, tuple[float, float, float]]:
    """``(T_base_box, size_m)``: the bounds of :data:`BASE_LINK`'s collision hull in the base
    frame (the motion checks leave it out: it never moves while the base stands; what it
    must keep clear of is the base stop's business, :func:`base_clash`)."""
    import pinocchio as pin

    _, cmodel, _ = pin.buildModelsFromUrdf(str(panda_assets.urdf_path()),
                                           package_dirs=[str(panda_assets.share_dir())])
    pts = []
    for g in cmodel.geometryObjects:
        if g.name.rsplit("_", 1)[0] != BASE_LINK:
            continue
        g.geometry.buildConvexHull(True, "Qt")
        P = np.asarray(g.geometry.convex.points(), dtype=float)
        M = g.placement.homogeneous
        pts.append(P @ M[:3, :3].T + M[:3, 3])
    if not pts:  # pragma: no cover - the URDF has a base link mesh
        raise ValueError(f"{panda_assets.urdf_path()}: no collision geometry for {BASE_LINK}")
    P = np.concatenate(pts)
    lo, hi = P.min(axis=0), P.max(axis=0)
    size = hi - lo
    return se3.trans(*((lo + hi) / 2.0)), (float(size[0]), float(size[1]), float(size[2]))


def box_gap(T_a: Array, size_a: Sequence[float], T_b: Array, size_b: Sequence[float]) -> float:
    """Separating-axis gap [m] between two oriented boxes: the largest separation over the
    15 axes of the test (the 3 + 3 face normals and their 9 cross products); negative when
    they interpenetrate (then minus the smallest penetration over the axes).

    Example:
        >>> s = (0.1, 0.1, 0.1)
        >>> round(box_gap(np.eye(4), s, se3.trans(0.15, 0.0, 0.0), s), 6)
        0.05
        >>> round(box_gap(np.eye(4), s, se3.trans(0.08, 0.0, 0.0) @ se3.rot_z(0.3), s), 6) < 0
        True
    """
    A, B = np.asarray(T_a, dtype=float), np.asarray(T_b, dtype=float)
    ha, hb = np.asarray(size_a, dtype=float) / 2.0, np.asarray(size_b, dtype=float) / 2.0
    Ra, Rb = A[:3, :3], B[:3, :3]
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, i] for i in range(3)]
    axes += [np.cross(Ra[:, i], Rb[:, j]) for i in range(3) for j in range(3)]
    d = B[:3, 3] - A[:3, 3]
    gap = -np.inf
    for n in axes:
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:  # parallel edges: the face normals cover it
            continue
        n = n / norm
        r = float(ha @ np.abs(Ra.T @ n) + hb @ np.abs(Rb.T @ n))
        gap = max(gap, abs(float(d @ n)) - r)
    return float(gap)


def base_clash(T_world_base: Array, bodies: Iterable[Body], clearance_m: float = 0.0
               ) -> tuple[Body, float] | None:
    """The first of ``bodies`` that :data:`BASE_LINK` (its hull's bounding box, at
    ``T_world_base``) comes closer to than ``clearance_m``, with the gap [m]; None if clear.

    A base stop in the footprint of a brick placed before (a wall's first course) would
    knock it over when the base moves there; the motion checks leave the base link out.
    """
    T_base_box, size = base_link_box()
    T_box = np.asarray(T_world_base, dtype=float) @ T_base_box
    for b in bodies:
        g = box_gap(T_box, size, b.T_world_body, b.size_m)
        if g < clearance_m:
            return b, g
    return None


def same_place(T_a: Array, T_b: Array, tol_m: float = 1e-3) -> bool:
    """True when two object poses have (nearly) the same centre (one slot, one goal)."""
    return bool(np.linalg.norm(np.asarray(T_a)[:3, 3] - np.asarray(T_b)[:3, 3]) < tol_m)


def same_slot(T_a: Array, T_b: Array, size_m: Sequence[float]) -> bool:
    """True when two objects of size ``size_m`` at ``T_a`` and ``T_b`` cannot both be there:
    ``T_b``'s centre lies within half the object's size of ``T_a``'s along each of ``T_a``'s
    axes (the boxes would interpenetrate by more than half their size). Sources in one slot
    are served one after the other (a magazine refilled, a pile slot re-stocked), so only one
    of them is ever present; a pile's neighbours (one length plus a gap apart) or the brick
    below (one height) are other slots. Robust to a few mm of placement noise (robustness
    runs move every source by its own offset), unlike a centre-distance tolerance.

    Example:
        >>> import numpy as np
        >>> same_slot(np.eye(4), se3.trans(0.004, -0.003, 0.0), (0.302, 0.302, 0.014))
        True
        >>> same_slot(np.eye(4), se3.trans(0.0, 0.0, 0.0508), (0.1016, 0.0508, 0.0508))
        False
    """
    A = np.asarray(T_a, dtype=float)
    d = A[:3, :3].T @ (np.asarray(T_b, dtype=float)[:3, 3] - A[:3, 3])
    return bool(np.all(np.abs(d) < 0.5 * np.asarray(size_m, dtype=float)))


@dataclass(frozen=True, eq=False)
class SceneObjects:
    """What lies around the robot while it works on one instance (world frame).

    Attributes:
        static: fixed boxes of the activity (frame, stations, supports).
        placed: objects already placed (``(instance index, T_world_O2)``).
        waiting: objects still at their source (``(instance index, T_world_O1)``).
        size_m: object size [m].
        kind: ``"brick"`` or ``"tile"``.
    """

    static: tuple[Body, ...]
    placed: tuple[tuple[int, Array], ...]
    waiting: tuple[tuple[int, Array], ...]
    size_m: tuple[float, float, float]
    kind: str = "brick"
    extra: tuple[Body, ...] = field(default_factory=tuple)

    def bodies(self) -> list[Body]:
        """Every scene box, named ``"<kind> <index> (placed)"`` / ``"(at its source)"``."""
        out = list(self.static) + list(self.extra)
        out += [Body(f"{self.kind} {i} (placed)", T, self.size_m) for i, T in self.placed]
        out += [Body(f"{self.kind} {i} (at its source)", T, self.size_m)
                for i, T in self.waiting]
        return out


__all__ = ["BASE_LINK", "GROUND", "Body", "CheckStats", "CollisionChecker", "Hit", "Part",
           "RobotGeometry", "SceneObjects", "arm_joint_poses", "base_clash", "base_link_box",
           "box_gap", "densify", "held_part", "robot_geometry", "same_place", "same_slot",
           "tile_tool_parts"]
