"""The product's segmentation against a kinlib-style greedy reference on real recordings.

Trials: the seven KU Leuven recordings in ``../shared/data/real`` (six human kettle-pouring
demonstrations and one translational motion), read through the ingest readers and cleaned as
the ingest stage does. Criteria (issue 15): segment count within 1, the main screw's axis
within 5 degrees and its pitch within 0.02 m/rad of the reference
(:mod:`stages.segment.reference`: kinlib's 5 mm / 0.01 pre-filter, its greedy loop, no code
shared with the kernels). The bundled synthetic recordings are compared the same way.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from stages.common import screw, se3
from stages.ingest.clean import clean
from stages.ingest.model import poses_from_pq
from stages.ingest.params import Params as IngestParams
from stages.ingest.readers import read_stream
from stages.ingest.sidecar import SourceSpec
from stages.segment.core import segment_trajectory
from stages.segment.noise import estimate_noise
from stages.segment.params import Params
from stages.segment.reference import KinlibSettings, kinlib_segment, nearest_on_screw
from stages.segment.synthetic import screw_chain

ROOT = Path(__file__).resolve().parents[1]
#: ``../shared/data/real`` beside the repo; PIPELINE_REAL_DATA overrides (e.g. from a worktree).
REAL = Path(os.environ.get("PIPELINE_REAL_DATA", ROOT.parent / "shared" / "data" / "real"))
KUL = REAL / "kuleuven_pouring_segmentation_icra2024"
KUL_FILES = sorted(KUL.glob("*/*.csv")) if KUL.is_dir() else []
if not KUL_FILES:
    print(f"\nSKIPPING the real-data comparison: {KUL} is absent (it lives beside the repo, in "
          "../shared/data/real; users who clone the project do not have it)")


def _load_kul(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """t, x, y, z, qx, qy, qz, qw, no header, Y up (SOURCE.txt), through the ingest path."""
    spec = SourceSpec(file=path, format="csv", frame="rh_y_up", length_unit="m",
                      time_unit="s", header=False)
    c = clean(read_stream(spec), IngestParams())
    return c.t_s - c.t_s[0], poses_from_pq(c.position_m, c.quat_wxyz)


def main_screw(T: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, float]:
    """Axis and pitch of the segment that rotates most (the pouring tilt)."""
    ends = np.asarray(ends)
    starts = np.r_[0, ends[:-1]]
    sc = screw.screws_between(T[starts], T[ends])
    i = int(np.argmax(np.where(np.isfinite(sc["h"]), sc["theta"], 0.0)))
    return sc["w"][i], float(sc["h"][i])


def agrees(T: np.ndarray, ends: np.ndarray, ref: np.ndarray) -> tuple[bool, str]:
    w, h = main_screw(T, ends)
    wr, hr = main_screw(T, ref)
    ang = float(np.degrees(np.arccos(np.clip(w @ wr, -1.0, 1.0))))
    ok = abs(len(ends) - len(ref)) <= 1 and ang <= 5.0 and abs(h - hr) <= 0.02
    return ok, f"{len(ends)} vs {len(ref)} segments, axis {ang:.2f} deg, pitch {h - hr:+.4f}"


def test_reference_nearest_is_the_projection_on_a_line() -> None:
    T_k = np.stack([se3.trans(0.37, 0.004, 0.0), se3.trans(1.2, 0.0, 0.0)])
    t, dp, dr = nearest_on_screw(np.eye(4), se3.trans(1.0, 0.0, 0.0), T_k, KinlibSettings())
    assert abs(t[0] - 0.37) < 2e-3 and dp[0] == pytest.approx(0.004, abs=1e-4)
    assert t[1] > 0.999 and dp[1] == pytest.approx(0.2, abs=1e-3) and np.all(dr < 1e-9)


def test_noise_estimate_recovers_the_synthetic_noise() -> None:
    for noise_m in (0.0005, 0.002):
        c = screw_chain(3, 4, noise_m=noise_m)
        est = estimate_noise(c.t_s, c.T_world_obj)["position_noise_m"]
        assert 0.6 * noise_m < est < 1.4 * noise_m, (noise_m, est)


def test_prefilter_steps_follow_the_noise_and_are_recorded() -> None:
    quiet = screw_chain(3, 4, noise_m=0.0)
    noisy = screw_chain(3, 4, noise_m=0.002)
    _, _, s_quiet = segment_trajectory(quiet.t_s, quiet.T_world_obj, Params())
    _, _, s_noisy = segment_trajectory(noisy.t_s, noisy.T_world_obj, Params())
    assert s_quiet["prefilter_pos_m"] == 0.005 and s_quiet["prefilter_chordal"] == 0.01
    f = Params().prefilter_noise_factor
    assert s_noisy["prefilter_pos_m"] == pytest.approx(f * s_noisy["position_noise_m"])
    assert s_noisy["prefilter_pos_m"] > 0.01
    _, _, s_fixed = segment_trajectory(noisy.t_s, noisy.T_world_obj,
                                       Params(prefilter_rule="fixed"))
    assert s_fixed["prefilter_pos_m"] == 0.005 and "position_noise_m" not in s_fixed


@pytest.mark.slow
@pytest.mark.skipif(not KUL_FILES, reason=f"LOUD SKIP: real recordings absent ({KUL})")
def test_real_recordings_match_the_kinlib_reference() -> None:
    """Target: >= 17 of 18 trials in the issue; here all 7 real trials available."""
    results = {}
    for path in KUL_FILES:
        t, T = _load_kul(path)
        segs, _, stats = segment_trajectory(t, T, Params())
        # real mocap noise is far below the kinlib spacing: the noise rule keeps 5 mm / 0.01
        assert stats["position_noise_m"] < 0.001 and stats["prefilter_pos_m"] == 0.005
        results[path.stem] = agrees(T, np.array([s.end_index for s in segs]),
                                    kinlib_segment(T))
    for name, (ok, msg) in results.items():
        print(f"{name}: {'match' if ok else 'DIFFERS'}: {msg}")
    assert sum(ok for ok, _ in results.values()) == len(KUL_FILES), results


QUEST_LOG = (REAL / "quest_headset_vs_optitrack_ismar2024" / "quest2" / "center_eye_data"
             / "traj1.txt")


@pytest.mark.slow
@pytest.mark.skipif(not QUEST_LOG.is_file(), reason=f"LOUD SKIP: real recordings absent ({REAL})")
def test_real_quest_log_windows_match_the_kinlib_reference() -> None:
    """The raw Quest 2 log (a head trajectory, 130 s): the 10-20 s window (19 segments)."""
    spec = SourceSpec(file=QUEST_LOG, format="unity_log", frame="unity", length_unit="m",
                      time_unit="ticks")
    c = clean(read_stream(spec), IngestParams())
    t, T = c.t_s - c.t_s[0], poses_from_pq(c.position_m, c.quat_wxyz)
    for w0 in (10.0,):
        m = (t >= w0) & (t < w0 + 10.0)
        segs, _, _ = segment_trajectory(t[m] - t[m][0], T[m], Params())
        ok, msg = agrees(T[m], np.array([s.end_index for s in segs]), kinlib_segment(T[m]))
        assert ok, (w0, msg)
