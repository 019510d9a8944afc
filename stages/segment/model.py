"""Data types of the segment stage (the segment -> plan contract of docs/ARCHITECTURE.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Object ids of a task instance.
OBJECT_IDS = ("O1", "O2")


@dataclass(frozen=True, eq=False)
class Segment:
    """One constant screw motion of the demonstration, from sample ``start_index`` to ``end_index``.

    Attributes:
        index: 0-based position in the segmentation.
        start_index: demonstration sample where it starts (== previous segment's end).
        end_index: demonstration sample where it ends.
        start_time_s: ``t_s[start_index]`` [s].
        end_time_s: ``t_s[end_index]`` [s].
        T_world_start: (4, 4) object pose at the start.
        T_world_end: (4, 4) object pose at the end.
        w: (3,) world-frame screw axis direction of ``T_world_end T_world_start^-1``.
        m: (3,) world-frame moment of the axis (zeros for a pure translation).
        h: pitch [m/rad]; ``inf`` for a pure translation.
        theta: rotation [rad], or translation distance [m] when ``kind == "translation"``.
        kind: ``"general"``, ``"rotation"``, ``"translation"`` or ``"identity"``.
        fit_pos_m: largest position distance of the segment's samples from its ScLERP [m].
        fit_angle_rad: largest rotation angle between a sample and its nearest ScLERP pose.
    """

    index: int
    start_index: int
    end_index: int
    start_time_s: float
    end_time_s: float
    T_world_start: Array
    T_world_end: Array
    w: Array
    m: Array
    h: float
    theta: float
    kind: str
    fit_pos_m: float
    fit_angle_rad: float

    @property
    def point(self) -> Array:
        """Point of the screw axis closest to the world origin (``w x m``)."""
        return np.cross(self.w, self.m)

    @property
    def duration_s(self) -> float:
        """Length of the segment [s]."""
        return self.end_time_s - self.start_time_s


@dataclass(frozen=True, eq=False)
class GuidingGroup:
    """Key-segment poses near one object, stored relative to it.

    Attributes:
        object_id: ``"O1"`` or ``"O2"``.
        T_obj_G: (K, 4, 4) guiding poses in the object's frame, ``O_j^-1 G_k``.
        sample_index: (K,) demonstration sample index of each guiding pose.
    """

    object_id: str
    T_obj_G: Array
    sample_index: NDArray[np.int64]

    def __post_init__(self) -> None:
        if self.object_id not in OBJECT_IDS:
            raise ValueError(f"object_id must be one of {OBJECT_IDS}, got {self.object_id!r}")
        if self.T_obj_G.ndim != 3 or self.T_obj_G.shape[1:] != (4, 4):
            raise ValueError(f"T_obj_G must be (K, 4, 4), got {self.T_obj_G.shape}")
        if self.sample_index.shape != (self.T_obj_G.shape[0],):
            raise ValueError("sample_index must have one entry per guiding pose")


@dataclass(frozen=True, eq=False)
class Roi:
    """Region of interest: a ball around an object's position."""

    object_id: str
    center_m: Array
    radius_m: float


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Result of the segment stage for one recording.

    Attributes:
        name: recording name.
        segments: the constant screw segments, in time order, contiguous.
        groups: the guiding-pose groups, in time order (at most one per object).
        rois: the regions of interest used.
        T_world_objects: the demonstration's task instance, ``{"O1": (4,4), "O2": (4,4)}``.
        kept_index: (M,) samples kept by the pre-filter (what the greedy saw).
        stats: counts and timings (JSON-able): nearest calls, mode, n_samples, ...
    """

    name: str
    segments: list[Segment]
    groups: list[GuidingGroup]
    rois: list[Roi]
    T_world_objects: dict[str, Array]
    kept_index: NDArray[np.int64]
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def sparse_index(self) -> NDArray[np.int64]:
        """Sample indices of the sparse poses D_1, E_1, ..., E_u."""
        if not self.segments:
            return np.zeros(0, dtype=np.int64)
        return np.array([self.segments[0].start_index] + [s.end_index for s in self.segments],
                        dtype=np.int64)

    @property
    def boundaries(self) -> NDArray[np.int64]:
        """End sample index of every segment."""
        return np.array([s.end_index for s in self.segments], dtype=np.int64)
