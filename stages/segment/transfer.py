"""Transfer of guiding poses to a new task instance (docs/method.md section 3):
``G' = O'_j G_rel``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.segment.model import GuidingGroup

Array = NDArray[np.float64]


class GuidingPoses(NamedTuple):
    """World-frame guiding poses of one task instance (unpacks as ``T_world_G, object_id``).

    Attributes:
        T_world_G: (M, 4, 4) the groups' poses concatenated in time order; each consecutive
            pair is one ScLERP leg (the transit between groups included).
        object_id: (M,) the object each pose is attached to.
    """

    T_world_G: Array
    object_id: tuple[str, ...]


def transfer(groups: Sequence[GuidingGroup], T_world_objects: Mapping[str, Array]) -> GuidingPoses:
    """Guiding poses for a new instance ``{"O1": T_world_O1', "O2": T_world_O2'}``.

    Each group's poses are mapped with its own object's new pose (paired by object id, not by
    list position), and the groups are concatenated in their order.

    Raises:
        KeyError: an object id of a group is missing from ``T_world_objects``.

    Example:
        >>> g = GuidingGroup("O2", np.stack([se3.trans(0, 0, 0.1), np.eye(4)]), np.array([5, 9]))
        >>> T, ids = transfer([g], {"O1": np.eye(4), "O2": se3.trans(1.0, 0, 0)})
        >>> T[:, :3, 3].tolist(), ids
        ([[1.0, 0.0, 0.1], [1.0, 0.0, 0.0]], ('O2', 'O2'))
    """
    parts: list[Array] = []
    ids: list[str] = []
    for g in groups:
        if g.object_id not in T_world_objects:
            raise KeyError(f"transfer: no pose for object {g.object_id!r}; got "
                           f"{sorted(T_world_objects)}")
        T_world_O = se3.check_pose(np.asarray(T_world_objects[g.object_id], dtype=float),
                                   f"T_world_{g.object_id}")
        parts.append(T_world_O @ g.T_obj_G)
        ids.extend([g.object_id] * g.T_obj_G.shape[0])
    T = np.concatenate(parts) if parts else np.zeros((0, 4, 4))
    return GuidingPoses(T_world_G=T, object_id=tuple(ids))


def carried_poses(T_world_G: Array, T_world_O2: Array, per_leg: int = 24) -> Array:
    """Object poses along the carried path: the guiding poses, then the goal, each leg one
    constant screw (ScLERP, as the planner moves it), ``per_leg`` poses per leg.

    Example:
        >>> S = carried_poses(np.stack([np.eye(4)]), se3.trans(0.0, 0.0, 0.1), per_leg=3)
        >>> S[:, 2, 3].round(3).tolist()
        [0.0, 0.05, 0.1]
    """
    P = [np.asarray(T) for T in T_world_G] + [np.asarray(T_world_O2)]
    out = [P[0][None]]
    for a, b in zip(P[:-1], P[1:], strict=True):
        out.append(se3.sclerp(a, b, np.linspace(0.0, 1.0, per_leg)[1:]))
    return np.concatenate(out)
