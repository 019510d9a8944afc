"""Parameters of the instances stage and the schema of ``[layouts.*]`` tables and ``base``.

``Params`` is the ``[stages.instances]`` section. A ``[layouts.<name>]`` table becomes a
:class:`LayoutSpec` through :func:`parse_layout`, an activity's ``base`` table a
:class:`BaseSpec` through :func:`parse_base`; both raise ``InputError`` naming the table and
the offending key. pipeline.toml holds the project's layouts.

Layout keys (lengths in metres, angles in degrees):

* every layout: ``kind`` ("brick" | "tile"), ``shape``, optional ``object_size_m`` (default:
  ``Params.brick_size_m`` / ``tile_size_m``), optional ``coordinates`` ("world", the
  default, or "base": every coordinate of the table is relative to the activity's base
  start pose, :func:`layout_in_world`).
* walls (``shape`` = "straight" | "arc" | "corner" | "polyline"): ``courses`` (alpha),
  ``gap_l_m``, ``gap_h_m`` (eps_l, eps_h), ``pile`` (a table, :class:`PileSpec`).
  straight / arc / corner: ``start`` = {x, y, z, yaw_deg} (B: the centre of brick (1,1,1)),
  ``bricks_per_course`` (beta). straight / arc: ``stretcher_offset_m`` (delta),
  ``rack_back_ends`` (default false, the paper's equations; true: offset courses one brick
  shorter, so no end brick overhangs the course below by delta and tips over). arc:
  ``radius_m``, ``arc_deg`` (signed: positive turns left); or, as a person draws it,
  ``centre`` = {x, y, z}, ``radius_m``, ``start_deg``, ``span_deg`` (signed) and optional
  ``bricks_per_course`` (default: as many as fit), instead of ``start`` / ``arc_deg``.
  corner: ``before_corner`` (c), ``turn`` ("left" | "right"). polyline: ``vertices_m``
  (list of [x, y]; corners of any angle up to 135 degrees, typed decimals tolerated; a run
  that is not a whole number of bricks warns), ``closed``, ``z_m`` (course-1 brick centre
  height), ``stretcher_offset_m`` (at open starts). ``pile = "auto"`` places the piles
  (:mod:`stages.instances.site`).
* ceilings (``shape`` = "ceiling"): ``n``, ``m`` (cells along the frame's x and y),
  ``frame_pose`` = {x, y, z, yaw_deg} (frame origin: grid centre, flanges' bottom plane),
  optional ``frame`` = CeilingFrameSpec fields, ``stack`` (a table, :class:`TileStackSpec`;
  ``stack = "auto"``, ``auto = true`` or a stack table without ``pose`` places one station
  per base stop automatically, :mod:`stages.instances.stations`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.config import (
    ROBUSTNESS_DEFAULTS,
    check_keys,
    read_choice,
    read_int,
    read_number,
    table_error,
)
from pipeline.errors import InputError
from stages.common import ceiling, se3
from stages.common.task import BRICK, TASK_KINDS, TILE, task_kind

Array = NDArray[np.float64]

#: The file layouts come from (named in errors).
CONFIG_FILE = "pipeline.toml"
WALL_SHAPES = ("straight", "arc", "corner", "polyline")
SHAPES = WALL_SHAPES + ("ceiling",)
BASE_POLICIES = ("fixed", "every_k", "auto")
#: Where ``auto`` looks for base stops: along the gantry line, or anywhere in the plane.
BASE_SEARCHES = ("line", "plane")


@dataclass(frozen=True)
class Params:
    """The ``[stages.instances]`` section.

    Attributes:
        brick_size_m: default brick (l, b, h) [m].
        tile_size_m: default tile (l, b, h) [m].
        overlap_tol_m: interpenetration allowed before two boxes count as overlapping [m].
        support_min_overlap_m: footprint overlap a brick needs with one below [m].
        support_tol_m: vertical tolerance of "resting on" [m].
        level_tol_rad: tilt allowed for a bottom face to count as parallel to the ground.
        ik_restarts: random IK restarts per reachability query (after the seeded starts).
        plinth_min_height_m: course-1 bricks / piles higher than this stand on boxes [m].
        feasibility: check every instance before planning with the plan stage's own
            planner (:mod:`stages.instances.feasibility`; needs the recording's
            segmentation); false: geometry only, every instance declared feasible.
        symmetry: choose the symmetric equivalent of each pick and place (brick 180
            degrees, square tile 90 degrees about its z) for the smallest carry rotation
            and the largest joint margin.
        symmetry_margin_gain_rad: keep the pose as drawn unless a symmetric equivalent with
            the same carry rotation has this much more joint margin [rad].
        pile_noise_pos_m: how far a real pile's bricks may lie off their slots in x and y
            (default: the robustness runs' bound, ``pipeline.config.ROBUSTNESS_DEFAULTS``);
            automatic piles space their bricks for it
            (:func:`stages.instances.site.pile_gaps`) [m].
        pile_noise_yaw_deg: ... and in yaw (default: the robustness runs' bound) [deg].
        pile_finger_clear_m: what the open fingers keep from a neighbouring pile brick
            once both lie off their slots by the noise above, in the worst case [m].
        pile_carry_clear_m: the transferred carry keeps this from every brick still in
            the pile, once both lie off their slots by the noise above (so the pick order
            asks ``pile_carry_clear_m + 2 pile_noise_pos_m``), else another slot of the
            layer is picked first (:func:`stages.instances.sources.clear_pick_slots`) [m].
        base_clearance_m: ``auto`` base stops keep the robot's base link this far from
            every goal (a stop in the wall's footprint knocks over the bricks placed from
            another stop) [m].
        support_centre_margin_m: the feasibility analysis refuses a brick whose centre of
            mass is less than this inside the support polygon of the bricks it rests on (it
            would tip off when released) [m].
    """

    brick_size_m: tuple[float, float, float] = BRICK.nominal_size_m
    tile_size_m: tuple[float, float, float] = TILE.nominal_size_m
    overlap_tol_m: float = 1e-6
    support_min_overlap_m: float = 0.01
    support_tol_m: float = 1e-6
    level_tol_rad: float = 1e-9
    ik_restarts: int = 24
    plinth_min_height_m: float = 1e-3
    feasibility: bool = True
    symmetry: bool = True
    symmetry_margin_gain_rad: float = 0.05
    pile_noise_pos_m: float = ROBUSTNESS_DEFAULTS["pile_pos_m"]
    pile_noise_yaw_deg: float = ROBUSTNESS_DEFAULTS["pile_yaw_deg"]
    pile_finger_clear_m: float = 0.005
    pile_carry_clear_m: float = 0.005
    base_clearance_m: float = 0.02
    support_centre_margin_m: float = 0.005

    def __post_init__(self) -> None:
        for name in ("brick_size_m", "tile_size_m"):
            v = getattr(self, name)
            if len(v) != 3 or min(v) <= 0:
                raise ValueError(f"{name} must be 3 positive lengths, got {v}")
        for name in ("overlap_tol_m", "support_min_overlap_m", "support_tol_m",
                     "level_tol_rad", "plinth_min_height_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)}")


@dataclass(frozen=True)
class PlanarPose:
    """A level pose: position and yaw about the world z."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw_deg: float = 0.0

    @property
    def T(self) -> Array:
        """(4, 4) the pose."""
        return se3.trans(self.x, self.y, self.z) @ se3.rot_z(np.radians(self.yaw_deg))


#: An automatic tile station's provisional pose in a stop's base frame, before the choice
#: (:mod:`stages.instances.stations`): the bundled layouts' hand-placed station, on the
#: robot's left.
PROVISIONAL_STATION_POSE = PlanarPose(0.30, 0.50, 0.55, 0.0)


@dataclass(frozen=True)
class PileSpec:
    """A pile of bricks: layers of ``rows x cols`` bricks, columns aligned, picked top first.

    Slot ``s = r * cols + c`` of a layer: row ``r`` along the pile's x (pitch ``l + gap_l_m``),
    column ``c`` along its y (pitch ``b + gap_b_m``: room for the fingers), centred on the pile
    origin; layer ``q`` at ``z + q h``. The pile holds exactly the bricks it serves: the top
    layer may be partial (slots ``0..``). Picks take the top layer's slots, then the next
    layer down; within a layer by slot index, or, when the instances stage has the
    demonstration, in the order that keeps each carry clear of the bricks still in the pile
    (:func:`stages.instances.sources.clear_pick_slots`). ``frame = "world"``: one pile at
    ``pose``; ``"base"``: one pile per distinct robot base pose, at ``T_world_base @ pose``,
    holding the bricks placed from there.

    Attributes:
        pose: pile origin; ``z`` is the bottom layer's brick centre height.
        rows, cols: bricks per layer along the pile's x and y.
        gap_l_m, gap_b_m: gaps between bricks in the pile [m].
        frame: "world" or "base".
        auto: place the piles automatically (:mod:`stages.instances.site`: one per base
            stop, more when a stop needs more than ``max_layers`` layers); ``pile = "auto"``
            is short for ``{ auto = true }``. ``pose`` and ``frame`` are then ignored.
        max_layers: most layers an automatic pile may have.
    """

    pose: PlanarPose = field(default_factory=lambda: PlanarPose(0.35, -0.40, 0.0254, 0.0))
    rows: int = 2
    cols: int = 3
    gap_l_m: float = 0.02
    gap_b_m: float = 0.04
    frame: str = "world"
    auto: bool = False
    max_layers: int = 4


@dataclass(frozen=True)
class TileStackSpec:
    """Where tiles are picked: a station holding a tile on two rails, its bottom face free.

    The vacuum pad works on the bottom face (stages.common.grasp), so a tile is picked from
    below and cannot be taken off a plain stack. ``mode = "magazine"``: one station that a
    magazine refills (every tile's O1' is the station pose; ``source`` gives the magazine
    level, top first; simulate spawns a tile when its instance starts). ``mode = "row"``:
    ``count`` stations side by side along the station's x, ``spacing_m`` apart, used in
    order. ``frame`` as for :class:`PileSpec`.

    Attributes:
        pose: the presented tile's centre.
        mode: "magazine" or "row".
        spacing_m: centre spacing of stations in a row [m].
        rail_width_m: width of the two rails under the tile's +-x edges [m].
        rail_height_m: height of the rails; posts carry them at their back (+y) ends [m].
        frame: "world" or "base".
        auto: choose the station pose per base stop (:mod:`stages.instances.stations`;
            ``stack = "auto"`` or a table without ``pose``); ``pose`` is then the
            provisional pose in the stop's base frame and ``frame`` is "base".
    """

    pose: PlanarPose = field(default_factory=lambda: PlanarPose(0.30, -0.45, 0.40, 0.0))
    mode: str = "magazine"
    spacing_m: float = 0.36
    rail_width_m: float = 0.02
    rail_height_m: float = 0.02
    frame: str = "world"
    auto: bool = False


@dataclass(frozen=True)
class LayoutSpec:
    """A parsed ``[layouts.<name>]`` table (see the module docstring for the keys)."""

    name: str
    kind: str
    shape: str
    object_size_m: tuple[float, float, float]
    courses: int = 1
    bricks_per_course: int = 1
    start: PlanarPose = field(default_factory=PlanarPose)
    gap_l_m: float = 0.0
    gap_h_m: float = 0.0
    stretcher_offset_m: float = 0.0
    rack_back_ends: bool = False
    radius_m: float = 0.0
    arc_deg: float = 0.0
    before_corner: int = 1
    turn: str = "left"
    vertices_m: tuple[tuple[float, float], ...] = ()
    closed: bool = False
    z_m: float = 0.0
    n: int = 1
    m: int = 1
    frame_pose: PlanarPose = field(default_factory=PlanarPose)
    frame: ceiling.CeilingFrameSpec = field(default_factory=ceiling.CeilingFrameSpec)
    pile: PileSpec = field(default_factory=PileSpec)
    stack: TileStackSpec = field(default_factory=TileStackSpec)
    coordinates: str = "world"

    @property
    def where(self) -> str:
        """The table name for error messages."""
        return f"[layouts.{self.name}]"


@dataclass(frozen=True)
class BaseSpec:
    """An activity's robot base policy (the ``base`` table).

    * ``fixed``: the base at (x, y, yaw_deg) for every instance.
    * ``every_k``: the paper's gantry: the base moves along the line through (x, y) with
      direction ``line_yaw_deg`` after every ``k`` instances, following the work: group g
      stands at the projection onto the line of its goals' centroid relative to group 0's,
      rounded to a multiple of ``step_m`` when given (stops are reused by later courses).
    * ``auto``: base positions on that line within ``range_m`` (offsets from (x, y)) sampled
      every ``search_step_m``, chosen so that every instance of a group is reachable with
      margin, with as few moves as possible. With ``search = "plane"`` the candidates are a
      grid in the floor plane (offsets within ``range_m`` along the line and across it,
      every ``search_step_m``): walls of any shape (arcs, polylines, U walls) get stops
      where their parts are, and a later course reuses an earlier stop that reaches it.
      ``max_span_m`` bounds how far apart the goals of one stop may be (a ceiling: 0.35 m,
      a pair of neighbouring cells per stop, the geometry its stations were chosen on).

    Attributes:
        policy: "fixed", "every_k" or "auto".
        x, y, yaw_deg: the base (start) pose.
        k: instances per base stop (every_k).
        line_yaw_deg: gantry line direction (every_k, auto).
        step_m: stop spacing (every_k); None follows the work exactly.
        range_m: (lo, hi) offsets along the line (auto).
        search_step_m: sampling step along the line (auto).
        search: "line" (the gantry) or "plane" (a grid around (x, y); auto).
        max_span_m: the goals one stop serves lie within this distance of each other (auto;
            None: no bound) [m].
    """

    policy: str = "fixed"
    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0
    k: int = 1
    line_yaw_deg: float = 90.0
    step_m: float | None = None
    range_m: tuple[float, float] = (-0.5, 0.5)
    search_step_m: float = 0.05
    search: str = "line"
    max_span_m: float | None = None

    @property
    def T_world_base0(self) -> Array:
        """(4, 4) the base (start) pose."""
        return PlanarPose(self.x, self.y, 0.0, self.yaw_deg).T

    @property
    def line_dir(self) -> Array:
        """(3,) unit direction of the gantry line in the world."""
        a = np.radians(self.line_yaw_deg)
        return np.array([np.cos(a), np.sin(a), 0.0])


# ----------------------------------------------------------------------------- parsing
_COMMON = ("kind", "shape", "object_size_m", "coordinates")
_WALL = ("courses", "gap_l_m", "gap_h_m", "pile")
_KEYS = {
    "straight": _COMMON + _WALL + ("start", "bricks_per_course", "stretcher_offset_m",
                                   "rack_back_ends"),
    "arc": _COMMON + _WALL + ("start", "bricks_per_course", "stretcher_offset_m", "radius_m",
                              "arc_deg", "rack_back_ends", "centre", "start_deg", "span_deg"),
    "corner": _COMMON + _WALL + ("start", "bricks_per_course", "before_corner", "turn"),
    "polyline": _COMMON + _WALL + ("vertices_m", "closed", "z_m", "stretcher_offset_m"),
    "ceiling": _COMMON + ("n", "m", "frame_pose", "frame", "stack"),
}


# the table readers of pipeline.toml (pipeline.config: one validation path, one-line errors
# naming the file, the table and the problem)
def _err(where: str, problem: str) -> InputError:
    return table_error(CONFIG_FILE, where, problem)


_check_keys = check_keys
_num = read_number
_int = read_int
_choice = read_choice


def _pose(table: Any, where: str) -> PlanarPose:
    _check_keys(table, ("x", "y", "z", "yaw_deg"), where)
    return PlanarPose(*(_num(table, k, 0.0, where) for k in ("x", "y", "z", "yaw_deg")))


def _size(v: Any, where: str) -> tuple[float, float, float]:
    if (not isinstance(v, (list, tuple)) or len(v) != 3
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not x > 0
                   for x in v)):
        raise _err(where, f"object_size_m must be 3 positive lengths, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def parse_layout(name: str, table: Mapping[str, Any], params: Params) -> LayoutSpec:
    """Validate a ``[layouts.<name>]`` table into a :class:`LayoutSpec`.

    Raises:
        InputError: naming ``[layouts.<name>]`` and the key: unknown keys, wrong types and
            degenerate values (zero bricks or courses, negative gaps, zero radius, ...).

    Example:
        >>> spec = parse_layout("w", {"kind": "brick", "shape": "straight", "courses": 3,
        ...                           "bricks_per_course": 7}, Params())
        >>> spec.courses, spec.object_size_m
        (3, (0.1016, 0.0508, 0.0508))
    """
    where = f"[layouts.{name}]"
    if not isinstance(table, Mapping):
        raise _err(where, "must be a table")
    shape = _choice(table, "shape", "", SHAPES, where)
    _check_keys(table, _KEYS[shape], where)
    kind = _choice(table, "kind", "tile" if shape == "ceiling" else "brick", TASK_KINDS, where)
    if (shape == "ceiling") != task_kind(kind).in_frame:
        raise _err(where, f"kind {kind!r} does not go with shape {shape!r}")
    default_size = task_kind(kind).of(params, "{}_size_m")
    size = _size(table.get("object_size_m", list(default_size)), where)
    kw: dict[str, Any] = {"name": name, "kind": kind, "shape": shape, "object_size_m": size,
                          "coordinates": _choice(table, "coordinates", "world", ("world", "base"),
                                              where)}
    if shape == "ceiling":
        kw["n"] = _int(table, "n", 1, where, 1)
        kw["m"] = _int(table, "m", 1, where, 1)
        kw["frame_pose"] = _pose(table.get("frame_pose", {}), where + ".frame_pose")
        try:
            kw["frame"] = ceiling.CeilingFrameSpec.from_dict(dict(table.get("frame", {})))
        except (TypeError, ValueError) as exc:
            raise _err(where + ".frame", str(exc)) from None
        problem = ceiling.tile_fit_problem(kw["frame"], size)
        if problem:
            raise _err(where, f"the tile does not fit its opening: {problem}")
        kw["stack"] = _stack(table.get("stack", {}), where + ".stack")
        return LayoutSpec(**kw)
    kw["courses"] = _int(table, "courses", 1, where, 1)
    kw["gap_l_m"] = _num(table, "gap_l_m", 0.0, where, minimum=0.0)
    kw["gap_h_m"] = _num(table, "gap_h_m", 0.0, where, minimum=0.0)
    kw["pile"] = _pile(table.get("pile", {}), where + ".pile")
    if shape == "arc" and "centre" in table:
        _arc_by_centre(table, kw, size, where)
    elif shape != "polyline":
        kw["start"] = _pose(table.get("start", {}), where + ".start")
        kw["bricks_per_course"] = _int(table, "bricks_per_course", 1, where,
                                       2 if shape in ("arc", "corner") else 1)
    if shape in ("straight", "arc", "polyline"):
        kw["stretcher_offset_m"] = _num(table, "stretcher_offset_m", 0.0, where, minimum=0.0)
    if shape in ("straight", "arc"):
        rb = table.get("rack_back_ends", False)
        if not isinstance(rb, bool):
            raise _err(where, f"rack_back_ends must be true or false, got {rb!r}")
        kw["rack_back_ends"] = rb
    if shape == "arc" and "centre" not in table:
        kw["radius_m"] = _num(table, "radius_m", 0.0, where, minimum=0.0, strict=True)
        kw["arc_deg"] = _num(table, "arc_deg", 0.0, where)
    if shape == "arc":
        if kw["arc_deg"] == 0.0 or abs(kw["arc_deg"]) >= 360.0:
            raise _err(where, f"arc_deg must be non-zero and within +-360, got {kw['arc_deg']}")
    if shape == "corner":
        kw["before_corner"] = _int(table, "before_corner", 1, where, 1)
        if kw["before_corner"] >= kw["bricks_per_course"]:
            raise _err(where, f"before_corner ({kw['before_corner']}) must be smaller than "
                              f"bricks_per_course ({kw['bricks_per_course']})")
        kw["turn"] = _choice(table, "turn", "left", ("left", "right"), where)
    if shape == "polyline":
        v = table.get("vertices_m")
        if (not isinstance(v, list) or any(not isinstance(p, (list, tuple)) or len(p) != 2
                                           for p in v)):
            raise _err(where, f"vertices_m must be a list of [x, y] pairs, got {v!r}")
        closed = table.get("closed", False)
        if not isinstance(closed, bool):
            raise _err(where, f"closed must be true or false, got {closed!r}")
        kw["closed"] = closed
        if len(v) < (3 if kw["closed"] else 2):
            raise _err(where, f"vertices_m needs at least {3 if kw['closed'] else 2} vertices")
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x)
               for p in v for x in p):
            raise _err(where, "vertices_m must hold finite numbers")
        kw["vertices_m"] = tuple((float(p[0]), float(p[1])) for p in v)
        kw["z_m"] = _num(table, "z_m", size[2] / 2.0, where)
    return LayoutSpec(**kw)


def _arc_by_centre(table: Mapping[str, Any], kw: dict[str, Any],
                   size: tuple[float, float, float], where: str) -> None:
    """An arc given as a person draws it: ``centre`` = {x, y, z}, ``radius_m``, ``start_deg``
    (where course 1 begins, measured at the centre from the x axis), ``span_deg`` (signed:
    positive counter-clockwise) and optionally ``bricks_per_course`` (default: as many as fit
    with ``gap_l_m`` between the bricks' inner corners). Turned into the start pose B and
    ``arc_deg`` of the paper's recursion."""
    for key in ("start", "arc_deg"):
        if key in table:
            raise _err(where, f"give either centre / start_deg / span_deg or start / arc_deg, "
                              f"not {key!r} with centre")
    c = table["centre"]
    _check_keys(c, ("x", "y", "z"), where + ".centre")
    cx, cy = _num(c, "x", 0.0, where + ".centre"), _num(c, "y", 0.0, where + ".centre")
    cz = _num(c, "z", size[2] / 2.0, where + ".centre")
    r = _num(table, "radius_m", 0.0, where, minimum=0.0, strict=True)
    if r <= size[1] / 2.0:
        raise _err(where, f"radius_m ({r:g}) must exceed half the brick's breadth")
    s = np.radians(_num(table, "start_deg", 0.0, where))
    span = _num(table, "span_deg", 0.0, where)
    if span == 0.0 or abs(span) >= 360.0:
        raise _err(where, f"span_deg must be non-zero and within +-360, got {span:g}")
    sign = 1.0 if span > 0 else -1.0
    gap = _num(table, "gap_l_m", 0.0, where, minimum=0.0)
    theta_min = 2.0 * np.arctan((size[0] / 2.0 + gap / 2.0) / (r - size[1] / 2.0))
    fit = int(np.floor(np.radians(abs(span)) / theta_min + 1e-9)) + 1
    if "bricks_per_course" in table:
        n = _int(table, "bricks_per_course", 2, where, 2)
    else:
        n = fit
        if n < 2:
            raise _err(where, f"the arc ({span:g} deg at {r:g} m) holds fewer than 2 bricks")
    kw["bricks_per_course"] = n
    kw["radius_m"] = r
    kw["arc_deg"] = span
    kw["start"] = PlanarPose(float(cx + r * np.cos(s)), float(cy + r * np.sin(s)), cz,
                             float(np.degrees(s) + sign * 90.0))


def _compose(T: Array, p: PlanarPose) -> PlanarPose:
    M = T @ p.T
    return PlanarPose(float(M[0, 3]), float(M[1, 3]), float(M[2, 3]),
                      float(np.degrees(np.arctan2(M[1, 0], M[0, 0]))))


def layout_in_world(spec: LayoutSpec, T_world_base: Array) -> LayoutSpec:
    """A layout drawn in the base frame (``coordinates = "base"``) expressed in the world.

    Every coordinate of the table (start, centre, vertices, ceiling frame pose, and the pile
    / stack pose when its own ``frame`` is "world") is relative to the activity's base
    (start) pose; piles with ``frame = "base"`` are per stop anyway.
    """
    import dataclasses

    if spec.coordinates != "base":
        return spec
    T = np.asarray(T_world_base, dtype=float)
    V = tuple((float(q[0]), float(q[1])) for q in
              (T[:2, :2] @ np.asarray(v) + T[:2, 3] for v in spec.vertices_m))
    pile, stack = spec.pile, spec.stack
    if pile.frame == "world":
        pile = dataclasses.replace(pile, pose=_compose(T, pile.pose))
    if stack.frame == "world":
        stack = dataclasses.replace(stack, pose=_compose(T, stack.pose))
    return dataclasses.replace(spec, start=_compose(T, spec.start), vertices_m=V,
                               frame_pose=_compose(T, spec.frame_pose), pile=pile,
                               stack=stack, coordinates="world")


def _pile(table: Any, where: str) -> PileSpec:
    if table == "auto":
        table = {"auto": True}
    allowed = tuple(f.name for f in fields(PileSpec))
    _check_keys(table, allowed, where)
    d = PileSpec()
    auto = table.get("auto", False)
    if not isinstance(auto, bool):
        raise _err(where, f"auto must be true or false, got {auto!r}")
    return PileSpec(
        auto=auto, max_layers=_int(table, "max_layers", d.max_layers, where, 1),
        pose=_pose(table["pose"], where + ".pose") if "pose" in table else d.pose,
        rows=_int(table, "rows", d.rows, where, 1),
        cols=_int(table, "cols", d.cols, where, 1),
        gap_l_m=_num(table, "gap_l_m", d.gap_l_m, where, minimum=0.0),
        gap_b_m=_num(table, "gap_b_m", d.gap_b_m, where, minimum=0.0),
        frame=_choice(table, "frame", d.frame, ("world", "base"), where),
    )


def _stack(table: Any, where: str) -> TileStackSpec:
    if table == "auto":
        table = {"auto": True}
    if not isinstance(table, Mapping):
        raise _err(where, f"must be a table or \"auto\", got {table!r}")
    allowed = tuple(f.name for f in fields(TileStackSpec))
    _check_keys(table, allowed, where)
    d = TileStackSpec()
    auto = table.get("auto", "pose" not in table)
    if not isinstance(auto, bool):
        raise _err(where, f"auto must be true or false, got {auto!r}")
    if auto:
        if "pose" in table and "auto" in table:
            raise _err(where, "give either pose or auto = true, not both")
        return TileStackSpec(
            pose=PROVISIONAL_STATION_POSE,
            mode=_choice(table, "mode", d.mode, ("magazine",), where),
            rail_width_m=_num(table, "rail_width_m", d.rail_width_m, where, minimum=0.0,
                              strict=True),
            rail_height_m=_num(table, "rail_height_m", d.rail_height_m, where, minimum=0.0,
                               strict=True),
            frame=_choice(table, "frame", "base", ("base",), where), auto=True)
    return TileStackSpec(
        pose=_pose(table["pose"], where + ".pose") if "pose" in table else d.pose,
        mode=_choice(table, "mode", d.mode, ("magazine", "row"), where),
        spacing_m=_num(table, "spacing_m", d.spacing_m, where, minimum=0.0, strict=True),
        rail_width_m=_num(table, "rail_width_m", d.rail_width_m, where, minimum=0.0,
                          strict=True),
        rail_height_m=_num(table, "rail_height_m", d.rail_height_m, where, minimum=0.0,
                           strict=True),
        frame=_choice(table, "frame", d.frame, ("world", "base"), where),
    )


def parse_base(activity: str, table: Mapping[str, Any] | None) -> BaseSpec:
    """Validate an activity's ``base`` table (missing: fixed at the origin).

    Example:
        >>> parse_base("a", {"policy": "every_k", "k": 3}).k
        3
    """
    where = f"activity {activity!r} base"
    table = dict(table or {})
    allowed = tuple(f.name for f in fields(BaseSpec))
    _check_keys(table, allowed, where)
    policy = _choice(table, "policy", "fixed", BASE_POLICIES, where)
    d = BaseSpec()
    step = table.get("step_m")
    if step is not None:
        step = _num(table, "step_m", 0.0, where)
    span = table.get("max_span_m")
    if span is not None:
        span = _num(table, "max_span_m", 0.0, where, minimum=0.0, strict=True)
    rng = table.get("range_m", list(d.range_m))
    if (not isinstance(rng, (list, tuple)) or len(rng) != 2
            or not all(isinstance(r, (int, float)) for r in rng) or rng[0] > rng[1]):
        raise _err(where, f"range_m must be [lo, hi] with lo <= hi, got {rng!r}")
    return BaseSpec(
        policy=policy,
        x=_num(table, "x", d.x, where),
        y=_num(table, "y", d.y, where),
        yaw_deg=_num(table, "yaw_deg", d.yaw_deg, where),
        k=_int(table, "k", d.k, where, 1),
        line_yaw_deg=_num(table, "line_yaw_deg", d.line_yaw_deg, where),
        step_m=step,
        range_m=(float(rng[0]), float(rng[1])),
        search_step_m=_num(table, "search_step_m", d.search_step_m, where, minimum=0.0,
                           strict=True),
        search=_choice(table, "search", d.search, BASE_SEARCHES, where),
        max_span_m=span,
    )
