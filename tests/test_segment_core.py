"""Segmentation core: kernels against se3, synthetic chains with known answers, errors."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from stages.common import se3
from stages.segment import kernels
from stages.segment.core import (
    pose_arrays,
    segment_boundaries,
    segment_demonstration,
    segment_trajectory,
)
from stages.segment.params import Params
from stages.segment.synthetic import expected_kind, screw_chain

NOISES_M = (0.0, 0.0005, 0.002)
SEEDS = range(12)


def test_kernel_sclerp_matches_se3() -> None:
    rng = np.random.default_rng(1)
    for th in (0.0, 1e-7, 1e-3, 0.5, 2.0, np.pi - 1e-3):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        A = se3.exp6(rng.normal(size=6))
        B = A @ se3.exp6(np.r_[rng.normal(size=3) * 0.3, axis * th])
        P, Q, R = pose_arrays(np.stack([A, B]))
        ts = np.linspace(0.0, 1.0, 7)
        p, q = kernels.sclerp_many(P, Q, R, 0, 1, ts)
        ref = se3.sclerp(A, B, ts)
        np.testing.assert_allclose(p, ref[:, :3, 3], atol=1e-12)
        np.testing.assert_allclose(se3.R_from_quat_wxyz(q), ref[:, :3, :3], atol=1e-12)


def test_kernel_nearest_finds_the_closest_point() -> None:
    """On a straight move the nearest t of an off-line point is its projection."""
    T = np.stack([np.eye(4), se3.trans(1.0, 0.0, 0.0), se3.trans(0.37, 0.004, 0.0)])
    P, Q, R = pose_arrays(T)
    res = kernels.nearest_many(P, Q, R, 0, 1, np.array([2]), 0, 10, 1e-3, 1e-3)
    t, dp, dr = res[0]
    assert abs(t - 0.37) < 2e-3 and dp == pytest.approx(0.004, abs=1e-4) and dr < 1e-12
    # exact search (no early stop): the true distance
    t, dp, _ = kernels.nearest_many(P, Q, R, 0, 1, np.array([2]), 0, 10, 0.0, 1e-9)[0]
    assert t == pytest.approx(0.37, abs=1e-8) and dp == pytest.approx(0.004, abs=1e-9)


#: Chains the default segmentation over-segments by one (known, documented in
#: stages/segment/params.py: the pre-filter noise factor was chosen on these chains and this one
#: stays at kinlib's 5 mm / 0.01 spacing, which splits one of its screws).
KNOWN_SPLIT = {(0.0005, 6)}


@pytest.mark.parametrize("noise_m", NOISES_M)
def test_synthetic_chains_are_recovered(noise_m: float) -> None:
    params = Params()
    for seed in SEEDS:
        n = 1 + seed % 8
        c = screw_chain(seed, n, noise_m=noise_m)
        segs, kept, stats = segment_trajectory(c.t_s, c.T_world_obj, params)
        found = np.array([s.end_index for s in segs[:-1]])
        if (noise_m, seed) in KNOWN_SPLIT:
            assert len(segs) == n + 1, (seed, c.corners, found)
            continue
        assert len(segs) == n, (seed, c.corners, found)
        # boundaries: at or just after each corner (the greedy notices a corner once the
        # next samples leave the screw); 12 samples = 40 mm of travel at 0.3 m/s
        assert np.all(found >= c.corners - 2) and np.all(found <= c.corners + 12), (
            seed, c.corners, found)
        for s in segs:
            # the segment's samples stay close to its ScLERP: within the thresholds plus
            # what the one failing end sample adds (close-at-failing: the end moves one kept
            # step, at most prefilter_pos_m plus one raw step, past the last passing end,
            # which can swing the chord by up to twice that), plus the noise
            step_m = params.prefilter_pos_m + 0.3 / 90.0
            assert s.fit_pos_m <= params.max_pos_m + 2 * step_m + 3 * noise_m
            assert 2 * np.sin(s.fit_angle_rad / 4) <= params.max_rot_chordal + 0.05
        # each segment moves along (nearly) the screw it covers most of
        bounds = np.r_[0, c.corners, len(c.t_s) - 1]
        for s in segs:
            overlap = [min(s.end_index, bounds[i + 1]) - max(s.start_index, bounds[i])
                       for i in range(n)]
            i = int(np.argmax(overlap))
            xi = c.twists[i]
            w_true = xi[3:] if expected_kind(c, i) != "translation" else xi[:3]
            w_true = w_true / np.linalg.norm(w_true)
            if s.kind != "translation" and expected_kind(c, i) != "translation":
                assert abs(s.w @ w_true) > 0.95, (seed, s.index, s.w, w_true)


def test_reconstruction_within_thresholds_when_closing_at_last_passing() -> None:
    params = Params(close_at="last_passing")
    for seed in SEEDS:
        c = screw_chain(seed, 1 + seed % 8, noise_m=0.0005)
        segs, _, _ = segment_trajectory(c.t_s, c.T_world_obj, params)
        assert len(segs) == 1 + seed % 8 + ((0.0005, seed) in KNOWN_SPLIT)
        # samples between kept ones are not checked by the greedy: allow their noise
        assert max(s.fit_pos_m for s in segs) <= params.max_pos_m + 0.002


def test_single_screws_give_their_exact_parameters() -> None:
    for kind in ("general", "rotation", "translation"):
        c = screw_chain(11, 1, kinds=(kind,))
        (s,), _, _ = segment_trajectory(c.t_s, c.T_world_obj, Params())
        assert s.kind == kind
        xi = c.twists[0]
        if kind == "translation":
            np.testing.assert_allclose(s.w * s.theta, xi[:3], atol=1e-9)
            assert s.h == np.inf
        else:
            np.testing.assert_allclose(s.w * s.theta, xi[3:], atol=1e-9)
            np.testing.assert_allclose(s.m + s.h * s.w, xi[:3] / s.theta, atol=1e-9)
        assert s.fit_pos_m < 1e-6 and s.fit_angle_rad < 1e-5


@pytest.mark.parametrize("kw", [{}, {"close_at": "last_passing"}, {"stagnation_at_end": True},
                                {"require_t_increase": True},
                                {"nearest_cost": "position_plus_chordal"},
                                {"prefilter": False},
                                {"prefilter_pos_m": 0.005, "prefilter_chordal": 0.01}])
def test_fast_equals_faithful_on_synthetic(kw: dict) -> None:
    for noise_m in NOISES_M:
        for seed in range(16):
            c = screw_chain(100 + seed, 1 + seed % 8, noise_m=noise_m,
                            speed_m_s=(0.1, 0.3, 0.6)[seed % 3])
            fast, _, _ = segment_boundaries(c.T_world_obj, Params(**kw))
            ref, _, _ = segment_boundaries(c.T_world_obj, Params(mode="faithful", **kw))
            np.testing.assert_array_equal(fast, ref, err_msg=f"{kw} {noise_m} {seed}")


def test_fast_needs_far_fewer_nearest_calls_on_long_segments() -> None:
    c = screw_chain(7, 3, noise_m=0.0005, size_scale=10.0)  # 1-3.5 m screws
    fast, kept, calls_fast = segment_boundaries(c.T_world_obj, Params())
    ref, _, calls_ref = segment_boundaries(c.T_world_obj, Params(mode="faithful"))
    np.testing.assert_array_equal(fast, ref)
    assert kept.shape[0] / len(ref) > 100  # long segments
    assert calls_fast * 4 < calls_ref


def test_spin_about_own_centre_needs_the_combined_cost() -> None:
    """The tracked point on the axis: position alone cannot place t; position + chordal can."""
    t = np.arange(120) / 90.0
    T = np.stack([se3.trans(0.2, 0.0, 0.1) @ se3.rot_z(1.2 * k / 119) for k in range(120)])
    T = np.concatenate([T, np.stack([T[-1] @ se3.trans(0.0, 0.0, 0.003 * k)
                                     for k in range(1, 80)])])
    t = np.arange(T.shape[0]) / 90.0
    segs, _, _ = segment_trajectory(t, T, Params(nearest_cost="position_plus_chordal"))
    assert len(segs) == 2 and abs(segs[0].end_index - 119) <= 12
    np.testing.assert_allclose(np.abs(segs[0].w), [0.0, 0.0, 1.0], atol=0.05)
    # position alone: t is undefined while the point sits on the axis -> many segments
    segs_pos, _, _ = segment_trajectory(t, T, Params())
    assert len(segs_pos) > 2


# ----------------------------------------------------------------------------- errors
def test_stationary_recording_is_an_input_error() -> None:
    rng = np.random.default_rng(0)
    T = np.repeat(se3.trans(0.1, 0.2, 0.3)[None], 200, axis=0)
    T[:, :3, 3] += rng.normal(scale=2e-4, size=(200, 3))
    with pytest.raises(InputError, match="stationary"):
        segment_trajectory(np.arange(200) / 90.0, T, Params(), source="rec.mcap")


def test_too_short_is_an_input_error() -> None:
    T = np.stack([np.eye(4), se3.trans(0.1, 0.0, 0.0)])
    with pytest.raises(InputError, match="too short"):
        segment_trajectory(np.array([0.0, 0.1]), T, Params(), source="rec.mcap")


def test_bad_times_and_poses_are_input_errors() -> None:
    c = screw_chain(0, 1)
    t = c.t_s.copy()
    t[5] = t[4]
    with pytest.raises(InputError, match="increasing"):
        segment_trajectory(t, c.T_world_obj, Params())
    T = c.T_world_obj.copy()
    T[3, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        segment_trajectory(c.t_s, T, Params())


def test_never_entering_an_roi_is_an_input_error() -> None:
    c = screw_chain(2, 3)
    far = se3.trans(5.0, 5.0, 5.0)
    with pytest.raises(InputError, match="never enters the region of interest of O2"):
        segment_demonstration("x", "brick", c.t_s, c.T_world_obj,
                              {"O1": c.T_world_obj[0], "O2": far}, Params(), source="x.mcap")


def test_groups_are_relative_to_their_objects_with_ids() -> None:
    c = screw_chain(3, 4, kinds=("translation", "general", "rotation", "translation"))
    objs = {"O1": c.T_world_obj[0], "O2": c.T_world_obj[-1]}
    seg = segment_demonstration("x", "brick", c.t_s, c.T_world_obj, objs, Params())
    assert [g.object_id for g in seg.groups] == ["O1", "O2"]
    g1, g2 = seg.groups
    np.testing.assert_allclose(g1.T_obj_G[0], np.eye(4), atol=1e-12)  # D_1 = O1
    np.testing.assert_allclose(g2.T_obj_G[-1], np.eye(4), atol=1e-12)  # E_u = O2
    for g in seg.groups:
        world = objs[g.object_id] @ g.T_obj_G
        np.testing.assert_allclose(world, c.T_world_obj[g.sample_index], atol=1e-12)
        d = np.linalg.norm(world[:, :3, 3] - objs[g.object_id][:3, 3], axis=1)
        assert np.all(d <= 0.30 + 1e-12)
    assert set(g1.sample_index).issubset(seg.sparse_index)


def _nearest_reference(A, B, G, tol_m=1e-3, bracket_tol=1e-3, n=10):
    """kinlib's getNearestPoseOnScrew written plainly with se3.sclerp (position cost)."""
    def d(t):
        return float(se3.position_distance(se3.sclerp(A, B, t), G))
    ds = [d(i / n) for i in range(n + 1)]
    idx = int(np.argmin(ds))
    t, min_d = idx / n, ds[idx]
    if min_d >= tol_m:
        ti, tf = (0.0, 1 / n) if idx == 0 else (1 - 1 / n, 1.0) if idx == n else \
            (t - 1 / n, t + 1 / n)
        while min_d > tol_m:
            L = tf - ti
            if L < bracket_tol:
                t = (ti + tf) / 2
                break
            t0, t1, t2 = ti + L / 4, ti + L / 2, tf - L / 4
            d0, d1, d2 = d(t0), d(t1), d(t2)
            if d0 < d1:
                tf, t, min_d = t1, t0, d0
            elif d2 < d1:
                ti, t, min_d = t1, t2, d2
            else:
                ti, tf, t, min_d = t0, t2, t1, d1
    Gt = se3.sclerp(A, B, t)
    return t, float(se3.position_distance(Gt, G)), float(se3.chordal_distance(Gt, G))


def test_kernel_nearest_equals_plain_kinlib_search() -> None:
    rng = np.random.default_rng(9)
    for trial in range(40):
        A = se3.exp6(rng.normal(size=6))
        th = [1e-9, 1e-3, 0.3, 1.5, 3.0][trial % 5]
        axis = rng.normal(size=3)
        B = A @ se3.exp6(np.r_[rng.normal(size=3) * 0.4, axis / np.linalg.norm(axis) * th])
        tau = rng.uniform(-0.1, 1.1)
        G = se3.sclerp(A, B, tau) @ se3.exp6(rng.normal(scale=[0.01] * 3 + [0.05] * 3))
        for tol_m, btol in ((1e-3, 1e-3), (0.0, 1e-6)):
            P, Q, R = pose_arrays(np.stack([A, B, G]))
            t, dp, dr = kernels.nearest_many(P, Q, R, 0, 1, np.array([2]), 0, 10, tol_m,
                                             btol)[0]
            t_ref, dp_ref, dr_ref = _nearest_reference(A, B, G, tol_m, btol)
            assert t == pytest.approx(t_ref, abs=1e-9), trial
            assert dp == pytest.approx(dp_ref, abs=1e-9)
            assert dr == pytest.approx(dr_ref, abs=1e-7)
