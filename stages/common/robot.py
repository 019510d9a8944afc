"""The Franka Panda as every stage sees it: pinocchio, fingers locked, tool ``panda_hand_tcp``.

The model is example-robot-data's URDF (:func:`stages.common.panda_assets.urdf_path`) loaded
with pinocchio; the two finger joints are removed with ``pin.buildReducedModel`` (locked at
their neutral value 0), leaving the 7 arm joints ``panda_joint1..7``.

Frames: all poses here are in the robot base frame ``panda_link0`` (``T_base_tcp``); a task in
the world is brought into the base with ``T_base_tcp = inv(T_world_base) @ T_world_tcp``.
Twists and Jacobians are ordered ``[v; w]``; the *spatial* Jacobian is pinocchio's ``WORLD``
frame Jacobian: ``V_s = J_s(q) dq`` with ``V_s = log(T_next @ inv(T_now))`` to first order
(``v`` is the velocity of the base-frame point at the base origin).

:func:`PandaModel.chain` exports the kinematic chain (joint placements, joint axes, tool
placement) as plain arrays, the input of the compiled kernels in ``stages.plan.kernels``.

Example:
    >>> panda = load_panda()
    >>> T_base_tcp = panda.fk(panda.q_neutral)
    >>> res = panda.ik(T_base_tcp @ se3.trans(0.0, 0.0, 0.05), panda.q_neutral)
    >>> bool(res.ok), res.pos_err_m < 1e-6
    (True, True)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import panda_assets, se3

Array = NDArray[np.float64]

#: Franka datasheet joint acceleration limits [rad/s^2] (panda_joint1..7).
ACCEL_LIMIT_RAD_S2 = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
#: The usual "ready" configuration (also the benchmark's q0).
Q_NEUTRAL = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: Where a ceiling activity starts: the hand pointing up (the tile grasp's tool z leaning 15
#: degrees), TCP at about (0.30, 0.0, 0.45) m, every joint >= 0.5 rad inside its limits and
#: every link well below a ceiling frame at 0.78-0.85 m. From Q_NEUTRAL (hand down, the wrist
#: housing a few cm under such a frame) the first free transit to a tile pre-grasp swung
#: panda_link6 into the frame's flanges (PyBullet).
Q_TILE_READY = np.array([0.66, 1.21, -0.62, -2.57, -0.93, 0.52, 0.65])


@dataclass(frozen=True)
class IkResult:
    """Outcome of :meth:`PandaModel.ik`.

    Attributes:
        q: (7,) joint vector [rad] (the best found, also when ``ok`` is False).
        ok: True when both errors are within the requested tolerances and ``q`` is in limits.
        pos_err_m: tool position error [m] at ``q``.
        rot_err_rad: tool rotation error (angle of the relative rotation) [rad] at ``q``.
        iterations: total damped-least-squares iterations used (over all restarts).
    """

    q: Array
    ok: bool
    pos_err_m: float
    rot_err_rad: float
    iterations: int = 0


@dataclass(frozen=True)
class KinematicChain:
    """The serial chain as plain arrays (input of compiled kernels).

    ``T_base_tcp(q) = P_1 Rot(a_1, q_1) P_2 Rot(a_2, q_2) ... P_7 Rot(a_7, q_7) T_7_tcp``: a
    product of exponentials in local form, ``Rot(a, q) = exp([0; a] q)``.

    Attributes:
        placements: (7, 4, 4) ``T_parent_joint`` of each joint at q = 0.
        axes: (7, 3) unit rotation axis of each joint in its own frame.
        T_last_tcp: (4, 4) tool frame in the frame of the last joint.
    """

    placements: Array
    axes: Array
    T_last_tcp: Array


class PandaModel:
    """Pinocchio Panda (7 DoF, fingers locked) with FK, spatial Jacobian and IK at the tool.

    Build it once with :func:`load_panda` (cached); the object holds pinocchio ``Data``, so
    one instance must not be used from several threads at once.

    Attributes:
        model: the reduced ``pin.Model``.
        tool_frame_id: frame id of ``panda_hand_tcp``.
        lower, upper: (7,) joint position limits [rad] from the URDF.
        velocity_limit: (7,) [rad/s] from the URDF.
        accel_limit: (7,) [rad/s^2] from Franka's datasheet (:data:`ACCEL_LIMIT_RAD_S2`).
        q_neutral: (7,) the ready configuration.
        joint_names: ``("panda_joint1", ..., "panda_joint7")``.
    """

    def __init__(self, urdf: str | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        path = str(urdf or panda_assets.urdf_path())
        full = pin.buildModelFromUrdf(path)
        lock = [full.getJointId(n) for n in panda_assets.FINGER_JOINTS]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.tool_frame_id = self.model.getFrameId(panda_assets.TOOL_FRAME)
        self.joint_names = tuple(self.model.names[1:])
        if self.joint_names != panda_assets.ARM_JOINTS:
            raise RuntimeError(f"unexpected Panda joints {self.joint_names}")
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=float)
        self.accel_limit = ACCEL_LIMIT_RAD_S2.copy()
        self.q_neutral = Q_NEUTRAL.copy()
        self.nq = int(self.model.nq)
        for a in (self.lower, self.upper, self.velocity_limit, self.accel_limit, self.q_neutral):
            a.setflags(write=False)

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: Array) -> Array:
        """Tool pose ``T_base_tcp`` (4, 4) at joint vector ``q`` (7,)."""
        pin = self._pin
        q = np.asarray(q, dtype=float)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array(self.data.oMf[self.tool_frame_id].homogeneous)

    def fk_frame(self, q: Array, frame: str) -> Array:
        """Pose ``T_base_<frame>`` of any model frame (e.g. ``"panda_link4"``)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.array(self.data.oMf[self.model.getFrameId(frame)].homogeneous)

    def joint_poses(self, q: Array) -> Array:
        """(7, 4, 4) poses ``T_base_joint_i`` of the joint frames (after their rotation)."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.stack([self.data.oMi[i].homogeneous for i in range(1, self.nq + 1)])

    def jacobian_spatial(self, q: Array) -> Array:
        """Spatial Jacobian (6, 7) of the tool, rows ``[v; w]``, in the base frame.

        ``log(fk(q + dq) @ inv(fk(q))) ~= J_s(q) dq`` for small ``dq``.
        """
        pin = self._pin
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        return np.array(
            pin.getFrameJacobian(
                self.model, self.data, self.tool_frame_id, pin.ReferenceFrame.WORLD
            )
        )

    def jacobian_spatial_and_tcp(self, q: Array) -> tuple[Array, Array]:
        """``(jacobian_spatial(q), fk(q)[:3, 3])`` from one kinematics pass (the same bits:
        the tool frame is placed from the joint poses the Jacobian pass computed)."""
        pin = self._pin
        q = np.asarray(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self.tool_frame_id)
        J_s = np.array(pin.getFrameJacobian(self.model, self.data, self.tool_frame_id,
                                            pin.ReferenceFrame.WORLD))
        return J_s, np.array(self.data.oMf[self.tool_frame_id].translation)

    def within_limits(self, q: Array, margin_rad: float = 0.0) -> bool:
        """True when every joint is inside ``[lower + margin, upper - margin]``."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower + margin_rad) and np.all(q <= self.upper - margin_rad))

    def chain(self) -> KinematicChain:
        """The chain as arrays for compiled kernels (see :class:`KinematicChain`)."""
        placements = np.stack(
            [self.model.jointPlacements[i].homogeneous for i in range(1, self.nq + 1)]
        )
        axes = np.zeros((self.nq, 3))
        for k, j in enumerate(self.model.joints[1:]):
            name = j.shortname()
            if not name.startswith("JointModelR") or name[-1] not in "XYZ":
                raise RuntimeError(f"joint {k + 1} is {name}; only RX/RY/RZ supported")
            axes[k, "XYZ".index(name[-1])] = 1.0
        fr = self.model.frames[self.tool_frame_id]
        if fr.parentJoint != self.nq:
            raise RuntimeError("tool frame is not attached to the last joint")
        return KinematicChain(placements, axes, np.array(fr.placement.homogeneous))

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self,
        T_base_tcp: Array,
        q_init: Array,
        *,
        pos_tol_m: float = 1e-6,
        rot_tol_rad: float = 1e-5,
        max_iterations: int = 300,
        damping: float = 1e-2,
        restarts: int = 8,
        seed: int = 0,
    ) -> IkResult:
        """Joint vector putting the tool at ``T_base_tcp``, near ``q_init``, within limits.

        Damped least squares on the body-frame error ``log6(inv(T_now) @ T_goal)`` with
        steps clipped to the joint limits; if the first attempt (from ``q_init``) fails, up to
        ``restarts`` further attempts start from seeded random configurations within limits,
        and the best result is returned. A non-finite goal returns ``ok=False`` (not raise).

        Args:
            T_base_tcp: (4, 4) goal tool pose in the base frame.
            q_init: (7,) start (and preferred) configuration [rad].
            pos_tol_m: position tolerance [m].
            rot_tol_rad: rotation tolerance [rad].
            max_iterations: iterations per attempt.
            damping: DLS damping lambda^2 at errors >= 1 (scaled by |error|^2 below).
            restarts: random restarts after a failed first attempt.
            seed: seed of the restart generator (deterministic).

        Example:
            >>> panda = load_panda()
            >>> T = panda.fk(np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.6, 0.5]))
            >>> r = panda.ik(T, panda.q_neutral)
            >>> bool(r.ok)
            True
        """
        T_goal = np.asarray(T_base_tcp, dtype=float)
        q0 = np.clip(np.asarray(q_init, dtype=float), self.lower, self.upper)
        if T_goal.shape != (4, 4) or not np.all(np.isfinite(T_goal)) or not np.all(np.isfinite(q0)):
            return IkResult(np.array(q0), False, float("inf"), float("inf"), 0)
        rng = np.random.default_rng(seed)
        best: IkResult | None = None
        total = 0
        for attempt in range(restarts + 1):
            start = q0 if attempt == 0 else rng.uniform(self.lower, self.upper)
            q, pe, re, it = self._dls(
                T_goal, start, pos_tol_m, rot_tol_rad, max_iterations, damping
            )
            total += it
            ok = pe <= pos_tol_m and re <= rot_tol_rad
            res = IkResult(q, ok, pe, re, total)
            if best is None or (pe + re) < (best.pos_err_m + best.rot_err_rad):
                best = res
            if ok:
                return IkResult(q, True, pe, re, total)
        assert best is not None
        return IkResult(best.q, False, best.pos_err_m, best.rot_err_rad, total)

    def _dls(
        self, T_goal: Array, q: Array, pos_tol: float, rot_tol: float, iters: int, damping: float
    ) -> tuple[Array, float, float, int]:
        pin = self._pin
        M_goal = pin.SE3(T_goal[:3, :3], T_goal[:3, 3])
        q = np.array(q)
        pe = re = float("inf")
        for it in range(iters):
            pin.framesForwardKinematics(self.model, self.data, q)
            M = self.data.oMf[self.tool_frame_id]
            err = pin.log6(M.actInv(M_goal)).vector  # body frame [v; w]
            pe = float(np.linalg.norm(M_goal.translation - M.translation))
            re = float(np.linalg.norm(err[3:]))
            if pe <= pos_tol and re <= rot_tol:
                return q, pe, re, it
            J = pin.computeFrameJacobian(
                self.model, self.data, q, self.tool_frame_id, pin.ReferenceFrame.LOCAL
            )
            # damping that vanishes with the error (quadratic convergence near a solution)
            lam2 = damping * min(1.0, float(err @ err)) + 1e-12
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), err)
            q = np.clip(q + dq, self.lower, self.upper)
        T_now = self.fk(q)
        pe, re = tool_pose_error(T_now, T_goal)
        return q, pe, re, iters


@functools.cache
def load_panda() -> PandaModel:
    """The shared :class:`PandaModel` (built once per process)."""
    return PandaModel()


def tool_pose_error(T_a: Array, T_b: Array) -> tuple[float, float]:
    """(position error [m], rotation angle [rad]) between two poses."""
    return float(se3.position_distance(T_a, T_b)), float(se3.angle_distance(T_a, T_b))
