"""Where each object comes from: the brick pile and the tile station (O1'), pure geometry.

Pile pattern (:class:`stages.instances.params.PileSpec`): layers of ``rows x cols`` level
bricks, columns aligned (each brick rests squarely on the one below), slot ``s = r * cols +
c`` with row ``r`` along the pile's x and column ``c`` along its y, centred on the pile
origin; the pile holds exactly the bricks it serves, so only its top layer may be partial.
Bricks are picked top first: the top layer's slots in order, then the layer below, ...
With the demonstrated carry (:func:`clear_pick_slots`, what the instances stage uses when it
has the segmentation) the order within a layer is chosen pick by pick: the first slot (by
index) whose transferred carry to that pick's goal keeps ``enough_m`` clear of every brick
still in the pile, else the slot whose carry keeps clearest (brick demo 3's transit descends
from its lift-off towards a lower course: from slot 0 it passed 26 mm deep through the brick
two slots on, towards the wall; docs/DECISIONS.md, "Pick order in a layer").

Example (5 bricks, 2 x 2 per layer: the top layer holds one brick, picked first):
    >>> from stages.instances.params import PileSpec, PlanarPose
    >>> T, labels = pile_poses(PileSpec(PlanarPose(0, 0, 0.0254), 2, 2, 0.0, 0.0), 5,
    ...                        (0.1016, 0.0508, 0.0508))
    >>> labels[:3], T[0, :3, 3].round(4).tolist()
    (['layer=1,slot=0', 'layer=0,slot=0', 'layer=0,slot=1'], [-0.0508, -0.0254, 0.0508])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.activity import Box
from stages.instances.params import PileSpec, TileStackSpec

Array = NDArray[np.float64]


def pile_slots(count: int, per_layer: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(layer, slot) of the bricks of a pile of ``count`` in pick order (top first).

    Example:
        >>> [a.tolist() for a in pile_slots(5, 2)]
        [[2, 1, 1, 0, 0], [0, 0, 1, 0, 1]]
    """
    layers = -(-count // per_layer)
    top = count - (layers - 1) * per_layer
    p = np.arange(count)
    rest = p - top
    layer = np.where(p < top, layers - 1, layers - 2 - rest // per_layer)
    slot = np.where(p < top, p, rest % per_layer)
    return layer.astype(np.int64), slot.astype(np.int64)


def _slot_xy(spec: PileSpec, size_m: tuple[float, float, float]) -> Array:
    """(rows * cols, 2) slot centres in the pile frame, slot ``s = r * cols + c``."""
    l, b, _ = size_m
    s = np.arange(spec.rows * spec.cols)
    r, c = s // spec.cols, s % spec.cols
    return np.stack([(r - (spec.rows - 1) / 2.0) * (l + spec.gap_l_m),
                     (c - (spec.cols - 1) / 2.0) * (b + spec.gap_b_m)], axis=1)


def _T_pile_slot(spec: PileSpec, size_m: tuple[float, float, float], layer: int, slot: int
                 ) -> Array:
    T = np.eye(4)
    T[:2, 3] = _slot_xy(spec, size_m)[slot]
    T[2, 3] = layer * size_m[2]
    return T


def clear_pick_slots(spec: PileSpec, count: int, size_m: tuple[float, float, float],
                     T_world_pile: Array, T_world_goals: Array,
                     carry_path: Callable[[Array, Array], Array], enough_m: float
                     ) -> NDArray[np.int64]:
    """The slot of each pick (pick order, layers as :func:`pile_slots`, a partial top layer
    in its slots ``0..``), chosen so each carry clears the bricks still in the pile.

    Pick ``p`` goes to ``T_world_goals[p]``; ``carry_path(T_world_O1, T_world_O2)`` gives
    the object's poses along the transferred carry. Among the slots of the layer still
    holding a brick, the first by index whose carry keeps ``enough_m`` from every other
    brick still in the pile (the one it rests on left out: it leaves it upwards) is taken,
    else the one whose carry keeps the most (ties by index). Greedy, one pick at a time: the
    bricks are interchangeable, the goals are fixed by the build order.
    """
    per = spec.rows * spec.cols
    layer, slot = pile_slots(count, per)
    present = set(zip(layer.tolist(), slot.tolist(), strict=True))
    T_pile = np.asarray(T_world_pile, dtype=float)
    world = {k: T_pile @ _T_pile_slot(spec, size_m, *k) for k in present}
    out = np.empty(count, dtype=np.int64)
    for p in range(count):
        q = int(layer[p])
        best: tuple[float, int] | None = None
        for s in sorted(k[1] for k in present if k[0] == q):
            S = np.asarray(carry_path(world[(q, s)], np.asarray(T_world_goals[p], dtype=float)))
            clear = carry_clearance_m(S, [world[k] for k in present
                                          if k != (q, s) and k != (q - 1, s)], size_m,
                                      enough_m)
            if clear >= enough_m:
                best = (clear, s)
                break
            if best is None or clear > best[0] + 1e-4:
                best = (clear, s)
        assert best is not None
        out[p] = best[1]
        present.remove((q, best[1]))
    return out


def carry_clearance_m(S: Array, T_world_bricks: Sequence[Array],
                      size_m: tuple[float, float, float], enough_m: float = np.inf) -> float:
    """Smallest distance [m] from the carried brick at the poses ``S`` (N, 4, 4) to the
    bricks at ``T_world_bricks`` (negative: the depth they interpenetrate); inf without
    bricks; a brick whose centre stays farther than ``|size| + enough_m`` from every pose
    is left out (it is at least ``enough_m`` away).

    Example:
        >>> from stages.common import se3
        >>> S = np.stack([se3.trans(0.0, 0.0, z) for z in (0.0, 0.05, 0.1)])
        >>> round(carry_clearance_m(S, [se3.trans(0.0, 0.15, 0.0)], (0.1, 0.1, 0.1)), 6)
        0.05
    """
    import coal

    box = coal.Box(*size_m)
    reach = float(np.linalg.norm(size_m)) + enough_m
    clear = np.inf
    for T in T_world_bricks:
        T = np.asarray(T, dtype=float)
        near = S[np.linalg.norm(S[:, :3, 3] - T[:3, 3], axis=1) < reach]
        tf = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
        for A in near:
            clear = min(clear, float(coal.distance(
                box, coal.Transform3s(A[:3, :3].copy(), A[:3, 3].copy()), box, tf,
                coal.DistanceRequest(), coal.DistanceResult())))
    return clear


def pile_poses(spec: PileSpec, count: int, size_m: tuple[float, float, float],
               slots: NDArray[np.int64] | None = None) -> tuple[Array, list[str]]:
    """Poses ``T_pile_obj`` (count, 4, 4) in the pile frame, in pick order, and their labels;
    ``slots``: each pick's slot in its layer (:func:`clear_pick_slots`; None: by index)."""
    h = size_m[2]
    layer, slot = pile_slots(count, spec.rows * spec.cols)
    if slots is not None:
        slots = np.asarray(slots, dtype=np.int64)
        if slots.shape != slot.shape or any(sorted(slots[layer == q].tolist())
                                            != sorted(slot[layer == q].tolist())
                                            for q in set(layer.tolist())):
            raise ValueError("pile_poses: slots do not fill the pile's layers")
        slot = slots
    p = np.concatenate([_slot_xy(spec, size_m)[slot], (layer * h)[:, None]], axis=1)
    T = np.broadcast_to(np.eye(4), (count, 4, 4)).copy()
    T[:, :3, 3] = p
    return T, [f"layer={q},slot={s}" for q, s in zip(layer.tolist(), slot.tolist(), strict=True)]


def pile_pallet(spec: PileSpec, T_world_pile: Array, size_m: tuple[float, float, float],
                box_id: str, min_height_m: float) -> list[Box]:
    """The box the pile stands on when its bottom is above the ground (else nothing)."""
    l, b, h = size_m
    height = float(T_world_pile[2, 3]) - h / 2.0
    if height <= min_height_m:
        return []
    sx = spec.rows * (l + spec.gap_l_m) - spec.gap_l_m
    sy = spec.cols * (b + spec.gap_b_m) - spec.gap_b_m
    T = T_world_pile @ se3.trans(0.0, 0.0, -h / 2.0 - height / 2.0)
    return [Box(box_id, T, (sx, sy, height), "pile")]


def station_poses(spec: TileStackSpec, count: int) -> tuple[Array, list[str]]:
    """Poses ``T_stack_obj`` (count, 4, 4) of the tiles at pick time, in pick order, labels.

    Magazine: all at the station (identity), labels ``level=q`` with ``q = count - 1`` first
    (top first). Row: station ``s`` at ``X(s spacing)``.

    Example:
        >>> from stages.instances.params import TileStackSpec
        >>> T, labels = station_poses(TileStackSpec(mode="row", spacing_m=0.4), 2)
        >>> T[:, 0, 3].tolist(), labels
        ([0.0, 0.4], ['station=0', 'station=1'])
    """
    T = np.broadcast_to(np.eye(4), (count, 4, 4)).copy()
    if spec.mode == "row":
        T[:, 0, 3] = np.arange(count) * spec.spacing_m
        return T, [f"station={s}" for s in range(count)]
    return T, [f"level={count - 1 - q}" for q in range(count)]


def station_rails(spec: TileStackSpec, T_world_tile: Array, size_m: tuple[float, float, float],
                  box_id: str, stop: int = -1) -> list[Box]:
    """A station's rack: two rails under the tile's +-x edges (along its y), carried by two
    posts at the rails' back (+y) ends; the bottom face and the space under the tile's front
    (-y) part stay free for the vacuum pad, the hand and the arm, which come in from the front.

    Why cantilevered: with rails standing on the ground along their whole length the arm's
    forearm (panda_link5) pushed against the rail on its side on the way in (PyBullet). Put
    the station with its front (-y) towards the robot; the tile grasp's trailing edge is the
    tile's -y edge (stages.common.grasp), so the pad is the part nearest the robot.
    ``stop``: the base stop the station travels with (:class:`stages.common.scene.Box`;
    -1: fixed in the world).
    """
    l, b, h = size_m
    height = float(T_world_tile[2, 3]) - h / 2.0
    if height <= 0.0:
        return []
    w, rail_h = spec.rail_width_m, min(spec.rail_height_m, height)
    out = []
    for name, sx in (("a", -1.0), ("b", 1.0)):
        x = sx * (l / 2.0 - w / 2.0)
        T = T_world_tile @ se3.trans(x, 0.0, -h / 2.0 - rail_h / 2.0)
        out.append(Box(f"{box_id}_rail_{name}", T, (w, b, rail_h), "tile_stack", stop))
        post_h = height - rail_h
        if post_h > 0.0:
            T = T_world_tile @ se3.trans(x, b / 2.0 + w / 2.0, -h / 2.0 - rail_h - post_h / 2.0)
            out.append(Box(f"{box_id}_post_{name}", T, (w, w, post_h), "tile_stack", stop))
    return out
