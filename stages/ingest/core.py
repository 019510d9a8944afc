"""The ingest core: cleaned stream + sidecar -> :class:`Demonstration`, with the checks that
the sidecar and the data agree (pure: no files).

Checks (each a one-line :class:`pipeline.errors.InputError` naming the file and place):

* enough samples (``min_samples``);
* the object never moves faster than ``max_speed_m_s`` over ``speed_window_s`` (wrong length
  unit or a glitch; faster single steps are timing artefacts, warned about);
* O1 / O2 default to the first / last cleaned pose; when the sidecar gives them, the
  first/last cleaned pose lies within ``task_pose_tol_m`` / ``task_rot_tol_rad`` of the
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
from stages.common.task import task_kind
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


def _end_poses(cleaned: Cleaned) -> Array:
    """(2, 4, 4): the first and the last cleaned pose (without building every pose)."""
    idx = [0, len(cleaned.t_s) - 1]
    return poses_from_pq(cleaned.position_m[idx], cleaned.quat_wxyz[idx])


def task_poses(sidecar: Sidecar, cleaned: Cleaned) -> tuple[Array, Array]:
    """O1 / O2: the sidecar's, or (when it leaves them out) the first / last cleaned pose."""
    T = _end_poses(cleaned)
    T_O1 = sidecar.T_world_O1 if sidecar.T_world_O1 is not None else T[0].copy()
    T_O2 = sidecar.T_world_O2 if sidecar.T_world_O2 is not None else T[-1].copy()
    return T_O1, T_O2


def check_task_poses(sidecar: Sidecar, stream: PoseStream, cleaned: Cleaned,
                     params: Params) -> dict[str, float]:
    """Compare the first/last cleaned poses with O1/O2 (those the sidecar gives); return the
    measured distances."""
    T = _end_poses(cleaned)
    checks: dict[str, float] = {}
    T_O1, T_O2 = task_poses(sidecar, cleaned)
    for key, T_task, k in (("O1", sidecar.T_world_O1, 0), ("O2", sidecar.T_world_O2, -1)):
        if T_task is None:
            continue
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
    if task_kind(sidecar.task_kind).in_frame and sidecar.frame is not None:
        from stages.common.ceiling import CeilingFrameSpec, seat_poses

        spec = CeilingFrameSpec.from_dict(sidecar.frame)
        n, m = sidecar.frame_grid
        i, j = sidecar.frame_cell
        T_seat = seat_poses(spec, n, m, sidecar.T_world_ref,
                            tuple(sidecar.object_size_m))[i * m + j]
        d_seat = float(se3.position_distance(T_seat, T_O2))
        checks["O2_seat_error_m"] = d_seat
        if d_seat > params.task_pose_tol_m:
            hint = _scale_hint(T_O2[:3, 3], T_seat[:3, 3])
            what = "[task.O2]" if sidecar.T_world_O2 is not None else "the last pose (O2)"
            raise InputError(sidecar.path, "[task.O2]",
                             f"{what} is {d_seat:.3f} m from the seat of cell "
                             f"{sidecar.frame_cell} of [task.reference] + [task.frame]" + hint)
    return checks


def check_speed(stream: PoseStream, cleaned: Cleaned, params: Params
                ) -> tuple[float, list[str]]:
    """Largest speed over windows of at least ``speed_window_s`` [m/s]; error beyond the limit.

    Timing artefacts (a burst of samples after a tracking stall, two rows logged 0.1 ms apart)
    give absurd speeds between consecutive samples while the object moved normally: the speed
    is judged over the shortest interval from each sample that spans ``speed_window_s``, and a
    step-wise speed beyond the limit that the windowed speed does not confirm is a warning.
    Millimetres read as metres multiply every speed by 1000 and are still refused.

    Returns:
        ``(v_max_m_s, warnings)``.

    Raises:
        InputError: the windowed speed exceeds ``max_speed_m_s`` (wrong unit or a glitch).
    """
    t, P = cleaned.t_s, cleaned.position_m
    if len(t) < 2:
        return 0.0, []
    j = np.searchsorted(t, t + params.speed_window_s, side="left")
    j = np.minimum(j, len(t) - 1)
    ok = j > np.arange(len(t))
    i = np.flatnonzero(ok)
    if not i.size:
        return 0.0, []
    v = np.linalg.norm(P[j[i]] - P[i], axis=1) / (t[j[i]] - t[i])
    k = int(np.argmax(v))
    if v[k] > params.max_speed_m_s:
        src = cleaned.source_index[j[i[k]]]
        where = stream.where(int(src)) if src >= 0 else f"t = {t[j[i[k]]]:.3f} s"
        raise InputError(stream.source_file, where,
                         f"the object moves at {v[k]:.3g} m/s over "
                         f"{(t[j[i[k]]] - t[i[k]]) * 1e3:.0f} ms (max_speed_m_s "
                         f"{params.max_speed_m_s:g}): wrong length unit or a tracking glitch")
    warnings: list[str] = []
    dt = np.diff(t)
    v_step = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
    fast = np.flatnonzero(v_step > params.max_speed_m_s)
    if fast.size:
        m = int(fast[np.argmax(v_step[fast])])
        src = cleaned.source_index[m + 1]
        where = stream.where(int(src)) if src >= 0 else f"t = {t[m + 1]:.3f} s"
        stall = float(dt[m - 1]) if m > 0 else 0.0
        warnings.append(
            f"{where}: timing artefact: {fast.size} step(s) faster than {params.max_speed_m_s:g}"
            f" m/s (up to {v_step[m]:.3g} m/s over {dt[m] * 1e3:.2g} ms, after a "
            f"{stall * 1e3:.3g} ms interval) but at most {v[k]:.3g} m/s over "
            f"{params.speed_window_s * 1e3:.0f} ms windows: kept as recorded")
    return float(v[k]), warnings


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
    vmax, speed_warnings = check_speed(stream, cleaned, params)
    checks["max_speed_m_s"] = vmax
    T_O1, T_O2 = task_poses(sidecar, cleaned)
    t0 = float(cleaned.t_s[0])
    demo = Demonstration(
        name=sidecar.name, task_kind=sidecar.task_kind,
        object_size_m=np.asarray(sidecar.object_size_m, dtype=float),
        t_s=cleaned.t_s - t0, T_world_obj=poses_from_pq(cleaned.position_m, cleaned.quat_wxyz),
        T_world_O1=T_O1, T_world_O2=T_O2,
        T_world_ref=sidecar.T_world_ref, frame=sidecar.frame, cleaning=dict(cleaned.counts),
        source_format=stream.source_format,
    )
    warnings = stream.warnings + tuple(speed_warnings) + tuple(
        f"[task.{key}] not given: the {which} cleaned pose is {key}"
        for key, which, T in (("O1", "first", sidecar.T_world_O1),
                              ("O2", "last", sidecar.T_world_O2)) if T is None)
    return IngestResult(demo, stream, cleaned, t0, checks, warnings)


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
