"""The shoulder-elbow-wrist (SEW) angle of the Panda and its Jacobian (stereographic form).

The SEW angle ``psi`` parameterises the self-motion of a 7-DoF arm: with the tool pose fixed,
the elbow swings about the shoulder-wrist line and ``psi`` measures that swing. Following Elias
& Wen (2024, "Redundancy parameterization and inverse kinematics of 7-DOF revolute
manipulators"), the stereographic SEW angle is

    w_hat = unit(W - S)
    n_ref = unit((w_hat - e_t) x e_r)
    n_sew = unit(P n_arm),   P = I - w_hat w_hat^T   (the arm-plane normal, made normal to w_hat)
    psi   = atan2(n_sew . (w_hat x n_ref), n_sew . n_ref)

It is singular only when ``w_hat = e_t``; ``e_t = -z`` (the wrist never goes straight below the
shoulder) and ``e_r = +x`` by default.

Points on the Panda (base frame): ``S`` = the shoulder, where joints 1-3 meet (0, 0, 0.333);
``E`` = the origin of the joint-4 frame; ``W`` = the origin of the joint-7 frame, 0.107 m
behind the flange: it is fixed by the tool pose, so ``psi`` is a true redundancy parameter
(a self-motion with the tool held changes only ``psi``).

The arm-plane normal ``n_arm``: two choices, both handled by the same core
(:func:`psi_and_gradient`):

* ``"elbow_axis"`` (default): ``n_arm = z4``, the joint-4 axis. S, E and the wrist centre lie
  in the plane normal to z4, so this is the classical arm plane; unlike ``(W - S) x (E - S)``
  it does not vanish or flip sign when the arm is stretched (S, E, W are collinear near
  q4 = -0.467 rad), and ``|P z4| >= 0.95`` on the Panda, so the angle is smooth everywhere
  except at ``w_hat = e_t``. Its Jacobian: ``J_psi = dpsi/dW . Jp_W + dpsi/dz4 . Jz4`` with
  ``Jz4[:, j] = w_j x z4`` (j < 4).
* ``"cross"``: ``n_arm = (W - S) x (E - S)`` (docs/method.md's form):
  ``J_psi = dpsi/dE . Jp_E + dpsi/dW . Jp_W``. Undefined when S, E, W are collinear.

The core functions are plain Python/numpy (callable as is) marked ``register_jitable``, so
the compiled planner in ``stages.plan.kernels`` inlines these very functions (one
implementation of the maths). Numba's on-disk cache of the kernels does not notice edits to
this file: after changing it, delete ``stages/plan/__pycache__/kernels.*.nb*``
(``tests/test_plan_kernels.py`` compares kernel and numpy results, so a stale cache fails).
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Default stereographic singular direction (the wrist never points straight down).
E_T = np.array([0.0, 0.0, -1.0])
#: Default stereographic reference direction (any unit vector normal to E_T).
E_R = np.array([1.0, 0.0, 0.0])
#: Shoulder-wrist distance [m] below which the angle is declared undefined.
MIN_ARM_LENGTH_M = 1e-6


@register_jitable
def _cross(a: Array, b: Array) -> Array:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@register_jitable
def _dot(a: Array, b: Array) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@register_jitable
def _norm(a: Array) -> float:
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@register_jitable
def psi_and_gradient(
    a: Array, n_arm: Array, e_t: Array, e_r: Array
) -> tuple[float, Array, Array, bool]:
    """Stereographic SEW angle and its gradients w.r.t. ``a = W - S`` and the raw normal.

    Args:
        a: (3,) shoulder-to-wrist vector ``W - S`` [m].
        n_arm: (3,) arm-plane normal before projection (need not be unit or normal to ``a``).
        e_t: (3,) unit singular direction.
        e_r: (3,) unit reference direction, normal to ``e_t``.

    Returns:
        ``(psi, dpsi_da (3,), dpsi_dn_arm (3,), ok)``; ``ok`` is False (and psi = 0) when the
        angle is undefined (``a`` tiny, ``w_hat = e_t``, or ``n_arm`` parallel to ``a``).

    Example:
        >>> psi, g_a, g_n, ok = psi_and_gradient(
        ...     np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), E_T, E_R)
        >>> round(float(psi), 6), ok
        (1.570796, True)
    """
    g_a = np.zeros(3)
    g_n = np.zeros(3)
    la = _norm(a)
    if la < MIN_ARM_LENGTH_M:
        return 0.0, g_a, g_n, False
    w = a / la
    # n_ref
    r = _cross(w - e_t, e_r)
    lr = _norm(r)
    # u = P n_arm
    wn = _dot(w, n_arm)
    u = n_arm - wn * w
    lu = _norm(u)
    if lr < 1e-9 or lu < 1e-9 * max(_norm(n_arm), 1e-300):
        return 0.0, g_a, g_n, False
    nr = r / lr
    n = u / lu
    m = _cross(w, nr)
    x = _dot(n, nr)
    y = _dot(n, m)
    rho = x * x + y * y
    psi = np.arctan2(y, x)
    # gradients of psi w.r.t. n, n_ref and w (w only through m = w x n_ref)
    gn = (x * m - y * nr) / rho
    gnr = (x * _cross(n, w) - y * n) / rho
    gw = -x * _cross(n, nr) / rho
    # n_ref(w): dnr = (I - nr nr^T)/lr * (-[e_r]x) dw  ->  gw += (-[e_r]x)^T (I - nr nr^T) gnr / lr
    t = (gnr - _dot(nr, gnr) * nr) / lr
    gw += _cross(e_r, t)  # (-[e_r]x)^T t = [e_r]x t = e_r x t
    # n(w, n_arm): dn = (I - n n^T)/lu * (P dn_arm - (wn I + w n_arm^T) dw)
    s = (gn - _dot(n, gn) * n) / lu
    gw -= wn * s + n_arm * _dot(w, s)  # (wn I + w n_arm^T)^T s = wn s + n_arm (w . s)
    g_n[:] = s - _dot(w, s) * w  # P s
    # w(a): dw = P / la da
    g_a[:] = (gw - _dot(w, gw) * w) / la
    return psi, g_a, g_n, True


@register_jitable
def sew_from_frames(
    p_S: Array,
    p_E: Array,
    p_W: Array,
    z4: Array,
    Jp_E: Array,
    Jp_W: Array,
    Jz4: Array,
    e_t: Array,
    e_r: Array,
    use_cross: bool,
) -> tuple[float, Array, bool]:
    """SEW angle and its joint Jacobian from the arm points and their Jacobians.

    Args:
        p_S, p_E, p_W: (3,) shoulder, elbow, wrist points in the base frame [m].
        z4: (3,) unit joint-4 axis in the base frame.
        Jp_E, Jp_W: (3, n) point Jacobians of E and W (``dp = Jp dq``).
        Jz4: (3, n) Jacobian of z4 (``dz4 = Jz4 dq``).
        e_t, e_r: stereographic directions (see :func:`psi_and_gradient`).
        use_cross: True for the ``"cross"`` normal ``(W - S) x (E - S)``, False for z4.

    Returns:
        ``(psi, J_psi (n,), ok)``.
    """
    a = p_W - p_S
    nq = Jp_W.shape[1]
    J = np.zeros(nq)
    if use_cross:
        b = p_E - p_S
        n_arm = _cross(a, b)
        psi, g_a, g_n, ok = psi_and_gradient(a, n_arm, e_t, e_r)
        if not ok:
            return 0.0, J, False
        # n_arm = a x b: d n_arm = -[b]x da + [a]x db
        g_a_tot = g_a + _cross(b, g_n)  # (-[b]x)^T g = [b]x g = b x g
        g_b = -_cross(a, g_n)  # ([a]x)^T g = -a x g
        for j in range(nq):
            J[j] = _dot(g_a_tot, Jp_W[:, j]) + _dot(g_b, Jp_E[:, j])
        return psi, J, True
    psi, g_a, g_n, ok = psi_and_gradient(a, z4, e_t, e_r)
    if not ok:
        return 0.0, J, False
    for j in range(nq):
        J[j] = _dot(g_a, Jp_W[:, j]) + _dot(g_n, Jz4[:, j])
    return psi, J, True


def sew_psi(panda, q: Array) -> float:
    """The SEW angle alone (the ``"elbow_axis"`` normal) at ``q`` [rad]: what
    :func:`sew_angle` returns first, by the same arithmetic, without its Jacobian (the twelve
    cross products of which cost six times the angle; the report evaluates ~150 000 angles
    for the paper suite's margin plots). 0.0 where the angle is undefined.

    Example:
        >>> from stages.common.robot import load_panda
        >>> q = load_panda().q_neutral
        >>> bool(sew_psi(load_panda(), q) == sew_angle(load_panda(), q)[0])
        True
    """
    T = panda.joint_poses(q)
    return float(psi_and_gradient(T[6, :3, 3] - T[1, :3, 3], T[3, :3, 2], E_T, E_R)[0])


def sew_angle(panda, q: Array, *, normal: str = "elbow_axis") -> tuple[float, Array, bool]:
    """SEW angle and its Jacobian ``J_psi`` (7,) at ``q`` from the pinocchio model.

    Args:
        panda: a :class:`stages.common.robot.PandaModel`.
        q: (7,) joint vector [rad].
        normal: ``"elbow_axis"`` (default) or ``"cross"`` (see the module docstring).

    Returns:
        ``(psi [rad], J_psi (7,), ok)`` with ``dpsi = J_psi . dq``.

    Example:
        >>> from stages.common.robot import load_panda
        >>> psi, J, ok = sew_angle(load_panda(), load_panda().q_neutral)
        >>> ok, J.shape
        (True, (7,))
    """
    if normal not in ("elbow_axis", "cross"):
        raise ValueError(f"normal must be 'elbow_axis' or 'cross', got {normal!r}")
    T = panda.joint_poses(q)  # (7, 4, 4) joint frames after rotation
    p_S, p_E, p_W = T[1, :3, 3], T[3, :3, 3], T[6, :3, 3]
    z = T[:, :3, 2]
    p = T[:, :3, 3]
    Jp_E = np.zeros((3, 7))
    Jp_W = np.zeros((3, 7))
    Jz4 = np.zeros((3, 7))
    for j in range(7):
        if j < 3:
            Jp_E[:, j] = np.cross(z[j], p_E - p[j])
            Jz4[:, j] = np.cross(z[j], z[3])
        if j < 6:
            Jp_W[:, j] = np.cross(z[j], p_W - p[j])
    return sew_from_frames(p_S, p_E, p_W, z[3], Jp_E, Jp_W, Jz4, E_T, E_R, normal == "cross")
