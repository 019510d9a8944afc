"""The recording sidecar ``recording.toml``: what the pose stream is and what it demonstrates.

Full schema with examples: docs/recording_formats.md. Every pose in the sidecar (O1, O2, the
reference) is in the *canonical* world frame (right-handed, Z up, metres), whatever the
source format of the stream. Unknown keys are errors (a typo must not pass silently).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import se3
from stages.common.task import task_kind
from stages.ingest.frames import LENGTH_UNITS_M, TIME_UNITS_S, axis_map_matrix
from stages.ingest.model import TASK_KINDS

Array = NDArray[np.float64]

#: File name of the sidecar inside a recording folder (TOML; YAML also accepted).
SIDECAR_NAME = "recording.toml"
#: Accepted sidecar names, in order of preference (YAML needs PyYAML installed).
SIDECAR_NAMES = ("recording.toml", "recording.yaml", "recording.yml")


def find_sidecar(folder: Path) -> Path | None:
    """The sidecar file of a recording folder, or None."""
    for name in SIDECAR_NAMES:
        if (folder / name).is_file():
            return folder / name
    return None


def _load_doc(path: Path) -> dict[str, Any]:
    """Parse a TOML or YAML sidecar into a dict."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, None, f"not UTF-8 text ({exc})") from None
    if path.suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise InputError(path, None, "YAML sidecars need PyYAML (pip install pyyaml); "
                                         "or write recording.toml") from None
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InputError(path, None, f"invalid YAML: {' '.join(str(exc).split())}"
                             ) from None
        if not isinstance(doc, dict):
            raise InputError(path, None, "invalid YAML: the top level must be a mapping")
        return doc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, None, f"invalid TOML: {exc}") from None
#: Readers by format name (see stages.ingest.readers).
FORMATS = ("csv", "unity_log", "unreal_csv", "tum", "mcap")
#: Default frame convention and units per format.
FORMAT_DEFAULTS: dict[str, dict[str, str]] = {
    "csv": {"frame": "rh_z_up", "length_unit": "m", "time_unit": "s"},
    "unity_log": {"frame": "unity", "length_unit": "m", "time_unit": "ticks"},
    "unreal_csv": {"frame": "unreal", "length_unit": "cm", "time_unit": "s"},
    "tum": {"frame": "rh_z_up", "length_unit": "m", "time_unit": "s"},
    "mcap": {"frame": "rh_z_up", "length_unit": "m", "time_unit": "ns"},
}
#: Roles of the pose columns of a CSV-like file.
COLUMN_ROLES = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "pitch", "yaw", "roll")

_TOP_KEYS = ("format_version", "name", "description", "synthetic", "task_kind", "object_size_m",
             "source", "task", "generator")
_COMMON_SOURCE_KEYS = ("file", "format", "frame", "length_unit", "time_unit")
_TEXT_KEYS = ("delimiter", "comment", "skip_lines")
#: The [source] keys each format uses; any other key is an error (it would do nothing).
SOURCE_KEYS: dict[str, tuple[str, ...]] = {
    "csv": (*_COMMON_SOURCE_KEYS, *_TEXT_KEYS, "header", "quaternion_order", "columns",
            "euler_order", "angle_unit", "duration_s"),
    "unity_log": (*_COMMON_SOURCE_KEYS, *_TEXT_KEYS),
    "unreal_csv": (*_COMMON_SOURCE_KEYS, *_TEXT_KEYS, "columns", "rotation", "duration_s"),
    "tum": (*_COMMON_SOURCE_KEYS, *_TEXT_KEYS, "duration_s"),
    "mcap": (*_COMMON_SOURCE_KEYS, "topic", "time_source"),
}
_SOURCE_KEYS = tuple(sorted({k for keys in SOURCE_KEYS.values() for k in keys}))
#: Column roles per format ([source.columns]).
FORMAT_ROLES: dict[str, tuple[str, ...]] = {
    "csv": ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "roll", "pitch", "yaw"),
    "unreal_csv": ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "pitch", "yaw", "roll"),
}
#: ``delimiter`` spellings that mean "runs of spaces and tabs".
WHITESPACE_DELIMITERS = ("whitespace", r"\s+", " ")
#: Euler angle units.
ANGLE_UNITS_RAD = {"deg": float(np.pi / 180.0), "rad": 1.0}
_TASK_KEYS = ("O1", "O2", "reference", "frame")
_POSE_KEYS = ("position_m", "quat_wxyz", "rpy_deg")
_REF_KEYS = ("kind", *_POSE_KEYS)
_FRAME_EXTRA_KEYS = ("grid", "cell")


@dataclass(frozen=True)
class SourceSpec:
    """How to read the pose stream (the sidecar's ``[source]`` table).

    Attributes:
        file: absolute path of the stream file.
        format: one of :data:`FORMATS`.
        frame: frame convention name or axis map (stages.ingest.frames).
        length_unit: ``m``, ``cm`` or ``mm``.
        time_unit: ``s``, ``ms``, ``us``, ``ns`` or ``ticks``.
        quaternion_order: ``xyzw`` or ``wxyz`` (positional CSV columns).
        header: whether a CSV has a header row (None: the format's default).
        delimiter: CSV field separator: one character, ``"whitespace"`` (runs of spaces and
            tabs; also spelled ``"\\s+"`` or ``" "``), or None (the format's default).
        whitespace: True when fields are separated by runs of whitespace.
        comment: comment prefix; such lines are skipped.
        skip_lines: lines at the start of the file to skip (metadata before the table).
        euler_order: csv only: the orientation is given by ``roll, pitch, yaw`` columns,
            composed in this order about the fixed source axes: ``"xyz"`` means
            ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (roll applied first); None = quaternion.
        angle_unit: ``deg`` or ``rad`` for Euler columns.
        duration_s: the time column is normalised (0 at the first sample, 1 at the last):
            this many seconds is the real length of the demonstration.
        columns: role -> column name (header) or 0-based index (no header).
        rotation: unreal_csv only: ``rotator``, ``quaternion`` or ``auto``.
        topic: mcap only: the pose topic (None: the only pose channel).
        time_source: mcap only: ``header`` (message stamp) or ``log_time``.
        sidecar: the sidecar file this came from (for error messages).
    """

    file: Path
    format: str
    frame: str
    length_unit: str
    time_unit: str
    quaternion_order: str = "xyzw"
    header: bool | None = None
    delimiter: str | None = None
    whitespace: bool = False
    comment: str = "#"
    skip_lines: int = 0
    euler_order: str | None = None
    angle_unit: str = "deg"
    duration_s: float | None = None
    columns: Mapping[str, str | int] = field(default_factory=dict)
    rotation: str = "auto"
    topic: str | None = None
    time_source: str = "header"
    sidecar: Path | None = None

    @property
    def length_scale_m(self) -> float:
        """Metres per source length unit."""
        return LENGTH_UNITS_M[self.length_unit]

    @property
    def time_scale_s(self) -> float:
        """Seconds per source time unit."""
        return TIME_UNITS_S[self.time_unit]


@dataclass(frozen=True, eq=False)
class Sidecar:
    """A parsed ``recording.toml``.

    Attributes:
        path: the sidecar file.
        name: recording name (default: the folder name).
        task_kind: ``brick`` or ``tile``.
        object_size_m: (l, b, h) [m].
        source: how to read the stream.
        T_world_O1, T_world_O2: the task instance (canonical frame); None when the sidecar
            leaves it out: the first / last cleaned pose is then used.
        T_world_ref: the reference brick, or the ceiling frame's frame for a tile.
        reference_kind: ``brick`` or ``ceiling_frame``.
        frame: tile only: ``CeilingFrameSpec`` fields; None for a brick.
        frame_grid: tile only: (n, m) cells of the frame the demo was made for.
        frame_cell: tile only: (i, j) 0-based cell the tile is seated in.
        description: free text.
        synthetic: True when made by the virtual demonstrator.
    """

    path: Path
    name: str
    task_kind: str
    object_size_m: Array
    source: SourceSpec
    T_world_O1: Array | None
    T_world_O2: Array | None
    T_world_ref: Array
    reference_kind: str
    frame: dict[str, float] | None = None
    frame_grid: tuple[int, int] = (1, 1)
    frame_cell: tuple[int, int] = (0, 0)
    description: str = ""
    synthetic: bool = False


def _unknown(table: Mapping[str, Any], allowed: tuple[str, ...], path: Path, where: str) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise InputError(path, where, f"unknown key {unknown[0]!r}; allowed: {sorted(allowed)}")


def _vector(v: Any, n: int, path: Path, where: str) -> Array:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(path, where, f"expected {n} numbers, got {v!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InputError(path, where, f"expected {n} finite numbers, got {v!r}")
    return arr


def parse_pose(table: Any, path: Path, where: str) -> Array:
    """A sidecar pose table ``{position_m = [x, y, z], quat_wxyz = [...] | rpy_deg = [...]}``.

    ``rpy_deg`` = (roll, pitch, yaw) about the fixed world x, y, z axes: ``R = Rz Ry Rx``.

    Example:
        >>> T = parse_pose({"position_m": [1, 2, 3], "rpy_deg": [0, 0, 90]}, Path("r.toml"), "O1")
        >>> T.round(6)[:3, :]
        array([[ 0., -1.,  0.,  1.],
               [ 1.,  0.,  0.,  2.],
               [ 0.,  0.,  1.,  3.]])
    """
    if not isinstance(table, Mapping):
        raise InputError(path, where, "must be a table with position_m and quat_wxyz or rpy_deg")
    _unknown(table, _REF_KEYS if where.endswith("reference]") else _POSE_KEYS, path, where)
    if "position_m" not in table:
        raise InputError(path, where, "missing position_m")
    p = _vector(table["position_m"], 3, path, f"{where} position_m")
    if "quat_wxyz" in table and "rpy_deg" in table:
        raise InputError(path, where, "give quat_wxyz or rpy_deg, not both")
    if "quat_wxyz" in table:
        q = _vector(table["quat_wxyz"], 4, path, f"{where} quat_wxyz")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-3:
            raise InputError(path, f"{where} quat_wxyz", f"not a unit quaternion (norm {n:.6g})")
        R = se3.R_from_quat_wxyz(q)
    elif "rpy_deg" in table:
        r, pch, y = np.radians(_vector(table["rpy_deg"], 3, path, f"{where} rpy_deg"))
        R = (se3.rot_z(y) @ se3.rot_y(pch) @ se3.rot_x(r))[:3, :3]
    else:
        R = np.eye(3)
    return se3.make_T(R, p)


def unit_mistake(ratio: float, ratio_max: float) -> str | None:
    """Name the unit mistake a length ratio (given / expected) suggests, or None if plausible.

    Example:
        >>> unit_mistake(100.3, 10.0), unit_mistake(0.001, 10.0), unit_mistake(2.0, 10.0)
        ('centimetres taken for metres (x100)', 'metres taken for millimetres (x1/1000)', None)
    """
    if 1.0 / ratio_max <= ratio <= ratio_max:
        return None
    for factor, unit in ((100.0, "centimetres"), (1000.0, "millimetres")):
        if factor / 3.0 <= ratio <= factor * 3.0:
            return f"{unit} taken for metres (x{factor:g})"
        if 1.0 / (factor * 3.0) <= ratio <= 3.0 / factor:
            return f"metres taken for {unit} (x1/{factor:g})"
    return f"a factor of {ratio:.3g}"


def check_object_size(kind: str, size_m: Array, path: Path, ratio_max: float) -> None:
    """Raise when ``object_size_m`` is implausible for the kind (e.g. centimetres given as m).

    Args:
        kind: task kind.
        size_m: (3,) sizes from the sidecar.
        path: sidecar path (for the message).
        ratio_max: largest accepted ratio between a size and the kind's nominal size.
    """
    nominal = np.asarray(task_kind(kind).nominal_size_m)
    ratio = float(np.exp(np.mean(np.log(np.asarray(size_m) / nominal))))
    mistake = unit_mistake(ratio, ratio_max)
    if mistake:
        raise InputError(path, "object_size_m",
                         f"{np.asarray(size_m).tolist()} m is implausible for a {kind} (nominal "
                         f"{list(task_kind(kind).nominal_size_m)} m): looks like {mistake}")


def read_sidecar(folder_or_file: str | Path, size_ratio_max: float = 10.0) -> Sidecar:
    """Parse and check the sidecar of a recording folder (or the sidecar file itself).

    The folder's ``recording.toml`` (or ``recording.yaml`` / ``.yml``, same keys) is read.

    Args:
        folder_or_file: the recording folder or its ``recording.toml``.
        size_ratio_max: see :func:`check_object_size`.

    Raises:
        InputError: missing/invalid TOML, a missing or unknown key, a bad value; the message
            names the sidecar file and the key.
    """
    p = Path(folder_or_file)
    path = (find_sidecar(p) or p / SIDECAR_NAME) if p.is_dir() else p
    if not path.is_file():
        raise InputError(path, None, "recording sidecar not found (a recording folder needs "
                                     f"{SIDECAR_NAME}; see docs/recording_formats.md)")
    doc = _load_doc(path)
    _unknown(doc, _TOP_KEYS, path, "top level")
    for key in ("task_kind", "object_size_m", "source", "task"):
        if key not in doc:
            raise InputError(path, "top level", f"missing key {key!r}")
    kind = doc["task_kind"]
    if kind not in TASK_KINDS:
        raise InputError(path, "task_kind", f"must be one of {list(TASK_KINDS)}, got {kind!r}")
    size = _vector(doc["object_size_m"], 3, path, "object_size_m")
    if np.any(size <= 0):
        raise InputError(path, "object_size_m", f"sizes must be positive, got {size.tolist()}")
    check_object_size(kind, size, path, size_ratio_max)
    source = _parse_source(doc["source"], path)
    task = doc["task"]
    if not isinstance(task, Mapping):
        raise InputError(path, "[task]", "must be a table")
    _unknown(task, _TASK_KEYS, path, "[task]")
    if "reference" not in task:
        raise InputError(path, "[task]", "missing [task.reference]")
    T_O1 = parse_pose(task["O1"], path, "[task.O1]") if "O1" in task else None
    T_O2 = parse_pose(task["O2"], path, "[task.O2]") if "O2" in task else None
    T_ref = parse_pose(task["reference"], path, "[task.reference]")
    tk = task_kind(kind)
    ref_kind = task["reference"].get("kind", tk.reference)
    if ref_kind != tk.reference:
        raise InputError(path, "[task.reference] kind",
                         f"a {kind} demonstration needs reference kind "
                         f"{tk.reference!r}, got {ref_kind!r}")
    frame, grid, cell = None, (1, 1), (0, 0)
    if tk.in_frame:
        if "frame" not in task:
            raise InputError(path, "[task]", "a tile demonstration needs [task.frame] "
                                             "(the ceiling frame's CeilingFrameSpec fields)")
        frame, grid, cell = _parse_frame(task["frame"], path, size)
    elif "frame" in task:
        raise InputError(path, "[task.frame]", "only a tile demonstration has a ceiling frame")
    return Sidecar(
        path=path, name=str(doc.get("name", path.parent.name)), task_kind=kind,
        object_size_m=size, source=source, T_world_O1=T_O1, T_world_O2=T_O2, T_world_ref=T_ref,
        reference_kind=ref_kind, frame=frame, frame_grid=grid, frame_cell=cell,
        description=str(doc.get("description", "")), synthetic=bool(doc.get("synthetic", False)),
    )


def _parse_source(src: Any, path: Path) -> SourceSpec:
    if not isinstance(src, Mapping):
        raise InputError(path, "[source]", "must be a table")
    _unknown(src, _SOURCE_KEYS, path, "[source]")
    for key in ("file", "format"):
        if key not in src:
            raise InputError(path, "[source]", f"missing key {key!r}")
    fmt = src["format"]
    if fmt not in FORMATS:
        raise InputError(path, "[source] format", f"unknown format {fmt!r}; known: {list(FORMATS)}")
    unused = sorted(set(src) - set(SOURCE_KEYS[fmt]))
    if unused:
        raise InputError(path, f"[source] {unused[0]}",
                         f"not used by format {fmt!r} (it would do nothing); the keys of "
                         f"{fmt!r} are {sorted(SOURCE_KEYS[fmt])}")
    d = FORMAT_DEFAULTS[fmt]
    frame = str(src.get("frame", d["frame"]))
    try:
        axis_map_matrix(frame)
    except ValueError as exc:
        raise InputError(path, "[source] frame", str(exc)) from None
    lu = src.get("length_unit", d["length_unit"])
    if lu not in LENGTH_UNITS_M:
        raise InputError(path, "[source] length_unit",
                         f"unknown unit {lu!r}; known: {list(LENGTH_UNITS_M)}")
    tu = src.get("time_unit", d["time_unit"])
    if tu not in TIME_UNITS_S:
        raise InputError(path, "[source] time_unit",
                         f"unknown unit {tu!r}; known: {list(TIME_UNITS_S)}")
    qo = src.get("quaternion_order", "xyzw")
    if qo not in ("xyzw", "wxyz"):
        raise InputError(path, "[source] quaternion_order", f"must be 'xyzw' or 'wxyz', got {qo!r}")
    if "quaternion_order" in src and src.get("header", True) is not False:
        raise InputError(path, "[source] quaternion_order",
                         "only used without a header (header = false): with a header, name the "
                         "quaternion columns in [source.columns]")
    cols = src.get("columns", {})
    if not isinstance(cols, Mapping):
        raise InputError(path, "[source.columns]", "must be a table of role = column")
    _unknown(cols, FORMAT_ROLES.get(fmt, COLUMN_ROLES), path, "[source.columns]")
    euler = src.get("euler_order")
    if euler is not None:
        if not (isinstance(euler, str) and sorted(euler) == ["x", "y", "z"]):
            raise InputError(path, "[source] euler_order",
                             f"must be an order of the fixed axes x, y, z such as 'xyz' "
                             f"(roll about x first), got {euler!r}")
        if any(r in cols for r in ("qw", "qx", "qy", "qz")):
            raise InputError(path, "[source.columns]",
                             "give quaternion columns or Euler columns (euler_order), not both")
    elif any(r in cols for r in ("roll", "pitch", "yaw")) and fmt == "csv":
        raise InputError(path, "[source.columns]",
                         "roll / pitch / yaw columns need [source] euler_order (e.g. 'xyz') "
                         "and angle_unit")
    au = src.get("angle_unit", "deg")
    if au not in ANGLE_UNITS_RAD:
        raise InputError(path, "[source] angle_unit", f"must be 'deg' or 'rad', got {au!r}")
    if "angle_unit" in src and euler is None:
        raise InputError(path, "[source] angle_unit", "only used with euler_order")
    rotation = src.get("rotation", "auto")
    if rotation not in ("auto", "rotator", "quaternion"):
        raise InputError(path, "[source] rotation",
                         f"must be 'auto', 'rotator' or 'quaternion', got {rotation!r}")
    ts = src.get("time_source", "header")
    if ts not in ("header", "log_time"):
        raise InputError(path, "[source] time_source",
                         f"must be 'header' or 'log_time', got {ts!r}")
    delim = src.get("delimiter")
    whitespace = False
    if delim is not None:
        if not isinstance(delim, str) or delim == "":
            raise InputError(path, "[source] delimiter", f"must be a string, got {delim!r}")
        if delim in WHITESPACE_DELIMITERS:
            whitespace, delim = True, None
        elif delim == "\\t":
            delim = "\t"
        elif len(delim) != 1:
            raise InputError(path, "[source] delimiter",
                             f"must be one character or \"whitespace\" (runs of spaces and "
                             f"tabs), got {delim!r}")
    skip = src.get("skip_lines", 0)
    if not isinstance(skip, int) or isinstance(skip, bool) or skip < 0:
        raise InputError(path, "[source] skip_lines", f"must be an integer >= 0, got {skip!r}")
    dur = src.get("duration_s")
    if dur is not None and (isinstance(dur, bool) or not isinstance(dur, int | float)
                            or not dur > 0):
        raise InputError(path, "[source] duration_s", f"must be a number > 0, got {dur!r}")
    comment = src.get("comment", "#")
    if not isinstance(comment, str):
        raise InputError(path, "[source] comment", f"must be a string, got {comment!r}")
    file = resolve_stream_file(path, src["file"])
    return SourceSpec(
        file=file, format=fmt, frame=frame, length_unit=lu, time_unit=tu, quaternion_order=qo,
        header=src.get("header"), delimiter=delim, whitespace=whitespace, comment=comment,
        skip_lines=skip, euler_order=euler, angle_unit=au,
        duration_s=None if dur is None else float(dur),
        columns=dict(cols), rotation=rotation, topic=src.get("topic"), time_source=ts,
        sidecar=path,
    )


def resolve_stream_file(sidecar: Path, name: Any) -> Path:
    """The stream file a sidecar names, which must lie inside the recording folder.

    The check is made after resolving symlinks (of the folder, of the file and of every
    folder between), so neither ``../``, an absolute path nor a symlink can reach a file
    elsewhere; the refusal names the sidecar and the key and prints nothing of that file.

    Raises:
        InputError: not a string, or resolving outside the folder.

    """
    if not isinstance(name, str) or not name:
        raise InputError(sidecar, "[source] file", f"must be a file name, got {name!r}")
    folder = sidecar.parent.resolve()
    target = (folder / name).resolve()
    if not target.is_relative_to(folder) or target == folder:
        raise InputError(sidecar, "[source] file",
                         f"{name!r} is outside the recording folder (the stream file must be "
                         "inside it, after symlinks)")
    return sidecar.parent / name


def _parse_frame(tab: Any, path: Path, tile_size_m: Array
                 ) -> tuple[dict[str, float], tuple[int, int], tuple[int, int]]:
    from stages.common.ceiling import CeilingFrameSpec, tile_fit_problem

    if not isinstance(tab, Mapping):
        raise InputError(path, "[task.frame]", "must be a table")
    spec_fields = {k: v for k, v in tab.items() if k not in _FRAME_EXTRA_KEYS}
    try:
        spec = CeilingFrameSpec.from_dict(spec_fields)
    except (ValueError, TypeError) as exc:
        raise InputError(path, "[task.frame]", str(exc)) from None
    grid = tuple(int(v) for v in tab.get("grid", (1, 1)))
    cell = tuple(int(v) for v in tab.get("cell", (0, 0)))
    if len(grid) != 2 or min(grid) < 1:
        raise InputError(path, "[task.frame] grid", f"must be [n, m] >= 1, got {grid}")
    if len(cell) != 2 or not (0 <= cell[0] < grid[0] and 0 <= cell[1] < grid[1]):
        raise InputError(path, "[task.frame] cell", f"cell {cell} is outside the {grid} grid")
    problem = tile_fit_problem(spec, tuple(tile_size_m))
    if problem:
        raise InputError(path, "[task.frame]", f"the tile does not fit this frame: {problem}")
    return spec.to_dict(), (grid[0], grid[1]), (cell[0], cell[1])
