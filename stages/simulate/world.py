"""The PyBullet world of one activity: Panda, ground, static boxes, bricks / tiles.

:class:`SimWorld` owns one PyBullet client in DIRECT mode (no GUI), started here and
disconnected by :meth:`SimWorld.close` (use it as a context manager). It loads the same Panda
URDF the planner uses (:func:`stages.common.panda_assets.urdf_for_pybullet`, collision meshes
on, fixed base at ``panda_link0``), a ground plane, every static box (frame flanges / webs,
pile and stack supports) as a fixed collision body, and the movable objects as dynamic boxes.
An activity is one world: objects stay where physics leaves them between placements.

For tiles a vacuum-pad extension (a box from the TCP up to the pad face,
``stages.common.grasp.TILE_PAD_EXTENSION_M`` long) is added as a dynamic body held rigidly on
the hand by a fixed constraint, so the whole tool, not only the tile, can touch the frame.

Determinism: every build starts a fresh client and issues the same calls in the same order,
with ``deterministicOverlappingPairs`` on; nothing depends on wall time or hashing order.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.panda_assets import ARM_JOINTS, FINGER_JOINTS, TOOL_FRAME, urdf_for_pybullet
from stages.common.scene import FINGER_OPEN_M, GROUND_Z_M
from stages.common.task import KINDS
from stages.simulate.model import ObjectSpec, WorldSpec
from stages.simulate.params import Params

Array = NDArray[np.float64]

#: Cross-section [m] of the vacuum-pad extension (a 30 mm square rod with the pad on its end).
PAD_EXTENSION_SECTION_M = 0.03
#: Mass [kg] of the pad extension.
PAD_EXTENSION_MASS_KG = 0.1
#: Body id used in contact records for the ground plane.
GROUND_ID = "ground"
#: Body id used for the robot and for the pad extension in contact records.
ROBOT_ID = "robot"
PAD_ID = "pad_extension"


def pose_from_pq(pos: Sequence[float], quat_xyzw: Sequence[float]) -> Array:
    """4x4 pose from a PyBullet position and ``quat_xyzw``."""
    return se3.make_T(se3.R_from_quat_xyzw(np.asarray(quat_xyzw, dtype=float)),
                      np.asarray(pos, dtype=float))


def pq_from_pose(T: Array) -> tuple[list[float], list[float]]:
    """PyBullet position and ``quat_xyzw`` lists from a 4x4 pose."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].tolist(), se3.quat_xyzw_from_R(T[:3, :3]).tolist()


def boxes_overlap(T_world_a: Array, size_a: Sequence[float], T_world_b: Array,
                  size_b: Sequence[float], margin_m: float = 0.0) -> bool:
    """Separating-axis test of two oriented boxes (full sizes), shrunk by ``margin_m``.

    Example:
        >>> boxes_overlap(np.eye(4), (1, 1, 1), se3.trans(0.9, 0, 0), (1, 1, 1))
        True
        >>> boxes_overlap(np.eye(4), (1, 1, 1), se3.trans(1.1, 0, 0), (1, 1, 1))
        False
    """
    Ra, Rb = np.asarray(T_world_a)[:3, :3], np.asarray(T_world_b)[:3, :3]
    ha = np.asarray(size_a, dtype=float) / 2.0 - margin_m
    hb = np.asarray(size_b, dtype=float) / 2.0 - margin_m
    d = np.asarray(T_world_b)[:3, 3] - np.asarray(T_world_a)[:3, 3]
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, i] for i in range(3)]
    for i in range(3):
        for j in range(3):
            c = np.cross(Ra[:, i], Rb[:, j])
            if np.linalg.norm(c) > 1e-9:
                axes.append(c / np.linalg.norm(c))
    for ax in axes:
        ra = float(np.sum(ha * np.abs(Ra.T @ ax)))
        rb = float(np.sum(hb * np.abs(Rb.T @ ax)))
        if abs(float(d @ ax)) > ra + rb:
            return False
    return True


def deferred_objects(objects: Iterable[ObjectSpec], margin_m: float = 1e-4) -> tuple[str, ...]:
    """Ids of objects whose start pose overlaps an earlier (non-deferred) object's.

    Several task instances may take their object from the same pile slot; only the first is
    spawned when the world is built, the others when their placement starts.

    Example:
        >>> a = ObjectSpec("a", "brick", (0.1, 0.05, 0.05), np.eye(4), 0.5, 0.7)
        >>> b = ObjectSpec("b", "brick", (0.1, 0.05, 0.05), np.eye(4), 0.5, 0.7)
        >>> c = ObjectSpec("c", "brick", (0.1, 0.05, 0.05), se3.trans(0, 0.2, 0), 0.5, 0.7)
        >>> deferred_objects([a, b, c])
        ('b',)
    """
    placed: list[ObjectSpec] = []
    out: list[str] = []
    for o in objects:
        if any(boxes_overlap(o.T_world_obj, o.size_m, p.T_world_obj, p.size_m, margin_m)
               for p in placed):
            out.append(o.id)
        else:
            placed.append(o)
    return tuple(out)


class SimWorld:
    """One PyBullet DIRECT client holding the activity's world.

    Attributes:
        pb: the ``pybullet`` module.
        cid: the physics client id (passed to every call).
        robot: body id of the Panda.
        arm_joints: PyBullet joint indices of ``panda_joint1..7``.
        finger_joints: joint indices of the two finger joints.
        tcp_link: link index of ``panda_hand_tcp``; ``hand_link`` of ``panda_hand``.
        effort_limits: (7,) URDF effort limits [N m] (times ``joint_force_scale``).
        link_names: link index -> name (``-1`` -> ``"panda_link0"``).
        bodies: id -> body id for objects, static boxes and the ground.
        roles: body id -> (id, role).
        pad: body id of the tile pad extension, or None.
    """

    def __init__(self, spec: WorldSpec, params: Params, with_pad_extension: bool = False,
                 pad_extension_m: float = 0.05) -> None:
        import pybullet as pb

        self.pb = pb
        self.params = params
        self.spec = spec
        self.cid = pb.connect(pb.DIRECT)
        try:
            self._build(spec, params, with_pad_extension, pad_extension_m)
        except Exception:
            pb.disconnect(physicsClientId=self.cid)
            raise

    # ------------------------------------------------------------------ building
    def _build(self, spec: WorldSpec, params: Params, with_pad: bool, pad_len_m: float) -> None:
        pb, c = self.pb, self.cid
        pb.resetSimulation(physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=params.dt_s,
            numSubSteps=int(params.num_substeps),
            numSolverIterations=int(params.num_solver_iterations),
            deterministicOverlappingPairs=int(bool(params.deterministic_overlapping_pairs)),
            contactBreakingThreshold=float(params.contact_breaking_threshold),
            physicsClientId=c,
        )
        pb.setGravity(0.0, 0.0, -float(params.gravity_mps2), physicsClientId=c)
        self.bodies: dict[str, int] = {}
        self.roles: dict[int, tuple[str, str]] = {}
        self.sizes: dict[str, tuple[float, float, float]] = {}
        self.kinds: dict[str, str] = {}

        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        gid = pb.createMultiBody(0.0, plane, -1, [0.0, 0.0, GROUND_Z_M],
                                 useMaximalCoordinates=int(bool(params.maximal_coordinates)),
                                 physicsClientId=c)
        self._register(GROUND_ID, gid, "ground")
        self._set_contact(gid, params.static_friction)

        self.robot = pb.loadURDF(
            str(urdf_for_pybullet()), useFixedBase=True,
            # visual meshes are never rendered here (DIRECT, no camera); loading them into
            # PyBullet's TinyRenderer took ~0.7 s of every world build
            flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_IGNORE_VISUAL_SHAPES,
            physicsClientId=c,
        )
        self.roles[self.robot] = (ROBOT_ID, "robot")
        name_to_joint: dict[str, int] = {}
        self.link_names: dict[int, str] = {-1: "panda_link0"}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            name_to_joint[info[1].decode()] = j
            self.link_names[j] = info[12].decode()
        self.arm_joints = [name_to_joint[n] for n in ARM_JOINTS]
        self.finger_joints = [name_to_joint[n] for n in FINGER_JOINTS]
        link_index = {v: k for k, v in self.link_names.items()}
        self.tcp_link = link_index[TOOL_FRAME]
        self.hand_link = link_index["panda_hand"]
        self.effort_limits = np.array(
            [pb.getJointInfo(self.robot, j, physicsClientId=c)[10] for j in self.arm_joints]
        ) * float(params.joint_force_scale)
        for j in self.finger_joints:
            pb.changeDynamics(self.robot, j, lateralFriction=float(params.finger_friction),
                              spinningFriction=float(params.finger_spinning_friction),
                              frictionAnchor=int(bool(params.friction_anchor)),
                              physicsClientId=c)
        # The Franka Hand's fingers are coupled mechanically (the URDF's <mimic>, which
        # PyBullet ignores): a gear constraint keeps them symmetric.
        gear = pb.createConstraint(self.robot, self.finger_joints[0], self.robot,
                                   self.finger_joints[1], pb.JOINT_GEAR, [0, 1, 0], [0, 0, 0],
                                   [0, 0, 0], physicsClientId=c)
        pb.changeConstraint(gear, gearRatio=-1, erp=float(params.finger_coupling_erp),
                            maxForce=float(params.finger_coupling_force_n), physicsClientId=c)
        self.set_base(spec.T_world_base)
        self.reset_arm(spec.q_init, FINGER_OPEN_M)

        for box in spec.static_boxes:
            self._add_box(box.id, box.role, box.size_m, box.T_world_box, 0.0,
                          params.static_friction)
        self._objects = {o.id: o for o in spec.objects}
        for o in spec.objects:
            if o.id not in spec.deferred:
                self.spawn(o.id)

        self.pad: int | None = None
        #: the fingers are force-controlled on an object (execute, finger_grip = "force")
        self.fingers_gripping = False
        self.pad_constraint: int | None = None
        if with_pad:
            self._add_pad(pad_len_m)
        self.n_steps = 0

    @property
    def time_s(self) -> float:
        """Sim time [s]: control ticks so far times the tick (exact, no accumulation)."""
        return self.n_steps * self.params.dt_s

    def step(self) -> None:
        """Advance one control tick."""
        self.pb.stepSimulation(physicsClientId=self.cid)
        self.n_steps += 1

    def _register(self, obj_id: str, body: int, role: str) -> None:
        if obj_id in self.bodies:
            raise ValueError(f"duplicate body id {obj_id!r} in the simulated world")
        self.bodies[obj_id] = body
        self.roles[body] = (obj_id, role)

    def _set_contact(self, body: int, friction: float) -> None:
        p = self.params
        self.pb.changeDynamics(body, -1, lateralFriction=float(friction),
                               spinningFriction=float(p.spinning_friction),
                               rollingFriction=float(p.rolling_friction),
                               restitution=float(p.restitution),
                               frictionAnchor=int(bool(p.friction_anchor)),
                               physicsClientId=self.cid)

    def _add_box(self, obj_id: str, role: str, size_m: Sequence[float], T_world: Array,
                 mass_kg: float, friction: float) -> int:
        pb, c = self.pb, self.cid
        size = np.asarray(size_m, dtype=float)
        if size.shape != (3,) or np.any(size <= 0) or not np.all(np.isfinite(size)):
            raise ValueError(f"box {obj_id!r}: size_m must be 3 positive lengths, got {size_m}")
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(size / 2.0).tolist(),
                                        physicsClientId=c)
        pos, quat = pq_from_pose(se3.check_pose(np.asarray(T_world, dtype=float), obj_id))
        # rigid bodies (cheaper contact rows), except the bodies that fixed constraints tie to
        # the hand (pad extension, tiles): a rigid body on a multibody fixed constraint sags
        # (the pad extension 0.8 mm under its 0.1 kg), a link-less multibody does not
        maximal = (bool(self.params.maximal_coordinates) and role != "tool"
                   and not (role in KINDS and KINDS[role].hold == "vacuum"))
        body = pb.createMultiBody(float(mass_kg), shape, -1, pos, quat,
                                  useMaximalCoordinates=int(maximal), physicsClientId=c)
        self._register(obj_id, body, role)
        self.sizes[obj_id] = (float(size[0]), float(size[1]), float(size[2]))
        self._set_contact(body, friction)
        if mass_kg > 0.0 and self.params.enable_sleeping:
            pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
                              physicsClientId=c)
        return body

    def _add_pad(self, length_m: float) -> None:
        """The tile pad's extension: TCP to pad face along tool z, fixed on the hand."""
        pb, c = self.pb, self.cid
        s = PAD_EXTENSION_SECTION_M
        T_tcp_pad = se3.trans(0.0, 0.0, length_m / 2.0)
        T_world_pad = self.T_world_tcp() @ T_tcp_pad
        self.pad = self._add_box(PAD_ID, "tool", (s, s, length_m), T_world_pad,
                                 PAD_EXTENSION_MASS_KG, self.params.static_friction)
        for link in [-1, *self.link_names]:
            pb.setCollisionFilterPair(self.robot, self.pad, link, -1, 0, physicsClientId=c)
        T_hand_pad = se3.inv(self.T_world_link(self.hand_link)) @ T_world_pad
        # constraint frames are relative to the link's inertial (COM) frame
        pos, quat = pq_from_pose(se3.inv(self.T_world_link_com(self.hand_link)) @ T_world_pad)
        self.pad_constraint = pb.createConstraint(
            self.robot, self.hand_link, self.pad, -1, pb.JOINT_FIXED, [0, 0, 0], pos, [0, 0, 0],
            quat, [0, 0, 0, 1], physicsClientId=c)
        pb.changeConstraint(self.pad_constraint, maxForce=1e4, physicsClientId=c)
        self.T_hand_pad = T_hand_pad

    def spawn(self, obj_id: str) -> int:
        """Create a movable object at its start pose (no-op if it exists)."""
        if obj_id in self.bodies:
            return self.bodies[obj_id]
        o = self._objects[obj_id]
        self.kinds[obj_id] = o.kind
        return self._add_box(o.id, o.kind, o.size_m, o.T_world_obj, o.mass_kg, o.friction)

    def source_pose(self, obj_id: str) -> Array:
        """(4, 4) the pose a movable object was created at (its source, O1)."""
        return np.array(self._objects[obj_id].T_world_obj, dtype=float)

    def move_box(self, obj_id: str, T_world: Array) -> None:
        """Put a box of the world (e.g. a tile station carried with the base) at ``T_world``."""
        pos, quat = pq_from_pose(se3.check_pose(np.asarray(T_world, dtype=float), obj_id))
        self.pb.resetBasePositionAndOrientation(self.bodies[obj_id], pos, quat,
                                                physicsClientId=self.cid)

    # ------------------------------------------------------------------ robot state
    def set_base(self, T_world_base: Array) -> None:
        """Move the Panda base (the gantry / mobile base between instances)."""
        T_world_base = se3.check_pose(np.asarray(T_world_base, dtype=float), "T_world_base")
        # PyBullet places a base by its inertial frame, not by its link frame.
        info = self.pb.getDynamicsInfo(self.robot, -1, physicsClientId=self.cid)
        pos, quat = pq_from_pose(T_world_base @ pose_from_pq(info[3], info[4]))
        self.pb.resetBasePositionAndOrientation(self.robot, pos, quat, physicsClientId=self.cid)
        self.T_world_base = np.asarray(T_world_base, dtype=float).copy()
        if getattr(self, "pad", None) is not None:
            self._snap_pad()

    def _snap_pad(self) -> None:
        pos, quat = pq_from_pose(self.T_world_link(self.hand_link) @ self.T_hand_pad)
        self.pb.resetBasePositionAndOrientation(self.pad, pos, quat, physicsClientId=self.cid)
        self.pb.resetBaseVelocity(self.pad, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)

    def reset_arm(self, q7: Array, finger_m: float) -> None:
        """Set the joints (zero velocity) without simulating: used only to start a trajectory."""
        pb, c = self.pb, self.cid
        q7 = np.asarray(q7, dtype=float)
        if q7.shape != (7,) or not np.all(np.isfinite(q7)):
            raise ValueError(f"q must be 7 finite joint angles, got shape {q7.shape}")
        for j, v in zip(self.arm_joints, q7.tolist(), strict=True):
            pb.resetJointState(self.robot, j, v, 0.0, physicsClientId=c)
        for j in self.finger_joints:
            pb.resetJointState(self.robot, j, float(finger_m), 0.0, physicsClientId=c)
        if getattr(self, "pad", None) is not None:
            self._snap_pad()

    def joint_positions(self) -> Array:
        """(9,) arm joints 1..7 [rad] and finger joints [m]."""
        states = self.pb.getJointStates(self.robot, self.arm_joints + self.finger_joints,
                                        physicsClientId=self.cid)
        return np.array([s[0] for s in states])

    def T_world_link(self, link: int) -> Array:
        """World pose of a robot link frame (its URDF frame)."""
        s = self.pb.getLinkState(self.robot, link, computeForwardKinematics=1,
                                 physicsClientId=self.cid)
        return pose_from_pq(s[4], s[5])

    def T_world_link_com(self, link: int) -> Array:
        """World pose of a robot link's inertial frame (constraint frames are given in it)."""
        s = self.pb.getLinkState(self.robot, link, computeForwardKinematics=1,
                                 physicsClientId=self.cid)
        return pose_from_pq(s[0], s[1])

    def T_world_tcp(self) -> Array:
        """World pose of ``panda_hand_tcp``."""
        return self.T_world_link(self.tcp_link)

    def T_world_obj(self, obj_id: str) -> Array:
        """World pose of a body's base (object, box)."""
        pos, quat = self.pb.getBasePositionAndOrientation(self.bodies[obj_id],
                                                          physicsClientId=self.cid)
        return pose_from_pq(pos, quat)

    def forget_contacts(self, body_a: int, links_a: Iterable[int], body_b: int) -> None:
        """Drop the contact points Bullet keeps between these links of ``body_a`` and
        ``body_b`` (their persistent manifolds); the next collision pass makes them afresh.

        A collision filter pair switched off removes the pair's manifold; switched on again,
        it collides as before (PyBullet has no direct call for this).
        """
        pb, c = self.pb, self.cid
        links = list(links_a)
        for link in links:
            pb.setCollisionFilterPair(body_a, body_b, int(link), -1, 0, physicsClientId=c)
        for link in links:
            pb.setCollisionFilterPair(body_a, body_b, int(link), -1, 1, physicsClientId=c)

    def object_ids(self) -> list[str]:
        """Ids of the movable objects that exist now, in spawn order."""
        return [k for k in self.bodies if k in self.kinds]

    def name_of(self, body: int, link: int) -> tuple[str, str, str]:
        """(body id, link name, role) of a PyBullet body / link."""
        obj_id, role = self.roles.get(body, (f"body{body}", "unknown"))
        link_name = self.link_names.get(link, f"link{link}") if body == self.robot else "base"
        return obj_id, link_name, role

    def resting_objects(self, exclude: Iterable[str] = ()) -> list[str]:
        """Ids of the movable objects at rest now, in spawn order (``exclude`` left out).

        At rest: speed below ``sleep_speed_tol_mps`` and spin below ``sleep_spin_tol_radps``.
        """
        pb, c, p = self.pb, self.cid, self.params
        v_tol2, w_tol2 = p.sleep_speed_tol_mps ** 2, p.sleep_spin_tol_radps ** 2
        skip = set(exclude)
        out = []
        for oid in self.object_ids():
            if oid in skip:
                continue
            v, w = pb.getBaseVelocity(self.bodies[oid], physicsClientId=c)
            if (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < v_tol2
                    and w[0] * w[0] + w[1] * w[1] + w[2] * w[2] < w_tol2):
                out.append(oid)
        return out

    def sleep_objects(self, ids: Iterable[str]) -> None:
        """Put these objects to sleep now (Bullet wakes them when something touches them)."""
        pb, c = self.pb, self.cid
        for oid in ids:
            pb.changeDynamics(self.bodies[oid], -1, activationState=pb.ACTIVATION_STATE_SLEEP,
                              physicsClientId=c)

    def sleep_resting(self) -> int:
        """Put every movable object that is at rest to sleep now; return how many.

        At rest: see :meth:`resting_objects`. Sleeping objects wake when something touches
        them (Bullet island activation).
        """
        ids = self.resting_objects()
        self.sleep_objects(ids)
        return len(ids)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self.cid is not None and self.cid >= 0:
            try:
                self.pb.disconnect(physicsClientId=self.cid)
            finally:
                self.cid = -1

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
