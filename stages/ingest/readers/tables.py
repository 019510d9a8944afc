"""Readers of the text formats: generic CSV, Unity / Meta Quest logs, Unreal CSV, TUM."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.ingest.frames import (
    axis_map_matrix,
    convert_positions,
    convert_quat_wxyz,
    unreal_rotator_to_quat_wxyz,
)
from stages.ingest.model import PoseStream
from stages.ingest.readers.text import Table, count_fields, parse_columns, read_table
from stages.ingest.sidecar import SourceSpec

Array = NDArray[np.float64]

#: Unity / Quest log (PoseCollector.cs): 16 comma-separated fields, no header.
UNITY_LOG_COLUMNS = ("ticks_local", "ticks_utc", "year", "month", "day", "hour", "minute",
                     "second", "millisecond", "px", "py", "pz", "qx", "qy", "qz", "qw")
#: Default header names of an Unreal CSV export.
UNREAL_DEFAULT_COLUMNS = {"t": "Time", "x": "LocX", "y": "LocY", "z": "LocZ", "pitch": "Pitch",
                          "yaw": "Yaw", "roll": "Roll", "qx": "QuatX", "qy": "QuatY",
                          "qz": "QuatZ", "qw": "QuatW"}
#: Default header names of a generic CSV.
CSV_DEFAULT_COLUMNS = {"t": "t", "x": "x", "y": "y", "z": "z",
                       "qx": "qx", "qy": "qy", "qz": "qz", "qw": "qw"}
POSE_ROLES = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")


def make_stream(source: SourceSpec, t_s: Array, p_source: Array, q_source_wxyz: Array,
                line: NDArray[np.int64], warnings: tuple[str, ...] = (),
                dropped: tuple[int, ...] = (), unit_label: str = "line") -> PoseStream:
    """Convert source-frame samples (time already in seconds) to a canonical PoseStream."""
    C = axis_map_matrix(source.frame)
    return PoseStream(
        t_s=np.asarray(t_s, dtype=float),
        position_m=convert_positions(p_source, C, source.length_scale_m),
        quat_wxyz=convert_quat_wxyz(q_source_wxyz, C),
        line=np.asarray(line, dtype=np.int64), source_file=str(source.file),
        source_format=source.format, warnings=warnings, dropped_lines=dropped,
        unit_label=unit_label,
    )


def _resolve(source: SourceSpec, table: Table, roles: tuple[str, ...],
             defaults: Mapping[str, str | int], delimiter: str | None) -> dict[str, int]:
    """Role -> 0-based column index, from header names or positions."""
    cols = {**defaults, **source.columns}
    out: dict[str, int] = {}
    for role in roles:
        ref = cols.get(role)
        if ref is None:
            raise InputError(source.sidecar or source.file, "[source.columns]",
                             f"no column given for role {role!r}")
        if table.header:
            if isinstance(ref, int):
                idx = ref
            elif ref in table.header:
                idx = table.header.index(ref)
            else:
                raise InputError(source.file, "line 1 (header)",
                                 f"missing column {ref!r} ({role}); the header has "
                                 f"{list(table.header)}")
        else:
            if not isinstance(ref, int):
                raise InputError(source.sidecar or source.file, "[source.columns]",
                                 f"the file has no header: give column {role!r} as a 0-based "
                                 f"index, not {ref!r}")
            idx = ref
        first = table.row(0)
        n = len(table.header) if table.header else count_fields(first, delimiter)
        if not 0 <= idx < n:
            raise InputError(source.file, f"line {table.line[0]}",
                             f"column index {idx} ({role}) out of range: rows have {n} fields")
        out[role] = idx
    return out


def _delimiter(source: SourceSpec, default: str | None = ",") -> str | None:
    """The field separator for read_table (None = runs of whitespace)."""
    if source.whitespace:
        return None
    return source.delimiter or default


def _table(source: SourceSpec, delim: str | None, header: bool, **kw: object) -> Table:
    return read_table(source.file, delimiter=delim, comment=source.comment, header=header,
                      skip_lines=source.skip_lines, **kw)  # type: ignore[arg-type]


def times_s(source: SourceSpec, t_raw: Array, line: NDArray[np.int64]) -> Array:
    """Source time column -> seconds; a normalised [0, 1] column needs ``duration_s``.

    Raises:
        InputError: a column running from exactly 0 to 1 without ``duration_s`` (a
            normalised time taken for a 1-second demonstration would be silently wrong), or
            ``duration_s`` with a column that does not run from 0 to 1.
    """
    t = np.asarray(t_raw, dtype=float)
    normalised = len(t) > 2 and abs(t[0]) < 1e-9 and abs(t[-1] - 1.0) < 1e-9
    if source.duration_s is not None:
        if not normalised:
            raise InputError(source.sidecar or source.file, "[source] duration_s",
                             f"given, but the time column runs from {t[0]:.6g} to {t[-1]:.6g}, "
                             "not from 0 to 1 (normalised time)")
        return t * source.duration_s
    if normalised:
        raise InputError(source.file, f"line {int(line[-1])}",
                         "the time column runs from 0 to 1: normalised time? give the "
                         "demonstration's length as [source] duration_s (seconds)")
    return t * source.time_scale_s


def _no_orientation(source: SourceSpec, table: Table, wanted: tuple[str, ...]) -> None:
    raise InputError(source.file, "line 1 (header)",
                     f"this file has no orientation: none of the columns "
                     f"{list(wanted)} in the header {list(table.header)}; the pipeline needs "
                     "the object's full pose (name the quaternion columns in [source.columns], "
                     "or Euler columns with euler_order; a marker-only export cannot be used)")


def euler_to_quat_wxyz(order: str, angles: dict[str, Array], unit: str) -> Array:
    """Euler columns -> quaternions: ``order`` of the fixed axes, roll = x, pitch = y, yaw = z.

    Example:
        >>> q = euler_to_quat_wxyz("xyz", {"roll": np.array([0.0]), "pitch": np.array([0.0]),
        ...                                "yaw": np.array([90.0])}, "deg")
        >>> q.round(4).tolist()
        [[0.7071, 0.0, 0.0, 0.7071]]
    """
    from scipy.spatial.transform import Rotation

    from stages.ingest.sidecar import ANGLE_UNITS_RAD

    role = {"x": "roll", "y": "pitch", "z": "yaw"}
    a = np.stack([angles[role[ax]] for ax in order], axis=1) * ANGLE_UNITS_RAD[unit]
    xyzw = Rotation.from_euler(order, a).as_quat()
    return np.roll(xyzw, 1, axis=1)


def read_csv(source: SourceSpec) -> PoseStream:
    """Generic CSV: time, position and quaternion (or Euler) columns; names/order/units from
    the sidecar. Fields may be separated by one character or by runs of whitespace."""
    header = True if source.header is None else bool(source.header)
    delim = _delimiter(source)
    table = _table(source, delim, header)
    rot_roles = ("roll", "pitch", "yaw") if source.euler_order else ("qw", "qx", "qy", "qz")
    if header:
        defaults: Mapping[str, str | int] = CSV_DEFAULT_COLUMNS
        cols = {**defaults, **source.columns}
        if not any(cols.get(r) in table.header for r in rot_roles):
            _no_orientation(source, table, tuple(str(cols.get(r, r)) for r in rot_roles))
    elif source.euler_order:
        defaults = {r: i for i, r in enumerate(("t", "x", "y", "z", "roll", "pitch", "yaw"))}
    else:
        qcols = ("qx", "qy", "qz", "qw") if source.quaternion_order == "xyzw" else (
            "qw", "qx", "qy", "qz")
        defaults = {r: i for i, r in enumerate(("t", "x", "y", "z", *qcols))}
    idx = _resolve(source, table, ("t", "x", "y", "z", *rot_roles), defaults, delim)
    v = parse_columns(source.file, table, delim, idx)
    line, warns, dropped = table.line, table.warnings, table.dropped_lines
    del table                                        # the file's bytes: free before converting
    p = np.stack([v.pop("x"), v.pop("y"), v.pop("z")], axis=1)
    if source.euler_order:
        q = euler_to_quat_wxyz(source.euler_order, v, source.angle_unit)
    else:
        q = np.stack([v.pop("qw"), v.pop("qx"), v.pop("qy"), v.pop("qz")], axis=1)
    return make_stream(source, times_s(source, v["t"], line), p, q, line, warns, dropped)


def read_unity_log(source: SourceSpec) -> PoseStream:
    """Unity / Meta Quest pose log (PoseCollector.cs layout, :data:`UNITY_LOG_COLUMNS`).

    Time = the UTC .NET ticks column (100 ns); the logger ends every row with a line break,
    so a last line without one is dropped with a warning (the real Quest logs end mid-row).
    """
    delim = _delimiter(source)
    table = _table(source, delim, False, n_fields=len(UNITY_LOG_COLUMNS),
                   drop_unterminated_last=True)
    idx = {"ticks": 1, "x": 9, "y": 10, "z": 11, "qx": 12, "qy": 13, "qz": 14, "qw": 15}
    v = parse_columns(source.file, table, delim, idx, int_roles=("ticks",))
    line, warns, dropped = table.line, table.warnings, table.dropped_lines
    del table                                        # the file's bytes: free before converting
    ticks = v.pop("ticks")
    t_s = (ticks - ticks[0]).astype(float) * source.time_scale_s
    p = np.stack([v.pop("x"), v.pop("y"), v.pop("z")], axis=1)
    q = np.stack([v.pop("qw"), v.pop("qx"), v.pop("qy"), v.pop("qz")], axis=1)
    return make_stream(source, t_s, p, q, line, warns, dropped)


def read_unreal_csv(source: SourceSpec) -> PoseStream:
    """Unreal Engine CSV export: ``Time`` [s], ``LocX/Y/Z`` [cm], rotator or quaternion.

    Rotator columns ``Pitch, Yaw, Roll`` [deg] follow ``FRotator`` (see
    :func:`stages.ingest.frames.unreal_rotator_to_quat_wxyz`); quaternion columns ``QuatX,
    QuatY, QuatZ, QuatW`` are an ``FQuat``. ``rotation = "auto"`` picks the rotator when its
    columns are present.
    """
    delim = _delimiter(source)
    table = _table(source, delim, True)
    cols = {**UNREAL_DEFAULT_COLUMNS, **source.columns}
    mode = source.rotation
    if mode == "auto":
        has_rot = all(cols[r] in table.header for r in ("pitch", "yaw", "roll"))
        mode = "rotator" if has_rot else "quaternion"
    rot_roles = ("pitch", "yaw", "roll") if mode == "rotator" else ("qw", "qx", "qy", "qz")
    if not any(cols[r] in table.header for r in rot_roles):
        _no_orientation(source, table, tuple(str(cols[r]) for r in rot_roles))
    idx = _resolve(source, table, ("t", "x", "y", "z", *rot_roles), UNREAL_DEFAULT_COLUMNS,
                   delim)
    v = parse_columns(source.file, table, delim, idx)
    p = np.stack([v["x"], v["y"], v["z"]], axis=1)
    if mode == "rotator":
        q = unreal_rotator_to_quat_wxyz(v["pitch"], v["yaw"], v["roll"])
    else:
        q = np.stack([v["qw"], v["qx"], v["qy"], v["qz"]], axis=1)
    return make_stream(source, times_s(source, v["t"], table.line), p, q, table.line,
                       table.warnings, table.dropped_lines)


def read_tum(source: SourceSpec) -> PoseStream:
    """TUM trajectory: ``timestamp tx ty tz qx qy qz qw``, whitespace-separated, ``#`` comments."""
    delim = _delimiter(source, None)
    table = read_table(source.file, delimiter=delim, comment=source.comment or "#",
                       header=False, n_fields=8, skip_lines=source.skip_lines)
    idx = {"t": 0, "x": 1, "y": 2, "z": 3, "qx": 4, "qy": 5, "qz": 6, "qw": 7}
    v = parse_columns(source.file, table, delim, idx)
    p = np.stack([v["x"], v["y"], v["z"]], axis=1)
    q = np.stack([v["qw"], v["qx"], v["qy"], v["qz"]], axis=1)
    t = times_s(source, v["t"], table.line)
    return make_stream(source, t, p, q, table.line, table.warnings, table.dropped_lines)
