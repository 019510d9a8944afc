"""Source conventions -> the canonical frame (right-handed, Z up, metres, seconds).

A source frame convention is an *axis map*: which signed source axis becomes each canonical
axis. ``"x,z,y"`` (Unity) means canonical x = source x, canonical y = source z, canonical
z = source y. Named conventions:

=============  =====================================  ==========  =========
name           source axes                            axis map    handed
=============  =====================================  ==========  =========
``rh_z_up``    x, y, z up (ROS, this project)         ``x,y,z``   right
``rh_y_up``    x right, y up, z back (OpenGL, mocap)  ``x,-z,y``  right
``unity``      x right, y up, z forward               ``x,z,y``   left
``unreal``     x forward, y right, z up               ``x,-y,z``  left
=============  =====================================  ==========  =========

With ``C`` the 3x3 signed permutation (``p_canonical = C p_source``), a source pose
``(R_s, p_s)`` becomes ``(C R_s C^T, C p_s)``: the object's local axes are mapped with the same
``C`` as the world's, so a Unity object whose local Y is its height gets canonical z = height.
For a left-handed source (``det C = -1``) ``C R C^T`` is still a proper rotation; on
quaternions the map is ``q_c = (w, det(C) C v)``, which keeps the norm (cleaning checks it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Named frame conventions -> axis maps.
FRAME_CONVENTIONS = {
    "rh_z_up": "x,y,z",
    "rh_y_up": "x,-z,y",
    "unity": "x,z,y",
    "lh_y_up": "x,z,y",
    "unreal": "x,-y,z",
    "lh_z_up": "x,-y,z",
}

#: Length units -> metres.
LENGTH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: Time units -> seconds (``ticks`` = .NET ticks of 100 ns).
TIME_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "ticks": 1e-7}


def axis_map_matrix(convention: str) -> Array:
    """The 3x3 matrix ``C`` with ``p_canonical = C p_source`` for a convention or axis map.

    Args:
        convention: a name of :data:`FRAME_CONVENTIONS` or an axis map such as ``"x,-z,y"``.

    Raises:
        ValueError: not a known name and not a valid signed permutation of x, y, z.

    Example:
        >>> axis_map_matrix("unity")
        array([[1., 0., 0.],
               [0., 0., 1.],
               [0., 1., 0.]])
    """
    spec = FRAME_CONVENTIONS.get(convention, convention)
    parts = [s.strip() for s in spec.split(",")]
    C = np.zeros((3, 3))
    used = set()
    if len(parts) != 3:
        raise ValueError(_bad_convention(convention))
    for row, part in enumerate(parts):
        sign = -1.0 if part.startswith("-") else 1.0
        axis = part.lstrip("+-")
        if axis not in ("x", "y", "z") or axis in used:
            raise ValueError(_bad_convention(convention))
        used.add(axis)
        C[row, "xyz".index(axis)] = sign
    return C


def _bad_convention(convention: str) -> str:
    return (f"unknown frame convention {convention!r}; use one of {sorted(FRAME_CONVENTIONS)} "
            "or an axis map like 'x,-z,y'")


def convert_positions(p_source: Array, C: Array, length_scale_m: float) -> Array:
    """Positions (N, 3) in source axes and units -> canonical metres.

    Example:
        >>> convert_positions(np.array([[100.0, 200.0, 300.0]]), axis_map_matrix("unreal"), 0.01)
        array([[ 1., -2.,  3.]])
    """
    return (np.asarray(p_source, dtype=float) @ C.T) * float(length_scale_m)


def convert_quat_wxyz(q_source_wxyz: Array, C: Array) -> Array:
    """Quaternions ``[w, x, y, z]`` in source axes -> canonical axes (norm preserved).

    The rotation ``R_s`` becomes ``C R_s C^T``, i.e. ``q_c = (w, det(C) C v)``.

    Example:
        >>> q = np.array([[np.cos(0.5), 0.0, np.sin(0.5), 0.0]])  # 1 rad about Unity's up (y)
        >>> convert_quat_wxyz(q, axis_map_matrix("unity")).round(4)  # -1 rad about z (left->right)
        array([[ 0.8776, -0.    , -0.    , -0.4794]])
    """
    q = np.asarray(q_source_wxyz, dtype=float)
    out = np.empty_like(q)
    out[:, 0] = q[:, 0]
    out[:, 1:] = np.linalg.det(C) * (q[:, 1:] @ C.T)
    return out


def unreal_rotator_to_quat_wxyz(pitch_deg: Array, yaw_deg: Array, roll_deg: Array) -> Array:
    """Unreal Engine ``FRotator`` (degrees) -> quaternion ``[w, x, y, z]`` in *Unreal's* axes.

    Unreal's rotation matrix (``FRotationMatrix``, Engine/Source/Runtime/Core/Public/Math/
    RotationTranslationMatrix.h) for a rotator (Pitch P, Yaw Y, Roll R) has as its rows the
    images of the local X, Y, Z axes (Unreal multiplies row vectors)::

        X' = ( cP cY,              cP sY,              sP    )
        Y' = ( sR sP cY - cR sY,   sR sP sY + cR cY,  -sR cP )
        Z' = (-(cR sP cY + sR sY), cY sR - cR sP sY,   cR cP )

    so in column form ``R = Rz(Y) Ry(-P) Rx(-R)`` (numerically, in Unreal's left-handed
    x forward, y right, z up axes): roll about the forward axis first, then pitch, then yaw.
    Positive pitch raises the nose (X toward +Z), positive yaw turns X toward +Y (clockwise
    seen from above), positive roll lowers the right wing (Y toward -Z). The result still has
    to go through :func:`convert_quat_wxyz` with the ``unreal`` axis map.

    Example:
        >>> unreal_rotator_to_quat_wxyz(np.array([0.0]), np.array([90.0]), np.array([0.0])).round(4)
        array([[ 0.7071, -0.    , -0.    ,  0.7071]])
    """
    from stages.common import se3

    P, Y, Rl = (np.radians(np.asarray(a, dtype=float)) for a in (pitch_deg, yaw_deg, roll_deg))
    sP, cP, sY, cY, sR, cR = np.sin(P), np.cos(P), np.sin(Y), np.cos(Y), np.sin(Rl), np.cos(Rl)
    M = np.empty(P.shape + (3, 3))  # rows = images of local axes (Unreal's row-vector form)
    M[..., 0, 0], M[..., 0, 1], M[..., 0, 2] = cP * cY, cP * sY, sP
    M[..., 1, 0] = sR * sP * cY - cR * sY
    M[..., 1, 1] = sR * sP * sY + cR * cY
    M[..., 1, 2] = -sR * cP
    M[..., 2, 0] = -(cR * sP * cY + sR * sY)
    M[..., 2, 1] = cY * sR - cR * sP * sY
    M[..., 2, 2] = cR * cP
    return se3.quat_wxyz_from_R(np.swapaxes(M, -1, -2))


def quat_wxyz_to_unreal_rotator(q_wxyz: Array) -> tuple[Array, Array, Array]:
    """Inverse of :func:`unreal_rotator_to_quat_wxyz`: (pitch, yaw, roll) in degrees.

    Used by the virtual demonstrator to write Unreal-style exports. Pitch in [-90, 90].

    Example:
        >>> q = unreal_rotator_to_quat_wxyz(np.array([10.0]), np.array([20.0]), np.array([30.0]))
        >>> [round(float(a[0]), 6) for a in quat_wxyz_to_unreal_rotator(q)]
        [10.0, 20.0, 30.0]
    """
    from stages.common import se3

    R = se3.R_from_quat_wxyz(np.asarray(q_wxyz, dtype=float))
    M = np.swapaxes(R, -1, -2)
    pitch = np.degrees(np.arcsin(np.clip(M[..., 0, 2], -1.0, 1.0)))
    yaw = np.degrees(np.arctan2(M[..., 0, 1], M[..., 0, 0]))
    roll = np.degrees(np.arctan2(-M[..., 1, 2], M[..., 2, 2]))
    return pitch, yaw, roll
