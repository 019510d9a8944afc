"""Synthetic demonstrations with known answers: chains of constant screw motions.

Used by the tests and the benchmark (pure functions, seeded). Each screw is general (rotation
about an offset axis plus translation along it), a pure rotation about an offset axis, or a
pure translation; the object's origin moves at a constant speed along each screw, sampled at
``rate_hz``; consecutive screws turn the origin's direction of travel by at least
``min_turn_deg`` so every junction is a visible corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import screw, se3

Array = NDArray[np.float64]

KINDS = ("general", "rotation", "translation")


@dataclass(frozen=True, eq=False)
class ScrewChain:
    """A synthetic trajectory and its ground truth.

    Attributes:
        t_s: (N,) sample times [s].
        T_world_obj: (N, 4, 4) noisy object poses.
        T_world_obj_clean: (N, 4, 4) the same without noise.
        corners: (n_screws - 1,) sample index where each screw ends and the next begins.
        kinds: kind of each screw (``"general"``, ``"rotation"``, ``"translation"``).
        twists: (n_screws, 6) spatial twist ``[v; w]`` of each whole screw displacement.
    """

    t_s: Array
    T_world_obj: Array
    T_world_obj_clean: Array
    corners: NDArray[np.int64]
    kinds: tuple[str, ...]
    twists: Array


def _unit(rng: np.random.Generator) -> Array:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _random_screw(rng: np.random.Generator, kind: str, T_world_cur: Array,
                  size_scale: float = 1.0) -> Array:
    """Spatial twist [v; w] (full magnitude) of one random screw displacement."""
    if kind == "translation":
        return np.r_[_unit(rng) * rng.uniform(0.15, 0.35) * size_scale, np.zeros(3)]
    w = _unit(rng)
    # axis through a point at 0.12 - 0.35 m from the object's origin, perpendicular to w
    radial = np.cross(w, _unit(rng))
    radial /= np.linalg.norm(radial)
    r = T_world_cur[:3, 3] + radial * rng.uniform(0.12, 0.35) * size_scale
    theta = rng.uniform(0.5, 1.3)
    h = 0.0 if kind == "rotation" else \
        rng.choice([-1.0, 1.0]) * rng.uniform(0.08, 0.2) * size_scale / theta
    unit = np.r_[np.cross(r, w) + h * w, w]  # [m + h w; w] with m = r x w
    return unit * theta


def _path_speed_dir(xi: Array, T: Array, tau: float) -> Array:
    """Direction of travel of the origin at parameter tau along spatial twist xi from T."""
    Tt = se3.exp6(tau * xi) @ T
    p = Tt[:3, 3]
    v = xi[:3] + np.cross(xi[3:], p)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def screw_chain(
    seed: int,
    n_screws: int,
    *,
    kinds: tuple[str, ...] | None = None,
    noise_m: float = 0.0,
    noise_rad_per_m: float = 1.0,
    rate_hz: float = 90.0,
    speed_m_s: float = 0.3,
    min_turn_deg: float = 50.0,
    size_scale: float = 1.0,
) -> ScrewChain:
    """A random chain of constant screw motions.

    Args:
        seed: RNG seed (deterministic).
        n_screws: number of screws.
        kinds: kind of each screw; default random.
        noise_m: per-axis Gaussian position noise [m].
        noise_rad_per_m: rotation noise [rad] per metre of ``noise_m`` (a random rotation
            vector with per-axis std ``noise_m * noise_rad_per_m``).
        rate_hz: sample rate [Hz].
        speed_m_s: speed of the object's origin along each screw [m/s].
        min_turn_deg: least change of the origin's travel direction at each junction.
        size_scale: scales translations and axis offsets (1: 0.15-0.35 m moves, axes
            0.12-0.35 m from the object; larger gives longer screws).

    Example:
        >>> c = screw_chain(0, 3, kinds=("translation", "rotation", "general"))
        >>> c.kinds, c.corners.shape, c.T_world_obj.shape[1:]
        (('translation', 'rotation', 'general'), (2,), (4, 4))
    """
    rng = np.random.default_rng(seed)
    if kinds is None:
        kinds = tuple(str(k) for k in rng.choice(KINDS, size=n_screws))
    if len(kinds) != n_screws:
        raise ValueError("kinds must have n_screws entries")
    T_cur = se3.make_T(se3.exp_so3(rng.normal(size=3)), rng.uniform(-0.2, 0.2, size=3))
    poses = [T_cur[None]]
    corners = []
    twists = []
    n_total = 1
    prev_dir = None
    for i, kind in enumerate(kinds):
        for _ in range(200):
            xi = _random_screw(rng, kind, T_cur, size_scale)
            d0 = _path_speed_dir(xi, T_cur, 0.0)
            if prev_dir is None or np.degrees(np.arccos(np.clip(prev_dir @ d0, -1, 1))) >= \
                    min_turn_deg:
                break
        # path length of the origin: integrate speed along tau
        taus = np.linspace(0.0, 1.0, 201)
        pts = (se3.exp6(taus[:, None] * xi) @ T_cur)[:, :3, 3]
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        n = max(2, int(np.ceil(length / speed_m_s * rate_hz)))
        tau = np.arange(1, n + 1) / n
        Ts = se3.exp6(tau[:, None] * xi) @ T_cur
        poses.append(Ts)
        twists.append(xi)
        n_total += n
        if i < n_screws - 1:
            corners.append(n_total - 1)
        prev_dir = _path_speed_dir(xi, T_cur, 1.0)
        T_cur = Ts[-1]
    T_clean = np.concatenate(poses)
    N = T_clean.shape[0]
    T_noisy = T_clean.copy()
    if noise_m > 0:
        T_noisy[:, :3, 3] += rng.normal(scale=noise_m, size=(N, 3))
        dR = se3.exp_so3(rng.normal(scale=noise_m * noise_rad_per_m, size=(N, 3)))
        T_noisy[:, :3, :3] = T_noisy[:, :3, :3] @ dR
    return ScrewChain(t_s=np.arange(N) / rate_hz, T_world_obj=T_noisy, T_world_obj_clean=T_clean,
                      corners=np.array(corners, dtype=np.int64), kinds=tuple(kinds),
                      twists=np.array(twists))


def expected_kind(chain: ScrewChain, i: int) -> str:
    """Kind label of screw ``i`` as :mod:`stages.common.screw` names it."""
    return screw.screw_from_T(se3.exp6(chain.twists[i])).kind
