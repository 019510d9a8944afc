"""Grasps: where the Panda's tool frame ``panda_hand_tcp`` sits on a brick or a tile.

``T_obj_tcp`` is the pose of the tool in the object frame (object frame: origin at the box
centre, x along the length ``l``, y along the breadth ``b``, z along the height ``h``; see
docs/ARCHITECTURE.md). With a rigid grasp the tool follows ``T_world_tcp = T_world_obj @
T_obj_tcp``, so the plan stage turns every guiding pose of the object into a tool target.

Brick (parallel-jaw gripper, from above, just above the centre):
    tool z = -object z (the hand points down), tool y = -object y (the fingers, which close
    along tool y, close across the 0.0508 m breadth), tool x = object x; the TCP (the point
    between the fingertips, the middle of the 18.5 mm rubber tips) is
    :data:`BRICK_GRASP_HEIGHT_M` = 0.004 m above the brick centre:
    ``T_obj_tcp = trans(0, 0, 0.004) rot_x(pi)``. Why not at the centre: the Panda finger's
    screw-mount block (its widest part, 66 mm from the TCP axis when open) reaches down to
    24 mm above the TCP, i.e. 1.4 mm *below* the top of a brick gripped at its centre, and
    picking from a pile (bricks 40 mm apart) it scraped the neighbouring brick's top
    (PyBullet: 50-95 N, 0.4-0.7 mm contacts at every pick). 4 mm higher it clears the
    neighbours' tops by 2.6 mm, and the palm the brick top by 16 mm. Why not higher: the
    brick hangs from the pinch line, so its centre of mass below it makes a pendulum; with
    10 mm it swung 2-3 degrees in the fingers in the fast wrist turns of an arc wall and
    landed with yaw errors above the 2-degree threshold (with 4 mm: below 1.5 degrees).

Tile (vacuum pad on the bottom face, on an angled extension):
    A hand pinching the tile's edge would be trapped above the seated tile (the tile is larger
    than the grid opening), so the tile is held by a vacuum pad on its bottom face. The pad
    (its face frame ``T_obj_pad``: on the bottom face, z = the tile's z) sits
    :data:`TILE_PAD_EDGE_INSET_M` = 0.06 m in from the edge that goes up through the opening
    **last** (the trailing edge; by default the object's -y edge, the lowest edge when the tile
    is tilted by a positive rotation about its own x axis). It is carried on a rod of
    :data:`TILE_PAD_EXTENSION_M` = 0.15 m from the TCP (``T_tcp_pad = trans(0, 0, L)
    rot(tilt)``); the rod leans :data:`TILE_PAD_TILT_RAD` = 15 degrees from the tile normal
    towards the trailing edge, and the hand is turned so that its wide axis (tool y, the
    fingers' axis, 0.2 m) runs along the trailing edge.
    Why (measured on the bundled demonstrations with the exact box test of
    tests/test_recordings_tile_clearance.py, tile + rod + fingers + hand + wrist against every
    flange and web): the tile crosses the grid tilted about 40 degrees (the flat section fits
    the opening's diagonal from about 25 degrees; the webs need more), and at the end of the
    slide its trailing edge must be above the webs before it is levelled, so the pad is then
    ~9 cm above the grid plane. With the rod along the tile normal (the former grasp) the rod
    left the grid plane next to the opening's far corner and hit the runner (-5 to -10 mm), and
    with a 0.05 m rod the hand itself rose into the grid (-30 to -40 mm). Leaning the rod 15
    degrees keeps it >= 7 mm clear of every flange and web all the way, and (reversed) 15
    degrees from vertical under the seated tile; 0.15 m keeps the fingers >= 27 mm and the hand
    >= 59 mm away from the frame all the way. The hand's wide axis along the trailing edge keeps
    its 0.2 m width horizontal while the tile is tilted (across it, it rose into the grid).
    The inset (0.06 m) keeps the pad clear of the 0.012 m the tile overlaps each flange (tile
    0.302 m, opening 0.278 m), so the pad releases a seated tile and withdraws down through the
    opening. :func:`trailing_edge_of` finds the trailing edge from a demonstration's object
    poses; pass it as ``trailing_edge`` when the demonstration lifts another edge last. The
    simulate stage checks the whole tool (hand, fingers and rod), not only the tile, against
    the frame.

Example:
    >>> T_obj_tcp("brick", (0.1016, 0.0508, 0.0508)).round(6)
    array([[ 1.   ,  0.   ,  0.   ,  0.   ],
           [ 0.   , -1.   , -0.   ,  0.   ],
           [ 0.   ,  0.   , -1.   ,  0.004],
           [ 0.   ,  0.   ,  0.   ,  1.   ]])
    >>> T_obj_tcp("tile", (0.302, 0.302, 0.014))[:3, 3].round(4)
    array([ 0.    , -0.1298, -0.1519])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.task import task_kind

Array = NDArray[np.float64]

#: Height [m] of the brick grasp's TCP above the brick centre (along the object's z).
BRICK_GRASP_HEIGHT_M = 0.004
#: Length [m] of the pad extension: pad face centre = TCP + this along tool z.
TILE_PAD_EXTENSION_M = 0.15
#: Lean [rad] of the pad extension from the tile normal, towards the trailing edge.
TILE_PAD_TILT_RAD = float(np.radians(15.0))
#: Distance [m] from the trailing edge to the pad centre, measured in the tile plane.
TILE_PAD_EDGE_INSET_M = 0.06
#: Edges a tile grasp can be placed near, as (axis index, sign) in the object frame.
TILE_EDGES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0)}


def T_obj_tcp(
    kind: str,
    object_size_m: tuple[float, float, float] | Array,
    *,
    trailing_edge: str = "-y",
    pad_extension_m: float = TILE_PAD_EXTENSION_M,
    pad_edge_inset_m: float = TILE_PAD_EDGE_INSET_M,
    pad_tilt_rad: float = TILE_PAD_TILT_RAD,
) -> Array:
    """Pose of the tool frame ``panda_hand_tcp`` in the object frame for a grasp.

    Args:
        kind: ``"brick"`` or ``"tile"``.
        object_size_m: (l, b, h) [m].
        trailing_edge: tile only: the edge that goes up last (``"+x"``, ``"-x"``, ``"+y"``,
            ``"-y"``), see :func:`trailing_edge_of`.
        pad_extension_m: tile only: TCP-to-pad distance along tool z [m].
        pad_edge_inset_m: tile only: pad centre distance from the trailing edge [m].
        pad_tilt_rad: tile only: lean of the extension from the tile normal [rad].

    Returns:
        (4, 4) ``T_obj_tcp``.

    Raises:
        ValueError: unknown kind or edge, or a size that cannot hold the grasp.
    """
    size = np.asarray(object_size_m, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"object_size_m must be 3 positive lengths, got {object_size_m!r}")
    hold = task_kind(kind).hold  # raises on an unknown kind
    if hold == "fingers":
        if not 0.0 <= BRICK_GRASP_HEIGHT_M < size[2] / 2.0:
            raise ValueError(f"brick height {size[2]} too small for the grasp height "
                             f"{BRICK_GRASP_HEIGHT_M}")
        return se3.trans(0.0, 0.0, BRICK_GRASP_HEIGHT_M) @ se3.rot_x(np.pi)
    if hold == "vacuum":
        T_obj_pad = tile_pad_face(size, trailing_edge=trailing_edge,
                                  pad_edge_inset_m=pad_edge_inset_m)
        return T_obj_pad @ se3.inv(T_tcp_pad(trailing_edge, pad_extension_m, pad_tilt_rad))
    raise ValueError(f"no grasp for a {hold!r} hold")


def tile_pad_face(
    object_size_m: tuple[float, float, float] | Array,
    *,
    trailing_edge: str = "-y",
    pad_edge_inset_m: float = TILE_PAD_EDGE_INSET_M,
) -> Array:
    """``T_obj_pad``: the pad face on the tile's bottom face (z = the tile's z), near an edge.

    Example:
        >>> tile_pad_face((0.302, 0.302, 0.014))[:3, 3].round(3)
        array([ 0.   , -0.091, -0.007])
    """
    size = np.asarray(object_size_m, dtype=float)
    if trailing_edge not in TILE_EDGES:
        raise ValueError(f"trailing_edge {trailing_edge!r} not in {sorted(TILE_EDGES)}")
    axis, sign = TILE_EDGES[trailing_edge]
    half = size[axis] / 2.0
    if not 0.0 < pad_edge_inset_m < half:
        raise ValueError(f"pad_edge_inset_m {pad_edge_inset_m} not in (0, {half})")
    p = np.zeros(3)
    p[axis] = sign * (half - pad_edge_inset_m)
    p[2] = -size[2] / 2.0
    return se3.make_T(np.eye(3), p)


def T_tcp_pad(
    trailing_edge: str = "-y",
    pad_extension_m: float = TILE_PAD_EXTENSION_M,
    pad_tilt_rad: float = TILE_PAD_TILT_RAD,
) -> Array:
    """The pad face in the tool frame: ``pad_extension_m`` along tool z, its z the tile's z.

    The tool z (the rod) leans ``pad_tilt_rad`` from the tile normal so that the TCP lies
    towards the trailing edge ``e``: ``z_tool = cos(a) z - sin(a) e``; tool y (the hand's wide
    axis) runs along the edge, ``y_tool = z x e``. Expressed in the pad face frame (axes of
    the tile), then inverted.

    Example:
        >>> T = T_tcp_pad("-y", 0.15, 0.0)
        >>> T[:3, 3].round(3) + 0.0, T[:3, 2].round(3) + 0.0
        (array([0.  , 0.  , 0.15]), array([0., 0., 1.]))
    """
    if trailing_edge not in TILE_EDGES:
        raise ValueError(f"trailing_edge {trailing_edge!r} not in {sorted(TILE_EDGES)}")
    if not pad_extension_m > 0.0 or not 0.0 <= pad_tilt_rad < np.pi / 2.0:
        raise ValueError(f"pad_extension_m {pad_extension_m} must be > 0 and pad_tilt_rad "
                         f"{pad_tilt_rad} in [0, pi/2)")
    axis, sign = TILE_EDGES[trailing_edge]
    e = np.zeros(3)
    e[axis] = sign
    ez = np.array([0.0, 0.0, 1.0])
    z_t = np.cos(pad_tilt_rad) * ez - np.sin(pad_tilt_rad) * e
    y_t = np.cross(ez, e)
    x_t = np.cross(y_t, z_t)
    R_pad_tcp = np.column_stack([x_t, y_t, z_t])
    T_pad_tcp = se3.make_T(R_pad_tcp, -pad_extension_m * z_t)
    return se3.inv(T_pad_tcp)


def pad_in_tcp(T_obj_tcp: Array, object_size_m: tuple[float, float, float] | Array) -> Array:
    """``T_tcp_pad`` of any tile grasp: where the tool z axis meets the tile's bottom face.

    The pad face frame has the tile's axes; this recovers it from a recorded ``T_obj_tcp`` (the
    simulator gets the grasp from the plan, whatever constants made it).

    Example:
        >>> size = (0.302, 0.302, 0.014)
        >>> T = pad_in_tcp(T_obj_tcp("tile", size), size)
        >>> bool(np.allclose(T, T_tcp_pad()))
        True
    """
    T = se3.check_pose(np.asarray(T_obj_tcp, dtype=float), "T_obj_tcp")
    size = np.asarray(object_size_m, dtype=float)
    z_t, p_t = T[:3, 2], T[:3, 3]
    if z_t[2] <= 1e-6:
        raise ValueError("the tool z axis of a tile grasp must point up into the tile")
    s = (-size[2] / 2.0 - p_t[2]) / z_t[2]
    return se3.inv(T) @ se3.make_T(np.eye(3), p_t + s * z_t)


def trailing_edge_of(T_world_obj: Array, object_size_m: tuple[float, float, float] | Array) -> str:
    """The tile edge that goes up last: the lowest edge at the most tilted demonstrated pose.

    Args:
        T_world_obj: (N, 4, 4) demonstrated object poses (world z up).
        object_size_m: (l, b, h) [m].

    Returns:
        One of ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``.

    Example:
        >>> T = np.stack([np.eye(4), se3.rot_x(np.radians(60.0))])
        >>> trailing_edge_of(T, (0.302, 0.302, 0.014))
        '-y'
    """
    T = se3.check_pose(np.asarray(T_world_obj, dtype=float).reshape(-1, 4, 4), "T_world_obj")
    size = np.asarray(object_size_m, dtype=float)
    tilt = np.arccos(np.clip(T[:, 2, 2], -1.0, 1.0))
    k = int(np.argmax(tilt))
    best, best_z = "-y", np.inf
    for name, (axis, sign) in TILE_EDGES.items():
        p_obj = np.zeros(3)
        p_obj[axis] = sign * size[axis] / 2.0
        z = float((T[k, :3, :3] @ p_obj + T[k, :3, 3])[2])
        if z < best_z:
            best, best_z = name, z
    return best
