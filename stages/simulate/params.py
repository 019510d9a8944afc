"""Parameters of the simulate stage: the ``[stages.simulate]`` section of ``pipeline.toml``.

Every physical constant the simulation uses is here, with its unit in the name and the reason
for its value in the comment; the code has no other literals. Defaults are documented in
``stages/simulate/README.md`` and ``pipeline.toml ([stages.simulate])``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from stages.common.scene import FINGER_OPEN_M


@dataclass(frozen=True)
class Params:
    """Physics, gripper, object, settling and success parameters.

    Attributes:
        physics_hz: control rate [Hz]: one ``stepSimulation`` per control tick, the joint
            targets are updated every tick.
        num_substeps: PyBullet sub-steps per control tick (solver rate = physics_hz * this).
        num_solver_iterations: constraint-solver iterations per sub-step.
        gravity_mps2: gravity along -z [m/s^2].
        position_gain: PyBullet POSITION_CONTROL position gain (``Kp`` of its velocity motor).
        velocity_gain: PyBullet POSITION_CONTROL velocity gain.
        joint_force_scale: multiplier on the URDF effort limits (87 / 12 N m); 1 = the URDF's.
        finger_force_n: force limit of each finger motor [N] (Franka Hand: 70 N continuous).
        finger_closed_m: finger joint target when closing [m] (0 = fully closed; on a brick
            the fingers stop on its faces and press with ``finger_force_n``).
        finger_speed_mps: finger joint speed limit [m/s] (URDF velocity 0.2; Franka 0.05 per
            finger would be slower and more realistic, see README).
        finger_coupling_force_n: force limit [N] of the gear constraint that couples the two
            fingers (the Franka Hand's fingers are driven by one motor through a mechanism, the
            URDF's ``<mimic>``): it is the mechanism's strength, not the grip force, which
            stays ``finger_force_n``. A coupling as weak as the grip lets a carried brick and
            both fingers swing sideways together in fast wrist turns (the fingers are two
            force-saturated motors pushing against each other) and the brick turns in the
            grasp (README, "Physical margin").
        finger_grip: ``"position"``: the fingers are position motors driven to
            ``finger_closed_m`` under a ``finger_force_n`` limit (PyBullet's solver then
            delivers only ~16-22 N of it on a brick: the motor rows do not converge to their
            limit in 30 iterations, measured); ``"force"``: the Franka Hand's grasp action,
            closing as a position motor for ``finger_force_after_s``, then each finger
            pressed with exactly ``finger_force_n`` (torque control) until the release.
        finger_force_after_s: see ``finger_grip`` [s].
        finger_touch_guard: in the force grasp, each tick's contacts are found before the
            step (PyBullet ``performCollisionDetection``: the points the solver will use),
            and a finger that touches nothing is driven closed at ``finger_speed_mps``
            (a velocity motor limited to ``finger_force_n``) instead of pressed with
            ``finger_force_n``, as the Franka Hand's speed-limited drive would. Without it,
            when a grasp's contact points lapsed for one tick (rigid box-box contacts are
            made only where the boxes overlap; the pads rest on persistent points at a
            0.02-0.08 mm gap, whose world normals go stale through wrist turns), a 70 N
            force on a 15 g finger closed it 81 mm in that tick and the brick fell out of
            the hand ("grasp lost": 54 of the 97 failed placements of the paper suite's
            K = 5 run; docs/DECISIONS.md, "Speed-limited fingers").
        release_fresh_contacts: when the fingers open, drop the finger-object contact points
            Bullet keeps from the grasp (the pair's persistent manifold; PyBullet
            ``setCollisionFilterPair`` off and on again), so the release is solved on
            contacts made from the bodies' geometry at that tick. The grasp's points keep
            the world normal they were made with: after a wrist turn some were 30-60 degrees
            off the pad face or reversed (a 180-degree turn), and an opening finger pulled
            the released brick with it (layout 2 demo 2's first brick, 9.0 mm / 3.7 degrees;
            docs/DECISIONS.md, "Fresh contacts at the release"). A real contact has no
            memory.
        finger_coupling_erp: error reduction of that coupling (how fast an asymmetry of the
            two fingers is corrected, per tick).
        finger_friction: lateral friction coefficient of the finger pads (rubber).
            Bullet multiplies the coefficients of the two bodies in contact: pad on brick =
            finger_friction * brick_friction.
        finger_spinning_friction: torsional friction of the pads (Bullet's
            ``spinningFriction``, a length [m] times the normal force), combined by
            product with the object's ``spinning_friction``; it keeps the brick from
            pivoting about the finger axis. 1.0 x 0.01 = a 10 mm torsional radius, the upper
            end for an 18 mm rubber pad; with 0.5 and pad friction 1.0 a brick turned by up to
            2 degrees in the grasp during a 90-degree carry (see README).
        brick_mass_kg: brick mass [kg]: 0.0508 x 0.0508 x 0.1016 m of clay at ~1900 kg/m^3
            gives 0.50 kg.
        brick_friction: lateral friction of bricks (with each other, the ground, the pile).
        tile_mass_kg: tile mass [kg]: 0.302 x 0.302 x 0.014 m of mineral fibre (~300 kg/m^3).
        tile_friction: lateral friction of tiles.
        static_friction: lateral friction of ground, pile, frame boxes.
        spinning_friction: torsional friction (PyBullet ``spinningFriction``) of all objects;
            holds a brick against turning about the finger axis.
        friction_anchor: Bullet friction anchors on fingers and objects (positional friction
            correction: without it a held brick creeps about its long axis, ~2 deg per
            placement; with it, see README).
        rolling_friction: PyBullet ``rollingFriction`` of all objects.
        restitution: restitution of all objects (0 = no bounce).
        vacuum_attach_distance_m: the pad attaches only if the tool point lies within this
            distance of the tile's bottom face (and inside its footprint).
        vacuum_attach_angle_rad: ... and the tool z axis within this angle of the tile's +z.
        vacuum_max_force_n: holding force of the vacuum pad [N]; the constraint breaks (the
            tile drops) when its force exceeds this.
        vacuum_max_moment_nm: holding moment of the pad [N m]; breaks above it.
        vacuum_break_after_s: the force / moment must stay above its limit this long before
            the seal breaks (air has to flow in; a one-tick solver spike does not detach a
            pad, e.g. the arm settling under gravity at the first tick).
        grip_settle_s: after a close event, the grasp reference ``T_tcp_obj`` is taken this
            much later (the fingers have stopped).
        grasp_lost_m: a slip of the brick in the grasp beyond this means it was lost [m]
            (reported as a reason; success itself is judged on the final pose).
        settle_s: after release the object settles this long before it is measured.
        tile_support_hold_s: a tile must stay put this long after it is measured.
        record_hz: rate of the recorded joint states / object poses [Hz] (decimated).
        contact_check_every: check contacts every this many control ticks.
        contact_force_threshold_n: a contact with a normal force at or above this counts as a
            collision (tile-frame, arm-wall, arm-pile) [N].
        contact_depth_threshold_m: ... or with a penetration deeper than this [m].
        reset_tolerance_rad: a trajectory whose first q differs from the robot's current q by
            more than this is started by resetting the joints (recorded as a jump).
        pos_tol_m: brick success: position error below this (paper: 0.0075 m).
        yaw_tol_rad: brick success: yaw error below this (paper: 2 degrees).
        disturb_pos_tol_m: a previously placed brick moved more than this = disturbed.
        source_move_tol_m: a brick still on the pile that a placement moved more than this is
            listed on that placement's record (``pile_moved``), and a later missed grasp of it
            names that placement [m]. Not a failure criterion.
        disturb_rot_tol_rad: ... or turned more than this.
        brick_yaw_symmetric: a brick turned by 180 degrees about z occupies the same space;
            when True the yaw error is taken modulo pi.
        tile_pos_tol_m: tile: centre within this of the seat [m].
        tile_level_tol_rad: tile: its z axis within this of the seat's z (levelness).
        tile_support_move_tol_m: tile: moves less than this during the support hold [m].
        seat_zone_pos_m: tile-frame contacts with the tile within this of its seat (and within
            ``seat_zone_angle_rad``) are seating contacts, not insertion collisions.
        seat_zone_angle_rad: see ``seat_zone_pos_m``.
        enable_sleeping: let objects at rest sleep (Bullet deactivation; a touch wakes them).
            A resting 36-brick wall and its piles cost ~10 ms per tick awake, <1 ms asleep.
        sleep_after_settle: after each placement is measured, put every object that is at
            rest (speed below ``sleep_speed_tol_mps``, spin below ``sleep_spin_tol_radps``) to
            sleep at once instead of waiting Bullet's 2 s deactivation time; a touch wakes it.
            The awake 36-brick wall costs ~2.2 ms a tick, asleep ~0.1 ms.
        sleep_check_s: while a trajectory runs, every this long [s] the objects found at rest
            at this and the previous check (never the handled one) are put to sleep; 0 =
            only after each placement. Without it a pile or wall woken by a pick or a
            placement stays awake until Bullet's own 2 s deactivation time (a woken pile of
            36 bricks costs ~1-2 ms a tick). Sleeping the handled brick too, before its
            grasp, made the grasp worse (wall yaw error +0.14 degrees on average).
        sleep_speed_tol_mps: see ``sleep_after_settle`` [m/s].
        sleep_spin_tol_radps: see ``sleep_after_settle`` [rad/s].
        deterministic_overlapping_pairs: PyBullet flag for reproducible contact order.
        contact_breaking_threshold: Bullet's contact breaking threshold (PyBullet
            ``contactBreakingThreshold``), a factor: Bullet multiplies it by each shape's
            bounding-sphere radius and a pair's contact points use the smaller of the two
            distances. A point stays in the pair's persistent manifold, with the normal it
            was created with, until the bodies separate or slide by more than that.
            Bullet's default 0.02 (1.2 mm for a brick, ~0.6 mm for a finger) kept the pads'
            grasp contacts through the release: their stale normals (up to 60 degrees off
            the pad face) turned the opening finger's motion into a pull, and a released
            brick followed one finger for ~8 mm and turned by up to 8 degrees
            (docs/DECISIONS.md, "Contact breaking threshold"). 0.003 (0.19 mm for a brick):
            the middle of the range that placed the most bricks on development seeds
            (0.002-0.004); at 0.001 resting bricks lost their contacts and jittered.
        maximal_coordinates: create the ground, the static boxes and the bricks as Bullet
            rigid bodies (PyBullet ``useMaximalCoordinates``) instead of link-less
            multibodies. Same rigid-box model; their contacts are solved as rigid-body rows
            (the robot stays a multibody), which is cheaper: one brick placement -14 % step
            time, the 36-brick wall -37 % (see README, speed). Tiles and the pad extension
            stay multibodies: held by a fixed constraint on the hand a rigid body sags (the
            pad extension 0.8 mm under its own 0.1 kg). Default off: on the 120-degree arc
            wall the rigid bricks turned > 2 degrees in the fingers in fast wrist turns (4
            bricks placed instead of 15, brick demo 1).
    """

    physics_hz: float = 240.0
    num_substeps: int = 1
    num_solver_iterations: int = 30
    gravity_mps2: float = 9.81
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    joint_force_scale: float = 1.0
    finger_force_n: float = 70.0
    finger_closed_m: float = 0.0
    finger_speed_mps: float = 0.2
    finger_coupling_force_n: float = 1000.0
    finger_grip: str = "force"
    finger_force_after_s: float = 0.1
    finger_touch_guard: bool = True
    release_fresh_contacts: bool = True
    finger_coupling_erp: float = 0.8
    finger_friction: float = 1.2
    finger_spinning_friction: float = 1.0
    brick_mass_kg: float = 0.5
    brick_friction: float = 0.7
    tile_mass_kg: float = 0.4
    tile_friction: float = 0.5
    static_friction: float = 0.7
    spinning_friction: float = 0.01
    rolling_friction: float = 0.0
    friction_anchor: bool = True
    restitution: float = 0.0
    vacuum_attach_distance_m: float = 0.005
    vacuum_attach_angle_rad: float = 0.175
    vacuum_max_force_n: float = 100.0
    vacuum_max_moment_nm: float = 10.0
    vacuum_break_after_s: float = 0.05
    grip_settle_s: float = 0.3
    grasp_lost_m: float = 0.02
    settle_s: float = 1.0
    tile_support_hold_s: float = 2.0
    record_hz: float = 30.0
    contact_check_every: int = 2
    contact_force_threshold_n: float = 1.0
    contact_depth_threshold_m: float = 0.001
    reset_tolerance_rad: float = 1e-3
    pos_tol_m: float = 0.0075
    yaw_tol_rad: float = 0.03490658503988659
    disturb_pos_tol_m: float = 0.0075
    source_move_tol_m: float = 0.001
    disturb_rot_tol_rad: float = 0.03490658503988659
    brick_yaw_symmetric: bool = True
    tile_pos_tol_m: float = 0.01
    tile_level_tol_rad: float = 0.03490658503988659
    tile_support_move_tol_m: float = 0.002
    seat_zone_pos_m: float = 0.01
    seat_zone_angle_rad: float = 0.0873
    enable_sleeping: bool = True
    sleep_after_settle: bool = True
    sleep_check_s: float = 0.25
    sleep_speed_tol_mps: float = 1e-3
    sleep_spin_tol_radps: float = 1e-2
    deterministic_overlapping_pairs: bool = True
    contact_breaking_threshold: float = 0.003
    maximal_coordinates: bool = False

    def __post_init__(self) -> None:
        positive = ("physics_hz", "gravity_mps2", "finger_force_n", "brick_mass_kg",
                    "tile_mass_kg", "record_hz", "pos_tol_m", "yaw_tol_rad",
                    "vacuum_max_force_n", "vacuum_max_moment_nm",
                    "contact_breaking_threshold")
        for name in positive:
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(
                    f"[stages.simulate] {name} must be > 0, got {getattr(self, name)}")
        for name in ("num_substeps", "num_solver_iterations", "contact_check_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(
                    f"[stages.simulate] {name} must be >= 1, got {getattr(self, name)}")
        for name in ("settle_s", "grip_settle_s", "tile_support_hold_s", "sleep_check_s"):
            if float(getattr(self, name)) < 0.0:
                raise ValueError(
                    f"[stages.simulate] {name} must be >= 0, got {getattr(self, name)}")
        if self.finger_grip not in ("position", "force"):
            raise ValueError(f"[stages.simulate] finger_grip must be 'position' or 'force', "
                             f"got {self.finger_grip!r}")
        if not 0.0 <= self.finger_closed_m < FINGER_OPEN_M:
            raise ValueError(
                "[stages.simulate] need 0 <= finger_closed_m < FINGER_OPEN_M (URDF "
                f"finger range), got {self.finger_closed_m}, {FINGER_OPEN_M}"
            )

    @property
    def dt_s(self) -> float:
        """Control tick [s]."""
        return 1.0 / float(self.physics_hz)


#: The friction coefficients a robustness run varies (each by its own factor).
PERTURBED_FRICTIONS = ("finger_friction", "brick_friction", "tile_friction", "static_friction")


def perturbed(params: Params, perturb: Mapping[str, Any] | None) -> Params:
    """``params`` with each friction of :data:`PERTURBED_FRICTIONS` scaled by its own factor
    drawn uniformly in ``1 +- perturb["friction_rel"]`` (robustness runs; the poses are
    perturbed by ``stages.instances.perturb``); unchanged when ``perturb`` is empty.

    The factors come from ``numpy.random.default_rng([seed, 1])`` (the instances stage uses
    ``seed`` alone), so the same copy gets the same frictions on every run.

    Example:
        >>> p = perturbed(Params(), {"seed": 3, "friction_rel": 0.2})
        >>> 0.8 * 0.7 <= p.brick_friction <= 1.2 * 0.7, p.brick_friction != 0.7
        (True, True)
        >>> perturbed(Params(), None) == Params()
        True
    """
    if not perturb:
        return params
    rel = float(perturb.get("friction_rel", 0.0))
    f = np.random.default_rng([int(perturb["seed"]), 1]).uniform(
        1.0 - rel, 1.0 + rel, len(PERTURBED_FRICTIONS))
    return dataclasses.replace(params, **{k: float(getattr(params, k)) * float(v)
                                          for k, v in zip(PERTURBED_FRICTIONS, f, strict=True)})
