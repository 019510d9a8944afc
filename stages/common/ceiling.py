"""Ceiling frame geometry: a suspended T-bar grid (main runners, cross tees, flanges).

The frame frame ``F`` has its origin at the centre of the grid on the flanges' bottom plane,
z up. An ``n x m`` grid has ``n`` cells along F's x and ``m`` along F's y; cell ``(i, j)``
(0-based here) is centred at ``((i - (n-1)/2) pitch, (j - (m-1)/2) pitch, 0)``.

Each grid line is an inverted T: a horizontal flange (``face_width_m`` wide,
``flange_thickness_m`` thick, bottom at z = 0) and a vertical web above it
(``web_thickness_m`` wide, ``web_height_m`` tall, from z = flange_thickness). A tile rests on
the flanges of the four T-bars around its cell: the clear *opening* under it is
``pitch - face_width`` and the clear space between webs above the flanges is
``pitch - web_thickness``; a tile fits when ``opening < tile side < web-to-web space``.

Main runners run along F's x at the ``m + 1`` lines ``y = (j - m/2) pitch`` and are
continuous (length ``n pitch + face_width``). Cross tees run along F's y at the ``n + 1``
lines ``x = (i - n/2) pitch``, one segment per cell edge, cut to end at the runners' flange
and web faces, so that no two boxes overlap.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CeilingFrameSpec:
    """Dimensions of a T-bar ceiling grid (defaults: the bundled frame).

    Attributes:
        pitch_m: T-bar centre spacing [m].
        face_width_m: flange (face) width [m]; opening = pitch - face = 0.278 m by default.
        flange_thickness_m: flange thickness [m]; a seated tile's bottom is at this height.
        web_height_m: height of the web above the flange [m].
        web_thickness_m: web thickness [m]; web-to-web space = pitch - web = 0.310 m (4 mm
            each side of a 0.302 m tile: with 2 mm the tile, lowered along a transferred
            constant-screw segment, touched a web in simulation).

    Example:
        >>> spec = CeilingFrameSpec()
        >>> round(spec.opening_m, 3), round(spec.web_clear_m, 3)
        (0.278, 0.31)
    """

    pitch_m: float = 0.314
    face_width_m: float = 0.036
    flange_thickness_m: float = 0.003
    web_height_m: float = 0.035
    web_thickness_m: float = 0.004

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"CeilingFrameSpec.{f.name} must be a positive number, got {v}")
        if self.face_width_m >= self.pitch_m:
            raise ValueError(
                f"CeilingFrameSpec.face_width_m ({self.face_width_m}) must be smaller than "
                f"pitch_m ({self.pitch_m}): the cells would have no opening"
            )
        if self.web_thickness_m > self.face_width_m:
            raise ValueError(
                f"CeilingFrameSpec.web_thickness_m ({self.web_thickness_m}) must not exceed "
                f"face_width_m ({self.face_width_m})"
            )

    @property
    def opening_m(self) -> float:
        """Clear opening of a cell between the flanges [m]."""
        return self.pitch_m - self.face_width_m

    @property
    def web_clear_m(self) -> float:
        """Clear space between the webs above the flanges [m]."""
        return self.pitch_m - self.web_thickness_m

    def to_dict(self) -> dict[str, float]:
        """The fields as a JSON-able dict."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CeilingFrameSpec:
        """Build from a dict of field values (missing keys take defaults).

        Raises:
            ValueError: on an unknown key (the message lists the valid ones) or a bad value.
        """
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"unknown CeilingFrameSpec key(s) {unknown}; valid: {names}")
        return cls(**{k: float(v) for k, v in d.items()})


def _check_grid(n: int, m: int) -> None:
    if int(n) != n or int(m) != m or n < 1 or m < 1:
        raise ValueError(f"ceiling grid must be at least 1 x 1 cells, got {n} x {m}")


def cell_centres_frame(spec: CeilingFrameSpec, n: int, m: int) -> Array:
    """Cell centres in the frame frame on the flanges' bottom plane, order ``i * m + j``.

    Args:
        spec: frame dimensions.
        n: cells along the frame's x.
        m: cells along the frame's y.

    Returns:
        (n*m, 3) positions [m].

    Example:
        >>> cell_centres_frame(CeilingFrameSpec(), 1, 2)
        array([[ 0.   , -0.157,  0.   ],
               [ 0.   ,  0.157,  0.   ]])
    """
    _check_grid(n, m)
    ii, jj = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    x = (ii.ravel() - (n - 1) / 2.0) * spec.pitch_m
    y = (jj.ravel() - (m - 1) / 2.0) * spec.pitch_m
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def seat_poses(
    spec: CeilingFrameSpec, n: int, m: int, T_world_frame: Array, tile_size_m: tuple[float, ...]
) -> Array:
    """World poses of tiles seated in every cell, order ``i * m + j`` (i along frame x).

    A seated tile is level, its edges parallel to the T-bars, its centre at the cell centre
    and ``z = flange_thickness + tile_h / 2`` in the frame frame.

    Args:
        spec: frame dimensions.
        n: cells along the frame's x.
        m: cells along the frame's y.
        T_world_frame: (4, 4) pose of the frame frame in the world.
        tile_size_m: (l, b, h) of the tile [m].

    Returns:
        (n*m, 4, 4) ``T_world_tile`` for each cell.

    Example:
        >>> T_world_frame = se3.trans(0.5, 0.0, 0.8)
        >>> T = seat_poses(CeilingFrameSpec(), 1, 2, T_world_frame, (0.302, 0.302, 0.014))
        >>> T[1, :3, 3].round(4)
        array([0.5  , 0.157, 0.81 ])
    """
    T_world_frame = se3.check_pose(np.asarray(T_world_frame, dtype=float), "T_world_frame")
    p_frame = cell_centres_frame(spec, n, m)
    p_frame[:, 2] = spec.flange_thickness_m + float(tile_size_m[2]) / 2.0
    T_frame_tile = se3.make_T(np.broadcast_to(np.eye(3), (len(p_frame), 3, 3)), p_frame)
    return np.einsum("ij,njk->nik", T_world_frame, T_frame_tile)


def frame_boxes(spec: CeilingFrameSpec, n: int, m: int, T_world_frame: Array) -> list[Any]:
    """The frame's flanges and webs as non-overlapping boxes in the world.

    Args:
        spec: frame dimensions.
        n: cells along the frame's x.
        m: cells along the frame's y.
        T_world_frame: (4, 4) pose of the frame frame in the world.

    Returns:
        ``stages.common.scene.Box`` list: per main runner (``m + 1``) a flange and a web
        (role ``"frame_runner"``), per cross-tee segment (``(n + 1) m``) a flange and a web
        (role ``"frame_tee"``); ``2 (m + 1) + 2 (n + 1) m`` boxes.

    Example:
        >>> boxes = frame_boxes(CeilingFrameSpec(), 1, 2, np.eye(4))
        >>> len(boxes), boxes[0].id, boxes[0].size_m
        (14, 'runner_j0_flange', (0.35, 0.036, 0.003))
    """
    from stages.common.scene import Box

    _check_grid(n, m)
    T_world_frame = se3.check_pose(np.asarray(T_world_frame, dtype=float), "T_world_frame")
    p, fw, ft = spec.pitch_m, spec.face_width_m, spec.flange_thickness_m
    wh, wt = spec.web_height_m, spec.web_thickness_m
    z_flange, z_web = ft / 2.0, ft + wh / 2.0
    out: list[Box] = []

    def add(box_id: str, centre: tuple[float, float, float], size: tuple[float, float, float],
            role: str) -> None:
        T = T_world_frame @ se3.trans(*centre)
        sx, sy, sz = (round(float(v), 12) for v in size)
        out.append(Box(box_id, T, (sx, sy, sz), role))

    length_x = n * p + fw
    for j in range(m + 1):
        y = (j - m / 2.0) * p
        add(f"runner_j{j}_flange", (0.0, y, z_flange), (length_x, fw, ft), "frame_runner")
        add(f"runner_j{j}_web", (0.0, y, z_web), (length_x, wt, wh), "frame_runner")
    for i in range(n + 1):
        x = (i - n / 2.0) * p
        for j in range(m):
            y = (j - (m - 1) / 2.0) * p
            add(f"tee_i{i}_j{j}_flange", (x, y, z_flange), (fw, p - fw, ft), "frame_tee")
            add(f"tee_i{i}_j{j}_web", (x, y, z_web), (wt, p - wt, wh), "frame_tee")
    return out


def tile_fit_problem(spec: CeilingFrameSpec, tile_size_m: tuple[float, ...]) -> str | None:
    """Why a tile does not fit a cell of this frame, or ``None`` when it does.

    A tile fits when both its sides are larger than the opening (it rests on the flanges)
    and smaller than the web-to-web space (it drops between the webs).

    Example:
        >>> tile_fit_problem(CeilingFrameSpec(), (0.302, 0.302, 0.014)) is None
        True
        >>> tile_fit_problem(CeilingFrameSpec(), (0.27, 0.302, 0.014))
        'tile side 0.27 m is not larger than the opening 0.278 m: it would fall through'
    """
    for side in (float(tile_size_m[0]), float(tile_size_m[1])):
        if side <= spec.opening_m:
            return (f"tile side {side:g} m is not larger than the opening "
                    f"{spec.opening_m:.3f} m: it would fall through")
        if side >= spec.web_clear_m:
            return (f"tile side {side:g} m is not smaller than the web-to-web space "
                    f"{spec.web_clear_m:.3f} m: it cannot drop between the webs")
    if float(tile_size_m[2]) <= 0.0:
        return f"tile thickness {tile_size_m[2]} m must be positive"
    return None
