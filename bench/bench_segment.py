"""Benchmark: segment a 10k-sample recording (fast vs faithful).

Run: python bench/bench_segment.py [--samples 10000] [--faithful-cap-s 20]

The recordings are synthetic chains of constant screws (stages.segment.synthetic) at 90 Hz,
cut to the requested length: a typical one (many short screws, noise, default parameters),
one with long screws (where the faithful loop's quadratic cost shows), and the typical one
with the pre-filter off. Timings are the best of 3 runs in process CPU time, after one
warm-up run (numba compilation is excluded and reported separately). The faithful mode is
timed on the whole input when a single run is predicted to fit in --faithful-cap-s;
otherwise it is timed on a prefix and extrapolated (per segment, or quadratically in the
length when the prefix is one long segment), and the output says so.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from stages.segment.core import segment_boundaries, segment_trajectory
from stages.segment.params import Params
from stages.segment.synthetic import screw_chain


def _best(fn, repeats: int = 3) -> tuple[float, object]:
    """Best-of-n CPU time of this process [s] (wall time is unreliable on a shared machine;
    the work is single-threaded, so CPU time is what an idle machine's wall clock shows)."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


CASES = (
    # name, screw_chain kwargs, Params kwargs
    ("typical: 60 screws, 0.5 mm noise, default params",
     {"seed": 2024, "n_screws": 60, "noise_m": 0.0005, "speed_m_s": 0.12}, {}),
    ("long screws: 1-3.5 m moves, 0.5 mm noise, default params",
     {"seed": 7, "n_screws": 30, "noise_m": 0.0005, "speed_m_s": 0.3, "size_scale": 10.0}, {}),
    ("very long screws: 5-14 m moves (segments of ~500-900 kept samples)",
     {"seed": 8, "n_screws": 12, "noise_m": 0.0005, "speed_m_s": 0.9, "size_scale": 40.0}, {}),
    ("typical recording with the pre-filter off (dense 0.5 mm noise)",
     {"seed": 2024, "n_screws": 60, "noise_m": 0.0005, "speed_m_s": 0.12}, {"prefilter": False}),
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--faithful-cap-s", type=float, default=20.0)
    args = ap.parse_args()

    warm = screw_chain(1, 2)
    t0 = time.perf_counter()
    for mode in ("fast", "faithful"):
        segment_trajectory(warm.t_s, warm.T_world_obj, Params(mode=mode))
    print(f"warm-up (numba cache load or compile): {time.perf_counter() - t0:.2f} s")

    for name, chain_kw, kw in CASES:
        chain = screw_chain(**chain_kw)
        n = min(args.samples, chain.t_s.shape[0])
        t_s, T = chain.t_s[:n], chain.T_world_obj[:n]
        n_true = int(np.sum(chain.corners < n - 1)) + 1
        tf, (ends_f, kept, calls_f) = _best(lambda kw=kw, T=T: segment_boundaries(T, Params(**kw)))
        tt, _ = _best(lambda kw=kw, t_s=t_s, T=T: segment_trajectory(t_s, T, Params(**kw)))
        # faithful: time a prefix first to predict the full cost (a sum over segments)
        pre = min(n, 2500)
        tp, (ends_p, _, _) = _best(lambda kw=kw, T=T, pre=pre: segment_boundaries(
            T[:pre], Params(mode="faithful", **kw)), 1)
        predicted = tp * n / pre if len(ends_p) <= 2 else tp * len(ends_f) / len(ends_p)
        if predicted <= args.faithful_cap_s:
            tF, (ends_F, _, calls_F) = _best(
                lambda kw=kw, T=T: segment_boundaries(T, Params(mode="faithful", **kw)), 1)
            same = np.array_equal(ends_f, ends_F)
            faithful = (f"{tF * 1e3:9.1f} ms  ({calls_F} nearest calls); identical "
                        f"boundaries: {same}")
        else:
            # quadratic in the segment length: scale the prefix time by (n / pre)^2 when the
            # prefix holds one long segment
            predicted = tp * (n / pre) ** 2 / max(len(ends_p), 1) * len(ends_f) \
                if len(ends_p) <= 2 else predicted
            faithful = (f"~{predicted:.1f} s EXTRAPOLATED (not run): {tp:.2f} s on the first "
                        f"{pre} samples ({len(ends_p)} segments)")
        print(f"\n[{name}]")
        print(f"  {n} samples at 90 Hz, {n_true} true screws; kept {kept.shape[0]} -> "
              f"{len(ends_f)} segments")
        print(f"  fast      greedy  {tf * 1e3:9.1f} ms  ({calls_f} nearest calls)")
        print(f"  fast      with screw parameters and fit report: {tt * 1e3:.1f} ms")
        print(f"  faithful  greedy  {faithful}")


if __name__ == "__main__":
    main()
