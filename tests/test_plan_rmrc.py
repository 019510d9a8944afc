"""ScLERP + RMRC legs: on the screw, Mode 2 rescues a joint-limit stop, failures are data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stages.common import se3
from stages.common.robot import load_panda
from stages.plan.params import RmrcParams
from stages.plan.rmrc import RmrcPlanner, screw_deviation

#: A goal (FK of this configuration, row 17 of the benchmark's fk_random set) whose straight
#: screw from the ready pose drives joint 2 into its limit.
Q_GOAL_JOINT2 = np.array([1.5374537157098405, 0.8766884581450896, 2.3393944039317858,
                          -2.8213658488030604, 0.3024344862123769, 2.1859747799632485,
                          2.6767365391297733])


@pytest.fixture(scope="module")
def panda():
    return load_panda()


@pytest.fixture(scope="module")
def planners(panda):
    p = RmrcParams()
    return {"sclerp_sew": RmrcPlanner(panda, dataclasses.replace(p, use_sew=True)),
            "sclerp": RmrcPlanner(panda, dataclasses.replace(p, use_sew=False))}


@pytest.mark.parametrize("planner", ["sclerp_sew", "sclerp"])
def test_tool_stays_on_the_screw_of_each_leg(panda, planners, planner):
    """Typical guiding legs (0.1 - 0.3 m, up to 90 degrees about an offset axis)."""
    pl = planners[planner]
    q0 = np.array([0.1, -0.4, 0.1, -2.2, 0.05, 1.9, 0.8])
    T0 = panda.fk(q0)
    legs = [T0 @ se3.trans(0.0, 0.0, -0.2),  # straight lift along the tool axis
            T0 @ se3.trans(0.1, 0.15, 0.05) @ se3.rot_z(np.pi / 2),  # translate + turn
            T0 @ se3.trans(0.0, 0.1, 0.0) @ se3.rot_x(0.6) @ se3.trans(0, -0.1, 0)]  # offset axis
    for T_goal in legs:
        r = pl.plan(q0, T_goal)
        assert r.ok, r.status
        T_path = pl.tool_poses(r.q)
        dp, da = screw_deviation(T_path, T0, T_goal)
        assert dp < 1e-3
        assert np.degrees(da) < 0.5
        assert se3.position_distance(T_path[-1], T_goal) < RmrcParams().pos_tol_m


def test_kinlib_steps_drift_off_the_screw_where_tracking_does_not(panda):
    """Why track_screw is the stage default: a long turning leg, same start and goal."""
    q0 = np.array(panda.q_neutral)
    T0 = panda.fk(q0)
    T_goal = T0 @ se3.trans(0.2, 0.25, -0.1) @ se3.rot_z(2.0) @ se3.rot_x(0.5)
    dev = {}
    for name, prm in (("kinlib", RmrcParams.kinlib()), ("tracking", RmrcParams())):
        pl = RmrcPlanner(panda, prm)
        r = pl.plan(q0, T_goal)
        assert r.ok
        dev[name] = screw_deviation(pl.tool_poses(r.q), T0, T_goal)[0]
    assert dev["tracking"] < 1e-3 < dev["kinlib"]


def test_sclerp_stops_at_a_joint_limit_where_sclerp_sew_completes(panda, planners):
    T_goal = panda.fk(Q_GOAL_JOINT2)
    q0 = np.array(panda.q_neutral)
    base = planners["sclerp"].plan(q0, T_goal)
    assert base.status == "joint_limit"
    assert 2 in base.limit_joints
    q_stop = base.q[-1]
    assert min(q_stop[1] - panda.lower[1], panda.upper[1] - q_stop[1]) < 1e-3  # really at it
    sew = planners["sclerp_sew"].plan(q0, T_goal)
    assert sew.ok, sew.status
    assert sew.n_episodes >= 1 and np.any(sew.mode == 2)
    T_end = panda.fk(sew.q[-1])
    assert se3.position_distance(T_end, T_goal) < RmrcParams().pos_tol_m
    assert se3.chordal_distance(T_end, T_goal) < RmrcParams().rot_tol_chordal
    # every configuration within the limits; outside Mode 2 never closer than eps_out
    assert np.all(sew.q >= panda.lower) and np.all(sew.q <= panda.upper)
    margin = np.minimum(sew.q - panda.lower, panda.upper - sew.q).min(axis=1)
    assert margin.min() >= RmrcParams().eps_out_rad - 1e-9
    # during Mode 2 the tool holds its pose: the self-motion changes only the SEW angle
    a, b = sew.episodes[0]
    T_ep = planners["sclerp_sew"].tool_poses(sew.q[a - 1:b + 1])
    assert se3.position_distance(T_ep, T_ep[0]).max() < 1e-4
    psi = planners["sclerp_sew"].sew_angles(sew.q[a - 1:b + 1])
    assert abs(psi[-1] - psi[0]) > 0.05


def test_failures_are_reported_not_raised(panda, planners):
    q0 = np.array(panda.q_neutral)
    pl = planners["sclerp_sew"]
    r = pl.plan(q0, np.full((4, 4), np.nan))
    assert r.status == "bad_input" and len(r.q) == 1
    r = pl.plan(np.full(7, np.nan), panda.fk(q0))
    assert r.status == "bad_input"
    far = se3.trans(1.5, 0.0, 0.4) @ panda.fk(q0)  # 1.5 m beyond reach
    r = pl.plan(q0, far)
    assert not r.ok and r.status in ("joint_limits_mode2", "singular", "iteration_cap")
    capped = RmrcPlanner(panda, dataclasses.replace(RmrcParams(), max_iterations=20))
    r = capped.plan(q0, panda.fk(q0) @ se3.trans(0.2, 0.0, 0.0))
    assert r.status == "iteration_cap" and r.iterations == 20 and len(r.q) == 21


def test_screw_deviation_matches_a_dense_numpy_search():
    rng = np.random.default_rng(12)
    T_a = se3.exp6(rng.normal(size=6) * 0.3)
    T_b = T_a @ se3.exp6(np.r_[0.2, -0.1, 0.15, 0.4, 0.9, -0.3])
    s = rng.uniform(0, 1, size=25)
    # poses near the screw, pushed off by known small offsets
    T_path = T_a @ se3.exp6(s[:, None] * se3.log6(se3.inv(T_a) @ T_b)) @ se3.exp6(
        rng.normal(size=(25, 6)) * 2e-3)
    dp, da = screw_deviation(T_path, T_a, T_b)
    dense = T_a @ se3.exp6(np.linspace(0, 1, 20001)[:, None] * se3.log6(se3.inv(T_a) @ T_b))
    d = np.linalg.norm(T_path[:, None, :3, 3] - dense[None, :, :3, 3], axis=-1)
    k = np.argmin(d, axis=1)
    assert dp == pytest.approx(float(d.min(axis=1).max()), abs=1e-6)
    assert da == pytest.approx(float(se3.angle_distance(dense[k], T_path).max()), abs=1e-4)


#: Singular passages (start q, goal = FK of the second q), built beside configurations with
#: q2 = q5 = 0 and a nearly stretched elbow where J J^T is singular to ~1e-6; at the branch
#: base the undamped planner jumped 0.6-2.4 rad in one step here and left the screw by
#: 24-339 mm (sclerp_sew and sclerp, most legs still reported as successes).
SINGULAR_PASSAGES = [
    ([-2.2712, -0.4984, 1.7119, -0.4832, 0.0422, 1.7156, 0.0369],
     [-2.5308, 0.4984, 1.7796, -0.589, -0.0422, 1.5152, -0.2797]),
    ([2.1058, 0.0322, 2.1442, -0.5176, 0.3741, 0.4307, 1.0761],
     [2.2805, -0.0322, 1.9093, -0.4488, -0.3741, 0.6377, 1.2235]),
    ([1.5061, 0.0403, -1.9443, -0.477, -0.202, 2.3807, 0.1855],
     [1.7638, -0.0403, -1.6208, -0.3028, 0.202, 2.6249, 0.1666]),
    ([-2.3246, 0.0051, 1.2411, -0.5886, 0.0592, 0.8939, 1.0862],
     [-1.9385, -0.0051, 1.1941, -0.3327, -0.0592, 1.1431, 1.3035]),
]


@pytest.mark.parametrize("planner", ["sclerp_sew", "sclerp"])
def test_singular_passages_stay_on_the_screw_or_fail_as_singular(panda, planners, planner):
    """Damped steps, capped joint steps, and the screw tolerance at every step."""
    prm = RmrcParams()
    pl = planners[planner]
    outcomes = []
    for q_a, q_b in SINGULAR_PASSAGES:
        q_a = np.array(q_a)
        assert np.linalg.svd(panda.jacobian_spatial(q_a), compute_uv=False)[-1] < 5e-3
        T_a, T_b = panda.fk(q_a), panda.fk(np.array(q_b))
        r = pl.plan(q_a, T_b)
        outcomes.append(r.status)
        assert np.abs(np.diff(r.q, axis=0)).max() <= prm.max_joint_step_rad + 1e-12
        assert r.ok or (r.status == "singular" and r.off_screw), r.status
        kept = r.q if r.ok else r.q[:-1]  # an off-screw failure ends at the offending pose
        dp, da = screw_deviation(pl.tool_poses(kept), T_a, T_b)
        # the kernel measures against the nearest screw pose in a weighted norm; the
        # diagnostic against the position-nearest one: allow that small difference
        assert dp < prm.max_screw_dev_m * 1.05 and da < prm.max_screw_dev_rad * 1.05
        if not r.ok:
            dp_all, da_all = screw_deviation(pl.tool_poses(r.q), T_a, T_b)
            assert dp_all > prm.max_screw_dev_m * 0.95 or da_all > prm.max_screw_dev_rad * 0.95
    assert outcomes.count("success") >= 2  # the damping carries most of them through


def test_exact_step_before_damping_keeps_a_near_singular_leg_on_its_screw(panda):
    """Below the damping onset a step stays exact (scaled to the joint cap) while it needs at
    most ``exact_step_ratio`` times the cap. On the first singular passage the old rule
    (ratio 1: damped as soon as the cap is exceeded) leaves the screw by ~18 mm and the leg
    fails as singular; with the default ratio it stays within 2 mm and succeeds."""
    q_a, q_b = (np.array(q) for q in SINGULAR_PASSAGES[0])
    T_a, T_b = panda.fk(q_a), panda.fk(q_b)
    loose = dict(max_screw_dev_m=np.inf, max_screw_dev_rad=np.inf)
    dev = {}
    for ratio in (1.0, RmrcParams().exact_step_ratio):
        pl = RmrcPlanner(panda, RmrcParams(exact_step_ratio=ratio, **loose))
        r = pl.plan(q_a, T_b)
        assert r.ok, (ratio, r.status)
        assert np.abs(np.diff(r.q, axis=0)).max() <= RmrcParams().max_joint_step_rad + 1e-12
        dev[ratio] = screw_deviation(pl.tool_poses(r.q), T_a, T_b)[0]
    assert dev[1.0] > 10e-3 and dev[RmrcParams().exact_step_ratio] < 2e-3, dev
    strict = RmrcPlanner(panda, RmrcParams(exact_step_ratio=1.0)).plan(q_a, T_b)
    assert strict.status == "singular" and strict.off_screw
    assert RmrcPlanner(panda, RmrcParams()).plan(q_a, T_b).ok


def test_damping_bounds_the_step_at_an_exact_singularity(panda):
    """At a rank-deficient J the plain pseudo-inverse fails; the damped one stays bounded."""
    from stages.plan import kernels as K

    q = np.array([-1.691, 0.0, -1.572, -0.273, 0.0, 3.358, -1.67])  # sigma_min ~ 5e-7
    J = panda.jacobian_spatial(q)
    U, S, Vt = np.linalg.svd(J)
    V = U[:, -1] * 0.01  # 1 cm / 0.01 rad along the lost direction
    dq = np.empty(7)
    M, L, y, u = np.empty((6, 6)), np.empty((6, 6)), np.empty(6), np.full(6, 6 ** -0.5)
    assert np.linalg.norm(np.linalg.pinv(J) @ V) > 1e3  # what the plain step would be
    ok, sigma = K.damped_solve(J, V, dq, 0.1, 0.02, 0.05, 1e-12, M, L, y, u, 3)
    assert ok and sigma < 1e-3
    lam2 = 0.05 ** 2 * (1 - (sigma / 0.02) ** 2)
    np.testing.assert_allclose(dq, J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), V),
                               atol=1e-9)
    assert np.linalg.norm(dq) <= 0.01 / (2 * np.sqrt(lam2)) + 1e-12
    # away from singularities: the exact minimum-norm step; the estimate bounds sigma above
    q = np.array(panda.q_neutral)
    J = panda.jacobian_spatial(q)
    u[:] = 6 ** -0.5
    ok, sigma = K.damped_solve(J, V, dq, 0.0, 0.02, 0.05, 1e-12, M, L, y, u, 3)
    sigma_true = np.linalg.svd(J, compute_uv=False)[-1]
    assert ok and sigma_true - 1e-12 <= sigma < sigma_true * 1.01
    np.testing.assert_allclose(dq, np.linalg.pinv(J) @ V, atol=1e-12)
    # a small step near the singularity is exact too (nothing asks for the lost direction)
    q = np.array([-1.691, 0.0, -1.572, -0.273, 0.0, 3.358, -1.67])
    J = panda.jacobian_spatial(q)
    V_ok = np.linalg.svd(J)[0][:, 0] * 0.01
    ok, sigma = K.damped_solve(J, V_ok, dq, 0.1, 0.02, 0.05, 1e-12, M, L, y, u, 3)
    assert ok and sigma == np.inf
    np.testing.assert_allclose(J @ dq, V_ok, atol=1e-9)


@pytest.mark.parametrize("damped", [False, True])
def test_a_step_shortened_in_mode2_advances_the_screw_by_as_much(panda, damped):
    """Mode 2's "joints already inside the inner bound" branch divides the step: the screw
    parameter must shrink with it. At the branch base it did not, the carrot ran ahead and
    the next steps were up to 7.9x the 1 cm cap (40 mm off the screw on this leg)."""
    plain = {} if damped else dict(damping_onset_sigma=0.0, max_damping=0.0,
                                   max_joint_step_rad=np.inf, max_screw_dev_m=np.inf,
                                   max_screw_dev_rad=np.inf)
    prm = RmrcParams(eps_in_rad=0.03, use_sew=True, **plain)  # small inner bound: often hit
    pl = RmrcPlanner(panda, prm)
    q0 = np.array(panda.q_neutral)
    T_goal = panda.fk(np.array([-1.3661, -1.5393, -1.4944, -2.8164, 1.7834, 0.6243, -1.7654]))
    r = pl.plan(q0, T_goal)
    assert r.ok, r.status
    P = pl.tool_poses(r.q)[:, :3, 3]
    d = np.linalg.norm(np.diff(P, axis=0), axis=1)
    mode1 = (r.mode[1:] == 1) & (r.mode[:-1] == 1)
    assert d[mode1].max() < prm.max_step_m * 1.05
    assert screw_deviation(pl.tool_poses(r.q), panda.fk(q0), T_goal)[0] < 1e-3
