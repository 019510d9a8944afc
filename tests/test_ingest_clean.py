"""Cleaning: duplicates, holds, signs, renormalisation, gaps (ScLERP), resampling, smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from stages.common import se3
from stages.ingest.clean import clean, make_sign_continuous
from stages.ingest.model import PoseStream
from stages.ingest.params import Params


def stream(t, p, q) -> PoseStream:
    t = np.asarray(t, float)
    return PoseStream(t, np.asarray(p, float), np.asarray(q, float),
                      np.arange(2, len(t) + 2), "f.csv", "csv")


def moving(n: int = 50, rate: float = 90.0):
    t = np.arange(n) / rate
    p = np.stack([0.1 * t, 0.05 * t**2, np.full(n, 0.3)], axis=1)
    q = se3.quat_wxyz_from_R(np.stack([se3.rot_z(0.5 * tk)[:3, :3] for tk in t]))
    return t, p, q


def test_clean_stream_passes_unchanged() -> None:
    t, p, q = moving()
    c = clean(stream(t, p, q), Params())
    np.testing.assert_array_equal(c.t_s, t)
    np.testing.assert_allclose(c.position_m, p)
    np.testing.assert_allclose(c.quat_wxyz, q, atol=1e-15)
    assert c.counts["samples_out"] == 50 and c.counts["gaps_filled"] == 0
    assert c.source_index.tolist() == list(range(50))


def test_duplicate_rows_and_logger_repeats() -> None:
    t, p, q = moving(40)
    # KU Leuven pattern: every pose logged twice with a new time stamp, sign may flip.
    t2 = np.arange(80) / 60.0
    p2 = np.repeat(p, 2, axis=0)
    q2 = np.repeat(q, 2, axis=0)
    q2[1::4] *= -1.0
    # plus one exact duplicate row (same time, same pose)
    t2 = np.insert(t2, 11, t2[10])
    p2 = np.insert(p2, 11, p2[10], axis=0)
    q2 = np.insert(q2, 11, q2[10], axis=0)
    c = clean(stream(t2, p2, q2), Params())
    assert c.counts["duplicate_rows_dropped"] == 1
    assert c.counts["repeated_poses_dropped"] == 40
    assert c.counts["samples_out"] == 40 and c.counts["gaps_filled"] == 0
    np.testing.assert_allclose(c.position_m, p)
    assert len(c.dropped_index) == 41


def test_hold_keeps_its_last_sample_and_is_not_a_gap() -> None:
    t, p, q = moving(30)
    p[10:25] = p[10]
    q[10:25] = q[10]        # the object lies still for 15 frames (0.17 s): a real hold
    c = clean(stream(t, p, q), Params(hold_min_s=0.1))
    assert c.counts["holds_kept"] == 1 and c.counts["repeated_poses_dropped"] == 13
    assert c.counts["gaps_filled"] == 0
    assert c.t_s.tolist() == [*t[:11].tolist(), *t[24:].tolist()]


def test_sign_continuity() -> None:
    q = np.tile([np.cos(0.1), 0.0, 0.0, np.sin(0.1)], (6, 1))
    q[[2, 3, 5]] *= -1
    out, flips = make_sign_continuous(q)
    assert flips == 3
    assert np.all(out[:, 0] > 0)


def test_renormalisation_within_tolerance_and_error_beyond() -> None:
    t, p, q = moving(20)
    q[5] *= 1.004
    c = clean(stream(t, p, q), Params(quat_norm_tol=0.01))
    assert c.counts["quaternions_renormalised"] == 1
    assert c.counts["max_quat_norm_error"] == pytest.approx(0.004)
    np.testing.assert_allclose(np.linalg.norm(c.quat_wxyz, axis=1), 1.0)
    q[7] *= 1.02
    with pytest.raises(InputError, match="quaternion norm 1.02") as e:
        clean(stream(t, p, q), Params(quat_norm_tol=0.01))
    assert e.value.where == "line 9"


def test_gap_filled_by_sclerp() -> None:
    t, p, q = moving(40)
    keep = np.r_[0:20, 24:40]       # 4 frames (44 ms) missing
    c = clean(stream(t[keep], p[keep], q[keep]), Params())
    assert c.counts["gaps_filled"] == 1 and c.counts["samples_filled"] == 4
    assert c.filled.sum() == 4 and np.all(c.source_index[c.filled] == -1)
    np.testing.assert_allclose(c.t_s, t, atol=1e-12)
    # The filled samples lie on the screw between the gap's ends (independent check with
    # pinocchio's exp6/log6).
    import pinocchio as pin

    T = c.T_world_obj
    Ta, Tb = T[19], T[24]
    xi = pin.log6(pin.SE3(np.linalg.inv(Ta) @ Tb)).vector  # [v; w]
    for j, k in enumerate(range(20, 24), start=1):
        expected = Ta @ pin.exp6(pin.Motion(xi * j / 5)).homogeneous
        np.testing.assert_allclose(T[k], expected, atol=1e-12)


def test_gap_too_long_is_an_error() -> None:
    t, p, q = moving(60)
    t[30:] += 0.5
    with pytest.raises(InputError, match="gap of 0.51") as e:
        clean(stream(t, p, q), Params(max_gap_s=0.25))
    assert e.value.where == "line 32"


def test_resample_and_smooth() -> None:
    t, p, q = moving(91)              # 1 s at 90 Hz
    c = clean(stream(t, p, q), Params(resample_hz=50.0))
    assert c.counts["samples_out"] == 51
    np.testing.assert_allclose(np.diff(c.t_s), 0.02, atol=1e-12)
    # ScLERP between 90 Hz neighbours: within a micrometre of the (nearly straight) path.
    np.testing.assert_allclose(c.position_m[:, 0], 0.1 * c.t_s, atol=1e-6)
    np.testing.assert_allclose(c.position_m[:, 1], 0.05 * c.t_s**2, atol=2e-6)
    rng = np.random.default_rng(0)
    noisy = p + rng.normal(0.0, 1e-3, p.shape)
    s = clean(stream(t, noisy, q), Params(smooth_window_s=0.1))
    assert s.counts["smoothing_window_samples"] == 9
    err_raw = np.abs(noisy - p)[10:-10].std()
    err_s = np.abs(s.position_m - p)[10:-10].std()
    assert err_s < 0.5 * err_raw


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(12, 60))
def test_property_repeats_flips_and_drops_are_undone(seed: int, n: int) -> None:
    """Repeating rows, flipping quaternion signs and dropping single frames never changes the
    poses that survive, and every dropped frame is refilled on the screw between neighbours."""
    rng = np.random.default_rng(seed)
    t, p, q = moving(n)
    drop = rng.random(n) < 0.15
    drop[[0, 1, -2, -1]] = False
    drop[1:] &= ~drop[:-1]                      # single-frame drops only
    rep = np.repeat(np.arange(n), np.where(rng.random(n) < 0.2, 2, 1))
    rep = rep[~drop[rep]]
    tt = t[rep].copy()
    tt[1:][rep[1:] == rep[:-1]] += 1e-4         # logger repeat: same pose, later time
    qq = q[rep] * np.where(rng.random(len(rep)) < 0.3, -1.0, 1.0)[:, None]
    c = clean(stream(tt, p[rep], qq), Params())
    assert c.counts["samples_out"] == n
    np.testing.assert_allclose(c.t_s, t, atol=1e-9)
    np.testing.assert_array_equal(c.filled, drop)
    np.testing.assert_allclose(c.position_m[~drop], p[~drop], atol=1e-12)
    np.testing.assert_allclose(c.position_m[drop], p[drop], atol=2e-5)  # screw vs parabola
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", c.quat_wxyz, q)), 1.0, atol=1e-9)
