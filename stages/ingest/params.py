"""Parameters of the ingest stage: the ``[stages.ingest]`` section of pipeline.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Params:
    """Ingest parameters (defaults: pipeline.toml [stages.ingest]).

    Attributes:
        quat_norm_tol: largest accepted ``| |q| - 1 |`` of a raw quaternion; within it the
            quaternion is renormalised, beyond it the recording is rejected.
        hold_min_s: a run of exactly repeated poses spanning at least this long is a real
            hold (the object lay still): its last sample is kept too, so the hold is not
            mistaken for a gap. Shorter runs are logger repeats (kept: the first sample only).
        gap_factor: an interval longer than ``gap_factor`` x the median interval is a gap.
        max_gap_s: gaps up to this long are filled by ScLERP at the median interval; longer
            gaps are an error.
        resample_hz: 0 = keep the cleaned samples; > 0 = resample on a uniform grid (ScLERP).
        smooth_window_s: 0 = no smoothing; > 0 = centred moving average of positions and
            (sign-continuous) quaternions over this window.
        task_pose_tol_m: the first/last cleaned pose must lie this close to the sidecar's
            O1/O2 (the paper's O1 = D_1, O2 = D_v).
        task_rot_tol_rad: the same for the rotation angle.
        max_speed_m_s: a faster object means wrong units or a glitch.
        speed_window_s: the speed is judged over the shortest interval of at least this
            long from each sample, so timing artefacts (a burst of samples after a stall,
            rows logged 0.1 ms apart) are not refused; faster single steps are warned about.
        min_samples: fewer cleaned samples than this is an error.
        size_ratio_max: the sidecar's object size may differ from the kind's nominal size by
            at most this factor (beyond it: a unit mistake is reported).
        max_stream_mb: a pose stream file larger than this [MB] is refused before it is
            read (ingest holds about 300 bytes per sample plus the file's bytes while parsing:
            bench/bench_ingest.py --memory-mb measures it); 0 = no limit.
        mcap_pose_stride: write every n-th cleaned sample as a foxglove.PoseInFrame (the full
            arrays always go to /demonstration). Default 3: 24-30 Hz for Foxglove's 3D view,
            a third of the writing time of a full-rate copy.
    """

    quat_norm_tol: float = 0.01
    hold_min_s: float = 0.1
    gap_factor: float = 1.6
    max_gap_s: float = 0.25
    resample_hz: float = 0.0
    smooth_window_s: float = 0.0
    task_pose_tol_m: float = 0.03
    task_rot_tol_rad: float = 0.15
    max_speed_m_s: float = 5.0
    speed_window_s: float = 0.05
    min_samples: int = 10
    size_ratio_max: float = 10.0
    mcap_pose_stride: int = 3
    max_stream_mb: float = 256.0

    def __post_init__(self) -> None:
        for name in ("quat_norm_tol", "hold_min_s", "max_gap_s", "task_pose_tol_m",
                     "task_rot_tol_rad", "max_speed_m_s", "speed_window_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"[stages.ingest] {name} must be > 0, got {getattr(self, name)}")
        if self.gap_factor <= 1.0:
            raise ValueError(f"[stages.ingest] gap_factor must be > 1, got {self.gap_factor}")
        if self.resample_hz < 0 or self.smooth_window_s < 0:
            raise ValueError("[stages.ingest] resample_hz and smooth_window_s must be >= 0")
        if self.min_samples < 2 or self.mcap_pose_stride < 1:
            raise ValueError("[stages.ingest] min_samples must be >= 2, mcap_pose_stride >= 1")
        if self.max_stream_mb < 0:
            raise ValueError("[stages.ingest] max_stream_mb must be >= 0 (0 = no limit)")
        if self.size_ratio_max <= 1.0:
            raise ValueError("[stages.ingest] size_ratio_max must be > 1")
