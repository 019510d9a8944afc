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

Tile (vacuum pad on the bottom face, on a short extension):
    A hand pinching the tile's edge would be trapped above the seated tile (the tile is larger
    than the grid opening), so the tile is held by a vacuum pad on its bottom face. The pad
    is carried on an extension of :data:`TILE_PAD_EXTENSION_M` = 0.05 m along tool z beyond
    the TCP, and the tool points up into the tile (tool z = object z, tool x = object x,
    tool y = object y). The pad is *not* at the tile centre: it sits
    :data:`TILE_PAD_EDGE_INSET_M` = 0.06 m in from the edge that goes up through the opening
    **last** (the trailing edge; by default the object's -y edge, which is the lowest edge
    when the tile is tilted by a positive rotation about its own x axis). Why: while the
    tilted tile crosses the grid plane the trailing edge is the lowest part of the tile, so a
    pad there keeps the whole tool below the grid until the tile is level; a pad at the
    centre would put the hand in the grid plane mid-crossing. The inset (0.06 m) keeps the
    pad clear of the 0.012 m the tile overlaps each flange (tile 0.302 m, opening 0.278 m),
    so the pad can release a seated tile and withdraw straight down through the opening.
    :func:`trailing_edge_of` finds the trailing edge from a demonstration's object poses;
    pass it as ``trailing_edge`` when the demonstration lifts another edge last. The
    simulate stage must check the whole tool (hand and extension), not only the tile,
    against the frame.

Example:
    >>> T_obj_tcp("brick", (0.1016, 0.0508, 0.0508)).round(6)
    array([[ 1.   ,  0.   ,  0.   ,  0.   ],
           [ 0.   , -1.   , -0.   ,  0.   ],
           [ 0.   ,  0.   , -1.   ,  0.004],
           [ 0.   ,  0.   ,  0.   ,  1.   ]])
    >>> T_obj_tcp("tile", (0.302, 0.302, 0.014))[:3, 3].round(4)
    array([ 0.   , -0.091, -0.057])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]

#: Height [m] of the brick grasp's TCP above the brick centre (along the object's z).
BRICK_GRASP_HEIGHT_M = 0.004
#: Length [m] of the pad extension: pad face = TCP + this along tool z.
TILE_PAD_EXTENSION_M = 0.05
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
) -> Array:
    """Pose of the tool frame ``panda_hand_tcp`` in the object frame for a grasp.

    Args:
        kind: ``"brick"`` or ``"tile"``.
        object_size_m: (l, b, h) [m].
        trailing_edge: tile only: the edge that goes up last (``"+x"``, ``"-x"``, ``"+y"``,
            ``"-y"``), see :func:`trailing_edge_of`.
        pad_extension_m: tile only: TCP-to-pad distance along tool z [m].
        pad_edge_inset_m: tile only: pad centre distance from the trailing edge [m].

    Returns:
        (4, 4) ``T_obj_tcp``.

    Raises:
        ValueError: unknown kind or edge, or a size that cannot hold the grasp.
    """
    size = np.asarray(object_size_m, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"object_size_m must be 3 positive lengths, got {object_size_m!r}")
    if kind == "brick":
        if not 0.0 <= BRICK_GRASP_HEIGHT_M < size[2] / 2.0:
            raise ValueError(f"brick height {size[2]} too small for the grasp height "
                             f"{BRICK_GRASP_HEIGHT_M}")
        return se3.trans(0.0, 0.0, BRICK_GRASP_HEIGHT_M) @ se3.rot_x(np.pi)
    if kind == "tile":
        if trailing_edge not in TILE_EDGES:
            raise ValueError(f"trailing_edge {trailing_edge!r} not in {sorted(TILE_EDGES)}")
        axis, sign = TILE_EDGES[trailing_edge]
        half = size[axis] / 2.0
        if not 0.0 < pad_edge_inset_m < half:
            raise ValueError(f"pad_edge_inset_m {pad_edge_inset_m} not in (0, {half})")
        p = np.zeros(3)
        p[axis] = sign * (half - pad_edge_inset_m)
        p[2] = -size[2] / 2.0 - pad_extension_m
        return se3.make_T(np.eye(3), p)
    raise ValueError(f"kind must be 'brick' or 'tile', got {kind!r}")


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
