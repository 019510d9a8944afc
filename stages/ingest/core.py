"""The ingest core: cleaned stream + sidecar -> :class:`Demonstration`, with the checks that
the sidecar and the data agree (pure: no files).

Checks (each a one-line :class:`pipeline.errors.InputError` naming the file and place):

* enough samples (``min_samples``);
* the object never moves faster than ``max_speed_m_s`` (wrong length unit or a glitch);
* the first/last cleaned pose lies within ``task_pose_tol_m`` / ``task_rot_tol_rad`` of the
  sidecar's O1/O2 (the paper's O1 = D_1, O2 = D_v); when the positions disagree by about a
  factor 100 or 1000 the message names the unit mistake (cm or mm taken for m);
* for a tile, O2 is the seat of the sidecar's cell in the sidecar's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import se3
from stages.ingest.clean import Cleaned, clean
from stages.ingest.model import Demonstration, PoseStream, poses_from_pq
from stages.ingest.params import Params
from stages.ingest.sidecar import Sidecar

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class IngestResult:
    """Everything the shell writes.

    Attributes:
        demo: the demonstration (t_s starts at 0).
        raw: the stream as read (canonical frame, source clock).
        cleaned: the cleaned samples with their provenance (source clock).
        t0_s: source time of the first kept sample (``demo.t_s = cleaned.t_s - t0_s``).
        checks: measured values of the sidecar-vs-data checks.
        warnings: notes for the report.
    """

    demo: Demonstration
    raw: PoseStream
    cleaned: Cleaned
    t0_s: float
    checks: dict[str, float]
    warnings: tuple[str, ...]


def _scale_hint(p_data: Array, p_sidecar: Array) -> str:
    """Name the unit mistake when data and sidecar positions differ by about x100 or x1000."""
    nd, ns = float(np.linalg.norm(p_data)), float(np.linalg.norm(p_sidecar))
    if nd < 1e-6 or ns < 1e-6:
        return ""
    r = nd / ns
    for factor, unit, name in ((100.0, "centimetres", "cm"), (1000.0, "millimetres", "mm")):
        if factor / 3.0 <= r <= factor * 3.0:
            return (f"; the data are {r:.3g} x farther from the origin than the sidecar's pose: "
                    f"the pose stream looks like {unit} read as metres "
                    f'(set [source] length_unit = "{name}")')
        if 1.0 / (3.0 * factor) <= r <= 3.0 / factor:
            return (f"; the sidecar's pose is {1.0 / r:.3g} x farther from the origin than the "
                    f"data: its positions look like {unit} (give them in metres)")
    return ""


def check_task_poses(sidecar: Sidecar, stream: PoseStream, cleaned: Cleaned,
                     params: Params) -> dict[str, float]:
    """Compare the first/last cleaned poses with O1/O2; return the measured distances."""
    T = cleaned.T_world_obj
    checks: dict[str, float] = {}
    for key, T_task, k in (("O1", sidecar.T_world_O1, 0), ("O2", sidecar.T_world_O2, -1)):
        d_m = float(se3.position_distance(T[k], T_task))
        d_rad = float(se3.angle_distance(T[k], T_task))
        checks[f"{key}_position_error_m"] = d_m
        checks[f"{key}_rotation_error_rad"] = d_rad
        if d_m > params.task_pose_tol_m:
            hint = _scale_hint(T[k][:3, 3], T_task[:3, 3])
            raise InputError(sidecar.path, f"[task.{key}]",
                             f"contradicts the data: the {'first' if k == 0 else 'last'} pose is "
                             f"{d_m:.3f} m from {key} (task_pose_tol_m {params.task_pose_tol_m:g})"
                             + hint)
        if d_rad > params.task_rot_tol_rad:
            raise InputError(sidecar.path, f"[task.{key}]",
                             f"contradicts the data: the {'first' if k == 0 else 'last'} pose is "
                             f"rotated {np.degrees(d_rad):.1f} deg from {key} (task_rot_tol_rad "
                             f"{params.task_rot_tol_rad:g}; check [source] frame)")
    if sidecar.task_kind == "tile" and sidecar.frame is not None:
        from stages.common.ceiling import CeilingFrameSpec, seat_poses

        spec = CeilingFrameSpec.from_dict(sidecar.frame)
        n, m = sidecar.frame_grid
        i, j = sidecar.frame_cell
        T_seat = seat_poses(spec, n, m, sidecar.T_world_ref,
                            tuple(sidecar.object_size_m))[i * m + j]
        d_seat = float(se3.position_distance(T_seat, sidecar.T_world_O2))
        checks["O2_seat_error_m"] = d_seat
        if d_seat > params.task_pose_tol_m:
            hint = _scale_hint(sidecar.T_world_O2[:3, 3], T_seat[:3, 3])
            raise InputError(sidecar.path, "[task.O2]",
                             f"is {d_seat:.3f} m from the seat of cell {sidecar.frame_cell} of "
                             f"[task.reference] + [task.frame]" + hint)
    return checks


def check_speed(stream: PoseStream, cleaned: Cleaned, params: Params) -> float:
    """Largest speed between consecutive cleaned samples [m/s]; error beyond the limit."""
    if len(cleaned.t_s) < 2:
        return 0.0
    v = np.linalg.norm(np.diff(cleaned.position_m, axis=0), axis=1) / np.diff(cleaned.t_s)
    k = int(np.argmax(v))
    if v[k] > params.max_speed_m_s:
        src = cleaned.source_index[k + 1]
        where = stream.where(int(src)) if src >= 0 else f"t = {cleaned.t_s[k + 1]:.3f} s"
        raise InputError(stream.source_file, where,
                         f"the object moves at {v[k]:.3g} m/s (max_speed_m_s "
                         f"{params.max_speed_m_s:g}): wrong length unit or a tracking glitch")
    return float(v[k])


def ingest(sidecar: Sidecar, stream: PoseStream, params: Params) -> IngestResult:
    """Clean a stream and check it against its sidecar.

    Args:
        sidecar: the parsed ``recording.toml``.
        stream: the pose stream as read (canonical frame).
        params: ingest parameters.

    Returns:
        The demonstration and what the shell needs to show how it was made.

    Raises:
        InputError: bad data or a sidecar that contradicts the data.
    """
    cleaned = clean(stream, params)
    if len(cleaned.t_s) < params.min_samples:
        raise InputError(stream.source_file, None,
                         f"only {len(cleaned.t_s)} samples after cleaning (min_samples "
                         f"{params.min_samples})")
    checks = check_task_poses(sidecar, stream, cleaned, params)
    vmax = check_speed(stream, cleaned, params)
    checks["max_speed_m_s"] = vmax
    t0 = float(cleaned.t_s[0])
    demo = Demonstration(
        name=sidecar.name, task_kind=sidecar.task_kind,
        object_size_m=np.asarray(sidecar.object_size_m, dtype=float),
        t_s=cleaned.t_s - t0, T_world_obj=poses_from_pq(cleaned.position_m, cleaned.quat_wxyz),
        T_world_O1=sidecar.T_world_O1, T_world_O2=sidecar.T_world_O2,
        T_world_ref=sidecar.T_world_ref, frame=sidecar.frame, cleaning=dict(cleaned.counts),
        source_format=stream.source_format,
    )
    return IngestResult(demo, stream, cleaned, t0, checks, stream.warnings)


def report(result: IngestResult, sidecar: Sidecar) -> dict[str, Any]:
    """The validation report (JSON-able) that ``pipeline ingest`` prints."""
    d = result.demo
    c = result.cleaned.counts
    return {
        "recording": d.name,
        "sidecar": str(sidecar.path),
        "source_file": result.raw.source_file,
        "source_format": d.source_format,
        "frame_convention": sidecar.source.frame,
        "length_unit": sidecar.source.length_unit,
        "task_kind": d.task_kind,
        "object_size_m": [float(v) for v in d.object_size_m],
        "samples_read": int(c["samples_read"]),
        "samples_out": int(c["samples_out"]),
        "duration_s": round(d.duration_s, 6),
        "rate_hz": round(1.0 / c["nominal_dt_s"], 3) if c["nominal_dt_s"] > 0 else 0.0,
        "cleaning": {k: (round(v, 9) if isinstance(v, float) else v) for k, v in c.items()},
        "checks": {k: round(v, 9) for k, v in result.checks.items()},
        "warnings": list(result.warnings),
        "synthetic": sidecar.synthetic,
    }
