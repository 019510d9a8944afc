"""Compiled (numba, ``cache=True``) inner loop of the ScLERP + RMRC planner, Modes 1 and 2.

The kinematics run over the chain exported by :meth:`stages.common.robot.PandaModel.chain`
(joint placements, joint axes, tool placement: a local product of exponentials), so the
kernel and pinocchio describe the same robot; ``tests/test_plan_kernels.py`` checks FK and the
spatial Jacobian against pinocchio to 1e-12. The SEW angle and ``J_psi`` are
:mod:`stages.common.sew`'s own functions (``register_jitable``), compiled into these kernels.

Compiled-only helpers (4x4 logarithm, Cholesky of the 6x6 / 7x7 normal matrices) are the
scalar forms of what :mod:`stages.common.se3` and numpy do on batches; they exist because a
numpy call on a 6x6 matrix costs microseconds of overhead, the whole budget of one planner
step.

The planner (:func:`plan_leg`) takes its robot and options as typed named tuples
(:class:`Chain`, :class:`Mode1Options`, :class:`Mode2Options`, :class:`LegBuffers`; numba
compiles them as structs) and runs the paper's Algorithm 1 as named steps:
:func:`start_leg` (the leg's screw), ``getFK`` and the error to the goal (written out in the loop),
:func:`aim_at_screw` and :func:`mode1_step` (Mode 1, a damped step near singularities,
:func:`damped_solve`), :func:`off_screw` (the screw tolerance), :func:`on_joint_limit` (the
``ReachedJointLimit`` branch: :func:`fit_within_limits` shortens the step, or
:func:`sew_change` = ``calculateSEWChange`` starts a Mode 2 episode, :func:`mode2_episode` /
:func:`sew_self_motion` / :func:`self_motion_step`) and :func:`take_step`. The loop's arrays
are unpacked from :class:`Work` into locals once per leg: a field read from a named tuple
costs a reference count, too much at every step.

The first call compiles (a few seconds) and writes numba's on-disk cache next to this file;
later processes load it in well under a second.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from stages.common import sew as _sew

# Status codes returned by :func:`plan_leg` (mapped to names in stages.plan.rmrc).
STATUS_SUCCESS = 0
STATUS_ITERATION_CAP = 1
STATUS_JOINT_LIMIT = 2
STATUS_MODE2_BLOCKED = 3  # two or more joints at limits: no self-motion helps
STATUS_SINGULAR = 4
STATUS_BAD_INPUT = 5
STATUS_OFF_SCREW = 6  # the tool left the leg's screw (near a singularity)

_sew_from_frames = _sew.sew_from_frames  # register_jitable: inlined into the kernels


# ----------------------------------------------------------------------------- kinematics
@njit(cache=True)
def _rot_axis(axis: np.ndarray, q: float, out: np.ndarray) -> None:
    """Rodrigues rotation about a unit axis into out (3, 3)."""
    c = np.cos(q)
    s = np.sin(q)
    v = 1.0 - c
    x, y, z = axis[0], axis[1], axis[2]
    out[0, 0] = c + x * x * v
    out[0, 1] = x * y * v - z * s
    out[0, 2] = x * z * v + y * s
    out[1, 0] = y * x * v + z * s
    out[1, 1] = c + y * y * v
    out[1, 2] = y * z * v - x * s
    out[2, 0] = z * x * v - y * s
    out[2, 1] = z * y * v + x * s
    out[2, 2] = c + z * z * v


@njit(cache=True)
def fk_frames(q, placements, axes, T_last_tcp, Tj, T_tcp):
    """Joint frames ``Tj`` (n, 4, 4) (after each joint's rotation) and tool pose ``T_tcp``.

    ``Tj[i] = Tj[i-1] @ placements[i] @ Rot(axes[i], q[i])``; a joint about its own z axis
    (every Panda joint) takes a fast path that mixes two columns instead of a 3x3 product.
    """
    n = q.shape[0]
    R = np.empty((3, 3))
    B = np.empty((3, 4))
    for i in range(n):
        P = placements[i]
        if i == 0:
            for r in range(3):
                for c in range(4):
                    B[r, c] = P[r, c]
        else:
            for r in range(3):
                a0, a1, a2, a3 = Tj[i - 1, r, 0], Tj[i - 1, r, 1], Tj[i - 1, r, 2], Tj[i - 1, r, 3]
                for c in range(4):
                    B[r, c] = a0 * P[0, c] + a1 * P[1, c] + a2 * P[2, c]
                B[r, 3] += a3
        ax = axes[i]
        if ax[0] == 0.0 and ax[1] == 0.0 and ax[2] == 1.0:
            c_ = np.cos(q[i])
            s_ = np.sin(q[i])
            for r in range(3):
                b0, b1 = B[r, 0], B[r, 1]
                Tj[i, r, 0] = c_ * b0 + s_ * b1
                Tj[i, r, 1] = c_ * b1 - s_ * b0
                Tj[i, r, 2] = B[r, 2]
                Tj[i, r, 3] = B[r, 3]
        else:
            _rot_axis(ax, q[i], R)
            for r in range(3):
                for c in range(3):
                    Tj[i, r, c] = B[r, 0] * R[0, c] + B[r, 1] * R[1, c] + B[r, 2] * R[2, c]
                Tj[i, r, 3] = B[r, 3]
        Tj[i, 3, 0] = 0.0
        Tj[i, 3, 1] = 0.0
        Tj[i, 3, 2] = 0.0
        Tj[i, 3, 3] = 1.0
    L = n - 1
    for r in range(3):
        for c in range(4):
            T_tcp[r, c] = (Tj[L, r, 0] * T_last_tcp[0, c] + Tj[L, r, 1] * T_last_tcp[1, c]
                           + Tj[L, r, 2] * T_last_tcp[2, c])
        T_tcp[r, 3] += Tj[L, r, 3]
    T_tcp[3, 0] = 0.0
    T_tcp[3, 1] = 0.0
    T_tcp[3, 2] = 0.0
    T_tcp[3, 3] = 1.0


@njit(cache=True)
def jacobian_spatial(Tj, axes, J):
    """Spatial Jacobian (6, n) ``[v; w]``: ``w_j = R_j a_j``, ``v_j = p_j x w_j`` (joint frames)."""
    n = Tj.shape[0]
    for j in range(n):
        a = axes[j]
        wx = Tj[j, 0, 0] * a[0] + Tj[j, 0, 1] * a[1] + Tj[j, 0, 2] * a[2]
        wy = Tj[j, 1, 0] * a[0] + Tj[j, 1, 1] * a[1] + Tj[j, 1, 2] * a[2]
        wz = Tj[j, 2, 0] * a[0] + Tj[j, 2, 1] * a[1] + Tj[j, 2, 2] * a[2]
        px, py, pz = Tj[j, 0, 3], Tj[j, 1, 3], Tj[j, 2, 3]
        J[0, j] = py * wz - pz * wy
        J[1, j] = pz * wx - px * wz
        J[2, j] = px * wy - py * wx
        J[3, j] = wx
        J[4, j] = wy
        J[5, j] = wz


@njit(cache=True)
def fk_tool(q, placements, axes, T_last_tcp):
    """Tool pose (4, 4) at ``q`` (allocating convenience wrapper, for tests and batches)."""
    Tj = np.empty((q.shape[0], 4, 4))
    T = np.empty((4, 4))
    fk_frames(q, placements, axes, T_last_tcp, Tj, T)
    return T


@njit(cache=True)
def fk_tool_batch(Q, placements, axes, T_last_tcp):
    """Tool poses (N, 4, 4) for joint vectors (N, n)."""
    N = Q.shape[0]
    out = np.empty((N, 4, 4))
    Tj = np.empty((Q.shape[1], 4, 4))
    T = np.empty((4, 4))
    for k in range(N):
        fk_frames(Q[k], placements, axes, T_last_tcp, Tj, T)
        out[k] = T
    return out


@njit(cache=True)
def jacobian_at(q, placements, axes, T_last_tcp):
    """Spatial Jacobian (6, n) at ``q`` (allocating wrapper)."""
    Tj = np.empty((q.shape[0], 4, 4))
    T = np.empty((4, 4))
    fk_frames(q, placements, axes, T_last_tcp, Tj, T)
    J = np.empty((6, q.shape[0]))
    jacobian_spatial(Tj, axes, J)
    return J


# ----------------------------------------------------------------------------- SE(3) scalar
@njit(cache=True)
def log6_rel(T_a, T_b, xi):
    """Body twist ``xi = log(inv(T_a) @ T_b)`` ([v; w]); returns the rotation angle [rad]."""
    # D = inv(T_a) T_b
    D = np.empty((3, 3))
    p = np.empty(3)
    for r in range(3):
        for c in range(3):
            D[r, c] = T_a[0, r] * T_b[0, c] + T_a[1, r] * T_b[1, c] + T_a[2, r] * T_b[2, c]
        p[r] = (
            T_a[0, r] * (T_b[0, 3] - T_a[0, 3])
            + T_a[1, r] * (T_b[1, 3] - T_a[1, 3])
            + T_a[2, r] * (T_b[2, 3] - T_a[2, 3])
        )
    # rotation log via the quaternion (robust near 0 and pi)
    tr = D[0, 0] + D[1, 1] + D[2, 2]
    if tr > D[0, 0] and tr > D[1, 1] and tr > D[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + tr, 0.0))
        qw = 0.25 * s
        qx = (D[2, 1] - D[1, 2]) / s
        qy = (D[0, 2] - D[2, 0]) / s
        qz = (D[1, 0] - D[0, 1]) / s
    elif D[0, 0] >= D[1, 1] and D[0, 0] >= D[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + D[0, 0] - D[1, 1] - D[2, 2], 0.0))
        qw = (D[2, 1] - D[1, 2]) / s
        qx = 0.25 * s
        qy = (D[0, 1] + D[1, 0]) / s
        qz = (D[0, 2] + D[2, 0]) / s
    elif D[1, 1] >= D[2, 2]:
        s = 2.0 * np.sqrt(max(1.0 + D[1, 1] - D[0, 0] - D[2, 2], 0.0))
        qw = (D[0, 2] - D[2, 0]) / s
        qx = (D[0, 1] + D[1, 0]) / s
        qy = 0.25 * s
        qz = (D[1, 2] + D[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(max(1.0 + D[2, 2] - D[0, 0] - D[1, 1], 0.0))
        qw = (D[1, 0] - D[0, 1]) / s
        qx = (D[0, 2] + D[2, 0]) / s
        qy = (D[1, 2] + D[2, 1]) / s
        qz = 0.25 * s
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    nv = np.sqrt(qx * qx + qy * qy + qz * qz)
    th = 2.0 * np.arctan2(nv, qw)
    if nv < 1e-12:
        k = 2.0 / max(qw, 1e-300)
    else:
        k = th / nv
    wx, wy, wz = k * qx, k * qy, k * qz
    # V^-1 = I - W/2 + c W^2
    if th < 1e-6:
        cc = 1.0 / 12.0 + th * th / 720.0
    else:
        cc = (1.0 - th * np.sin(th) / (2.0 * (1.0 - np.cos(th)))) / (th * th)
    # W p and W W p
    a0 = wy * p[2] - wz * p[1]
    a1 = wz * p[0] - wx * p[2]
    a2 = wx * p[1] - wy * p[0]
    b0 = wy * a2 - wz * a1
    b1 = wz * a0 - wx * a2
    b2 = wx * a1 - wy * a0
    xi[0] = p[0] - 0.5 * a0 + cc * b0
    xi[1] = p[1] - 0.5 * a1 + cc * b1
    xi[2] = p[2] - 0.5 * a2 + cc * b2
    xi[3] = wx
    xi[4] = wy
    xi[5] = wz
    return th


@njit(cache=True)
def exp6_into(xi, out):
    """``out = exp([v; w])`` (4, 4), series forms below 1e-6 rad."""
    wx, wy, wz = xi[3], xi[4], xi[5]
    th = np.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-6:
        a = 1.0 - th * th / 6.0
        b = 0.5 - th * th / 24.0
        c = 1.0 / 6.0 - th * th / 120.0
    else:
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / (th * th)
        c = (th - np.sin(th)) / (th * th * th)
    W = np.empty((3, 3))
    W[0, 0] = 0.0
    W[0, 1] = -wz
    W[0, 2] = wy
    W[1, 0] = wz
    W[1, 1] = 0.0
    W[1, 2] = -wx
    W[2, 0] = -wy
    W[2, 1] = wx
    W[2, 2] = 0.0
    for r in range(3):
        for k in range(3):
            W2 = W[r, 0] * W[0, k] + W[r, 1] * W[1, k] + W[r, 2] * W[2, k]
            eye = 1.0 if r == k else 0.0
            out[r, k] = eye + a * W[r, k] + b * W2
    for r in range(3):
        s = 0.0
        for k in range(3):
            W2 = W[r, 0] * W[0, k] + W[r, 1] * W[1, k] + W[r, 2] * W[2, k]
            eye = 1.0 if r == k else 0.0
            s += (eye + b * W[r, k] + c * W2) * xi[k]
        out[r, 3] = s
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def matmul4(A, B, out):
    """``out = A @ B`` for homogeneous 4x4 transforms (out must not alias A or B)."""
    for r in range(3):
        for c in range(4):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]
        out[r, 3] += A[r, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def adjoint_apply(T, xi, out, scale):
    """``out = scale * Ad(T) xi`` for [v; w] twists (body -> spatial)."""
    w0 = T[0, 0] * xi[3] + T[0, 1] * xi[4] + T[0, 2] * xi[5]
    w1 = T[1, 0] * xi[3] + T[1, 1] * xi[4] + T[1, 2] * xi[5]
    w2 = T[2, 0] * xi[3] + T[2, 1] * xi[4] + T[2, 2] * xi[5]
    v0 = T[0, 0] * xi[0] + T[0, 1] * xi[1] + T[0, 2] * xi[2]
    v1 = T[1, 0] * xi[0] + T[1, 1] * xi[1] + T[1, 2] * xi[2]
    v2 = T[2, 0] * xi[0] + T[2, 1] * xi[1] + T[2, 2] * xi[2]
    px, py, pz = T[0, 3], T[1, 3], T[2, 3]
    out[0] = scale * (v0 + py * w2 - pz * w1)
    out[1] = scale * (v1 + pz * w0 - px * w2)
    out[2] = scale * (v2 + px * w1 - py * w0)
    out[3] = scale * w0
    out[4] = scale * w1
    out[5] = scale * w2


# ----------------------------------------------------------------------------- linear algebra
@njit(cache=True, inline="always")
def _normal_matrix(A, M):
    """``M = A A^T`` (m, m) for ``A`` (m, n)."""
    m, n = A.shape
    for r in range(m):
        for c in range(r, m):
            s = 0.0
            for k in range(n):
                s += A[r, k] * A[c, k]
            M[r, c] = s
            M[c, r] = s


@njit(cache=True, inline="always")
def _cholesky(M, L, pivot_tol):
    """Lower Cholesky factor ``L`` of the symmetric ``M``; False if a pivot is at most
    ``pivot_tol`` times the largest diagonal entry (``M`` (near) singular)."""
    m = M.shape[0]
    dmax = 0.0
    for r in range(m):
        dmax = max(dmax, M[r, r])
    for j in range(m):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= pivot_tol * dmax:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            t = M[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return True


@njit(cache=True, inline="always")
def _cholesky_solve(L, b, x):
    """``x = (L L^T)^-1 b`` by forward and back substitution (``x`` may alias ``b``)."""
    m = L.shape[0]
    for i in range(m):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * x[k]
        x[i] = t / L[i, i]
    for i in range(m - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, m):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]


@njit(cache=True, inline="always")
def _transpose_apply(A, y, x):
    """``x = A^T y``."""
    m, n = A.shape
    for k in range(n):
        s = 0.0
        for r in range(m):
            s += A[r, k] * y[r]
        x[k] = s


@njit(cache=True)
def pinv_apply(J, V, dq, pivot_tol):
    """``dq = J^T (J J^T)^-1 V`` by Cholesky of the 6x6 ``J J^T``; False if (near) singular.

    ``pivot_tol`` is the smallest allowed Cholesky pivot squared, relative to the largest
    diagonal entry (a conditioning test on ``J J^T``).
    """
    m = J.shape[0]
    M = np.empty((m, m))
    L = np.empty((m, m))
    y = np.empty(m)
    _normal_matrix(J, M)
    if not _cholesky(M, L, pivot_tol):
        return False
    _cholesky_solve(L, V, y)
    _transpose_apply(J, y, dq)
    return True


@njit(cache=True)
def damped_solve(A, b, x, max_step, onset_sigma, max_damping, pivot_tol, M, L, y, u,
                 iterations):
    """The minimum-norm solution of ``A x = b`` (A (m, n), m <= n), damped where it would jump.

    First the exact ``x = A^T (A A^T)^-1 b`` (for a square ``A``, ``A^-1 b``). If ``A A^T`` is
    (near) singular or ``max|x| > max_step``, the smallest singular value ``sigma`` of ``A``
    is estimated and, below ``onset_sigma``, ``x`` becomes the damped least squares solution
    ``A^T (A A^T + lam^2 I)^-1 b`` with ``lam^2 = max_damping^2 (1 - (sigma / onset_sigma)^2)``:
    the damping grows smoothly from 0 at ``onset_sigma`` to ``max_damping`` at a singularity
    (Nakamura & Hanafusa 1986; Maciejewski & Klein 1988), and ``|x|`` stays below about
    ``|b| / (2 max_damping)``. A step that passes a near-singular configuration without
    asking for motion along the lost direction is small and stays exact. The caller caps the
    step itself. ``sigma^2`` comes from ``iterations`` inverse iterations with the Cholesky
    factor of ``A A^T``, from ``u`` (m,) (the weakest direction found, updated in place):
    with ``z = (A A^T)^-1 u``, ``sigma^2 ~ 1 / (u . z)``, an upper bound of the true one.
    ``M``, ``L`` (m, m) and ``y`` (m,) are scratch.

    Returns:
        ``(ok, sigma)``: ok is False only when ``A A^T`` is singular and no damping is
        allowed (``max_damping`` or ``onset_sigma`` 0); ``sigma`` the estimate (inf when not
        needed, 0 when the factorisation failed).

    Example:
        >>> A = np.diag([1.0, 1e-4]); x = np.empty(2)
        >>> ok, s = damped_solve(A, np.array([1.0, 1.0]), x, 0.1, 0.02, 0.05, 1e-12,
        ...                      np.empty((2, 2)), np.empty((2, 2)), np.empty(2),
        ...                      np.array([0.0, 1.0]), 1)
        >>> ok, round(s, 6), round(x[1], 4)  # 1e-4 / (1e-8 + 0.05^2 (1 - 1/4e4)): not 1e4
        (True, 0.0001, 0.04)
    """
    m = A.shape[0]
    n = A.shape[1]
    _normal_matrix(A, M)
    sig2 = 0.0
    if _cholesky(M, L, pivot_tol):
        _cholesky_solve(L, b, y)
        _transpose_apply(A, y, x)
        big = 0.0
        for k in range(n):
            big = max(big, abs(x[k]))
        if big <= max_step or onset_sigma <= 0.0:
            return True, np.inf
        for _ in range(iterations):
            _cholesky_solve(L, u, y)
            uz = 0.0
            nrm = 0.0
            for i in range(m):
                uz += u[i] * y[i]
                nrm += y[i] * y[i]
            nrm = np.sqrt(nrm)
            if not (nrm > 0.0 and uz > 0.0 and np.isfinite(nrm)):
                uz = 0.0
                nrm = np.sqrt(m)
                for i in range(m):
                    y[i] = 1.0
            for i in range(m):
                u[i] = y[i] / nrm
            sig2 = 1.0 / uz if uz > 0.0 else np.inf
        if sig2 >= onset_sigma * onset_sigma:
            return True, np.sqrt(sig2)
    lam2 = max_damping * max_damping
    if onset_sigma > 0.0:
        lam2 *= max(0.0, 1.0 - sig2 / (onset_sigma * onset_sigma))
    else:
        lam2 = 0.0
    if not lam2 > 0.0:
        return False, np.sqrt(sig2)
    for i in range(m):
        M[i, i] += lam2
    if not _cholesky(M, L, 0.0):
        return False, np.sqrt(sig2)
    _cholesky_solve(L, b, y)
    _transpose_apply(A, y, x)
    return True, np.sqrt(sig2)


# ----------------------------------------------------------------------------- SEW
@njit(cache=True)
def sew_at(Tj, e_t, e_r, use_cross):
    """SEW angle and ``J_psi`` (n,) from joint frames (S = joint 2, E = joint 4, W = joint 7)."""
    n = Tj.shape[0]
    p_S = Tj[1, :3, 3].copy()
    p_E = Tj[3, :3, 3].copy()
    p_W = Tj[6, :3, 3].copy()
    z4 = Tj[3, :3, 2].copy()
    Jp_E = np.zeros((3, n))
    Jp_W = np.zeros((3, n))
    Jz4 = np.zeros((3, n))
    for j in range(n):
        z = Tj[j, :3, 2]
        p = Tj[j, :3, 3]
        if j < 3:
            d = p_E - p
            Jp_E[0, j] = z[1] * d[2] - z[2] * d[1]
            Jp_E[1, j] = z[2] * d[0] - z[0] * d[2]
            Jp_E[2, j] = z[0] * d[1] - z[1] * d[0]
            Jz4[0, j] = z[1] * z4[2] - z[2] * z4[1]
            Jz4[1, j] = z[2] * z4[0] - z[0] * z4[2]
            Jz4[2, j] = z[0] * z4[1] - z[1] * z4[0]
        if j < 6:
            d = p_W - p
            Jp_W[0, j] = z[1] * d[2] - z[2] * d[1]
            Jp_W[1, j] = z[2] * d[0] - z[0] * d[2]
            Jp_W[2, j] = z[0] * d[1] - z[1] * d[0]
    return _sew_from_frames(p_S, p_E, p_W, z4, Jp_E, Jp_W, Jz4, e_t, e_r, use_cross)


@njit(cache=True)
def sew_path(Q, placements, axes, T_last_tcp, e_t, e_r, use_cross):
    """SEW angle for each row of ``Q`` (N, n) (NaN where undefined)."""
    N = Q.shape[0]
    out = np.empty(N)
    Tj = np.empty((Q.shape[1], 4, 4))
    T = np.empty((4, 4))
    for k in range(N):
        fk_frames(Q[k], placements, axes, T_last_tcp, Tj, T)
        psi, _, ok = sew_at(Tj, e_t, e_r, use_cross)
        out[k] = psi if ok else np.nan
    return out


@njit(cache=True)
def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def calculate_sew_change(q, ndir, lower, upper, eps_in, max_dpsi, min_gain):
    """The paper's ``calculateSEWChange``: SEW change [rad] for the self-motion ``dq/dpsi = ndir``.

    First choice: the smallest ``|d|`` that puts every joint inside the inner bound
    ``[l + eps_in, u - eps_in]`` (linear in ``d``). When no ``d`` does, the ``d`` (with
    ``|d| <= max_dpsi``) that maximises the smallest margin to the hard limits, i.e. moves the
    joints at their limits away by equal amounts. Returns ``(d, ok)``; ``ok`` is False when no
    self-motion raises the smallest margin by at least ``min_gain`` (two or more joints at
    limits pull the elbow opposite ways).
    """
    n = q.shape[0]
    dlo = -max_dpsi
    dhi = max_dpsi
    feasible = True
    for j in range(n):
        lo = lower[j] + eps_in - q[j]
        hi = upper[j] - eps_in - q[j]
        if abs(ndir[j]) < 1e-12:
            if lo > 0.0 or hi < 0.0:
                feasible = False
            continue
        a = lo / ndir[j]
        b = hi / ndir[j]
        if a > b:
            a, b = b, a
        dlo = max(dlo, a)
        dhi = min(dhi, b)
    if feasible and dlo <= dhi:
        if dlo > 0.0:
            return dlo, True
        if dhi < 0.0:
            return dhi, True
        return 0.0, True
    # maximin of margins m_j(d) = min(q_j - l_j + n_j d, u_j - q_j - n_j d) over |d| <= max_dpsi
    m0 = 1e300
    for j in range(n):
        m0 = min(m0, q[j] - lower[j], upper[j] - q[j])
    best_d = 0.0
    best_m = m0
    # candidate d: the bounds and every crossing of two margin lines
    ncand = 2 + (2 * n) * (2 * n)
    cand = np.empty(ncand)
    cand[0] = -max_dpsi
    cand[1] = max_dpsi
    k = 2
    for i in range(2 * n):
        ji = i // 2
        si = 1.0 if i % 2 == 0 else -1.0
        ci = (q[ji] - lower[ji]) if si > 0 else (upper[ji] - q[ji])
        for m in range(2 * n):
            jm = m // 2
            sm = 1.0 if m % 2 == 0 else -1.0
            cm = (q[jm] - lower[jm]) if sm > 0 else (upper[jm] - q[jm])
            slope = si * ndir[ji] - sm * ndir[jm]
            if abs(slope) > 1e-12:
                cand[k] = (cm - ci) / slope
            else:
                cand[k] = 0.0
            k += 1
    for c in range(ncand):
        d = cand[c]
        if d < -max_dpsi or d > max_dpsi:
            continue
        mm = 1e300
        for j in range(n):
            mm = min(mm, q[j] - lower[j] + ndir[j] * d, upper[j] - q[j] - ndir[j] * d)
        if mm > best_m + 1e-15 or (abs(mm - best_m) <= 1e-15 and abs(d) < abs(best_d)):
            best_m = mm
            best_d = d
    if best_m - m0 < min_gain:
        return 0.0, False
    return best_d, True


# ----------------------------------------------------------------------------- diagnostics
@njit(cache=True)
def screw_deviation_kernel(T_path, T_a, xi, grid_points, refine_iterations):
    """Per pose: (position, angle) distance to the screw ``T_a exp(s xi)``, s in [0, 1].

    The ``s`` of least position distance is found on a grid and refined by golden-section
    search; the angle is taken to the screw pose at that ``s``. Returns (N, 2).
    """
    N = T_path.shape[0]
    out = np.empty((N, 2))
    E = np.empty((4, 4))
    S = np.empty((4, 4))
    xs = np.empty(6)
    G = np.empty((grid_points, 3))
    for g in range(grid_points):
        s = g / (grid_points - 1.0)
        for i in range(6):
            xs[i] = s * xi[i]
        exp6_into(xs, E)
        matmul4(T_a, E, S)
        G[g, 0], G[g, 1], G[g, 2] = S[0, 3], S[1, 3], S[2, 3]
    for k in range(N):
        px, py, pz = T_path[k, 0, 3], T_path[k, 1, 3], T_path[k, 2, 3]
        best = 0
        bd = 1e300
        for g in range(grid_points):
            d = (G[g, 0] - px) ** 2 + (G[g, 1] - py) ** 2 + (G[g, 2] - pz) ** 2
            if d < bd:
                bd = d
                best = g
        lo = max(best - 1, 0) / (grid_points - 1.0)
        hi = min(best + 1, grid_points - 1) / (grid_points - 1.0)
        for _ in range(refine_iterations):
            m1 = lo + 0.382 * (hi - lo)
            m2 = hi - 0.382 * (hi - lo)
            d12 = np.empty(2)
            for j, m in enumerate((m1, m2)):
                for i in range(6):
                    xs[i] = m * xi[i]
                exp6_into(xs, E)
                matmul4(T_a, E, S)
                d12[j] = (S[0, 3] - px) ** 2 + (S[1, 3] - py) ** 2 + (S[2, 3] - pz) ** 2
            if d12[0] < d12[1]:
                hi = m2
            else:
                lo = m1
        m = 0.5 * (lo + hi)
        for i in range(6):
            xs[i] = m * xi[i]
        exp6_into(xs, E)
        matmul4(T_a, E, S)
        out[k, 0] = np.sqrt((S[0, 3] - px) ** 2 + (S[1, 3] - py) ** 2 + (S[2, 3] - pz) ** 2)
        # angle of R_s^T R_k from its trace
        tr = 0.0
        for r in range(3):
            for c in range(3):
                tr += S[r, c] * T_path[k, r, c]
        ca = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
        out[k, 1] = np.arccos(ca)
    return out


# ----------------------------------------------------------------------------- named structures
class Chain(NamedTuple):
    """The robot as the kernels see it (:meth:`stages.common.robot.PandaModel.chain`).

    Attributes:
        placements: (n, 4, 4) joint placements in the parent joint's frame.
        axes: (n, 3) joint axes in the joint frames.
        T_last_tcp: (4, 4) tool pose in the last joint's frame.
        lower: (n,) joint lower limits [rad].
        upper: (n,) joint upper limits [rad].
    """

    placements: np.ndarray
    axes: np.ndarray
    T_last_tcp: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class Mode1Options(NamedTuple):
    """ScLERP + RMRC (Mode 1) settings; see :class:`stages.plan.params.RmrcParams`.

    Attributes:
        beta, tau: RMRC gain and ScLERP fraction.
        pos_tol_m, rot_tol_chordal: goal tolerances.
        max_iterations: iteration cap (Mode 1 and Mode 2 steps together).
        step_divisor: a step that would cross a limit is divided by this.
        min_step_rad: joint-limit failure when the largest joint step is at most this.
        pivot_tol: relative Cholesky pivot below which ``J J^T`` counts as singular.
        max_step_m, max_step_rad: tool-step caps (inf: kinlib).
        track_screw: aim each step at the leg's own screw (else kinlib's ScLERP step).
        damping_onset_sigma: damped least squares below this smallest singular value.
        max_damping: damping at a singularity.
        max_joint_step_rad: largest joint change of one step (the step is scaled down).
        max_screw_dev_m, max_screw_dev_rad: the tool stays this close to the leg's screw
            (``track_screw`` only; inf: not checked), else the leg fails (off the screw).
        exact_step_ratio: near a singularity the exact step is kept (and scaled to the cap)
            up to this many times ``max_joint_step_rad``; beyond, it is damped.
    """

    beta: float
    tau: float
    pos_tol_m: float
    rot_tol_chordal: float
    max_iterations: int
    step_divisor: float
    min_step_rad: float
    pivot_tol: float
    max_step_m: float
    max_step_rad: float
    track_screw: bool
    damping_onset_sigma: float
    max_damping: float
    max_joint_step_rad: float
    max_screw_dev_m: float
    max_screw_dev_rad: float
    exact_step_ratio: float


class Mode2Options(NamedTuple):
    """SEW self-motion (Mode 2) settings; see :class:`stages.plan.params.RmrcParams`.

    Attributes:
        use_sew: Mode 2 on (``sclerp_sew``) or off (``sclerp``, the baseline).
        eps_in, eps_out: inner and outer bound margins [rad].
        gain: fraction of the remaining SEW change commanded per step.
        max_step_rad: largest SEW change per step [rad].
        psi_tol_rad: an episode ends this close to its SEW target [rad].
        max_dpsi_rad: largest SEW change one episode may ask for [rad].
        min_margin_gain_rad: Mode 2 is impossible when it cannot raise the smallest joint
            margin by this much [rad].
        max_iterations: steps per episode at most.
        e_t, e_r: (3,) the SEW angle's reference directions.
        use_cross: arm-plane normal ``(W - S) x (E - S)`` instead of the joint-4 axis.
    """

    use_sew: bool
    eps_in: float
    eps_out: float
    gain: float
    max_step_rad: float
    psi_tol_rad: float
    max_dpsi_rad: float
    min_margin_gain_rad: float
    max_iterations: int
    e_t: np.ndarray
    e_r: np.ndarray
    use_cross: bool


class LegBuffers(NamedTuple):
    """Output rows of one leg (allocated once per planner, reused).

    Attributes:
        q: (max_iterations + 1, n) every configuration, the start included [rad].
        mode: (max_iterations + 1,) int8, 1 or 2 for each row.
        episodes: (E, 2) int64, first and last row of each Mode 2 episode.
    """

    q: np.ndarray
    mode: np.ndarray
    episodes: np.ndarray


class Work(NamedTuple):
    """Per-leg state and scratch arrays (:func:`make_work`); the leg's screw is
    ``T_start exp(s xi0)``, s in [0, 1]."""

    q: np.ndarray  # (n,) current configuration
    dq: np.ndarray  # (n,) the step
    Tj: np.ndarray  # (n, 4, 4) joint frames at q
    T_c: np.ndarray  # (4, 4) tool pose at q
    J: np.ndarray  # (6, n) spatial Jacobian
    J_a: np.ndarray  # (7, n) augmented Jacobian [J; J_psi]
    xi: np.ndarray  # (6,) body twist of the step's target
    e0: np.ndarray  # (6,) body twist from a screw pose to the tool
    V: np.ndarray  # (6,) spatial twist
    rhs: np.ndarray  # (7,) Mode 2 right-hand side [V_hold; dpsi]
    ndir: np.ndarray  # (n,) self-motion direction dq/dpsi
    e_last: np.ndarray  # (7,) [0_6; 1]
    T_start: np.ndarray  # (4, 4) tool pose at the start of the leg
    xi0: np.ndarray  # (6,) the leg's screw
    T_carrot: np.ndarray  # (4, 4) the screw pose a Mode 1 step aims at
    T_hold: np.ndarray  # (4, 4) the pose Mode 2 holds
    T_ref: np.ndarray  # (4, 4) a screw pose (deviation checks)
    T_s: np.ndarray  # (4, 4) scratch
    E6: np.ndarray  # (4, 4) scratch
    xi_s: np.ndarray  # (6,) scratch
    M6: np.ndarray  # (6, 6) damped least squares scratch
    L6: np.ndarray
    y6: np.ndarray
    u6: np.ndarray  # (6,) weakest direction of J J^T (warm start)
    M7: np.ndarray  # (7, 7) the same for J_a
    L7: np.ndarray
    y7: np.ndarray
    u7: np.ndarray


@njit(cache=True)
def make_work(n):
    """Fresh :class:`Work` for an ``n``-joint chain."""
    e_last = np.zeros(7)
    e_last[6] = 1.0
    return Work(
        np.empty(n), np.empty(n), np.empty((n, 4, 4)), np.empty((4, 4)), np.empty((6, n)),
        np.empty((7, n)), np.empty(6), np.empty(6), np.empty(6), np.empty(7), np.empty(n),
        e_last, np.empty((4, 4)), np.empty(6), np.empty((4, 4)), np.empty((4, 4)),
        np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty(6),
        np.empty((6, 6)), np.empty((6, 6)), np.empty(6), np.full(6, 1.0 / np.sqrt(6.0)),
        np.empty((7, 7)), np.empty((7, 7)), np.empty(7), np.full(7, 1.0 / np.sqrt(7.0)),
    )


# ----------------------------------------------------------------------------- the planner
@njit(cache=True, inline="always")
def _cap_twist(V, Tc, max_m, max_rad):
    """Scale the spatial twist V so the tool point moves <= max_m and turns <= max_rad."""
    px, py, pz = Tc[0, 3], Tc[1, 3], Tc[2, 3]
    # velocity of the tool point: v + w x p
    ux = V[0] + V[4] * pz - V[5] * py
    uy = V[1] + V[5] * px - V[3] * pz
    uz = V[2] + V[3] * py - V[4] * px
    lin = np.sqrt(ux * ux + uy * uy + uz * uz)
    ang = np.sqrt(V[3] * V[3] + V[4] * V[4] + V[5] * V[5])
    s = 1.0
    if lin > max_m:
        s = max_m / lin
    if ang * s > max_rad:
        s = max_rad / ang
    if s < 1.0:
        for i in range(6):
            V[i] *= s


@njit(cache=True, inline="always")
def _outside(q, dq, lo, hi, margin):
    for j in range(q.shape[0]):
        v = q[j] + dq[j]
        if v < lo[j] + margin or v > hi[j] - margin:
            return True
    return False


@njit(cache=True, inline="always")
def _limit_mask(q, dq, lo, hi, margin):
    """Bit j set for each joint with ``q + dq`` outside ``[l + margin, u - margin]``."""
    mask = 0
    for j in range(q.shape[0]):
        v = q[j] + dq[j]
        if v < lo[j] + margin or v > hi[j] - margin:
            mask |= 1 << j
    return mask


@njit(cache=True, inline="always")
def cap_joint_step(dq, max_rad):
    """Scale ``dq`` so its largest joint change is at most ``max_rad``; returns the factor."""
    big = 0.0
    for j in range(dq.shape[0]):
        big = max(big, abs(dq[j]))
    if big <= max_rad:
        return 1.0
    f = max_rad / big
    for j in range(dq.shape[0]):
        dq[j] *= f
    return f


@njit(cache=True, inline="always")
def fit_within_limits(q, dq, lower, upper, margin, min_step_rad, divisor):
    """Limit handling: divide ``dq`` by ``divisor`` until ``q + dq`` is inside
    ``[l + margin, u - margin]``.

    Returns:
        ``(shrink, blocked)``: the factor ``dq`` was scaled by, and True when the largest joint
        change fell to ``min_step_rad`` first (the joint-limit stop).
    """
    shrink = 1.0
    while _outside(q, dq, lower, upper, margin):
        big = 0.0
        for j in range(q.shape[0]):
            big = max(big, abs(dq[j]))
        if big <= min_step_rad:
            return shrink, True
        for j in range(q.shape[0]):
            dq[j] /= divisor
        shrink /= divisor
    return shrink, False


@njit(cache=True, inline="always")
def screw_pose(T_start, xi0, s, xi_s, E6, out):
    """``out = T_start exp(s xi0)``: the leg's screw at ``s`` (``xi_s``, ``E6`` scratch)."""
    for i in range(6):
        xi_s[i] = s * xi0[i]
    exp6_into(xi_s, E6)
    matmul4(T_start, E6, out)


@njit(cache=True, inline="always")
def off_screw(T_c, e0, s_ref, T_start, xi0, m1, xi_s, E6, T_s):
    """True when the tool pose ``T_c`` is farther than the tolerances from the leg's screw.

    ``e0 = log(inv(T(s_ref)) T_c)`` is the tool's body twist from the screw pose at ``s_ref``.
    To first order ``log(inv(T(s)) T_c) = e0 - (s - s_ref) xi0``, so the nearest screw pose (in
    the norm that weighs position by ``1 / max_screw_dev_m`` and angle by
    ``1 / max_screw_dev_rad``) is at ``s* = s_ref + <e0, xi0> / <xi0, xi0>`` (clipped to
    [0, 1]); the tool's exact position distance and angle to ``T(s*)`` are then compared with
    the tolerances (both must hold: a pose on the screw path within 2 mm and 0.01 rad, say).
    ``xi_s``, ``E6``, ``T_s`` are scratch.
    """
    if not m1.track_screw or (m1.max_screw_dev_m == np.inf and m1.max_screw_dev_rad == np.inf):
        return False
    wp = 1.0 / (m1.max_screw_dev_m * m1.max_screw_dev_m)
    wr = 1.0 / (m1.max_screw_dev_rad * m1.max_screw_dev_rad)
    num = 0.0
    den = 0.0
    for i in range(3):
        num += wp * e0[i] * xi0[i] + wr * e0[i + 3] * xi0[i + 3]
        den += wp * xi0[i] * xi0[i] + wr * xi0[i + 3] * xi0[i + 3]
    s = s_ref
    if den > 0.0:
        s = min(1.0, max(0.0, s_ref + num / den))
    screw_pose(T_start, xi0, s, xi_s, E6, T_s)
    d2 = 0.0
    tr = 0.0
    for r in range(3):
        d2 += (T_c[r, 3] - T_s[r, 3]) ** 2
        for c in range(3):
            tr += T_s[r, c] * T_c[r, c]
    return d2 > m1.max_screw_dev_m * m1.max_screw_dev_m or 0.5 * (tr - 1.0) < np.cos(
        min(m1.max_screw_dev_rad, np.pi))


@njit(cache=True, inline="always")
def aim_at_screw(s_cur, ds_cap, m1, T_start, xi0, T_c, xi, e0, T_carrot, xi_s, E6):
    """The carrot of a ``track_screw`` step: the leg's screw advanced by the nominal ScLERP
    progress, ``s_next = s_cur + min(beta tau (1 - s_cur), ds_cap)``.

    Sets ``T_carrot = T(s_next)``, ``xi = log(inv(T_c) T_carrot)`` and ``e0 = -xi``
    (``= log(inv(T_carrot) T_c)``, for :func:`off_screw`); returns ``s_next``.
    """
    if s_cur < 1.0:
        s_next = s_cur + min(m1.beta * m1.tau * (1.0 - s_cur), ds_cap)
        if 1.0 - s_next < 1e-9:
            s_next = 1.0
    else:
        s_next = 1.0
    screw_pose(T_start, xi0, s_next, xi_s, E6, T_carrot)
    log6_rel(T_c, T_carrot, xi)
    for i in range(6):
        e0[i] = -xi[i]
    return s_next


@njit(cache=True, inline="always")
def mode1_step(Tj, T_c, xi, V, J, dq, axes, m1, sigma_iterations, M6, L6, y6, u6):
    """Algorithm 1's Mode 1 step: ``dq`` from the twist to the next ScLERP pose.

    ``track_screw``: the target is the carrot on the leg's own screw (``xi`` holds the body
    twist to it, :func:`aim_at_screw`); kinlib: ``tau`` of the way from ``T_c`` to the goal
    (``xi = log(inv(T_c) T_goal)``), the twist capped and the step scaled by ``beta``. The
    joint step is the minimum-norm solution, damped where it would exceed
    ``exact_step_ratio * max_joint_step_rad`` near a singularity (:func:`damped_solve`,
    ``sigma_iterations`` inverse iterations for the estimate), then scaled to at most
    ``max_joint_step_rad``.

    Returns:
        ``(ok, shrink)``: ok False when ``J`` is singular and no damping is allowed;
        ``shrink`` the factor the joint-step cap scaled the step by.
    """
    if m1.track_screw:
        adjoint_apply(T_c, xi, V, 1.0)
    else:
        adjoint_apply(T_c, xi, V, m1.tau)
        _cap_twist(V, T_c, m1.max_step_m / m1.beta, m1.max_step_rad / m1.beta)
    jacobian_spatial(Tj, axes, J)
    big = m1.max_joint_step_rad if m1.track_screw else m1.max_joint_step_rad / m1.beta
    # exact (then capped below) up to exact_step_ratio times the cap: a shorter step along the
    # screw; damped beyond, where the exact one would need many capped steps
    ok, _ = damped_solve(J, V, dq, big * m1.exact_step_ratio, m1.damping_onset_sigma,
                         m1.max_damping, m1.pivot_tol, M6, L6, y6, u6, sigma_iterations)
    if not ok:
        return False, 1.0
    if not m1.track_screw:
        for j in range(dq.shape[0]):
            dq[j] *= m1.beta
    return True, cap_joint_step(dq, m1.max_joint_step_rad)


# what :func:`sew_change` asks the caller to do
_SEW_SWING = 0  # run a Mode 2 episode to psi + d
_SEW_SHORTEN = 1  # the joints are inside the inner bound: the step itself is too long
_SEW_BLOCKED = 2  # no self-motion raises the smallest margin
_SEW_SINGULAR = 3  # SEW angle undefined or J_a singular


@njit(cache=True, inline="always")
def _augment(J, Jpsi, J_a):
    """``J_a = [J; J_psi]`` (7, n): the augmented Jacobian of Mode 2."""
    for r in range(6):
        for c in range(J.shape[1]):
            J_a[r, c] = J[r, c]
    for c in range(J.shape[1]):
        J_a[6, c] = Jpsi[c]


@njit(cache=True)
def sew_change(q, Tj, J, chain, m1, m2, w):
    """Algorithm 1's ``calculateSEWChange`` at ``q`` (joint frames ``Tj`` and ``J`` current).

    The self-motion direction ``dq/dpsi = J_a^-1 [0_6; 1]`` (damped like Mode 1) and
    :func:`calculate_sew_change` give the SEW change ``d``.

    Returns:
        ``(action, psi_target)``: one of ``_SEW_SWING`` (to ``psi_target``), ``_SEW_SHORTEN``,
        ``_SEW_BLOCKED``, ``_SEW_SINGULAR``.
    """
    ndir = w.ndir
    psi_c, Jpsi, ok = sew_at(Tj, m2.e_t, m2.e_r, m2.use_cross)
    if not ok:
        return _SEW_SINGULAR, 0.0
    _augment(J, Jpsi, w.J_a)
    ok, _ = damped_solve(w.J_a, w.e_last, ndir, np.inf, m1.damping_onset_sigma, m1.max_damping,
                         m1.pivot_tol, w.M7, w.L7, w.y7, w.u7, 3)
    if not ok:
        return _SEW_SINGULAR, 0.0
    d, ok = calculate_sew_change(q, ndir, chain.lower, chain.upper, m2.eps_in,
                                 m2.max_dpsi_rad, m2.min_margin_gain_rad)
    if not ok:
        return _SEW_BLOCKED, 0.0
    if abs(d) < m2.psi_tol_rad:
        return _SEW_SHORTEN, 0.0
    return _SEW_SWING, psi_c + d


@njit(cache=True)
def self_motion_step(dpsi, Jpsi, T_hold, axes, m1, Tj, T_c, J, J_a, xi, V, rhs, dq, M7, L7, y7,
                     u7):
    """One Mode 2 step: ``J_a dq = [V_hold; dpsi]``, the tool held at ``T_hold``.

    ``V_hold`` is the spatial twist from the tool pose ``T_c`` back to ``T_hold``; the solve is
    damped like Mode 1's (:func:`damped_solve`) and ``dq`` capped to ``max_joint_step_rad``.
    Returns False when ``J_a`` is singular and no damping is allowed.
    """
    jacobian_spatial(Tj, axes, J)
    log6_rel(T_c, T_hold, xi)
    adjoint_apply(T_c, xi, V, 1.0)
    for r in range(6):
        rhs[r] = V[r]
    rhs[6] = dpsi
    _augment(J, Jpsi, J_a)
    ok, _ = damped_solve(J_a, rhs, dq, m1.max_joint_step_rad, m1.damping_onset_sigma,
                         m1.max_damping, m1.pivot_tol, M7, L7, y7, u7, 3)
    if ok:
        cap_joint_step(dq, m1.max_joint_step_rad)
    return ok


@njit(cache=True, inline="always")
def take_step(q, dq, mode, rows, q_out, mode_out):
    """``q += dq`` and its row (``mode`` 1 or 2) appended to the outputs; returns the rows."""
    for j in range(q.shape[0]):
        q[j] += dq[j]
    q_out[rows] = q
    mode_out[rows] = mode
    return rows + 1


@njit(cache=True)
def sew_self_motion(psi_d, s_cur, rows, it, chain, m1, m2, w, out):
    """Algorithm 1's Mode 2: swing the elbow to the SEW angle ``psi_d``, the tool held.

    Each step (:func:`self_motion_step`) commands ``dpsi`` = ``gain`` times the remaining
    change, at most ``max_step_rad``; the episode ends at the target, at a step that would
    leave the limits, or after ``max_iterations`` steps, and every pose is checked against the
    leg's screw like Mode 1's. Rows are appended to ``out`` (mode 2); ``w.q``, ``w.Tj``,
    ``w.T_c`` follow the robot.

    Returns:
        ``(status, rows, it)``: ``STATUS_SUCCESS`` (the episode ran), ``STATUS_SINGULAR``,
        ``STATUS_OFF_SCREW`` or ``STATUS_MODE2_BLOCKED`` (no step was possible).
    """
    q, dq, Tj, T_c, J, J_a, xi, e0, V, rhs = (w.q, w.dq, w.Tj, w.T_c, w.J, w.J_a, w.xi, w.e0,
                                              w.V, w.rhs)
    T_hold, T_ref, T_start, xi0, xi_s, E6, T_s = (w.T_hold, w.T_ref, w.T_start, w.xi0, w.xi_s,
                                                  w.E6, w.T_s)
    M7, L7, y7, u7, q_out, mode_out = w.M7, w.L7, w.y7, w.u7, out.q, out.mode
    placements, axes, T_last_tcp, lower, upper = chain
    e_t, e_r = m2.e_t, m2.e_r
    T_hold[:, :] = T_c
    screw_pose(T_start, xi0, s_cur, xi_s, E6, T_ref)
    first = rows
    for _k in range(m2.max_iterations):
        if it >= m1.max_iterations:
            break
        if rows > first:
            fk_frames(q, placements, axes, T_last_tcp, Tj, T_c)
            log6_rel(T_ref, T_c, e0)
            if off_screw(T_c, e0, s_cur, T_start, xi0, m1, xi_s, E6, T_s):
                return STATUS_OFF_SCREW, rows, it
        psi_c, Jpsi, ok = sew_at(Tj, e_t, e_r, m2.use_cross)
        if not ok:
            return STATUS_SINGULAR, rows, it
        err = _wrap(psi_d - psi_c)
        if abs(err) < m2.psi_tol_rad:
            break
        dpsi = min(max(m2.gain * err, -m2.max_step_rad), m2.max_step_rad)
        if not self_motion_step(dpsi, Jpsi, T_hold, axes, m1, Tj, T_c, J, J_a, xi, V, rhs, dq,
                                M7, L7, y7, u7):
            return STATUS_SINGULAR, rows, it
        if _outside(q, dq, lower, upper, 0.0):
            break
        rows = take_step(q, dq, 2, rows, q_out, mode_out)
        it += 1
    if rows == first:
        return STATUS_MODE2_BLOCKED, rows, it
    return STATUS_SUCCESS, rows, it


@njit(cache=True)
def mode2_episode(psi_d, s_cur, rows, it, n_ep, chain, m1, m2, w, out):
    """One Mode 2 episode (:func:`sew_self_motion`), its first and last row recorded.

    Returns:
        ``(status, rows, it, n_episodes, limit_mask)``; a blocked episode marks the joints
        outside the inner bound ``[l + eps_in, u - eps_in]`` (the paper's ``eps_in``).
    """
    first = rows
    status, rows, it = sew_self_motion(psi_d, s_cur, rows, it, chain, m1, m2, w, out)
    if n_ep < out.episodes.shape[0]:
        out.episodes[n_ep, 0] = first
        out.episodes[n_ep, 1] = rows - 1
    mask = 0
    if status == STATUS_MODE2_BLOCKED:
        w.dq[:] = 0.0
        mask = _limit_mask(w.q, w.dq, chain.lower, chain.upper, m2.eps_in)
    return status, rows, it, n_ep + 1, mask


# what :func:`on_joint_limit` asks :func:`plan_leg` to do (or a STATUS_* failure)
_TAKE_STEP = -1  # take the (shortened) Mode 1 step
_RESUME_MODE1 = -2  # a Mode 2 episode ran: the next Mode 1 step starts from where it ended


@njit(cache=True, inline="always")
def on_joint_limit(s_cur, rows, it, n_ep, chain, m1, m2, w, out):
    """Algorithm 1's ``ReachedJointLimit`` branch, for the Mode 1 step ``w.dq`` from ``w.q``.

    Baseline (``use_sew`` False): :func:`fit_within_limits` shortens the step into
    ``[l, u]``; a joint-limit failure when it cannot. With ``use_sew`` (the step leaves the
    outer bound ``[l + eps_out, u - eps_out]``): :func:`sew_change` decides between a Mode 2
    episode (:func:`mode2_episode`), shortening the step to the outer bound (the joints are
    already inside the inner bound) and failing (two or more joints at their limits).

    Returns:
        ``(verdict, shrink, rows, it, n_episodes, limit_mask)``: verdict ``_TAKE_STEP`` (``dq``
        scaled by ``shrink``), ``_RESUME_MODE1`` or the failure's ``STATUS_*``; ``limit_mask``
        has bit j set for each joint that blocks.
    """
    q, dq, lower, upper = w.q, w.dq, chain.lower, chain.upper
    margin, blocked_status = 0.0, STATUS_JOINT_LIMIT
    if m2.use_sew:
        action, psi_d = sew_change(q, w.Tj, w.J, chain, m1, m2, w)
        if action == _SEW_SINGULAR:
            return STATUS_SINGULAR, 1.0, rows, it, n_ep, 0
        if action == _SEW_BLOCKED:
            return (STATUS_MODE2_BLOCKED, 1.0, rows, it, n_ep,
                    _limit_mask(q, dq, lower, upper, m2.eps_out))
        if action == _SEW_SWING:
            status, rows, it, n_ep, mask = mode2_episode(psi_d, s_cur, rows, it, n_ep, chain,
                                                         m1, m2, w, out)
            verdict = _RESUME_MODE1 if status == STATUS_SUCCESS else status
            return verdict, 1.0, rows, it, n_ep, mask
        margin, blocked_status = m2.eps_out, STATUS_MODE2_BLOCKED  # _SEW_SHORTEN
    shrink, blocked = fit_within_limits(q, dq, lower, upper, margin, m1.min_step_rad,
                                        m1.step_divisor)
    if blocked:
        return blocked_status, shrink, rows, it, n_ep, _limit_mask(q, dq, lower, upper, margin)
    return _TAKE_STEP, shrink, rows, it, n_ep, 0


@njit(cache=True, inline="always")
def _bad_input(q0, T_goal):
    for j in range(q0.shape[0]):
        if not np.isfinite(q0[j]):
            return True
    for r in range(4):
        for c in range(4):
            if not np.isfinite(T_goal[r, c]):
                return True
    return False


@njit(cache=True)
def start_leg(q0, T_goal, chain, m1, w, out):
    """The leg's first row ``q0`` and its screw ``T(s) = T_start exp(s xi0)`` (ScLERP from the
    start pose to ``T_goal``).

    Returns:
        ``(ok, ds_cap)``: ok False for a non-finite ``q0`` or ``T_goal``; ``ds_cap`` the
        largest screw advance of one step within the tool-step caps.
    """
    w.q[:] = q0
    out.q[0] = w.q
    out.mode[0] = 1
    if _bad_input(q0, T_goal):
        return False, 1.0
    fk_frames(w.q, chain.placements, chain.axes, chain.T_last_tcp, w.Tj, w.T_start)
    xi0 = w.xi0
    log6_rel(w.T_start, T_goal, xi0)
    lin0 = np.sqrt(xi0[0] ** 2 + xi0[1] ** 2 + xi0[2] ** 2)
    ang0 = np.sqrt(xi0[3] ** 2 + xi0[4] ** 2 + xi0[5] ** 2)
    ds_cap = 1.0
    if lin0 * ds_cap > m1.max_step_m:
        ds_cap = m1.max_step_m / lin0
    if ang0 * ds_cap > m1.max_step_rad:
        ds_cap = m1.max_step_rad / ang0
    return True, ds_cap


@njit(cache=True)
def plan_leg(q0, T_goal, chain, m1, m2, out):
    """ScLERP + RMRC from ``q0`` to the tool pose ``T_goal``, with optional SEW self-motion.

    The paper's Algorithm 1, one iteration per loop: getFK and the error to the goal (stop
    there);
    with ``track_screw`` :func:`aim_at_screw` and :func:`off_screw` (the tool stays on the
    leg's screw, :func:`start_leg`; else ``STATUS_OFF_SCREW``, that pose the last row);
    :func:`mode1_step`; a step that would leave ``[l, u]`` (``use_sew``: the outer bound
    ``[l + eps_out, u - eps_out]``) goes to :func:`on_joint_limit` (shorten it, Mode 2 or
    fail); :func:`take_step`, the screw parameter advanced by the fraction of the step taken.
    Outputs are written into ``out`` (:class:`LegBuffers`).

    Returns:
        ``(status, n_rows, iterations, n_episodes, limit_mask, pos_err_m, rot_err_chordal)``;
        ``limit_mask`` has bit j set for each joint at (or blocking at) its limit.
    """
    w = make_work(q0.shape[0])
    ok, ds_cap = start_leg(q0, T_goal, chain, m1, w, out)
    if not ok:
        return STATUS_BAD_INPUT, 1, 0, 0, 0, np.inf, np.inf
    # the arrays as locals (a field read from a tuple costs a reference count in the loop)
    q, dq, Tj, T_c, J, xi, e0, V = w.q, w.dq, w.Tj, w.T_c, w.J, w.xi, w.e0, w.V
    T_start, xi0, T_carrot, xi_s, E6, T_s = w.T_start, w.xi0, w.T_carrot, w.xi_s, w.E6, w.T_s
    M6, L6, y6, u6, q_out, mode_out = w.M6, w.L6, w.y6, w.u6, out.q, out.mode
    placements, axes, T_last_tcp, lower, upper = chain
    margin = m2.eps_out if m2.use_sew else 0.0
    rows, it, n_ep, s_cur, s_next = 1, 0, 0, 0.0, 0.0
    status, mask = STATUS_ITERATION_CAP, 0
    while True:
        # getFK and log(G_c^-1 G_d), written out: an inlined step's array arguments each cost
        # a reference count per iteration, measurable in this loop (docs/DECISIONS.md)
        fk_frames(q, placements, axes, T_last_tcp, Tj, T_c)
        th = log6_rel(T_c, T_goal, xi)
        dx = T_goal[0, 3] - T_c[0, 3]
        dy = T_goal[1, 3] - T_c[1, 3]
        dz = T_goal[2, 3] - T_c[2, 3]
        pe = np.sqrt(dx * dx + dy * dy + dz * dz)
        re = 2.0 * np.sin(th / 4.0)
        if pe < m1.pos_tol_m and re < m1.rot_tol_chordal:
            status = STATUS_SUCCESS
            break
        if m1.track_screw:
            s_next = aim_at_screw(s_cur, ds_cap, m1, T_start, xi0, T_c, xi, e0, T_carrot, xi_s,
                                  E6)
            if off_screw(T_c, e0, s_next, T_start, xi0, m1, xi_s, E6, T_s):
                status = STATUS_OFF_SCREW
                break
        if it >= m1.max_iterations:
            break
        ok, shrink = mode1_step(Tj, T_c, xi, V, J, dq, axes, m1, 3, M6, L6, y6, u6)
        if not ok:
            status = STATUS_SINGULAR
            break
        if _outside(q, dq, lower, upper, margin):
            verdict, f, rows, it, n_ep, mask = on_joint_limit(s_cur, rows, it, n_ep, chain, m1,
                                                              m2, w, out)
            if verdict == _RESUME_MODE1:
                continue
            if verdict != _TAKE_STEP:
                status = verdict
                break
            shrink *= f
        rows = take_step(q, dq, 1, rows, q_out, mode_out)
        it += 1
        if m1.track_screw:
            s_cur = s_cur + (s_next - s_cur) * shrink
    return status, rows, it, n_ep, mask, pe, re
