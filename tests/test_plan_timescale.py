"""Time scaling: every sample within the velocity and acceleration limits, path kept."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common.robot import load_panda
from stages.plan.timescale import limit_violation, thin_waypoints, time_scale


@pytest.fixture(scope="module")
def panda():
    return load_panda()


def _curvy_path(panda, n=120):
    s = np.linspace(0.0, 1.0, n)[:, None]
    q0 = np.asarray(panda.q_neutral)
    amp = np.array([1.2, 0.5, 0.9, 0.6, 1.5, 0.7, 2.0])
    return q0 + amp * np.sin(np.pi * s) * np.array([1, -1, 1, 1, -1, 1, 1]) * (1 + 0.3 * s)


def test_every_sample_is_within_the_limits(panda):
    vlim, alim = np.asarray(panda.velocity_limit), np.asarray(panda.accel_limit)
    Q = _curvy_path(panda)
    tr = time_scale([Q[:60], Q[59:], 0.5, Q[::-1]], vlim, alim, sample_dt_s=0.01)
    v, a = limit_violation(tr.qd, tr.qdd, vlim, alim)
    assert v <= 1.0 and a <= 1.0
    assert v > 0.5 or a > 0.5  # time-optimal-ish: the limits are actually used
    dt = np.diff(tr.t_s)
    np.testing.assert_allclose(dt, 0.01, atol=1e-9)  # uniform samples
    # at rest where pieces meet, and the path passes through the piece end points
    for t_end, Q_end in zip(tr.piece_end_s, [Q[59], Q[-1], Q[-1], Q[0]], strict=True):
        k = int(np.argmin(np.abs(tr.t_s - t_end)))
        assert abs(tr.t_s[k] - t_end) < 1e-9
        np.testing.assert_allclose(tr.q[k], Q_end, atol=1e-12)
        np.testing.assert_allclose(tr.qd[k], 0.0, atol=1e-9)
    # the hold keeps still
    hold = tr.piece == 2
    assert np.all(tr.qd[hold] == 0.0) and np.ptp(tr.q[hold], axis=0).max() == 0.0
    # positions stay within the span of the waypoints (PCHIP does not overshoot)
    assert np.all(tr.q >= Q.min(axis=0) - 1e-12) and np.all(tr.q <= Q.max(axis=0) + 1e-12)


def test_samples_follow_the_waypoint_path(panda):
    Q = _curvy_path(panda, 200)
    tr = time_scale([Q], np.asarray(panda.velocity_limit), np.asarray(panda.accel_limit))
    # every sample lies close to the polyline through the waypoints
    seg_a, seg_b = Q[:-1], Q[1:]
    worst = 0.0
    for q in tr.q[::5]:
        t = np.clip(np.einsum("ij,ij->i", q - seg_a, seg_b - seg_a)
                    / np.einsum("ij,ij->i", seg_b - seg_a, seg_b - seg_a), 0, 1)
        worst = max(worst, float(np.min(np.linalg.norm(seg_a + t[:, None] * (seg_b - seg_a) - q,
                                                       axis=1))))
    assert worst < 1e-3


def test_thin_waypoints_keeps_ends_and_drops_repeats():
    Q = np.array([[0.0], [1e-6], [0.5], [0.5 + 1e-7], [1.0], [1.0]])
    out = thin_waypoints(Q, 1e-4)
    np.testing.assert_array_equal(out[:, 0], [0.0, 0.5, 1.0])


def test_tool_limits_cap_the_carry_and_leave_other_pieces_alone(panda):
    from stages.plan.timescale import ToolLimits, tcp_jacobian, tool_twist

    vlim, alim = np.asarray(panda.velocity_limit), np.asarray(panda.accel_limit)
    Q = _curvy_path(panda)[:60]  # a wrist-turning path without a cusp
    lim = ToolLimits(ang_vel_radps=1.0, ang_acc_radps2=4.0, lin_vel_mps=0.5, lin_acc_mps2=2.0)
    J = tcp_jacobian(panda)
    free = time_scale([Q], vlim, alim)
    held = time_scale([Q, Q[::-1]], vlim, alim, tool_limits=[lim, None], tool_jacobian=J)
    tw_free = tool_twist(panda, free.q, free.qd)
    assert np.linalg.norm(tw_free[:, 3:], axis=1).max() > 2.0  # the free path turns fast
    first = held.piece == 0
    tw = tool_twist(panda, held.q[first], held.qd[first])
    assert np.linalg.norm(tw[:, 3:], axis=1).max() <= 1.0 * 1.02
    assert np.linalg.norm(tw[:, :3], axis=1).max() <= 0.5 * 1.02
    acc = np.diff(tw, axis=0)[1:-1] / 0.01  # limits hold at toppra's grid points: ~10 % between
    assert np.abs(acc[:, 3:]).max() <= 4.0 * 1.15 and np.abs(acc[:, :3]).max() <= 2.0 * 1.15
    # the second piece (no tool limits) is as fast as the free path reversed
    assert held.piece_end_s[1] - held.piece_end_s[0] == pytest.approx(free.t_s[-1], abs=0.011)
    v, a = limit_violation(held.qd, held.qdd, vlim, alim)
    assert v <= 1.0 and a <= 1.0


def test_tcp_jacobian_matches_finite_differences(panda):
    from stages.plan.timescale import tcp_jacobian

    q = np.asarray(panda.q_neutral) + 0.2
    dq = np.full(7, 1e-6)
    T0, T1 = panda.fk(q), panda.fk(q + dq)
    tw = tcp_jacobian(panda)(q) @ dq
    np.testing.assert_allclose(tw[:3], T1[:3, 3] - T0[:3, 3], atol=1e-10)


def test_tcp_jacobian_is_bitwise_the_cross_product_form(panda):
    """The written-out ``v - p x w`` and the one-pass FK give the bits of the original
    ``jacobian_spatial`` + ``fk`` + ``np.cross`` form (plan outputs stay byte-identical)."""
    from stages.plan.timescale import tcp_jacobian

    J = tcp_jacobian(panda)
    rng = np.random.default_rng(7)
    for q in rng.uniform(panda.lower, panda.upper, size=(300, 7)):
        Js, p = panda.jacobian_spatial(q), panda.fk(q)[:3, 3]
        ref = Js.copy()
        ref[:3] = Js[:3] - np.cross(p, Js[3:].T).T
        assert np.array_equal(J(q), ref)
        J_s, p_tcp = panda.jacobian_spatial_and_tcp(q)
        assert np.array_equal(J_s, Js) and np.array_equal(p_tcp, p)


def test_pieces_share_the_joint_constraints_with_the_same_result(panda):
    """The joint constraints are made once per limits and shared by every piece: a piece
    timed with them is bit for bit the piece timed with freshly made ones."""
    from stages.plan import timescale

    vlim, alim = np.asarray(panda.velocity_limit), np.asarray(panda.accel_limit)
    Q = _curvy_path(panda)[:60]
    timescale._joint_constraints.cache_clear()
    fresh = time_scale([Q], vlim, alim)
    shared = time_scale([Q[::-1], Q], vlim, alim)  # the second piece reuses the first's
    assert timescale._joint_constraints.cache_info().hits >= 1
    n = len(fresh.t_s) - 1  # a later piece's first sample is the earlier one's last
    assert np.array_equal(shared.piece[-n:], np.ones(n))
    for a, b in ((fresh.q, shared.q), (fresh.qd, shared.qd), (fresh.qdd, shared.qdd)):
        assert np.array_equal(a[1:], b[-n:])


def test_a_retreat_one_toppra_grid_finds_uncontrollable_is_scaled_on_another(panda):
    """A real retreat (ScLERP + SEW, its steps shrinking to 1e-6 rad as RMRC converges) on
    which toppra's 200-point grid found the path uncontrollable on the CI machine kind (AMD
    EPYC): the instance failed with "no feasible parameterisation" in a robustness copy
    of the paper suite, while 100 and 400 points scale it. The piece is tried on the grids
    of :func:`grid_sizes` in turn; the samples keep the limits and the path."""
    from pathlib import Path

    from stages.plan.params import Params
    from stages.plan.timescale import grid_sizes

    Q = np.loadtxt(Path(__file__).parent / "data" / "retreat_toppra_grid.csv", delimiter=",")
    p = Params()
    vlim = np.asarray(panda.velocity_limit) * p.velocity_scale
    alim = np.asarray(panda.accel_limit) * p.accel_scale
    assert grid_sizes(p.toppra_gridpoints)[0] == 200
    tr = time_scale([Q], vlim, alim, sample_dt_s=p.sample_dt_s, gridpoints=p.toppra_gridpoints)
    v, a = limit_violation(tr.qd, tr.qdd, vlim, alim)
    assert v <= 1.0 and a <= 1.0
    np.testing.assert_allclose(tr.q[0], Q[0], atol=1e-12)
    np.testing.assert_allclose(tr.q[-1], Q[-1], atol=1e-12)
    assert grid_sizes(30) == (30, 60)  # no grid repeated, none below 30 points
