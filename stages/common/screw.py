"""Screw parameters of rigid displacements: the one place for them (paper, Section III).

A displacement ``T = (R, p)`` from the identity is a rotation ``theta`` about a fixed axis and
a translation ``h * theta`` along it (Chasles). The axis is given in Plucker coordinates:
unit direction ``w`` and moment ``m = r x w`` for any point ``r`` on it. ``h`` is the pitch
[m/rad]. Special cases:

* pure translation (``R = I``): ``h = inf``, ``m = 0``, ``theta = |p|`` [m], ``w = p / |p|``;
* no motion at all: kind ``"identity"``, ``theta = 0``, ``w = m = 0``, ``h = 0``;
* ``theta -> 0`` with ``R != I``: the parameters are computed from :func:`se3.log6`, whose
  series expansions stay accurate; below ``translation_tol_rad`` the displacement is reported
  as a pure translation;
* ``theta -> pi``: :func:`se3.log6` returns the angle in [0, pi]; at exactly pi the axis sign is
  arbitrary (both signs give the same displacement).

The screw of the motion between two poses is the *spatial* one, ``T_b T_a^-1`` (the paper's
``log(G_f G_i^-1)``), so ``w``, ``m`` are in the world frame and the axis can be drawn there.
Twists are ``[v; w]`` as everywhere in this project.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stages.common import se3

Array = NDArray[np.float64]

#: Screw kinds.
KIND_GENERAL = "general"
KIND_ROTATION = "rotation"
KIND_TRANSLATION = "translation"
KIND_IDENTITY = "identity"
KINDS = (KIND_GENERAL, KIND_ROTATION, KIND_TRANSLATION, KIND_IDENTITY)

#: Default: a rotation below this angle [rad] counts as none (pure translation).
TRANSLATION_TOL_RAD = 1e-9
#: Default: a translation along the axis below this [m] counts as none (pure rotation).
ROTATION_TOL_M = 1e-9
#: Default: a displacement below this translation [m] (and no rotation) is the identity.
IDENTITY_TOL_M = 1e-12


@dataclass(frozen=True, eq=False)
class Screw:
    """Screw parameters of one displacement.

    Attributes:
        w: (3,) unit axis direction (zeros for the identity).
        m: (3,) moment ``r x w`` of the axis (zeros for a pure translation).
        h: pitch [m/rad]; ``inf`` for a pure translation.
        theta: magnitude: rotation angle [rad] in [0, pi], or the distance [m] when ``h = inf``.
        kind: ``"general"``, ``"rotation"`` (h = 0 within tolerance), ``"translation"``
            or ``"identity"``.
    """

    w: Array
    m: Array
    h: float
    theta: float
    kind: str

    @property
    def point(self) -> Array:
        """The axis point closest to the origin, ``r = w x m`` (zeros for a translation)."""
        return np.cross(self.w, self.m)

    @property
    def translation_along_axis(self) -> float:
        """``h * theta`` [m] (``theta`` itself for a pure translation)."""
        return self.theta if self.kind == KIND_TRANSLATION else self.h * self.theta


def screw_from_T(
    T: Array,
    *,
    translation_tol_rad: float = TRANSLATION_TOL_RAD,
    rotation_tol_m: float = ROTATION_TOL_M,
    identity_tol_m: float = IDENTITY_TOL_M,
) -> Screw:
    """Screw parameters ``(w, m, h, theta, kind)`` of the displacement ``T`` from the identity.

    Args:
        T: (4, 4) rigid transform.
        translation_tol_rad: rotation angles at or below this count as a pure translation.
        rotation_tol_m: when ``|h * theta|`` is at or below this the kind is ``"rotation"``
            (the parameters are still the exact ones; only the label changes).
        identity_tol_m: a pure translation shorter than this is the identity.

    Returns:
        The :class:`Screw`.

    Example:
        A quarter turn about the vertical axis through (1, 0, 0), rising 0.1 m:

        >>> T = se3.make_T(se3.exp_so3(np.array([0, 0, np.pi / 2])), np.array([1.0, -1.0, 0.1]))
        >>> s = screw_from_T(T)
        >>> s.w.round(6), s.point.round(6) + 0.0, round(s.h * s.theta, 6), s.kind
        (array([0., 0., 1.]), array([1., 0., 0.]), 0.1, 'general')
    """
    T = se3.check_pose(T, "T")
    if T.shape != (4, 4):
        raise ValueError(f"T: expected shape (4, 4), got {T.shape}; use screws_from_T for batches")
    b = screws_from_T(
        T[None],
        translation_tol_rad=translation_tol_rad,
        rotation_tol_m=rotation_tol_m,
        identity_tol_m=identity_tol_m,
    )
    return Screw(w=b["w"][0], m=b["m"][0], h=float(b["h"][0]), theta=float(b["theta"][0]),
                 kind=str(b["kind"][0]))


def screws_from_T(
    T: Array,
    *,
    translation_tol_rad: float = TRANSLATION_TOL_RAD,
    rotation_tol_m: float = ROTATION_TOL_M,
    identity_tol_m: float = IDENTITY_TOL_M,
) -> dict[str, Array]:
    """Batch version of :func:`screw_from_T` over (N, 4, 4).

    Returns:
        dict with ``w`` (N, 3), ``m`` (N, 3), ``h`` (N,), ``theta`` (N,), ``kind`` (N,) str.

    Example:
        >>> b = screws_from_T(np.stack([se3.trans(0.0, 0.2, 0.0), se3.rot_x(0.5)]))
        >>> b["kind"].tolist(), b["h"].tolist(), b["theta"].round(6).tolist()
        (['translation', 'rotation'], [inf, 0.0], [0.2, 0.5])
    """
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    xi = se3.log6(T)
    v_th, w_th = xi[:, :3], xi[:, 3:]
    theta_rot = np.linalg.norm(w_th, axis=1)
    p = T[:, :3, 3]
    dist = np.linalg.norm(p, axis=1)

    is_trans = theta_rot <= translation_tol_rad
    rot = ~is_trans
    n = T.shape[0]
    w = np.zeros((n, 3))
    m = np.zeros((n, 3))
    h = np.zeros(n)
    theta = np.zeros(n)
    kind = np.empty(n, dtype=object)

    # rotations: unit twist [m + h w; w] = xi / theta
    th_safe = np.where(rot, theta_rot, 1.0)
    w_r = w_th / th_safe[:, None]
    v_r = v_th / th_safe[:, None]
    h_r = np.einsum("ij,ij->i", w_r, v_r)
    m_r = v_r - h_r[:, None] * w_r
    w[rot], m[rot], h[rot], theta[rot] = w_r[rot], m_r[rot], h_r[rot], theta_rot[rot]
    kind[rot] = np.where(np.abs(h_r[rot] * theta_rot[rot]) <= rotation_tol_m, KIND_ROTATION,
                         KIND_GENERAL)

    # pure translations
    moving = is_trans & (dist > identity_tol_m)
    d_safe = np.where(moving, dist, 1.0)
    w[moving] = p[moving] / d_safe[moving, None]
    h[is_trans] = np.inf
    theta[moving] = dist[moving]
    kind[moving] = KIND_TRANSLATION
    still = is_trans & ~moving
    h[still] = 0.0
    kind[still] = KIND_IDENTITY
    return {"w": w, "m": m, "h": h, "theta": theta, "kind": kind.astype(str)}


def screw_between(T_world_a: Array, T_world_b: Array, **tols: float) -> Screw:
    """Screw of the motion from pose ``a`` to pose ``b``, in the world frame.

    It is the screw of the spatial displacement ``T_world_b T_world_a^-1`` (paper:
    ``log(G_f G_i^-1)``); ScLERP between the two poses moves along it.

    Example:
        >>> s = screw_between(se3.trans(1.0, 0.0, 0.0), se3.trans(1.0, 0.0, 0.0) @ se3.rot_z(0.3))
        >>> s.kind, s.w.tolist(), (s.point.round(6) + 0.0).tolist(), round(s.theta, 6)
        ('rotation', [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 0.3)
    """
    return screw_from_T(np.asarray(T_world_b) @ se3.inv(T_world_a), **tols)


def screws_between(T_world_a: Array, T_world_b: Array, **tols: float) -> dict[str, Array]:
    """Batch version of :func:`screw_between` over (N, 4, 4) pairs."""
    return screws_from_T(np.asarray(T_world_b) @ se3.inv(T_world_a), **tols)


def unit_twist(screw: Screw) -> Array:
    """Unit twist ``[v; w]`` of a screw: ``[m + h w; w]``, or ``[w; 0]`` for a translation.

    ``exp6(unit_twist(s) * s.theta)`` is the displacement (paper, Eq. unit twist).

    Example:
        >>> unit_twist(Screw(np.array([0, 0, 1.0]), np.zeros(3), np.inf, 2.0, "translation"))
        array([0., 0., 1., 0., 0., 0.])
    """
    if screw.kind == KIND_TRANSLATION or not np.isfinite(screw.h):
        return np.concatenate([screw.w, np.zeros(3)])
    return np.concatenate([screw.m + screw.h * screw.w, screw.w])


def T_from_screw(screw: Screw, theta: float | None = None) -> Array:
    """The displacement ``exp(unit_twist * theta)`` (default: the screw's own ``theta``).

    Example:
        >>> s = screw_from_T(se3.trans(0.0, 0.0, 0.5) @ se3.rot_z(1.0))
        >>> bool(np.allclose(T_from_screw(s), se3.trans(0.0, 0.0, 0.5) @ se3.rot_z(1.0)))
        True
    """
    th = screw.theta if theta is None else float(theta)
    return se3.exp6(unit_twist(screw) * th)


def screw_from_T_paper(T: Array) -> tuple[Array, Array, float, float]:
    """The paper's closed form (Section III), kept as an independent check of :func:`screw_from_T`.

    For ``R != I``: ``w``, ``theta`` from the rotation, ``v = [(I - R) [w] + theta w w^T]^-1 p``,
    ``h = w . v``, ``m = v - h w``. Not for ``R = I`` (raises ``ValueError``).

    Returns:
        ``(w, m, h, theta)``.

    Example:
        >>> w, m, h, th = screw_from_T_paper(se3.trans(0.0, 0.0, 0.2) @ se3.rot_z(0.5))
        >>> w.round(6).tolist(), round(h, 6), round(th, 6)
        ([0.0, 0.0, 1.0], 0.4, 0.5)
    """
    T = np.asarray(T, dtype=float)
    rv = se3.log_so3(T[:3, :3])
    theta = float(np.linalg.norm(rv))
    if theta <= 0.0:
        raise ValueError("screw_from_T_paper: R = I (pure translation) has no finite pitch")
    w = rv / theta
    A = (np.eye(3) - T[:3, :3]) @ se3.hat(w) + theta * np.outer(w, w)
    v = np.linalg.solve(A, T[:3, 3])
    h = float(w @ v)
    return w, v - h * w, h, theta
