"""Data contract of the plan stage (pure-core types, read by simulate and report).

An :class:`ActivityPlan` holds, per task instance, an :class:`InstancePlan`: its legs
(:class:`LegPlan`: the joint path of one motion, with status and, when it failed, a
:class:`Failure` record) and, when every leg succeeded, the :class:`TimedTrajectory` the
simulator executes (uniform samples of t, q, qd, qdd and the gripper events).

Leg names, in order: ``transit`` (free joint-space motion to the pre-grasp), ``approach``
(ScLERP to the grasp; the gripper closes after it), ``guide_1 ... guide_k`` (one ScLERP per
consecutive pair of transferred guiding poses), ``place`` (only when the last guiding pose
differs from the goal pose; the gripper opens after the last of these), ``retreat``.
All poses here are in the robot base frame (``T_base_tcp``) unless named otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Failure kinds (``Failure.kind``).
FAILURE_KINDS = (
    "joint_limit",  # baseline: a step would cross a joint limit and cannot shrink further
    "joint_limits_mode2",  # Mode 2: two or more joints at limits, no self-motion helps
    "iteration_cap",  # max iterations reached before the goal
    "singular",  # J J^T (or the augmented J_a) singular, or the SEW angle undefined
    "unreachable",  # no IK solution for a free-motion goal (pre-grasp)
    "invalid_pose",  # NaN / non-rigid pose in the instance or guiding poses
    "time_scaling",  # toppra found no parameterisation
    "collision",  # a leg touches the scene (both bodies named), or no free transit found
    "infeasible",  # declared infeasible before planning by the instances stage: not attempted
)
#: Instance statuses.
INSTANCE_STATUSES = ("success", "failed", "not_planned", "infeasible")
#: Gripper event names.
GRIPPER_EVENTS = ("close", "open")


@dataclass(frozen=True, eq=False)
class Failure:
    """Where and why planning an instance stopped.

    Attributes:
        instance: index of the task instance.
        leg: name of the leg that failed.
        kind: one of :data:`FAILURE_KINDS`.
        joints: 1-based joints at (or blocking at) their limits (empty if not a limit).
        q: (7,) configuration where it stopped [rad].
        T_base_tcp: (4, 4) tool pose there (NaN if unknown).
        message: a one-line human-readable reason.
    """

    instance: int
    leg: str
    kind: str
    joints: tuple[int, ...]
    q: Array
    T_base_tcp: Array
    message: str

    def __post_init__(self) -> None:
        if self.kind not in FAILURE_KINDS:
            raise ValueError(f"failure kind {self.kind!r} is not one of {FAILURE_KINDS}")

    def to_dict(self) -> dict[str, Any]:
        return dict(instance=self.instance, leg=self.leg, kind=self.kind,
                    joints=list(self.joints), q=_list(self.q), T_base_tcp=_list(self.T_base_tcp),
                    message=self.message)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Failure:
        return cls(int(d["instance"]), d["leg"], d["kind"], tuple(int(j) for j in d["joints"]),
                   _arr(d["q"]), _arr(d["T_base_tcp"]), d["message"])


@dataclass(frozen=True, eq=False)
class LegPlan:
    """One planned motion.

    Attributes:
        name: leg name (see the module docstring).
        kind: ``"joint"`` (joint-space interpolation) or ``"sclerp"`` (ScLERP + RMRC).
        q: (M, 7) joint path [rad], the start included.
        status: ``"success"`` or a failure kind.
        failure: the failure record, or None.
        iterations: planner iterations (0 for joint legs).
        time_s: planning wall time [s] (NaN when read from an MCAP: timings live in the
            plan's ``.timing.json`` leaf so the MCAP stays deterministic).
        T_base_goal: (4, 4) the leg's tool goal.
        mode: (M,) 1 (RMRC) or 2 (SEW self-motion) per row (all 1 for joint legs).
        episodes: (E, 2) first/last row of each Mode 2 episode.
        pos_err_m: final tool position error [m].
        rot_err_chordal: final chordal rotation error.
        screw_dev_m: ScLERP legs: largest distance of the tool from the leg's screw [m].
        screw_dev_rad: ScLERP legs: largest angle of the tool from the leg's screw [rad].
        method: how the leg was made beyond its kind: for transits ``"straight"`` or
            ``"rrt_connect"`` (empty when not collision-checked).
        check_configs: configurations collision-checked for this leg (RRT edges included).
        check_time_s: wall time of those checks [s] (NaN when read from an MCAP; in the
            ``.timing.json`` leaf).
    """

    name: str
    kind: str
    q: Array
    status: str
    failure: Failure | None
    iterations: int
    time_s: float
    T_base_goal: Array = field(default_factory=lambda: np.full((4, 4), np.nan))
    mode: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    episodes: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    pos_err_m: float = 0.0
    rot_err_chordal: float = 0.0
    screw_dev_m: float = 0.0
    screw_dev_rad: float = 0.0
    method: str = ""
    check_configs: int = 0
    check_time_s: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "success"

    def to_dict(self) -> dict[str, Any]:
        return dict(name=self.name, kind=self.kind, q=_list(self.q), status=self.status,
                    failure=None if self.failure is None else self.failure.to_dict(),
                    iterations=self.iterations, time_s=self.time_s,
                    T_base_goal=_list(self.T_base_goal), mode=self.mode.astype(int).tolist(),
                    episodes=self.episodes.astype(int).tolist(), pos_err_m=self.pos_err_m,
                    rot_err_chordal=self.rot_err_chordal, screw_dev_m=self.screw_dev_m,
                    screw_dev_rad=self.screw_dev_rad, method=self.method,
                    check_configs=self.check_configs, check_time_s=self.check_time_s)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LegPlan:
        return cls(
            d["name"], d["kind"], _arr(d["q"]).reshape(-1, 7), d["status"],
            None if d["failure"] is None else Failure.from_dict(d["failure"]),
            int(d["iterations"]), float(d.get("time_s", np.nan)), _arr(d["T_base_goal"]),
            np.asarray(d["mode"], dtype=np.int8),
            np.asarray(d["episodes"], dtype=np.int64).reshape(-1, 2),
            float(d["pos_err_m"]), float(d["rot_err_chordal"]),
            float(d.get("screw_dev_m", 0.0)), float(d.get("screw_dev_rad", 0.0)),
            str(d.get("method", "")), int(d.get("check_configs", 0)),
            float(d.get("check_time_s", np.nan)),
        )


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """What the simulator executes for one instance (uniform samples, robot at rest at ends).

    Attributes:
        t_s: (K,) sample times from 0 [s], uniform period.
        q: (K, 7) joint positions [rad].
        qd: (K, 7) joint velocities [rad/s].
        qdd: (K, 7) joint accelerations [rad/s^2].
        gripper: ``(t_s, "close" | "open")`` events, in time order; the robot holds still for
            the dwell time after each event.
        leg: (K,) index into the instance's legs of each sample (-1 during a gripper dwell).
    """

    t_s: Array
    q: Array
    qd: Array
    qdd: Array
    gripper: list[tuple[float, str]]
    leg: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def gripper_state(self) -> NDArray[np.int8]:
        """(K,) 1 while the gripper is closed (from its close event on), else 0."""
        state = np.zeros(len(self.t_s), dtype=np.int8)
        for t, ev in self.gripper:
            state[self.t_s >= t - 1e-12] = 1 if ev == "close" else 0
        return state

    def to_dict(self) -> dict[str, Any]:
        return dict(t_s=_list(self.t_s), q=_list(self.q), qd=_list(self.qd),
                    qdd=_list(self.qdd), gripper=[[float(t), e] for t, e in self.gripper],
                    leg=self.leg.astype(int).tolist())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TimedTrajectory:
        return cls(_arr(d["t_s"]), _arr(d["q"]).reshape(-1, 7), _arr(d["qd"]).reshape(-1, 7),
                   _arr(d["qdd"]).reshape(-1, 7), [(float(t), str(e)) for t, e in d["gripper"]],
                   np.asarray(d["leg"], dtype=np.int64))


@dataclass(frozen=True, eq=False)
class InstancePlan:
    """The plan of one task instance.

    Attributes:
        index: task instance index.
        status: ``"success"``, ``"failed"``, ``"not_planned"`` (after a stop) or
            ``"infeasible"`` (declared so by the instances stage; not attempted, the
            failure record holds the reason).
        legs: the legs planned (up to and including a failed one).
        trajectory: the timed trajectory (None unless status is success).
        failure: the first failure (None on success).
        T_world_base: (4, 4) robot base pose for this instance.
        q_start: (7,) configuration the instance starts from [rad].
    """

    index: int
    status: str
    legs: list[LegPlan]
    trajectory: TimedTrajectory | None
    failure: Failure | None = None
    T_world_base: Array = field(default_factory=lambda: np.eye(4))
    q_start: Array = field(default_factory=lambda: np.full(7, np.nan))

    def __post_init__(self) -> None:
        if self.status not in INSTANCE_STATUSES:
            raise ValueError(f"instance {self.index}: status {self.status!r} is not one of "
                             f"{INSTANCE_STATUSES}")

    @property
    def q_end(self) -> Array:
        """Where the robot ends (its start if the instance was not executed)."""
        if self.status == "success" and self.legs:
            return self.legs[-1].q[-1]
        return self.q_start

    def to_dict(self) -> dict[str, Any]:
        return dict(index=self.index, status=self.status, legs=[g.to_dict() for g in self.legs],
                    trajectory=None if self.trajectory is None else self.trajectory.to_dict(),
                    failure=None if self.failure is None else self.failure.to_dict(),
                    T_world_base=_list(self.T_world_base), q_start=_list(self.q_start))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InstancePlan:
        return cls(
            int(d["index"]), d["status"], [LegPlan.from_dict(g) for g in d["legs"]],
            None if d["trajectory"] is None else TimedTrajectory.from_dict(d["trajectory"]),
            None if d["failure"] is None else Failure.from_dict(d["failure"]),
            _arr(d["T_world_base"]), _arr(d["q_start"]),
        )


@dataclass(frozen=True, eq=False)
class ActivityPlan:
    """All instances of one activity, planned with one planner.

    Attributes:
        activity: activity name.
        planner: ``"sclerp_sew"`` or ``"sclerp"``.
        kind: ``"brick"`` or ``"tile"``.
        object_size_m: (l, b, h) [m].
        T_obj_tcp: (4, 4) the grasp used.
        failure_policy: ``"stop"`` or ``"skip"``.
        instances: one plan per task instance, in build order (the order planned and
            executed: a repair may have changed the instances stage's order).
        repairs: instance index -> how its plan was repaired (e.g. a changed build order).
    """

    activity: str
    planner: str
    kind: str
    object_size_m: tuple[float, float, float]
    T_obj_tcp: Array
    failure_policy: str
    instances: list[InstancePlan]
    repairs: dict[int, str] = field(default_factory=dict)

    @property
    def n_success(self) -> int:
        return sum(1 for p in self.instances if p.status == "success")

    @property
    def n_before_first_failure(self) -> int:
        """Instances planned successfully before the first failure (the paper's Table I)."""
        n = 0
        for p in self.instances:
            if p.status != "success":
                break
            n += 1
        return n

    def failures(self) -> list[Failure]:
        return [p.failure for p in self.instances if p.failure is not None]

    def header_dict(self) -> dict[str, Any]:
        return dict(activity=self.activity, planner=self.planner, kind=self.kind,
                    object_size_m=list(self.object_size_m), T_obj_tcp=_list(self.T_obj_tcp),
                    failure_policy=self.failure_policy, n_instances=len(self.instances),
                    n_success=self.n_success,
                    n_before_first_failure=self.n_before_first_failure,
                    repairs={str(k): v for k, v in sorted(self.repairs.items())})


def _list(a: Array) -> list:
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, np.nan).tolist()


def _arr(x: Any) -> Array:
    return np.asarray(x, dtype=float)
