"""Tracking a time-parameterized joint trajectory in a :class:`~stages.simulate.world.SimWorld`.

Inputs are plain arrays, so this module does not depend on the plan stage's types:
``t_s`` (N,) trajectory times [s], ``q`` (N, 7) joint positions [rad], optional ``qd`` (N, 7)
[rad/s], and gripper events ``[(t_s, "close" | "open"), ...]`` on the same time axis.

Every control tick (``1 / physics_hz``) the arm's position motors get the linearly
interpolated target ``q(t)`` (and ``qd(t)``) under the URDF effort limits (87 N m for joints
1-4, 12 N m for 5-7), then PyBullet steps (``num_substeps`` sub-steps). Gripper events:

* brick (``hold="fingers"``): ``close`` drives both fingers toward ``finger_closed_m`` with at
  most ``finger_force_n`` each; the brick is then held only by finger contact and friction.
  ``open`` drives them back to ``stages.common.scene.FINGER_OPEN_M``.
* tile (``hold="vacuum"``): ``close`` switches the vacuum on: if the pad face (``T_tcp_pad``
  in the tool frame, from the plan's grasp) touches the tile's bottom face, a fixed
  constraint is created at the *current* relative pose (no snapping); it breaks (is removed)
  as soon as its force exceeds ``vacuum_max_force_n`` or its moment ``vacuum_max_moment_nm``.
  ``open`` switches the vacuum off.

After the trajectory the last target is held until ``hold_until_s`` (sim time), e.g. release
time + settling time. A trajectory whose last gripper event is ``close`` gets an implicit
``open`` at its end (recorded with that reason): nothing stays attached to the robot.
Contacts of the robot (and pad extension) and of the handled object with anything are
checked every ``contact_check_every`` ticks and merged into
:class:`~stages.simulate.model.ContactEpisode` records; joint states and object poses are
recorded at ``record_hz``. Every ``sleep_check_s`` the objects at rest at this and the
previous check (never the handled one) are put to sleep; Bullet wakes them when something
touches them.

"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from stages.common import grasp, se3
from stages.common.scene import FINGER_OPEN_M
from stages.simulate.model import GRIPPER_ACTIONS, ContactEpisode, ExecutionTrace, GripEvent
from stages.simulate.world import SimWorld, pq_from_pose

Array = NDArray[np.float64]


def check_trajectory(t_s: Array, q: Array, qd: Array | None,
                     gripper: Sequence[tuple[float, str]]) -> tuple[Array, Array, Array]:
    """Validate a trajectory; return float arrays ``(t_s, q, qd)`` (qd by finite differences).

    Raises:
        ValueError: wrong shapes, non-finite values, times not increasing, unknown gripper
            action or an event outside the trajectory's time span.

    Example:
        >>> t, q, qd = check_trajectory(np.array([0.0, 1.0]), np.zeros((2, 7)), None, [])
        >>> qd.shape
        (2, 7)
    """
    t_s = np.asarray(t_s, dtype=float)
    q = np.asarray(q, dtype=float)
    if t_s.ndim != 1 or len(t_s) < 1:
        raise ValueError(f"t_s must be a non-empty 1-D array, got shape {t_s.shape}")
    if q.shape != (len(t_s), 7):
        raise ValueError(f"q must have shape ({len(t_s)}, 7), got {q.shape}")
    if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(q))):
        raise ValueError("t_s and q must be finite")
    if len(t_s) > 1 and np.any(np.diff(t_s) <= 0.0):
        k = int(np.argmax(np.diff(t_s) <= 0.0))
        raise ValueError(f"t_s must increase strictly; sample {k + 1} ({t_s[k + 1]}) "
                         f"<= sample {k} ({t_s[k]})")
    if qd is None:
        qd = np.gradient(q, t_s, axis=0) if len(t_s) > 1 else np.zeros_like(q)
    else:
        qd = np.asarray(qd, dtype=float)
        if qd.shape != q.shape or not np.all(np.isfinite(qd)):
            raise ValueError(f"qd must be finite with shape {q.shape}, got {qd.shape}")
    for t_e, action in gripper:
        if action not in GRIPPER_ACTIONS:
            raise ValueError(f"gripper action must be one of {GRIPPER_ACTIONS}, got {action!r}")
        if not t_s[0] - 1e-9 <= float(t_e) <= t_s[-1] + 1e-9:
            raise ValueError(f"gripper event at {t_e} s is outside the trajectory "
                             f"[{t_s[0]}, {t_s[-1]}] s")
    return t_s, q, qd


@dataclass
class _ContactLog:
    """Merges contact points of consecutive checks into episodes."""

    open: dict[tuple[str, str, str], dict] = field(default_factory=dict)
    closed: list[ContactEpisode] = field(default_factory=list)

    def update(self, t_s: float, seen: dict[tuple[str, str, str], tuple]) -> None:
        for key in list(self.open):
            if key not in seen:
                self.closed.append(self._episode(key, self.open.pop(key)))
        for key, (role, depth, force, point) in seen.items():
            ep = self.open.get(key)
            if ep is None:
                self.open[key] = dict(t0=t_s, t1=t_s, role=role, depth=depth, force=force,
                                      point=point, t_force=t_s, n=1)
            else:
                ep["t1"] = t_s
                ep["n"] += 1
                ep["depth"] = max(ep["depth"], depth)
                if force > ep["force"]:
                    ep["force"], ep["point"], ep["t_force"] = force, point, t_s

    def finish(self) -> tuple[ContactEpisode, ...]:
        for key in list(self.open):
            self.closed.append(self._episode(key, self.open.pop(key)))
        return tuple(sorted(self.closed, key=lambda e: (e.t_start_s, e.body_a, e.link_a,
                                                         e.body_b)))

    @staticmethod
    def _episode(key: tuple[str, str, str], ep: dict) -> ContactEpisode:
        return ContactEpisode(
            t_start_s=float(ep["t0"]), t_end_s=float(ep["t1"]), body_a=key[0], link_a=key[1],
            body_b=key[2], role_b=ep["role"], max_depth_m=float(ep["depth"]),
            max_force_n=float(ep["force"]),
            point_world=tuple(float(v) for v in ep["point"]),  # type: ignore[arg-type]
            t_max_force_s=float(ep["t_force"]), n_checks=int(ep["n"]),
        )


class _Vacuum:
    """The tile pad: a fixed constraint that breaks above a force / moment limit."""

    def __init__(self, world: SimWorld, obj_id: str, T_tcp_pad: Array) -> None:
        self.world = world
        self.obj_id = obj_id
        self.T_tcp_pad = np.asarray(T_tcp_pad, dtype=float)
        self.cid: int | None = None
        self.over_s = 0.0

    def on(self, t_s: float) -> GripEvent:
        w, p = self.world, self.world.params
        T_world_pad = w.T_world_tcp() @ self.T_tcp_pad
        T_world_obj = w.T_world_obj(self.obj_id)
        l, b, h = w.sizes[self.obj_id]
        p_obj = (se3.inv(T_world_obj) @ T_world_pad)[:3, 3]
        cos_angle = float(T_world_pad[:3, 2] @ T_world_obj[:3, 2])
        gap = abs(p_obj[2] + h / 2.0)
        inside = abs(p_obj[0]) <= l / 2.0 and abs(p_obj[1]) <= b / 2.0
        if not (inside and gap <= p.vacuum_attach_distance_m
                and cos_angle >= math.cos(p.vacuum_attach_angle_rad)):
            return GripEvent(t_s, "vacuum_miss",
                             f"pad {gap:.4f} m from the bottom face, inside={inside} (at "
                             f"x={p_obj[0]:+.3f}, y={p_obj[1]:+.3f} m in the tile), "
                             f"angle={math.degrees(math.acos(min(1.0, cos_angle))):.1f} deg")
        pb = w.pb
        # constraint frames are relative to the hand's inertial (COM) frame
        T_handcom_obj = se3.inv(w.T_world_link_com(w.hand_link)) @ T_world_obj
        pos, quat = pq_from_pose(T_handcom_obj)
        self.cid = pb.createConstraint(w.robot, w.hand_link, w.bodies[self.obj_id], -1,
                                       pb.JOINT_FIXED, [0, 0, 0], pos, [0, 0, 0], quat,
                                       [0, 0, 0, 1], physicsClientId=w.cid)
        pb.changeConstraint(self.cid, maxForce=10.0 * p.vacuum_max_force_n,
                            physicsClientId=w.cid)
        return GripEvent(t_s, "vacuum_on", f"pad gap {gap:.4f} m")

    def off(self, t_s: float, action: str = "vacuum_off", detail: str = "") -> GripEvent:
        if self.cid is not None:
            self.world.pb.removeConstraint(self.cid, physicsClientId=self.world.cid)
            self.cid = None
        self.over_s = 0.0
        return GripEvent(t_s, action, detail)

    def check(self, t_s: float) -> GripEvent | None:
        """Break the pad when its force or moment is above the limit."""
        if self.cid is None:
            return None
        p = self.world.params
        f = np.asarray(self.world.pb.getConstraintState(self.cid, physicsClientId=self.world.cid))
        force, moment = float(np.linalg.norm(f[:3])), float(np.linalg.norm(f[3:6]))
        if force > p.vacuum_max_force_n or moment > p.vacuum_max_moment_nm:
            self.over_s += p.dt_s
            if self.over_s >= p.vacuum_break_after_s - 1e-12:
                return self.off(t_s, "vacuum_break",
                                f"force {force:.1f} N, moment {moment:.2f} N m for "
                                f"{self.over_s:.3f} s")
        else:
            self.over_s = 0.0
        return None


def _tcp_held(rows: Sequence[Sequence[float] | None]) -> Array:
    """(N, 4, 4) ``T_tcp_obj`` from recorded TCP + object position / ``quat_xyzw`` rows.

    ``None`` rows (nothing held) give NaN poses.
    """
    out = np.full((len(rows), 4, 4), np.nan)
    held = [i for i, r in enumerate(rows) if r is not None]
    if held:
        pq = np.asarray([rows[i] for i in held], dtype=float).reshape(len(held), 2, 7)
        out[held] = se3.inv(_poses_from_pq(pq[:, 0])) @ _poses_from_pq(pq[:, 1])
    return out


def _poses_from_pq(pq: Array) -> Array:
    """(..., 7) position + ``quat_xyzw`` rows -> (..., 4, 4) poses (one batched conversion)."""
    return se3.make_T(se3.R_from_quat_xyzw(pq[..., 3:7]), pq[..., :3]) if pq.size else \
        np.zeros(pq.shape[:-1] + (4, 4))


class _ContactScan:
    """Contacts of the robot, the pad and the handled object: key (a, link_a, b) -> data.

    Everything that does not change during one trajectory (the bodies queried, the filters,
    the names of bodies and links) is looked up once here, not at every check: the check
    runs every ``contact_check_every`` ticks.
    """

    def __init__(self, world: SimWorld, handled: str | None) -> None:
        self.pb, self.cid, self.world = world.pb, world.cid, world
        self.robot = world.robot
        self.sources = [world.robot]
        if world.pad is not None:
            self.sources.append(world.pad)
        if handled is not None:
            self.sources.append(world.bodies[handled])
        self.fingers = frozenset(world.finger_joints)
        self.held = world.bodies[handled] if handled is not None else -2
        self.skip_b = frozenset((world.robot, world.pad if world.pad is not None else -2))
        self.support = frozenset(b for b, (_i, role) in world.roles.items()
                                 if role in ("ground", "table"))
        self.names: dict[tuple[int, int], tuple[str, str, str]] = {}

    def _name(self, body: int, link: int) -> tuple[str, str, str]:
        key = (body, link)
        name = self.names.get(key)
        if name is None:
            name = self.names[key] = self.world.name_of(body, link)
        return name

    def __call__(self) -> dict[tuple[str, str, str], tuple]:
        seen: dict[tuple[str, str, str], tuple] = {}
        robot, held, fingers, support, skip_b = (self.robot, self.held, self.fingers,
                                                 self.support, self.skip_b)
        get_points, c, name = self.pb.getContactPoints, self.cid, self._name
        for body_a in self.sources:
            from_robot, from_held = body_a == robot, body_a == held
            for pt in get_points(bodyA=body_a, physicsClientId=c):
                b_body, link_a = pt[2], pt[3]
                # cheap integer filters first, the most frequent (the grasp) first
                if from_robot:
                    if b_body == held and link_a in fingers:
                        continue  # the grasp itself
                    if link_a == -1 and b_body in support:
                        continue  # the base stands on its support
                elif from_held and b_body in skip_b:
                    continue  # seen from the robot's / pad's side already
                distance, force = pt[8], pt[9]
                if distance > 0.0 and force <= 0.0:
                    continue
                link_b = pt[4]
                a_id, a_link, _ = name(body_a, link_a)
                b_id, _, b_role = name(b_body, link_b)
                key = (a_id, a_link, b_id)
                depth = max(0.0, -distance)
                prev = seen.get(key)
                if prev is None or force > prev[2]:
                    depth = max(depth, prev[1]) if prev else depth
                    seen[key] = (b_role, depth, force, tuple(pt[6]))
                else:
                    seen[key] = (prev[0], max(prev[1], depth), prev[2], prev[3])
        return seen


@dataclass(frozen=True)
class _Schedule:
    """The control ticks of one execution.

    Attributes:
        n_ticks: control ticks to simulate (the trajectory, then holding its last target).
        q_tgt: (n_ticks, 7) joint position targets [rad], interpolated at the tick times.
        qd_tgt: (n_ticks, 7) joint velocity targets [rad/s] (0 after the trajectory's end).
        ev_tick: ``(tick, action)`` of each gripper event: the first tick whose trajectory
            time reaches it.
        implicit_open: the last event is the ``open`` added because the trajectory ended
            with the gripper closed.
    """

    n_ticks: int
    q_tgt: Array
    qd_tgt: Array
    ev_tick: list[tuple[int, str]]
    implicit_open: bool


#: Detail of the ``open`` event :func:`_schedule` adds at the end of a trajectory.
IMPLICIT_OPEN_DETAIL = "the trajectory ended with the gripper closed: released at its end"


def _schedule(t_s: Array, q: Array, qd: Array, gripper: Sequence[tuple[float, str]],
              dt: float, t0_sim: float, hold_until_s: float,
              settle_after_release_s: float) -> _Schedule:
    """How long to simulate, the targets of every tick and the tick of every gripper event."""
    n_traj = int(math.ceil((t_s[-1] - t_s[0]) / dt - 1e-9))
    events = sorted(((float(te), a) for te, a in gripper), key=lambda e: e[0])
    implicit_open = bool(events) and events[-1][1] == "close"
    if implicit_open:  # never leave an object attached to the robot after its trajectory
        events.append((float(t_s[-1]), "open"))
    release_traj = [te for te, a in events if a == "open"]
    end_sim = t0_sim + n_traj * dt
    if release_traj:
        end_sim = max(end_sim, t0_sim + (release_traj[-1] - t_s[0]) + settle_after_release_s)
    if np.isfinite(hold_until_s):
        end_sim = max(end_sim, float(hold_until_s))
    n_ticks = max(n_traj, int(math.ceil((end_sim - t0_sim) / dt - 1e-9)))

    tau = t_s[0] + dt * np.arange(1, n_ticks + 1)
    tau_c = np.minimum(tau, t_s[-1])
    q_tgt = np.stack([np.interp(tau_c, t_s, q[:, j]) for j in range(7)], axis=1)
    qd_tgt = np.stack([np.interp(tau_c, t_s, qd[:, j]) for j in range(7)], axis=1)
    qd_tgt[tau > t_s[-1]] = 0.0
    ev_tick = [(max(0, int(math.ceil((te - t_s[0]) / dt - 1e-9)) - 1), a) for te, a in events]
    return _Schedule(n_ticks, q_tgt, qd_tgt, ev_tick, implicit_open)


class _Hand:
    """The gripper through one execution: the fingers (brick) or the vacuum pad (tile), the
    force-controlled grasp, and from when the object counts as held (its reference pose in
    the grasp, ``grip_settle_s`` after the grasp)."""

    def __init__(self, world: SimWorld, hold: str, handled: str | None, T_tcp_pad: Array,
                 schedule: _Schedule) -> None:
        p = world.params
        self.world, self.p, self.pb, self.c, self.dt = world, p, world.pb, world.cid, p.dt_s
        self.hold, self.handled = hold, handled
        self.held_body = world.bodies[handled] if handled is not None else None
        self.ev_tick, self.implicit_open = schedule.ev_tick, schedule.implicit_open
        self.vacuum = (_Vacuum(world, handled, T_tcp_pad)
                       if (hold == "vacuum" and handled) else None)
        if self.vacuum is not None and world.pad is not None:
            self.pb.setCollisionFilterPair(world.pad, self.held_body, -1, -1, 0,
                                           physicsClientId=self.c)
        self.events: list[GripEvent] = []
        self.t_release = float("nan")
        self.t_grip_ref = float("nan")
        self.T_tcp_ref = np.full((4, 4), np.nan)
        self.holding = False
        self.grip_ref_tick = -1
        self.fingers_on = -1
        self.ev_i = 0
        self.force_tick = -1
        self.gripping = False
        self.grip_n = float(p.finger_force_n)
        if hold == "fingers" and p.finger_grip == "force" and world.fingers_gripping:
            self.gripping, self.force_tick = True, 0  # still gripping from an earlier trajectory

    def fire(self, k: int, t_now: float) -> None:
        """The gripper events due at tick ``k`` (sim time ``t_now`` at its end)."""
        while self.ev_i < len(self.ev_tick) and self.ev_tick[self.ev_i][0] <= k:
            action = self.ev_tick[self.ev_i][1]
            self.ev_i += 1
            detail = (IMPLICIT_OPEN_DETAIL if self.implicit_open
                      and self.ev_i == len(self.ev_tick) else "")
            if self.hold == "fingers":
                self._fingers(k, t_now - self.dt, action, detail)
            elif self.vacuum is not None:
                self._vacuum(k, t_now - self.dt, action, detail)

    def _fingers(self, k: int, t: float, action: str, detail: str) -> None:
        p, pb = self.p, self.pb
        target = p.finger_closed_m if action == "close" else FINGER_OPEN_M
        for j in self.world.finger_joints:
            pb.setJointMotorControl2(self.world.robot, j, pb.POSITION_CONTROL,
                                     targetPosition=float(target), force=float(p.finger_force_n),
                                     maxVelocity=float(p.finger_speed_mps), physicsClientId=self.c)
        # force-controlled grasp (the Franka Hand's grasp action): once the fingers have
        # closed on the object, each presses with exactly finger_force_n
        self.force_tick = (k + max(1, int(round(p.finger_force_after_s / self.dt)))
                           if action == "close" and p.finger_grip == "force" else -1)
        self.events.append(GripEvent(t, action, detail))
        if action == "close":
            self.grip_ref_tick = k + int(round(p.grip_settle_s / self.dt))
        else:
            self.holding = False
            self.t_release = t
            if p.release_fresh_contacts and self.held_body is not None:
                self.world.forget_contacts(self.world.robot, self.world.finger_joints,
                                           self.held_body)

    def _vacuum(self, k: int, t: float, action: str, detail: str) -> None:
        assert self.vacuum is not None
        if action == "close":
            ev = self.vacuum.on(t)
            if ev.action == "vacuum_on":
                self.grip_ref_tick = k + int(round(self.p.grip_settle_s / self.dt))
        else:
            ev = self.vacuum.off(t, detail=detail)
            self.holding = False
            self.t_release = t
        self.events.append(ev)

    def drive_fingers(self, k: int) -> None:
        """Before the step: switch the fingers to a constant closing force when due."""
        pb, robot, c = self.pb, self.world.robot, self.c
        if k == self.force_tick:  # the position motors off, a constant closing force on
            for j in self.world.finger_joints:
                pb.setJointMotorControl2(robot, j, pb.VELOCITY_CONTROL, force=0.0,
                                         physicsClientId=c)
            self.gripping = True
        elif self.force_tick < 0:
            self.gripping = False
        if self.gripping:
            guard = bool(self.p.finger_touch_guard)
            if guard:  # this tick's contacts, as the solver will see them (see Params)
                pb.performCollisionDetection(physicsClientId=c)
            for j in self.world.finger_joints:
                if guard and not pb.getContactPoints(bodyA=robot, linkIndexA=j,
                                                     physicsClientId=c):
                    # touching nothing: the drive closes at its speed, not at 4700 m/s^2
                    pb.setJointMotorControl2(robot, j, pb.VELOCITY_CONTROL,
                                             targetVelocity=-float(self.p.finger_speed_mps),
                                             force=self.grip_n, physicsClientId=c)
                    continue
                if guard:
                    pb.setJointMotorControl2(robot, j, pb.VELOCITY_CONTROL, force=0.0,
                                             physicsClientId=c)
                pb.setJointMotorControl2(robot, j, pb.TORQUE_CONTROL, force=-self.grip_n,
                                         physicsClientId=c)

    def after_step(self, k: int, t_now: float) -> None:
        """After the step: a pad over its limits breaks; the grasp's reference pose."""
        if self.vacuum is not None:
            ev = self.vacuum.check(t_now)
            if ev is not None:
                self.events.append(ev)
                self.holding = False
        if k == self.grip_ref_tick and self.held_body is not None:
            w = self.world
            self.T_tcp_ref = se3.inv(w.T_world_tcp()) @ w.T_world_obj(self.handled)
            self.t_grip_ref = t_now
            self.holding = True
            if self.hold == "fingers":
                self.fingers_on = sum(
                    bool(self.pb.getContactPoints(bodyA=w.robot, bodyB=self.held_body,
                                                  linkIndexA=j, physicsClientId=self.c))
                    for j in w.finger_joints)

    def finish(self) -> None:
        """After the last tick: the pad collides with the object again; the force grasp
        carries over to the next trajectory."""
        if self.vacuum is not None and self.world.pad is not None:
            self.pb.setCollisionFilterPair(self.world.pad, self.held_body, -1, -1, 1,
                                           physicsClientId=self.c)
        self.world.fingers_gripping = bool(self.gripping)


class _Recorder:
    """Joint states, targets, object poses and the held object in the grasp, at the record
    ticks (raw PyBullet rows; converted in one batch by :meth:`arrays`)."""

    def __init__(self, world: SimWorld, handled: str | None) -> None:
        self.world, self.pb, self.c = world, world.pb, world.cid
        self.obj_ids = world.object_ids()
        self.bodies = [world.bodies[o] for o in self.obj_ids]
        self.held_body = world.bodies[handled] if handled is not None else None
        self.t: list[float] = []
        self.q: list[Array] = []
        self.qt: list[Array] = []
        self.T: list[list[float]] = []
        self.held: list[list[float] | None] = []  # TCP and object position + quat_xyzw, or None

    def __call__(self, t_now: float, q_target: Array, holding: bool) -> None:
        get_base_pose, c = self.pb.getBasePositionAndOrientation, self.c
        self.t.append(t_now)
        self.q.append(self.world.joint_positions())
        self.qt.append(q_target)
        self.T.append([v for b in self.bodies for part in get_base_pose(b, physicsClientId=c)
                       for v in part])
        if holding and self.held_body is not None:
            s_tcp = self.pb.getLinkState(self.world.robot, self.world.tcp_link,
                                         computeForwardKinematics=1, physicsClientId=c)
            self.held.append([*s_tcp[4], *s_tcp[5], *(v for part in get_base_pose(
                self.held_body, physicsClientId=c) for v in part)])
        else:
            self.held.append(None)

    def arrays(self) -> dict[str, object]:
        """The recorded series as :class:`ExecutionTrace` fields."""
        n = len(self.t)
        return dict(
            t_s=np.asarray(self.t), q=np.asarray(self.q), q_target=np.asarray(self.qt),
            object_ids=tuple(self.obj_ids),
            T_world_objs=_poses_from_pq(np.asarray(self.T, dtype=float).reshape(
                n, len(self.obj_ids), 7)),
            T_tcp_held=_tcp_held(self.held))


def _start_at(world: SimWorld, q_start: Array) -> float:
    """Start at the trajectory's first configuration: the arm is reset there when it is more
    than ``reset_tolerance_rad`` away (the fingers kept). Returns that jump [rad] (0 if none)."""
    q_now = world.joint_positions()
    jump = float(np.max(np.abs(q_now[:7] - q_start)))
    if jump > world.params.reset_tolerance_rad:
        world.reset_arm(q_start, float(np.mean(q_now[7:])))
        return jump
    return 0.0


def _arm_motors(world: SimWorld, sched: _Schedule) -> Callable[[int], None]:
    """``command(k)``: the arm's position motors get tick ``k``'s targets (URDF effort limits,
    the position and velocity gains)."""
    p, pb = world.params, world.pb
    forces = world.effort_limits.tolist()
    kp = [float(p.position_gain)] * 7
    kv = [float(p.velocity_gain)] * 7
    q_list, qd_list = sched.q_tgt.tolist(), sched.qd_tgt.tolist()
    robot, arm_joints, c = world.robot, world.arm_joints, world.cid
    set_motors, position_control = pb.setJointMotorControlArray, pb.POSITION_CONTROL

    def command(k: int) -> None:
        set_motors(robot, arm_joints, position_control, targetPositions=q_list[k],
                   targetVelocities=qd_list[k], forces=forces, positionGains=kp,
                   velocityGains=kv, physicsClientId=c)
    return command


class _Sleeper:
    """Resting objects are put to sleep during the motion too (not only after a placement):
    every ``sleep_check_s``, those at rest at this and the previous check; never the handled
    one (sleeping it before the grasp made the grasp worse: wall yaw error +0.14 deg on
    average, see README)."""

    def __init__(self, world: SimWorld, handled: str | None) -> None:
        p = world.params
        self.world = world
        self.every = (max(1, int(round(p.sleep_check_s / p.dt_s)))
                      if p.enable_sleeping and p.sleep_check_s > 0.0 else 0)
        self.awake = () if handled is None else (handled,)
        self.resting_before: set[str] = set()

    def __call__(self, k: int) -> None:
        """After tick ``k``."""
        if self.every and (k + 1) % self.every == 0:
            resting = self.world.resting_objects(self.awake)
            self.world.sleep_objects(o for o in resting if o in self.resting_before)
            self.resting_before = set(resting)


def _track(world: SimWorld, sched: _Schedule, t0_sim: float, hand: _Hand, record: _Recorder,
           contacts: _ContactLog, handled: str | None) -> None:
    """The control ticks: each fires the gripper events due and drives the fingers
    (:class:`_Hand`), commands the arm (:func:`_arm_motors`), steps, checks the pad and the
    grasp, then every ``contact_check_every`` ticks scans contacts (:class:`_ContactScan`),
    puts resting objects to sleep (:class:`_Sleeper`) and records at ``record_hz``
    (:class:`_Recorder`); the last tick always scans and records."""
    p = world.params
    dt, n_ticks, q_tgt = p.dt_s, sched.n_ticks, sched.q_tgt
    command, step = _arm_motors(world, sched), world.step
    scan_contacts, sleep = _ContactScan(world, handled), _Sleeper(world, handled)
    record_every = max(1, int(round(p.physics_hz / p.record_hz)))
    check_every = int(p.contact_check_every)
    for k in range(n_ticks):
        t_now = t0_sim + (k + 1) * dt
        hand.fire(k, t_now)
        hand.drive_fingers(k)
        command(k)
        step()
        hand.after_step(k, t_now)
        if (k + 1) % check_every == 0 or k == n_ticks - 1:
            contacts.update(t_now, scan_contacts())
        sleep(k)
        if (k + 1) % record_every == 0 or k == n_ticks - 1:
            record(t_now, q_tgt[k], hand.holding)


def execute(
    world: SimWorld,
    t_s: Array,
    q: Array,
    gripper: Sequence[tuple[float, str]],
    *,
    qd: Array | None = None,
    handled: str | None = None,
    hold: str = "fingers",
    hold_until_s: float = float("nan"),
    settle_after_release_s: float = 0.0,
    T_tcp_pad: Array | None = None,
) -> ExecutionTrace:
    """Track one trajectory in the world, then hold its last target and settle.

    The arm starts at the trajectory's first configuration (:func:`_start_at`), the ticks are
    planned (:func:`_schedule`) and then simulated (:func:`_track`): the gripper
    (:class:`_Hand`), the arm's motors, contacts, sleeping and the recording
    (:class:`_Recorder`) at every tick.

    Args:
        world: the simulated world (advanced in place; its sim time goes on).
        t_s: (N,) trajectory times [s]; the trajectory starts at the world's current time.
        q: (N, 7) joint targets [rad].
        gripper: ``(t_s, "close" | "open")`` events on the trajectory's time axis.
        qd: (N, 7) joint velocity targets [rad/s]; finite differences of ``q`` if None.
        handled: id of the object this trajectory moves (grasp contacts with it are not
            contact events; its slip in the grasp is recorded), or None.
        hold: ``"fingers"`` (brick) or ``"vacuum"`` (tile), see the module docstring.
        hold_until_s: keep holding the last target until this sim time (NaN: no extra).
        settle_after_release_s: at least this long after the last release is simulated.
        T_tcp_pad: (4, 4) the vacuum pad face in the tool frame (its z the tile's normal);
            None: the default tile grasp's (:func:`stages.common.grasp.T_tcp_pad`).

    Returns:
        The :class:`~stages.simulate.model.ExecutionTrace`.

    Raises:
        ValueError: a malformed trajectory (see :func:`check_trajectory`) or unknown hold.
    """
    if hold not in ("fingers", "vacuum"):
        raise ValueError(f"hold must be 'fingers' or 'vacuum', got {hold!r}")
    t_s, q, qd = check_trajectory(t_s, q, qd, gripper)
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    jump = _start_at(world, q[0])
    t0_sim = world.time_s
    sched = _schedule(t_s, q, qd, gripper, world.params.dt_s, t0_sim, hold_until_s,
                      settle_after_release_s)
    hand = _Hand(world, hold, handled, grasp.T_tcp_pad() if T_tcp_pad is None else T_tcp_pad,
                 sched)
    record = _Recorder(world, handled)
    contacts = _ContactLog()
    _track(world, sched, t0_sim, hand, record, contacts, handled)
    hand.finish()
    return ExecutionTrace(
        **record.arrays(), T_tcp_ref=hand.T_tcp_ref,
        contacts=contacts.finish(), grip_events=tuple(hand.events),
        t_release_s=hand.t_release, t_grip_ref_s=hand.t_grip_ref, t_end_s=world.time_s,
        reset_jump_rad=jump, wall_time_s=time.perf_counter() - wall0,
        cpu_time_s=time.process_time() - cpu0, n_steps=sched.n_ticks,
        grip_fingers_on_object=hand.fingers_on,
    )
