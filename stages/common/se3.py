"""SE(3) and SO(3) maths shared by every stage: the one place for it.

Conventions (docs/CONVENTIONS.md):
    * Poses are 4x4 float64 arrays. ``T_a_b`` is the pose of frame ``b`` in frame ``a``.
      Batches are (N, 4, 4).
    * Twists are ordered ``[v; w]`` (pinocchio's order). ``twist_vw_from_wv`` is the only
      converter from the ``[w; v]`` order of Modern Robotics.
    * Quaternions appear only at boundaries, with the order in the name (``quat_xyzw``).

All functions accept a single element or a batch (leading dimension) unless stated.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Below this rotation angle [rad] series expansions replace the closed forms.
SMALL_ANGLE_RAD = 1e-6
#: Below this angle [rad] the SE(3) V / V^-1 coefficients use their Taylor series: their
#: closed forms cancel catastrophically (``1 - cos``, ``th - sin``) well above 1e-6 rad.
SERIES_ANGLE_RAD = 1e-2


def hat(w: Array) -> Array:
    """Skew-symmetric matrix of a 3-vector (batched over leading axes).

    Example:
        >>> hat(np.array([1.0, 2.0, 3.0]))
        array([[ 0., -3.,  2.],
               [ 3.,  0., -1.],
               [-2.,  1.,  0.]])
    """
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W: Array) -> Array:
    """Inverse of :func:`hat` (takes the antisymmetric part)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def make_T(R: Array, p: Array) -> Array:
    """Homogeneous transform(s) from rotation(s) (...,3,3) and translation(s) (...,3)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    out = np.zeros(np.broadcast_shapes(R.shape[:-2], p.shape[:-1]) + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def inv(T: Array) -> Array:
    """Inverse of homogeneous transform(s): ``inv(T_a_b) = T_b_a``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    p = T[..., :3, 3]
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, p))


def trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Array:
    """Pure translation."""
    return make_T(np.eye(3), np.array([x, y, z], dtype=float))


def rot_z(theta_rad: float) -> Array:
    """Pure rotation about z as a 4x4 transform (the paper's R(theta))."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return make_T(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def rot_x(theta_rad: float) -> Array:
    """Pure rotation about x as a 4x4 transform."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return make_T(np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]), np.zeros(3))


def rot_y(theta_rad: float) -> Array:
    """Pure rotation about y as a 4x4 transform."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return make_T(np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]), np.zeros(3))


# ----------------------------------------------------------------------------- quaternions
def quat_wxyz_from_R(R: Array) -> Array:
    """Unit quaternion(s) ``[w, x, y, z]`` with ``w >= 0`` from rotation matrices (Shepperd)."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    d = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(d, axis=1)
    q = np.empty((R.shape[0], 4))
    for case in range(4):
        m = k == case
        if not np.any(m):
            continue
        r = R[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s,
                             (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
        elif case == 1:
            s = 2.0 * np.sqrt(max_(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2]))
            q[m] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s,
                             (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s], axis=1)
        elif case == 2:
            s = 2.0 * np.sqrt(max_(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2]))
            q[m] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                             0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(max_(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]))
            q[m] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                             (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(batch + (4,))


def max_(x: Array) -> Array:
    """Clamp at zero (guards sqrt against -1e-17)."""
    return np.maximum(x, 0.0)


def R_from_quat_wxyz(q_wxyz: Array) -> Array:
    """Rotation matrices from quaternion(s) ``[w, x, y, z]`` (normalised first)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_xyzw_from_R(R: Array) -> Array:
    """Unit quaternion(s) ``[x, y, z, w]`` with ``w >= 0``."""
    return np.roll(quat_wxyz_from_R(R), -1, axis=-1)


def R_from_quat_xyzw(q_xyzw: Array) -> Array:
    """Rotation matrices from quaternion(s) ``[x, y, z, w]``."""
    return R_from_quat_wxyz(np.roll(np.asarray(q_xyzw, dtype=float), 1, axis=-1))


# ----------------------------------------------------------------------------- SO(3)
def exp_so3(w: Array) -> Array:
    """Rotation matrix of rotation vector(s) ``w`` (axis * angle), Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = hat(w)
    small = th < SMALL_ANGLE_RAD
    th_safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(th_safe) / th_safe)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(th_safe)) / th_safe**2)
    return np.eye(3) + a * W + b * (W @ W)


def log_so3(R: Array) -> Array:
    """Rotation vector(s) of rotation matrices, angle in [0, pi], robust near 0 and pi."""
    q = quat_wxyz_from_R(R)
    qw = q[..., 0]
    qv = q[..., 1:]
    n = np.linalg.norm(qv, axis=-1)
    small = n < 1e-9
    n_safe = np.where(small, 1.0, n)
    qw_safe = np.where(small, np.maximum(qw, 1e-300), qw)
    scale = np.where(small, 2.0 / qw_safe, 2.0 * np.arctan2(n_safe, qw) / n_safe)
    return scale[..., None] * qv


def rotation_angle(R: Array) -> Array:
    """Rotation angle(s) in [0, pi]."""
    q = quat_wxyz_from_R(R)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


# ----------------------------------------------------------------------------- SE(3)
def _V_coeffs(th: Array) -> tuple[Array, Array]:
    small = th < SERIES_ANGLE_RAD
    ts = np.where(small, 1.0, th)
    t2 = th**2
    b = np.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, (1.0 - np.cos(ts)) / ts**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (ts - np.sin(ts)) / ts**3)
    return b, c


def exp6(xi_vw: Array) -> Array:
    """Exponential of twist(s) ``[v; w]`` (6,) or (N, 6) to transform(s).

    Example:
        >>> exp6(np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2])).round(6)[:3, :3]
        array([[ 0., -1.,  0.],
               [ 1.,  0.,  0.],
               [ 0.,  0.,  1.]])
    """
    xi = np.asarray(xi_vw, dtype=float)
    v, w = xi[..., :3], xi[..., 3:]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = hat(w)
    b, c = _V_coeffs(th)
    V = np.eye(3) + b * W + c * (W @ W)
    return make_T(exp_so3(w), np.einsum("...ij,...j->...i", V, v))


def log6(T: Array) -> Array:
    """Logarithm of transform(s) as twist(s) ``[v; w]``, rotation angle in [0, pi]."""
    T = np.asarray(T, dtype=float)
    w = log_so3(T[..., :3, :3])
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = hat(w)
    small = th < SERIES_ANGLE_RAD
    ts = np.where(small, 1.0, th)
    # V^-1 = I - W/2 + k W^2, k = (1 - th sin th / (2 (1 - cos th))) / th^2
    k = np.where(
        small,
        1.0 / 12.0 + th**2 / 720.0 + th**4 / 30240.0,
        (1.0 - ts * np.sin(ts) / (2.0 * (1.0 - np.cos(ts)))) / ts**2,
    )
    Vinv = np.eye(3) - 0.5 * W + k * (W @ W)
    v = np.einsum("...ij,...j->...i", Vinv, T[..., :3, 3])
    return np.concatenate([v, w], axis=-1)


def twist_vw_from_wv(xi_wv: Array) -> Array:
    """Reorder a twist from Modern Robotics' ``[w; v]`` to this project's ``[v; w]``."""
    xi = np.asarray(xi_wv, dtype=float)
    return np.concatenate([xi[..., 3:], xi[..., :3]], axis=-1)


def twist_wv_from_vw(xi_vw: Array) -> Array:
    """Reorder a twist from ``[v; w]`` to Modern Robotics' ``[w; v]``."""
    xi = np.asarray(xi_vw, dtype=float)
    return np.concatenate([xi[..., 3:], xi[..., :3]], axis=-1)


def adjoint(T: Array) -> Array:
    """6x6 adjoint of ``T`` for ``[v; w]`` twists: ``V_a = Ad(T_a_b) V_b``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., :3, 3:] = hat(p) @ R
    return out


def sclerp(T_start: Array, T_end: Array, tau: float | Array) -> Array:
    """Screw linear interpolation ``T_start exp(tau log(T_start^-1 T_end))``.

    ``tau`` may be a scalar (returns (4, 4)) or a 1-D array (returns (len(tau), 4, 4)).
    The interpolant follows one constant screw; the rotation takes the short way (angle <= pi).

    Example:
        >>> T = sclerp(np.eye(4), trans(1.0, 0.0, 0.0), 0.25)
        >>> T[:3, 3]
        array([0.25, 0.  , 0.  ])
    """
    xi = log6(inv(T_start) @ T_end)
    tau_arr = np.asarray(tau, dtype=float)
    return T_start @ exp6(tau_arr[..., None] * xi)


def spatial_twist(T_from: Array, T_to: Array) -> Array:
    """Spatial (world-frame) twist ``[v; w]`` ``log(T_to T_from^-1)`` moving ``T_from`` to
    ``T_to``."""
    return log6(T_to @ inv(T_from))


def position_distance(T_a: Array, T_b: Array) -> Array:
    """Euclidean distance [m] between the origins of poses."""
    return np.linalg.norm(np.asarray(T_a)[..., :3, 3] - np.asarray(T_b)[..., :3, 3], axis=-1)


def angle_distance(T_a: Array, T_b: Array) -> Array:
    """Relative rotation angle [rad] in [0, pi] between poses."""
    R_a = np.asarray(T_a)[..., :3, :3]
    R_b = np.asarray(T_b)[..., :3, :3]
    return rotation_angle(np.swapaxes(R_a, -1, -2) @ R_b)


def chordal_distance(T_a: Array, T_b: Array) -> Array:
    """Chordal quaternion distance ``min(|q_a - q_b|, |q_a + q_b|) = 2 sin(angle / 4)``."""
    return 2.0 * np.sin(angle_distance(T_a, T_b) / 4.0)


def check_pose(T: Array, name: str = "pose", tol: float = 1e-6) -> Array:
    """Validate a (4, 4) or (N, 4, 4) rigid transform; return it as float64 or raise ValueError."""
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: contains NaN or inf")
    R = T[..., :3, :3]
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() if T.size else 0.0
    if err > tol:
        raise ValueError(f"{name}: rotation part is not orthonormal (error {err:.2e})")
    if T.size and (np.abs(T[..., 3, :] - np.array([0, 0, 0, 1.0])).max() > tol):
        raise ValueError(f"{name}: last row is not [0, 0, 0, 1]")
    return T
