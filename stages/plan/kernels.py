"""Compiled (numba, ``cache=True``) inner loop of the ScLERP + RMRC planner, Modes 1 and 2.

The kinematics run over the chain exported by :meth:`stages.common.robot.PandaModel.chain`
(joint placements, joint axes, tool placement: a local product of exponentials), so the
kernel and pinocchio describe the same robot; ``tests/test_plan_kernels.py`` checks FK and the
spatial Jacobian against pinocchio to 1e-12. The SEW angle and ``J_psi`` are
:mod:`stages.common.sew`'s own functions (``register_jitable``), compiled into these kernels.

Compiled-only helpers (4x4 logarithm, 6x6 Cholesky, 7x7 elimination) are the scalar forms of
what :mod:`stages.common.se3` and numpy do on batches; they exist because a numpy call on a
6x6 matrix costs microseconds of overhead, the whole budget of one planner step.

The first call compiles (a few seconds) and writes numba's on-disk cache next to this file;
later processes load it in well under a second.
"""

from __future__ import annotations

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
@njit(cache=True)
def pinv_apply(J, V, dq, pivot_tol):
    """``dq = J^T (J J^T)^-1 V`` by Cholesky of the 6x6 ``J J^T``; False if (near) singular.

    ``pivot_tol`` is the smallest allowed Cholesky pivot squared, relative to the largest
    diagonal entry (a conditioning test on ``J J^T``).
    """
    m, n = J.shape
    A = np.empty((m, m))
    for r in range(m):
        for c in range(r, m):
            s = 0.0
            for k in range(n):
                s += J[r, k] * J[c, k]
            A[r, c] = s
            A[c, r] = s
    dmax = 0.0
    for r in range(m):
        dmax = max(dmax, A[r, r])
    L = np.zeros((m, m))
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= pivot_tol * dmax:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    y = np.empty(m)
    for i in range(m):
        t = V[i]
        for k in range(i):
            t -= L[i, k] * y[k]
        y[i] = t / L[i, i]
    for i in range(m - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, m):
            t -= L[k, i] * y[k]
        y[i] = t / L[i, i]
    for k in range(n):
        s = 0.0
        for r in range(m):
            s += J[r, k] * y[r]
        dq[k] = s
    return True


@njit(cache=True)
def solve_square(A_in, b, x, pivot_tol):
    """Solve ``A x = b`` (n x n) by elimination with partial pivoting; False if singular."""
    n = A_in.shape[0]
    A = A_in.copy()
    y = b.copy()
    amax = 0.0
    for r in range(n):
        for c in range(n):
            amax = max(amax, abs(A[r, c]))
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(A[r, col]) > abs(A[piv, col]):
                piv = r
        if abs(A[piv, col]) <= pivot_tol * amax:
            return False
        if piv != col:
            for c in range(n):
                A[col, c], A[piv, c] = A[piv, c], A[col, c]
            y[col], y[piv] = y[piv], y[col]
        for r in range(col + 1, n):
            f = A[r, col] / A[col, col]
            for c in range(col, n):
                A[r, c] -= f * A[col, c]
            y[r] -= f * y[col]
    for r in range(n - 1, -1, -1):
        t = y[r]
        for c in range(r + 1, n):
            t -= A[r, c] * x[c]
        x[r] = t / A[r, r]
    return True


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


# ----------------------------------------------------------------------------- the planner
@njit(cache=True)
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


@njit(cache=True)
def _outside(q, dq, lo, hi, margin):
    for j in range(q.shape[0]):
        v = q[j] + dq[j]
        if v < lo[j] + margin or v > hi[j] - margin:
            return True
    return False


@njit(cache=True)
def plan_leg(
    q0,
    T_goal,
    placements,
    axes,
    T_last_tcp,
    lower,
    upper,
    beta,
    tau,
    pos_tol_m,
    rot_tol_chordal,
    max_iterations,
    step_divisor,
    min_step_rad,
    pivot_tol,
    max_step_m,
    max_step_rad,
    track_screw,
    use_sew,
    eps_in,
    eps_out,
    sew_gain,
    sew_max_step_rad,
    psi_tol_rad,
    max_dpsi_rad,
    min_margin_gain_rad,
    max_sew_iterations,
    e_t,
    e_r,
    use_cross,
    q_out,
    mode_out,
    episodes_out,
):
    """ScLERP + RMRC from ``q0`` to the tool pose ``T_goal``, with optional SEW self-motion.

    Mode 1 step: ``V = tau Ad(T_c) log(inv(T_c) T_goal)`` (the spatial twist from the current
    pose to ``ScLERP(T_c, T_goal, tau)``, exactly), scaled down if needed so that ``beta V``
    moves the tool point at most ``max_step_m`` and turns it at most ``max_step_rad`` (inf:
    kinlib's planner; finite caps keep the first-order step error, hence the deviation from
    the screw, small), and ``dq = beta J^T (J J^T)^-1 V``.
    Baseline (``use_sew`` False): a step that would leave ``[l, u]`` is divided by
    ``step_divisor`` until it fits; when ``max|dq| <= min_step_rad`` the leg fails (joint
    limit). With ``use_sew`` (the paper's Algorithm 1), a step that would leave the outer bound
    ``[l + eps_out, u - eps_out]`` triggers Mode 2: :func:`calculate_sew_change` gives the SEW
    change ``d``, and the elbow swings to ``psi + d`` with ``dq = J_a^-1 [V_hold; dpsi]``,
    ``J_a = [J_s; J_psi]`` (``V_hold`` keeps the tool at the pose where Mode 2 began, ``dpsi``
    is ``sew_gain`` times the remaining change, at most ``sew_max_step_rad``); then Mode 1
    resumes. If no SEW change helps, the leg fails (two joints at limits).

    Outputs are written into ``q_out`` (max_iterations + 1, n) (every configuration, start
    included), ``mode_out`` (same rows: 1 or 2) and ``episodes_out`` (E, 2: first/last row of
    each Mode 2 episode).

    Returns:
        ``(status, n_rows, iterations, n_episodes, limit_mask, pos_err_m, rot_err_chordal)``;
        ``limit_mask`` has bit j set for each joint at (or blocking at) its limit.
    """
    n = q0.shape[0]
    Tj = np.empty((n, 4, 4))
    Tc = np.empty((4, 4))
    J = np.empty((6, n))
    Ja = np.empty((n, n))
    xi = np.empty(6)
    V = np.empty(6)
    rhs = np.zeros(n)
    dq = np.empty(n)
    ndir = np.empty(n)
    e_last = np.zeros(n)
    e_last[n - 1] = 1.0
    T_hold = np.empty((4, 4))
    q = q0.copy()
    rows = 0
    q_out[0] = q
    mode_out[0] = 1
    rows = 1
    it = 0
    n_ep = 0
    max_ep = episodes_out.shape[0]
    status = STATUS_ITERATION_CAP
    mask = 0
    pe = np.inf
    re = np.inf
    for j in range(n):
        if not np.isfinite(q[j]):
            return STATUS_BAD_INPUT, rows, 0, 0, 0, pe, re
    for r in range(4):
        for c in range(4):
            if not np.isfinite(T_goal[r, c]):
                return STATUS_BAD_INPUT, rows, 0, 0, 0, pe, re
    # the leg's screw (for track_screw): T(s) = T_start exp(s xi0), s in [0, 1]
    T_start = np.empty((4, 4))
    T_carrot = np.empty((4, 4))
    E6 = np.empty((4, 4))
    xi0 = np.empty(6)
    xi_s = np.empty(6)
    fk_frames(q, placements, axes, T_last_tcp, Tj, T_start)
    log6_rel(T_start, T_goal, xi0)
    lin0 = np.sqrt(xi0[0] * xi0[0] + xi0[1] * xi0[1] + xi0[2] * xi0[2])
    ang0 = np.sqrt(xi0[3] * xi0[3] + xi0[4] * xi0[4] + xi0[5] * xi0[5])
    ds_cap = 1.0
    if lin0 * ds_cap > max_step_m:
        ds_cap = max_step_m / lin0
    if ang0 * ds_cap > max_step_rad:
        ds_cap = max_step_rad / ang0
    s_cur = 0.0
    s_next = 0.0
    while True:
        fk_frames(q, placements, axes, T_last_tcp, Tj, Tc)
        th = log6_rel(Tc, T_goal, xi)
        dx = T_goal[0, 3] - Tc[0, 3]
        dy = T_goal[1, 3] - Tc[1, 3]
        dz = T_goal[2, 3] - Tc[2, 3]
        pe = np.sqrt(dx * dx + dy * dy + dz * dz)
        re = 2.0 * np.sin(th / 4.0)
        if pe < pos_tol_m and re < rot_tol_chordal:
            status = STATUS_SUCCESS
            break
        if it >= max_iterations:
            status = STATUS_ITERATION_CAP
            break
        if track_screw:
            # carrot on the leg's own screw, advanced by the nominal ScLERP progress
            if s_cur < 1.0:
                ds = min(beta * tau * (1.0 - s_cur), ds_cap)
                s_next = s_cur + ds
                if 1.0 - s_next < 1e-9:
                    s_next = 1.0
            else:
                s_next = 1.0
            for i in range(6):
                xi_s[i] = s_next * xi0[i]
            exp6_into(xi_s, E6)
            matmul4(T_start, E6, T_carrot)
            log6_rel(Tc, T_carrot, xi)
            adjoint_apply(Tc, xi, V, 1.0)
            jacobian_spatial(Tj, axes, J)
            if not pinv_apply(J, V, dq, pivot_tol):
                status = STATUS_SINGULAR
                break
        else:
            adjoint_apply(Tc, xi, V, tau)
            _cap_twist(V, Tc, max_step_m / beta, max_step_rad / beta)
            jacobian_spatial(Tj, axes, J)
            if not pinv_apply(J, V, dq, pivot_tol):
                status = STATUS_SINGULAR
                break
            for j in range(n):
                dq[j] *= beta
        shrink = 1.0
        if use_sew and _outside(q, dq, lower, upper, eps_out):
            # ---------------- Mode 2: swing the elbow (Algorithm 1)
            psi_c, Jpsi, ok = sew_at(Tj, e_t, e_r, use_cross)
            if not ok:
                status = STATUS_SINGULAR
                break
            for r in range(6):
                for c in range(n):
                    Ja[r, c] = J[r, c]
            for c in range(n):
                Ja[6, c] = Jpsi[c]
            if not solve_square(Ja, e_last, ndir, pivot_tol):
                status = STATUS_SINGULAR
                break
            d, ok = calculate_sew_change(q, ndir, lower, upper, eps_in, max_dpsi_rad,
                                         min_margin_gain_rad)
            if ok and abs(d) < psi_tol_rad:
                # (nearly) inside the inner bound already: the step itself is too long
                stuck = False
                while _outside(q, dq, lower, upper, eps_out):
                    big = 0.0
                    for j in range(n):
                        big = max(big, abs(dq[j]))
                    if big <= min_step_rad:
                        stuck = True
                        break
                    for j in range(n):
                        dq[j] /= step_divisor
                if stuck:
                    status = STATUS_MODE2_BLOCKED
                    for j in range(n):
                        if q[j] + dq[j] < lower[j] + eps_out or q[j] + dq[j] > upper[j] - eps_out:
                            mask |= 1 << j
                    break
            elif not ok:
                status = STATUS_MODE2_BLOCKED
                for j in range(n):
                    if q[j] + dq[j] < lower[j] + eps_out or q[j] + dq[j] > upper[j] - eps_out:
                        mask |= 1 << j
                break
            else:
                psi_d = psi_c + d
                T_hold[:, :] = Tc
                first = rows
                sew_failed = False
                for _k in range(max_sew_iterations):
                    if it >= max_iterations:
                        break
                    fk_frames(q, placements, axes, T_last_tcp, Tj, Tc)
                    psi_c, Jpsi, ok = sew_at(Tj, e_t, e_r, use_cross)
                    if not ok:
                        sew_failed = True
                        break
                    err = _wrap(psi_d - psi_c)
                    if abs(err) < psi_tol_rad:
                        break
                    step = sew_gain * err
                    if step > sew_max_step_rad:
                        step = sew_max_step_rad
                    elif step < -sew_max_step_rad:
                        step = -sew_max_step_rad
                    jacobian_spatial(Tj, axes, J)
                    log6_rel(Tc, T_hold, xi)
                    adjoint_apply(Tc, xi, V, 1.0)
                    for r in range(6):
                        rhs[r] = V[r]
                        for c in range(n):
                            Ja[r, c] = J[r, c]
                    rhs[6] = step
                    for c in range(n):
                        Ja[6, c] = Jpsi[c]
                    if not solve_square(Ja, rhs, dq, pivot_tol):
                        sew_failed = True
                        break
                    if _outside(q, dq, lower, upper, 0.0):
                        break
                    for j in range(n):
                        q[j] += dq[j]
                    q_out[rows] = q
                    mode_out[rows] = 2
                    rows += 1
                    it += 1
                if n_ep < max_ep:
                    episodes_out[n_ep, 0] = first
                    episodes_out[n_ep, 1] = rows - 1
                n_ep += 1
                if sew_failed:
                    status = STATUS_SINGULAR
                    break
                if rows == first:
                    # no self-motion step was possible: blocked
                    status = STATUS_MODE2_BLOCKED
                    for j in range(n):
                        if q[j] < lower[j] + eps_in or q[j] > upper[j] - eps_in:
                            mask |= 1 << j
                    break
                continue
        else:
            blocked = False
            while _outside(q, dq, lower, upper, 0.0):
                big = 0.0
                for j in range(n):
                    big = max(big, abs(dq[j]))
                if big <= min_step_rad:
                    blocked = True
                    break
                for j in range(n):
                    dq[j] /= step_divisor
                shrink /= step_divisor
            if blocked:
                status = STATUS_JOINT_LIMIT
                for j in range(n):
                    if q[j] + dq[j] < lower[j] or q[j] + dq[j] > upper[j]:
                        mask |= 1 << j
                break
        for j in range(n):
            q[j] += dq[j]
        q_out[rows] = q
        mode_out[rows] = 1
        rows += 1
        it += 1
        if track_screw:
            s_cur = s_cur + (s_next - s_cur) * shrink
    return status, rows, it, n_ep, mask, pe, re
