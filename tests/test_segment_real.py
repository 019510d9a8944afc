"""The real KU Leuven pouring demonstrations segment without error, fast == faithful."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from stages.common import se3
from stages.segment.core import segment_boundaries, segment_demonstration
from stages.segment.params import Params

#: ``../shared/data/real`` beside the repo; PIPELINE_REAL_DATA overrides (e.g. from a worktree).
DATA = Path(os.environ.get("PIPELINE_REAL_DATA", Path(__file__).resolve().parents[1].parent
                           / "shared/data/real")) / "kuleuven_pouring_segmentation_icra2024"
FILES = sorted(DATA.glob("*/*.csv")) if DATA.is_dir() else []


def load_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """t, x, y, z, qx, qy, qz, qw; drop the repeated rows (every pose is logged twice)."""
    a = np.loadtxt(path, delimiter=",")
    keep = np.r_[True, np.any(np.diff(a[:, 1:], axis=0) != 0, axis=1)]
    a = a[keep]
    R = se3.R_from_quat_xyzw(a[:, 4:8])  # sign flips do not matter for R
    return a[:, 0] - a[0, 0], se3.make_T(R, a[:, 1:4])


@pytest.mark.skipif(not FILES, reason=f"LOUD SKIP: real recordings absent ({DATA})")
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_real_pouring_segments(path: Path) -> None:
    t, T = load_csv(path)
    seg = segment_demonstration(path.stem, "brick", t, T, {"O1": T[0], "O2": T[-1]}, Params(),
                                source=str(path))
    n = len(seg.segments)
    # reach / lift / tilt / hold / return / place: a handful to a few dozen screws
    assert 3 <= n <= 60, n
    assert [g.object_id for g in seg.groups] == ["O1", "O2"]
    for mode_kw in ({}, {"close_at": "last_passing"}):
        fast, _, _ = segment_boundaries(T, Params(**mode_kw))
        ref, _, _ = segment_boundaries(T, Params(mode="faithful", **mode_kw))
        np.testing.assert_array_equal(fast, ref)
    print(f"{path.stem}: {len(t)} poses, {n} segments, "
          f"{sum(g.T_obj_G.shape[0] for g in seg.groups)} guiding poses")
