"""Parameters of the plan stage: the ``[stages.plan]`` section of pipeline.toml.

Defaults are docs/method.md section 5's (kinlib's ScLERP + RMRC, the paper's eps_in / eps_out).
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Planner names: the paper's planner and its baseline (Mode 2 off).
PLANNERS = ("sclerp_sew", "sclerp")
#: Activity policies after a failed instance.
FAILURE_POLICIES = ("stop", "skip")


@dataclass(frozen=True)
class RmrcParams:
    """ScLERP + RMRC (Mode 1) and SEW self-motion (Mode 2) settings for one leg.

    docs/method.md section 5's defaults, except how a step is aimed: by default each step follows
    the leg's own screw (``track_screw``) with steps of at most 1 cm / 0.03 rad, which keeps
    the tool within ~0.2 mm and ~0.1 degree of the screw; kinlib's ScLERP-from-the-current-pose
    steps drift by millimetres on long, strongly rotating legs. :meth:`kinlib` gives kinlib's
    step (used by the benchmark against the C++ peer).

    Attributes:
        beta: RMRC gain on the pseudo-inverse step.
        tau: ScLERP fraction toward the goal per iteration.
        pos_tol_m: stop when the tool position error is below this [m].
        rot_tol_chordal: ... and the chordal quaternion distance below this.
        max_iterations: iteration cap (Mode 1 and Mode 2 steps together).
        step_divisor: a step that would cross a limit is divided by this and retried.
        min_step_rad: joint-limit failure when the largest joint step is at most this [rad].
        pivot_tol: relative Cholesky pivot below which ``J J^T`` (or ``J_a J_a^T``) counts as
            singular (then the step is fully damped).
        damping_onset_sigma: a step (Mode 1 or Mode 2) whose exact solution would change a
            joint by more than ``max_joint_step_rad`` becomes damped least squares when the
            Jacobian's smallest singular value is below this; the damping ``lambda^2 =
            max_damping^2 (1 - (sigma / onset)^2)`` grows as it falls (0: never damped).
        max_damping: the damping ``lambda`` at a singularity.
        max_joint_step_rad: largest change of any joint in one step [rad] (the step is scaled
            down, and the screw parameter with it).
        exact_step_ratio: a Mode 1 step near a singularity (smallest singular value below
            ``damping_onset_sigma``) stays the exact solution, scaled down to
            ``max_joint_step_rad`` (a shorter step along the screw), while its largest joint
            change is at most this many times ``max_joint_step_rad``; only beyond that it is
            damped. 1: damped as soon as it exceeds the cap (the earlier rule), which left the
            screw by 5-7 mm on carries that pass near a singularity (docs/DECISIONS.md, "Exact
            before damped").
        max_screw_dev_m: the tool must stay this close to the leg's screw at every step
            (``track_screw``), else the leg fails as ``singular`` [m] (inf: not checked).
            5 mm: below the placement tolerance (7.5 mm) and far below the excursions the
            check exists for (24-339 mm near q2 ~ q5 ~ 0); clearance to the scene along the
            real path is the collision check's job (docs/DECISIONS.md, "Plan").
        max_screw_dev_rad: ... and within this angle of the screw pose [rad] (0.02: below
            the 2-degree yaw tolerance, 0.035 rad).
        max_step_m: largest tool-point displacement of one Mode 1 step [m] (inf = kinlib).
        max_step_rad: largest tool rotation of one Mode 1 step [rad] (inf = kinlib).
        track_screw: False (kinlib, the benchmark): each step goes to ScLERP(current, goal,
            tau). True: each step goes to the next point of the leg's own screw
            ``T_start exp(s xi)``, ``s`` advanced by ``beta tau (1 - s)`` (capped by the step
            limits), so a deviation from the screw is corrected instead of carried along.
        use_sew: Mode 2 on (``sclerp_sew``) or off (``sclerp``, the baseline); the plan stage
            sets it from the planner name.
        eps_in_rad: inner-bound margin (Mode 2 moves the joints inside it) [rad].
        eps_out_rad: outer-bound margin (Mode 2 starts when a step would leave it) [rad].
        sew_gain: fraction of the remaining SEW change commanded per Mode 2 step.
        sew_max_step_rad: largest SEW change per Mode 2 step [rad].
        psi_tol_rad: Mode 2 ends when the SEW angle is this close to its target [rad].
        max_dpsi_rad: largest SEW change one Mode 2 episode may ask for [rad].
        min_margin_gain_rad: Mode 2 is declared impossible when it cannot raise the smallest
            joint margin by at least this much [rad].
        max_sew_iterations: Mode 2 steps per episode at most.
        max_episodes: Mode 2 episodes recorded per leg (more are counted, not stored).
        sew_normal: arm-plane normal of the SEW angle, ``"elbow_axis"`` or ``"cross"``.
    """

    beta: float = 0.5
    tau: float = 0.1
    pos_tol_m: float = 1e-4
    rot_tol_chordal: float = 1e-3
    max_iterations: int = 10000
    step_divisor: float = 10.0
    min_step_rad: float = 1e-4
    pivot_tol: float = 1e-12
    damping_onset_sigma: float = 0.02
    max_damping: float = 0.05
    max_joint_step_rad: float = 0.1
    exact_step_ratio: float = 10.0
    max_screw_dev_m: float = 5e-3
    max_screw_dev_rad: float = 0.02
    max_step_m: float = 0.01
    max_step_rad: float = 0.03
    track_screw: bool = True
    use_sew: bool = True
    eps_in_rad: float = 0.2
    eps_out_rad: float = 0.01
    sew_gain: float = 0.5
    sew_max_step_rad: float = 0.05
    psi_tol_rad: float = 1e-3
    max_dpsi_rad: float = 1.5
    min_margin_gain_rad: float = 1e-3
    max_sew_iterations: int = 500
    max_episodes: int = 256
    sew_normal: str = "elbow_axis"

    @classmethod
    def kinlib(cls, **overrides: object) -> RmrcParams:
        """kinlib's (and the C++ peer's) step: ScLERP from the current pose, no tool-step caps.

        Its path is not the start-goal screw (each step re-aims from the current pose), so
        the screw-deviation check is off; the damping and the joint-step cap stay.
        """
        kw: dict = dict(track_screw=False, max_step_m=float("inf"), max_step_rad=float("inf"),
                        max_screw_dev_m=float("inf"), max_screw_dev_rad=float("inf"))
        kw.update(overrides)
        return cls(**kw)


@dataclass(frozen=True)
class Params:
    """``[stages.plan]``: how every instance of an activity is planned and time-scaled.

    Attributes:
        rmrc: leg planner settings (``use_sew`` is set per planner name).
        failure_policy: ``"stop"`` at the first failed instance (the paper's Table I count)
            or ``"skip"`` it and go on from where the robot stands.
        approach_distance_m: pre-grasp / retreat distance along the tool's -z [m].
        min_leg_length_m: a ScLERP leg shorter than this and this rotation is skipped [m].
        min_leg_angle_rad: see ``min_leg_length_m`` [rad].
        ik_pos_tol_m: IK tolerance for free-motion goals [m].
        ik_rot_tol_rad: IK tolerance for free-motion goals [rad].
        ik_restarts: when the pre-grasp IK from the current configuration fails, this many
            seeded random starts are tried and the solution farthest from the joint limits
            (largest smallest margin) is taken.
        ik_min_sigma: a pre-grasp configuration whose tool Jacobian's smallest singular value
            is below this is near a singularity (the approach leaving it would be damped and
            leave its screw): the local solution is then not taken, and among the restarts the
            well-conditioned ones win. Twice the RMRC damping onset (0.02).
        pick_restarts: the SEW planner (``rmrc.use_sew``) only: when a ScLERP leg fails at a
            joint limit, a singularity or the iteration cap, or an arm link (``panda_link1..7``)
            touches the scene or the carried object, from the pre-grasp solution
            nearest the current configuration, up to this many other arm configurations at
            the pre-grasp (distinct well-conditioned IK solutions, largest joint margin
            first, :func:`stages.plan.planner.pre_grasp_alternatives`) are tried and the
            first whose legs all plan is taken (the tool's path is the same; the SEW angle
            and branch the joints start from are not). 0: off. The baseline never restarts.
        free_step_rad: joint-space interpolation step of free motions [rad].
        velocity_scale: fraction of the URDF velocity limits used by time scaling.
        accel_scale: fraction of the datasheet acceleration limits used by time scaling.
        sample_dt_s: sampling period of the timed trajectory [s].
        gripper_dwell_s: the robot holds still this long at each gripper event [s].
        toppra_gridpoints: toppra grid size per timed segment (at most).
        q_start: start configuration of an activity (None: the ready pose of its kind,
            :func:`stages.plan.planner.ready_pose`).
        tile_trailing_edge: tile grasp: the edge the vacuum pad sits near (``"auto"``: the
            lowest edge at the demonstration's steepest tilt, see
            :func:`stages.common.grasp.trailing_edge_of`; or ``"+x"``, ``"-x"``, ``"+y"``,
            ``"-y"``).
        mcap_stride: every n-th trajectory sample goes to the MCAP's foxglove channels.
        collision: check every leg against the scene (:mod:`stages.common.collision`) and
            plan transits around it (:mod:`stages.plan.transit`).
        collision_step_m: collision resolution: largest tool travel between two checked
            configurations [m].
        collision_step_rad: collision resolution: largest tool rotation and joint step
            between two checked configurations [rad].
        collision_clearance_m: the held object is shrunk by this on every side, so setting it
            on its course, beside its neighbours or on the flanges is not a collision [m].
        transit_margin_m: free transits keep at least this distance from the scene (it
            covers what moves between two checked configurations) [m].
        transit_seed: seed of the RRT-Connect transits (plus the instance index).
        transit_max_iterations: RRT-Connect iterations per transit at most.
        transit_extend_rad: RRT-Connect extension step (largest joint change) [rad].
        transit_shortcuts: random shortcut attempts on an RRT-Connect path.
        reorder_corners: when the hand at an instance's goal would touch a brick placed
            just before it (the finger in the 2 mm joint beside a corner brick), place this
            instance first (see :func:`stages.plan.repair.reorder_for_clearance`).
        setdown_clearance_m: when the demonstrated set-down brings a brick closer than this
            to a brick of its course, it is set down straight from above instead
            (:func:`stages.plan.repair.set_down_from_above`) [m].
        setdown_height_m: ... from this high above its goal (more than a brick's height, so
            it passes above its neighbours) [m].
        carry_tool_ang_vel_radps: while an object is carried (after the grasp's dwell up to
            the release): limit on the tool's angular speed [rad/s] (None / key absent =
            none), so wrist turns do not turn the brick in the fingers
            (:class:`stages.plan.timescale.ToolLimits`).
        carry_tool_ang_acc_radps2: ... on its angular acceleration per axis [rad/s^2].
        carry_tool_lin_vel_mps: ... on the TCP speed [m/s].
        carry_tool_lin_acc_mps2: ... on the TCP acceleration per axis [m/s^2].
        place_tool_lin_vel_mps: TCP speed limit on the final approach (the ``place`` leg)
            [m/s]: the brick comes down slowly onto the wall.
    """

    rmrc: RmrcParams = field(default_factory=RmrcParams)
    failure_policy: str = "stop"
    approach_distance_m: float = 0.10
    min_leg_length_m: float = 1e-4
    min_leg_angle_rad: float = 1e-3
    ik_pos_tol_m: float = 1e-6
    ik_rot_tol_rad: float = 1e-5
    ik_restarts: int = 32
    ik_min_sigma: float = 0.04
    pick_restarts: int = 8
    free_step_rad: float = 0.05
    velocity_scale: float = 0.9
    accel_scale: float = 0.9
    sample_dt_s: float = 0.01
    gripper_dwell_s: float = 0.5
    toppra_gridpoints: int = 200
    q_start: tuple[float, ...] | None = None
    tile_trailing_edge: str = "auto"
    mcap_stride: int = 5
    collision: bool = True
    collision_step_m: float = 0.005
    collision_step_rad: float = 0.02
    collision_clearance_m: float = 0.001
    transit_margin_m: float = 0.01
    transit_seed: int = 0
    transit_max_iterations: int = 3000
    transit_extend_rad: float = 0.3
    transit_shortcuts: int = 60
    reorder_corners: bool = True
    setdown_clearance_m: float = 0.0015
    setdown_height_m: float = 0.06
    carry_tool_ang_vel_radps: float | None = None
    carry_tool_ang_acc_radps2: float | None = None
    carry_tool_lin_vel_mps: float | None = None
    carry_tool_lin_acc_mps2: float | None = None
    place_tool_lin_vel_mps: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.rmrc, dict):  # filled from TOML
            object.__setattr__(self, "rmrc", RmrcParams(**self.rmrc))
        if self.failure_policy not in FAILURE_POLICIES:
            raise ValueError(
                f"failure_policy {self.failure_policy!r} not in {FAILURE_POLICIES}"
            )
        if not 0 < self.velocity_scale <= 1 or not 0 < self.accel_scale <= 1:
            raise ValueError("velocity_scale and accel_scale must be in (0, 1]")
        if self.tile_trailing_edge not in ("auto", "+x", "-x", "+y", "-y"):
            raise ValueError(f"tile_trailing_edge {self.tile_trailing_edge!r} is not one of "
                             "'auto', '+x', '-x', '+y', '-y'")
        if self.rmrc.sew_normal not in ("elbow_axis", "cross"):
            raise ValueError(f"rmrc.sew_normal {self.rmrc.sew_normal!r} is not 'elbow_axis' "
                             "or 'cross'")
        if int(self.ik_restarts) != self.ik_restarts or self.ik_restarts < 0:
            raise ValueError(f"ik_restarts must be a whole number >= 0, got {self.ik_restarts}")
        if int(self.pick_restarts) != self.pick_restarts or self.pick_restarts < 0:
            raise ValueError(
                f"pick_restarts must be a whole number >= 0, got {self.pick_restarts}")
        if not (self.collision_step_m > 0 and self.collision_step_rad > 0):
            raise ValueError("collision_step_m and collision_step_rad must be > 0")
        if self.q_start is not None and len(self.q_start) != 7:
            raise ValueError(f"q_start must have 7 values, got {len(self.q_start)}")
