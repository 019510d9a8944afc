"""Parameters of the segment stage: the ``[stages.segment]`` section of ``pipeline.toml``.

Defaults follow docs/method.md sections 2-3 (Mahalingam et al. 2023 and kinlib where the paper is
silent). Every threshold of the method is here; the code holds no magic numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("fast", "faithful")
CLOSE_AT = ("failing", "last_passing")
NEAREST_COSTS = ("position", "position_plus_chordal")
ROI_MODES = ("fixed", "scale")
PREFILTER_RULES = ("noise", "fixed")


@dataclass(frozen=True)
class Params:
    """Segmentation, key-segment and fit settings.

    Attributes:
        mode: ``"fast"`` (default; same boundaries as the reference at ~O(N log N) cost) or
            ``"faithful"`` (kinlib's greedy loop, quadratic per segment, kept for comparison).
        max_pos_m: largest position distance [m] of a sample from the segment's ScLERP.
        max_rot_chordal: largest chordal quaternion distance (``2 sin(angle / 4)``).
        min_dt_step: stagnation threshold: the nearest-point parameter ``t`` of each sample
            must advance by at least this over the previous sample.
        require_t_increase: True: ``t_k - t_{k-1} >= min_dt_step`` (docs/method.md); False
            (default): kinlib's ``|t_k - t_{k-1}| >= min_dt_step``. Noise reverses ``t``
            between close samples, and the strict form then breaks segments everywhere.
        stagnation_at_end: also apply the stagnation test to the end sample ``k = e`` itself
            (kinlib; default). Its ``t`` is 1 by construction, so with noise of the order of
            the sample spacing the previous sample often projects at ``t ~ 1`` and the segment
            breaks: the noise rule of the pre-filter keeps the spacing far above the noise.
            Off, 3 of the 7 real KU Leuven recordings differ from kinlib (segment count or
            main screw).
        close_at: ``"failing"`` (kinlib: the segment ends at the first end index that fails)
            or ``"last_passing"`` (it ends one sample earlier, at the last end that held).
        nearest_cost: what the nearest-pose search minimises: ``"position"`` (kinlib) or
            ``"position_plus_chordal"`` (needed when the tracked point lies on the axis).
        nearest_coarse_steps: coarse samples of ``t`` in [0, 1] (kinlib: 10, i.e. step 0.1).
        nearest_tol_m: the search stops once the cost is at or below this [m] (kinlib: 1 mm).
        nearest_bracket_tol: ... or once its bracket on ``t`` is shorter than this.
        prefilter: keep a pose only if it moved ``prefilter_pos_m`` or ``prefilter_chordal``
            from the last kept pose (the first and last samples are always kept).
        prefilter_rule: ``"noise"`` (default): both pre-filter steps are multiplied by
            ``s = max(1, f sigma_p / prefilter_pos_m, f sigma_r / prefilter_chordal)`` with
            ``f = prefilter_noise_factor`` and the tracking noise ``sigma_p`` [m], ``sigma_r``
            [chordal] estimated from the recording itself (:mod:`stages.segment.noise`; the
            estimate and the steps are in the artifact's stats). ``"fixed"``: the steps are
            ``prefilter_pos_m`` / ``prefilter_chordal`` whatever the noise.
        prefilter_pos_m: pre-filter position step [m] (docs/method.md / kinlib: 5 mm); with the
            noise rule, the smallest step.
        prefilter_chordal: pre-filter rotation step (chordal; docs/method.md / kinlib: 0.01); with
            the noise rule, the smallest step.
        prefilter_noise_factor: noise rule: the kept spacing in units of the noise. Chosen on
            the synthetic chains of tests/test_segment_core.py only (0, 0.5 and 2 mm noise;
            5, 6, 8 tried: 3, 1, 1 of 36 chains off by one segment; 8 scales the steps to
            about 16 mm / 0.03 at 2 mm noise). Real mocap / VR tracking (0.06-0.45 mm) keeps
            kinlib's 5 mm / 0.01, which is what matches kinlib on the real recordings.
        stationary_pos_m: a recording whose poses all stay within this [m] ...
        stationary_chordal: ... and this chordal distance of the first pose is stationary.
        min_samples: fewer samples than this cannot be segmented.
        fast_watch: fast mode: how many of the most marginal samples it re-checks for every
            end index between its probes (see :mod:`stages.segment.kernels`).
        fast_watch_margin: ... plus every sample whose normalised margin is below this ...
        fast_watch_max: ... up to this many samples in all.
        fast_exact_below: fast mode: the first this-many end indices of every segment are
            checked one by one as the faithful loop does (exact; for short segments that is
            also the cheapest); only longer segments are probed, bisected and confirmed.
        fast_tail_m: fast mode: the sweep also re-checks the samples within this distance [m]
            of each end pose.
        roi_mode: ``"fixed"`` radius per task kind, or ``"scale"``: ``roi_scale_alpha`` times
            the distance between O1 and O2.
        roi_radius_brick_m: ROI radius for a brick [m].
        roi_radius_tile_m: ROI radius for a tile [m] (more than the 0.427 m tile diagonal).
        roi_scale_alpha: scale-mode factor.
        kind_translation_tol_rad: a segment rotating at most this [rad] is labelled a pure
            translation (h = inf).
        kind_rotation_tol_m: a segment translating at most this [m] along its axis is labelled
            a pure rotation.
        fit_bracket_tol: bracket on ``t`` for the (exact) nearest search of the fit report.
    """

    mode: str = "fast"
    max_pos_m: float = 0.015
    max_rot_chordal: float = 0.15
    min_dt_step: float = 1e-3
    require_t_increase: bool = False
    stagnation_at_end: bool = True
    close_at: str = "failing"
    nearest_cost: str = "position"
    nearest_coarse_steps: int = 10
    nearest_tol_m: float = 1e-3
    nearest_bracket_tol: float = 1e-3
    prefilter: bool = True
    prefilter_rule: str = "noise"
    prefilter_pos_m: float = 0.005
    prefilter_chordal: float = 0.01
    prefilter_noise_factor: float = 8.0
    stationary_pos_m: float = 0.005
    stationary_chordal: float = 0.01
    min_samples: int = 3
    fast_watch: int = 6
    fast_watch_margin: float = 0.25
    fast_watch_max: int = 32
    fast_exact_below: int = 32
    fast_tail_m: float = 0.01
    roi_mode: str = "fixed"
    roi_radius_brick_m: float = 0.30
    roi_radius_tile_m: float = 0.43
    roi_scale_alpha: float = 0.5
    kind_translation_tol_rad: float = 0.02
    kind_rotation_tol_m: float = 0.005
    fit_bracket_tol: float = 1e-5

    def __post_init__(self) -> None:
        for name, options in (("mode", MODES), ("close_at", CLOSE_AT),
                              ("nearest_cost", NEAREST_COSTS), ("roi_mode", ROI_MODES),
                              ("prefilter_rule", PREFILTER_RULES)):
            if getattr(self, name) not in options:
                raise ValueError(
                    f"stages.segment.{name} = {getattr(self, name)!r}; valid: {list(options)}"
                )
        for name in ("max_pos_m", "max_rot_chordal", "nearest_tol_m", "nearest_bracket_tol",
                     "roi_radius_brick_m", "roi_radius_tile_m", "roi_scale_alpha",
                     "fit_bracket_tol", "prefilter_pos_m", "prefilter_chordal",
                     "prefilter_noise_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"stages.segment.{name} must be > 0, got {getattr(self, name)}")
        if self.nearest_coarse_steps < 1:
            raise ValueError("stages.segment.nearest_coarse_steps must be >= 1")
        if self.min_samples < 2:
            raise ValueError("stages.segment.min_samples must be >= 2")
        if self.fast_watch < 0:
            raise ValueError("stages.segment.fast_watch must be >= 0")
