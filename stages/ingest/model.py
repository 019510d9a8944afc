"""Data types of the ingest stage (pure-core types; ``Demonstration`` is read by segment).

``Demonstration`` is the contract of docs/ARCHITECTURE.md. ``PoseStream`` is what every reader
returns: samples already in the canonical frame (right-handed, Z up, metres, seconds), with the
source line (or message index) of each sample so later checks can point at the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.task import TASK_KINDS  # the kinds a recording can demonstrate

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One cleaned demonstration in the canonical world frame (right-handed, Z up, m, s).

    Attributes:
        name: recording folder name, e.g. ``"brick_demo_1"``.
        task_kind: ``"brick"`` or ``"tile"``.
        object_size_m: (3,) object extents (l, b, h) along the object frame's x, y, z [m].
        t_s: (N,) sample times [s], strictly increasing, ``t_s[0] == 0``.
        T_world_obj: (N, 4, 4) object poses.
        T_world_O1: (4, 4) the task instance's initial object pose (pile / stand).
        T_world_O2: (4, 4) the final object pose (in the wall / seated in the frame).
        T_world_ref: (4, 4) the reference object's pose: the brick it was placed against, or
            the ceiling frame's frame (``stages.common.ceiling`` conventions).
        frame: tile only: the ceiling frame the demo was made for, as
            ``stages.common.ceiling.CeilingFrameSpec`` fields; ``None`` for a brick.
        cleaning: counts of what cleaning did (see :func:`stages.ingest.clean.clean`).
        source_format: the reader that produced it (``"csv"``, ``"unity_log"``, ...).
    """

    name: str
    task_kind: str
    object_size_m: Array
    t_s: Array
    T_world_obj: Array
    T_world_O1: Array
    T_world_O2: Array
    T_world_ref: Array
    frame: dict[str, float] | None
    cleaning: dict[str, Any]
    source_format: str

    def __post_init__(self) -> None:
        if self.task_kind not in TASK_KINDS:
            raise ValueError(f"task_kind must be one of {TASK_KINDS}, got {self.task_kind!r}")
        n = len(self.t_s)
        if self.T_world_obj.shape != (n, 4, 4):
            raise ValueError(f"T_world_obj must be ({n}, 4, 4), got {self.T_world_obj.shape}")
        if self.object_size_m.shape != (3,):
            raise ValueError(f"object_size_m must be (3,), got {self.object_size_m.shape}")

    @property
    def duration_s(self) -> float:
        """Length of the demonstration [s]."""
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0


@dataclass(frozen=True, eq=False)
class PoseStream:
    """Samples of one pose stream, converted to the canonical frame but not yet cleaned.

    Attributes:
        t_s: (N,) times [s] on the source's clock (not shifted to start at 0).
        position_m: (N, 3) object positions [m], canonical world frame.
        quat_wxyz: (N, 4) object orientations, canonical frame, *as read* (not normalised,
            signs not made continuous): cleaning needs the raw norms.
        line: (N,) 1-based source line of each sample (message index + 1 for MCAP).
        source_file: path of the file read (for error messages).
        source_format: reader name.
        warnings: human-readable notes (e.g. a truncated last line that was dropped).
        dropped_lines: source lines that were read but discarded by the reader.
        unit_label: what ``line`` counts: ``"line"`` (text) or ``"message"`` (MCAP).
    """

    t_s: Array
    position_m: Array
    quat_wxyz: Array
    line: NDArray[np.int64]
    source_file: str
    source_format: str
    warnings: tuple[str, ...] = ()
    dropped_lines: tuple[int, ...] = field(default=())
    unit_label: str = "line"

    def where(self, k: int) -> str:
        """Location of sample ``k`` in the source, e.g. ``"line 12"``."""
        return f"{self.unit_label} {int(self.line[k])}"

    def __len__(self) -> int:
        return len(self.t_s)


def poses_from_pq(position_m: Array, quat_wxyz: Array) -> Array:
    """(N, 4, 4) poses from positions and quaternions ``[w, x, y, z]`` (the one place this is done).

    Using a single function for this in the core and in :func:`stages.ingest.io.read_demonstration`
    makes the MCAP round trip exact.

    Example:
        >>> poses_from_pq(np.array([[1.0, 2.0, 3.0]]), np.array([[1.0, 0.0, 0.0, 0.0]]))[0, :3, 3]
        array([1., 2., 3.])
    """
    return se3.make_T(se3.R_from_quat_wxyz(quat_wxyz), np.asarray(position_m, dtype=float))
