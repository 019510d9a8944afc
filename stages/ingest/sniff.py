"""``pipeline ingest PATH --init``: guess how to read a pose stream and draft its sidecar.

Pure guessing from the file's bytes and values; the draft is then read back through the
ordinary readers (so a wrong guess fails the same way a hand-written sidecar would):

* format: ``.mcap`` -> mcap; 16 fields with two integer .NET tick columns -> unity_log;
  a header with ``LocX, LocY, LocZ`` and a rotator or quaternion -> unreal_csv; 8
  whitespace-separated fields without header -> tum; else csv;
* delimiter: the one of ``,``, tab, ``;``, whitespace that splits the body into a constant
  field count >= 7; metadata lines: the leading lines with another count (``skip_lines``);
* header: a first row with a non-numeric field (quotes are stripped by the reader);
* time column: a non-decreasing column named like a time (``t``, ``timestamp``, ``*time*``),
  else the first non-decreasing column with fractions, else the first one; time unit: the
  unit that puts the median interval closest to 1/60 s (``s, ms, us, ns, ticks``);
* quaternion: 4 adjacent columns whose rows have unit norm; scalar first or last: a header
  name containing ``w``, else the end column that never goes negative, else scalar last (the
  ROS / TUM / Unity convention; flagged as a guess: a permutation of the components is as
  smooth as the true order, the values cannot tell);
* positions: the 3 columns before the quaternion (after the time); length unit: the unit that
  puts the motion's extent closest to 0.5 m (``m, cm, mm``);
* frame: ``unity`` for a Unity log; else the axis the object is lifted along (it rises more
  than 2 cm above the straight line from its start to its end, over twice as much as along
  any other axis), or y when every y is above 0.5 m and the largest coordinate (a headset);
  ``rh_y_up`` / ``rh_z_up`` accordingly, right-handed assumed; else ``rh_z_up``. Always to
  be checked: O1 / O2 come from the data, so nothing else can refute a wrong frame.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from stages.ingest.frames import LENGTH_UNITS_M, TIME_UNITS_S

_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_DELIMS = {",": ",", "\t": "\\t", ";": ";"}
SNIFF_LINES = 2000


def _fields(line: str, delim: str | None) -> list[str]:
    return line.split() if delim is None else [f.strip() for f in line.split(delim)]


def _numeric(fields: list[str]) -> bool:
    return all(_NUM.match(f.strip().strip('"')) for f in fields)


def pick_stream_file(folder: Path) -> Path:
    """The one stream file of a folder (not a sidecar, not hidden)."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                   and not p.name.startswith("recording."))
    if len(files) != 1:
        raise InputError(folder, None, f"--init needs exactly one stream file in the folder, "
                         f"found {[p.name for p in files]}")
    return files[0]


def sniff_layout(path: Path) -> dict[str, Any]:
    """Delimiter, skip_lines, header and the sample rows of a text stream."""
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = [ln.rstrip("\r\n") for _, ln in zip(range(SNIFF_LINES), f, strict=False)]
    body = [(i, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if len(body) < 3:
        raise InputError(path, None, "too few lines to guess the layout")
    best: tuple[int, str | None, int] | None = None
    tail = body[len(body) // 2:]
    for d in [*_DELIMS, None]:
        counts = [len(_fields(ln, d)) for _, ln in tail]
        n = max(set(counts), key=counts.count)
        if n >= 7 and counts.count(n) >= 0.9 * len(counts) and (best is None or n > best[0]):
            best = (n, d, 0)
    if best is None:
        raise InputError(path, None, "no delimiter (',', tab, ';', whitespace) splits the rows "
                                     "into 7 or more fields")
    n, d, _ = best
    k = 0
    while k < len(body) and len(_fields(body[k][1], d)) != n:
        k += 1
    skip = body[k][0] if k else 0
    first = _fields(body[k][1], d)
    header = not _numeric(first)
    names = [f.strip().strip("\"'") for f in first] if header else []
    rows = [_fields(ln, d) for _, ln in body[k + int(header):]]
    rows = [r for r in rows if len(r) == n and _numeric(r)]
    data = np.array([[float(v.strip('"')) for v in r] for r in rows])
    return {"delimiter": d, "n_fields": n, "skip_lines": skip, "header": header,
            "names": names, "data": data, "quoted": any(f.strip().startswith('"') for f in first)}


def _up_axis(p_m: np.ndarray) -> tuple[str | None, str]:
    """Which source axis is up: the one the object is lifted along (a pick-and-place rises
    above both its start and its end), or a height above 0.5 m everywhere (a headset)."""
    n = len(p_m)
    s = np.linspace(0.0, 1.0, n)[:, None]
    chord = p_m[:1] + s * (p_m[-1:] - p_m[:1])
    bulge = np.max(p_m - chord, axis=0)              # rise above the start-end line
    order = np.argsort(bulge)[::-1]
    if bulge[order[0]] > 0.02 and bulge[order[0]] > 2.0 * max(bulge[order[1]], 1e-9):
        ax = "xyz"[int(order[0])]
        return ax, (f"the object rises {bulge[order[0]]:.3f} m along {ax} above its start-end "
                    f"line, over twice any other axis: {ax} up")
    if np.all(p_m[:, 1] > 0.5) and np.mean(p_m[:, 1]) >= np.max(np.mean(p_m, axis=0)):
        return "y", "y is the height (every y > 0.5 m, the largest): Y up"
    return None, "no axis is clearly up: Z up assumed"


def _closest(value: float, target: float, units: dict[str, float]) -> str:
    return min(units, key=lambda u: abs(np.log(max(value * units[u], 1e-300) / target)))


def guess_source(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    """The ``[source]`` table for a stream file, and a comment per guessed key."""
    if path.suffix.lower() == ".mcap":
        return ({"file": path.name, "format": "mcap"},
                {"format": "from the .mcap extension (the pose channel is found by its schema)"})
    lay = sniff_layout(path)
    a, n, names = lay["data"], lay["n_fields"], lay["names"]
    src: dict[str, Any] = {"file": path.name}
    why: dict[str, str] = {}
    dname = "whitespace" if lay["delimiter"] is None else _DELIMS[lay["delimiter"]]
    ticks = (n == 16 and not lay["header"] and np.all(a[:, :2] > 1e17)
             and np.all(a[:, :2] == np.round(a[:, :2])))
    if ticks:
        src.update(format="unity_log", frame="unity", length_unit="m", time_unit="ticks")
        why["format"] = "16 fields, two integer .NET tick columns: a Unity / Quest pose log"
        return src, why
    unreal = bool(names) and {"LocX", "LocY", "LocZ"} <= set(names) and (
        {"Pitch", "Yaw", "Roll"} <= set(names) or {"QuatX", "QuatY", "QuatZ", "QuatW"}
        <= set(names))
    if unreal:
        src.update(format="unreal_csv", frame="unreal", length_unit="cm", time_unit="s")
        why["format"] = "a header with Unreal's LocX / LocY / LocZ and rotator or quaternion"
        if lay["delimiter"] != ",":
            src["delimiter"] = dname
        if lay["skip_lines"]:
            src["skip_lines"] = lay["skip_lines"]
        return src, why
    # time: a column named like a time, else the first non-decreasing non-integer column
    mono = [j for j in range(n) if np.all(np.diff(a[:, j]) >= 0) and np.ptp(a[:, j]) > 0]
    if not mono:
        raise InputError(path, None, "no column is a non-decreasing time")
    named = [j for j in mono if names and (names[j].lower() in ("t", "timestamp")
                                           or "time" in names[j].lower())]
    frac = [j for j in mono if not np.all(a[:, j] == np.round(a[:, j]))]
    jt = (named or frac or mono)[0]
    qn = [j for j in range(n - 3)
          if np.median(np.abs(np.linalg.norm(a[:, j:j + 4], axis=1) - 1.0)) < 1e-3]
    if not qn:
        raise InputError(path, None, "this file has no orientation: no 4 adjacent columns form "
                                     "a unit quaternion (Euler columns: write the sidecar by "
                                     "hand, see docs/recording_formats.md)")
    jq = qn[0]
    if jq < 3 or jq - 3 < 0:
        raise InputError(path, None, "no 3 position columns before the quaternion columns")
    jp = jq - 3
    qa = a[:, jq:jq + 4]
    if names and any("w" in names[jq + i].lower() for i in (0, 3)):
        scalar_first = "w" in names[jq].lower()
        why_q = f"header name {names[jq if scalar_first else jq + 3]!r}"
    elif np.all(qa[:, 0] >= 0) != np.all(qa[:, 3] >= 0):
        scalar_first = bool(np.all(qa[:, 0] >= 0))
        why_q = "the scalar is the end column that never goes negative"
    else:
        scalar_first = False
        why_q = ("GUESS: scalar last, the ROS / TUM / Unity convention; the values cannot "
                 "tell: CHECK")
    order = "wxyz" if scalar_first else "xyzw"
    tum = (not lay["header"] and lay["delimiter"] is None and n == 8 and jt == 0 and jq == 4
           and order == "xyzw")
    dt = float(np.median(np.diff(a[:, jt])[np.diff(a[:, jt]) > 0]))
    tu = _closest(dt, 1.0 / 60.0, TIME_UNITS_S)
    ext = float(np.max(np.ptp(a[:, jp:jp + 3], axis=0)))
    lu = _closest(ext, 0.5, LENGTH_UNITS_M)
    p_m = a[:, jp:jp + 3] * LENGTH_UNITS_M[lu]
    up, up_why = _up_axis(p_m)
    frame = {"y": "rh_y_up", "z": "rh_z_up"}.get(up, "rh_z_up")
    src["format"] = "tum" if tum else "csv"
    why["format"] = ("8 whitespace fields, no header, t x y z qx qy qz qw: TUM" if tum else
                     f"{n} fields, {'a header' if lay['header'] else 'no header'}")
    src.update(frame=frame, length_unit=lu, time_unit=tu)
    why["frame"] = up_why + ": CHECK (right-handed assumed)"
    why["length_unit"] = f"the motion spans {ext:.4g} {lu}"
    why["time_unit"] = f"median interval {dt:.4g} {tu} ({1.0 / (dt * TIME_UNITS_S[tu]):.1f} Hz)"
    if not tum:
        if lay["delimiter"] != ",":
            src["delimiter"] = dname
            why["delimiter"] = "splits every row into the same number of fields"
        if lay["skip_lines"]:
            src["skip_lines"] = lay["skip_lines"]
            why["skip_lines"] = f"{lay['skip_lines']} metadata line(s) before the table"
        src["header"] = lay["header"]
        why["header"] = ("the first row is not numeric" + (" (quoted names)" if lay["quoted"]
                                                            else "")) if lay["header"] else \
            "the first row is numeric"
        roles = ["x", "y", "z"] + (["qw", "qx", "qy", "qz"] if scalar_first
                                   else ["qx", "qy", "qz", "qw"])
        cols: dict[str, Any] = {"t": names[jt] if names else jt}
        for i, r in enumerate(roles):
            cols[r] = names[jp + i] if names else jp + i
        src["columns"] = cols
        why["columns"] = (f"time = the first non-decreasing column; quaternion = the unit-norm "
                          f"columns, {order} ({why_q})")
    return src, why


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(round(v, 6))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def _pose_lines(T: np.ndarray) -> list[str]:
    from stages.common import se3

    q = se3.quat_wxyz_from_R(T[:3, :3])
    return [f"position_m = {_toml_value([float(x) for x in T[:3, 3]])}",
            f"quat_wxyz = {_toml_value([float(x) for x in q])}"]


def draft_sidecar(folder: Path, params: Any) -> str:
    """The commented ``recording.toml`` draft for a folder holding one stream file.

    Raises:
        InputError: no single stream file, or a layout the guesses cannot read.
    """
    from stages.common.task import BRICK
    from stages.ingest.clean import clean
    from stages.ingest.readers import read_stream
    from stages.ingest.sidecar import _parse_source

    stream_file = pick_stream_file(folder)
    src, why = guess_source(stream_file)
    spec = _parse_source(src, folder / "recording.toml")
    cleaned = clean(read_stream(spec), params)
    T = cleaned.T_world_obj
    out = ["# recording.toml: DRAFT written by `pipeline ingest --init` from the data alone.",
           "# Every guess is commented; CHECK them, set task_kind and the reference, then run",
           "# `pipeline ingest` on this folder. O1 / O2 are the first / last cleaned poses in the",
           "# canonical frame (right-handed, Z up, metres); delete them to keep that default.",
           'task_kind = "brick"                      # CHECK: "brick" | "tile" (a guess)',
           f"object_size_m = {_toml_value(list(BRICK.nominal_size_m))}"
           "  # CHECK: (l, b, h) [m]", "", "[source]"]
    for k, v in src.items():
        if k == "columns":
            continue
        out.append(f"{k} = {_toml_value(v)}" + (f"  # {why[k]}" if k in why else ""))
    if "columns" in src:
        out += ["", f"[source.columns]  # {why['columns']}"]
        out += [f"{r} = {_toml_value(c)}" for r, c in src["columns"].items()]
    out += ["", f"[task.O1]  # the first cleaned pose (t = {cleaned.t_s[0]:.3f} s)",
            *_pose_lines(T[0]), "",
            f"[task.O2]  # the last cleaned pose (t = {cleaned.t_s[-1]:.3f} s)",
            *_pose_lines(T[-1]), "",
            "[task.reference]  # EDIT: the brick it was placed against (here: O2's pose)",
            'kind = "brick"', *_pose_lines(T[-1]), ""]
    return "\n".join(out)
