"""A streamed take -> a recording folder, checked by the ingest and segment stages' own code.

A take is the object's pose for every XR frame: rows ``(t_ms, x, y, z, qx, qy, qz, qw,
penetration_m)`` in the robot's world frame, ``t_ms`` the frame's predicted display time
[ms] and ``penetration_m`` the object's deepest overlap with the reference brick or the
ceiling frame that frame (0 when clear). It is written as the documented generic ``csv``
format (``docs/recording_formats.md``; the extra column is ignored by the reader) with a
``recording.toml`` whose ``[task]`` comes from the scene. The folder is assembled and checked
in a hidden staging folder and only renamed into ``recordings/`` when the ingest and segment
checks pass, so a refused take never breaks ``pipeline run all``; refused takes are kept in
``recordings/.refused/`` for inspection (also where the staging folder lives).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common.task import task_kind

Array = NDArray[np.float64]

STREAM_FILE = "object_pose.csv"
SIDECAR_FILE = "recording.toml"
REFUSED_DIR = ".refused"
COLUMNS = ("t_ms", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "penetration_m")
#: An overlap deeper than this is reported as a penetration [m] (touching is not one).
PENETRATION_TOL_M = 0.001
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def as_frames(rows: Sequence[Sequence[float]], where: str = "take") -> Array:
    """The take as an (N, 9) array, checked: finite, 9 columns, times strictly increasing.

    Raises:
        InputError: a malformed row (names its index).
    """
    try:
        a = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise InputError(where, None, "frames must be rows of 9 numbers") from None
    if a.ndim != 2 or a.shape[1] != len(COLUMNS):
        raise InputError(where, None, f"frames must be rows of {len(COLUMNS)} numbers "
                                      f"{COLUMNS}, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if bad.size:
        raise InputError(where, f"frame {int(bad[0])}", "non-finite value")
    back = np.flatnonzero(np.diff(a[:, 0]) <= 0)
    if back.size:
        raise InputError(where, f"frame {int(back[0]) + 1}",
                         "predicted display time does not increase")
    return a


def penetration_summary(frames: Array, tol_m: float = PENETRATION_TOL_M) -> dict[str, Any]:
    """Deepest overlap, frames in penetration, and when (seconds from the first frame).

    Example:
        >>> f = np.zeros((3, 9)); f[:, 0] = [0, 10, 20]; f[1, 8] = 0.004
        >>> penetration_summary(f)["frames"], penetration_summary(f)["max_m"]
        (1, 0.004)
    """
    pen = frames[:, 8] if len(frames) else np.zeros(0)
    hit = np.flatnonzero(pen > tol_m)
    out: dict[str, Any] = {"max_m": float(pen.max()) if pen.size else 0.0,
                           "frames": int(hit.size), "tol_m": tol_m}
    if hit.size:
        t0 = frames[0, 0]
        out["first_s"] = round(float(frames[hit[0], 0] - t0) / 1e3, 4)
        out["last_s"] = round(float(frames[hit[-1], 0] - t0) / 1e3, 4)
    return out


def stream_csv(frames: Array) -> str:
    """The take as the generic ``csv`` format (header row, ``t_ms`` and metres)."""
    lines = ["# pipeline record: object pose per XR frame, robot world frame (Z up, m); "
             "t_ms = predicted display time",
             ",".join(COLUMNS)]
    for r in frames:
        lines.append(f"{r[0]:.4f},{r[1]:.6f},{r[2]:.6f},{r[3]:.6f},{r[4]:.9f},{r[5]:.9f},"
                     f"{r[6]:.9f},{r[7]:.9f},{r[8]:.6f}")
    return "\n".join(lines) + "\n"


def _vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.9g}" for x in v) + "]"


def _pose_toml(table: str, pose: Mapping[str, Any], extra: str = "") -> str:
    return (f"[{table}]\n{extra}position_m = {_vec(pose['position_m'])}\n"
            f"quat_wxyz = {_vec(pose['quat_wxyz'])}\n")


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def sidecar_toml(scene: Mapping[str, Any], name: str, device: str, rate_hz: float,
                 frames: Array, created_utc: str) -> str:
    """The ``recording.toml`` of a take (ingest's keys; the recorder's facts in
    ``[generator]``, which the ingest stage treats as documentation)."""
    pen = penetration_summary(frames)
    kind = scene["kind"]
    dur = (frames[-1, 0] - frames[0, 0]) / 1e3 if len(frames) > 1 else 0.0
    desc = (f"{kind} demonstration recorded in VR for activity {scene['activity']} "
            f"(layout {scene['layout']}) on {device}")
    parts = [
        "# Recorded in VR with `pipeline record` (WebXR); a real take, not synthetic.",
        "format_version = 1",
        f"name = {_toml_str(name)}",
        f"description = {_toml_str(desc)}",
        "synthetic = false",
        f"task_kind = {_toml_str(kind)}",
        f"object_size_m = {_vec(scene['object_size_m'])}",
        "",
        "[source]",
        f"file = {_toml_str(STREAM_FILE)}",
        'format = "csv"',
        'frame = "rh_z_up"',
        'length_unit = "m"',
        'time_unit = "ms"',
        "",
        "[source.columns]",
        't = "t_ms"', 'x = "x_m"', 'y = "y_m"', 'z = "z_m"',
        'qx = "qx"', 'qy = "qy"', 'qz = "qz"', 'qw = "qw"',
        "",
        "# Task instance, canonical world frame (right-handed, Z up, metres), from the scene.",
        _pose_toml("task.O1", scene["O1"]),
        _pose_toml("task.O2", scene["O2"]),
        _pose_toml("task.reference", scene["reference"],
                   f"kind = {_toml_str(scene['reference']['kind'])}\n"),
    ]
    if task_kind(kind).in_frame:
        fr = scene["frame"]
        parts.append("[task.frame]\n" + "".join(
            f"{k} = {_vec(v) if isinstance(v, list) else f'{float(v):.9g}'}\n"
            for k, v in fr.items() if k not in ("grid", "cell"))
            + f"grid = [{int(fr['grid'][0])}, {int(fr['grid'][1])}]\n"
            + f"cell = [{int(fr['cell'][0])}, {int(fr['cell'][1])}]\n")
    parts += [
        "# How it was made (documentation only).",
        "[generator]",
        'tool = "pipeline record"',
        f"device = {_toml_str(device)}",
        f"rate_hz = {float(rate_hz):.6g}",
        f"activity = {_toml_str(str(scene['activity']))}",
        f"layout = {_toml_str(str(scene['layout']))}",
        f"created_utc = {_toml_str(created_utc)}",
        f"duration_s = {dur:.4f}",
        f"samples = {len(frames)}",
        f"penetration_max_m = {pen['max_m']:.6f}",
        f"penetration_frames = {pen['frames']}",
        "",
    ]
    return "\n".join(parts)


def pick_name(recordings: Path, name: str | None, kind: str, now: time.struct_time) -> str:
    """A free folder name: ``name`` (must be new) or ``vr_<kind>_<UTC stamp>[_n]``.

    Raises:
        InputError: an invalid name or one that exists already.
    """
    if name is not None:
        if not _NAME_RE.match(name):
            raise InputError(recordings, name, "a recording name is letters, digits, '_', '-', "
                                               "'.', at most 64, not starting with '.'")
        if (recordings / name).exists():
            raise InputError(recordings, name, "a recording of this name exists already")
        return name
    base = f"vr_{kind}_{time.strftime('%Y%m%d-%H%M%S', now)}"
    cand, n = base, 2
    while (recordings / cand).exists():
        cand, n = f"{base}_{n}", n + 1
    return cand


def check_folder(folder: Path, cfg: Mapping[str, Any]) -> tuple[Any, Any, Any]:
    """Ingest and segment one folder with the project's parameters (the stages' code paths).

    Returns:
        (ingest report, demonstration, segmentation).

    Raises:
        InputError: the ingest or segment stage refuses the recording.
    """
    from pipeline.config import build_params
    from stages.ingest.params import Params as IngestParams
    from stages.ingest.stage import check_recording
    from stages.segment.params import Params as SegmentParams
    from stages.segment.stage import segment_file

    st = cfg.get("stages", {})
    ip = build_params(IngestParams, st.get("ingest"), "[stages.ingest]")
    sp = build_params(SegmentParams, st.get("segment"), "[stages.segment]")
    with tempfile.TemporaryDirectory(prefix="record-check-") as tmp:
        mcap = Path(tmp) / "ingest.mcap"
        rep = check_recording(folder, out=mcap, params=ip)
        demo, seg = segment_file(mcap, sp)
    return rep, demo, seg


def result_view(rep: Mapping[str, Any], demo: Any, seg: Any, max_points: int = 400
                ) -> dict[str, Any]:
    """What the page draws: the path per segment (subsampled), guiding poses, the report."""
    P = demo.T_world_obj[:, :3, 3]
    segs = []
    for s in seg.segments:
        idx = np.arange(s.start_index, s.end_index + 1)
        step = max(1, int(np.ceil(len(P) / max_points)))
        keep = np.unique(np.concatenate([idx[::step], idx[-1:]]))
        segs.append({"index": s.index, "kind": s.kind, "t0_s": round(s.start_time_s, 4),
                     "t1_s": round(s.end_time_s, 4),
                     "points_m": np.round(P[keep], 5).tolist()})
    guiding = []
    for g in seg.groups:
        T_world_O = seg.T_world_objects[g.object_id]
        for T_rel in g.T_obj_G:
            T = T_world_O @ T_rel
            guiding.append({"object": g.object_id, "T_world_G": np.round(T, 6).tolist()})
    return {"ok": True, "segments": segs, "guiding": guiding,
            "samples": int(rep["samples_out"]), "duration_s": float(rep["duration_s"]),
            "rate_hz": float(rep["rate_hz"]), "warnings": list(rep.get("warnings", []))}


def save_take(recordings: Path, scene: Mapping[str, Any], frames: Array, cfg: Mapping[str, Any],
              device: str, rate_hz: float, name: str | None = None) -> dict[str, Any]:
    """Write, check and (when it passes) publish one take as ``recordings/<name>/``.

    Returns:
        The page's result: ``ok``, ``name``, ``folder``, ``penetration`` and either the
        segments / guiding poses (:func:`result_view`) or ``error`` (the one-line reason).
    """
    recordings.mkdir(parents=True, exist_ok=True)
    now = time.gmtime()
    name = pick_name(recordings, name, str(scene["kind"]), now)
    # staged one level down (the ingest stage only looks at direct sub-folders), same file
    # system (the publishing rename is atomic)
    (recordings / REFUSED_DIR).mkdir(exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".staging-{name}.", dir=recordings / REFUSED_DIR))
    try:
        (stage / STREAM_FILE).write_text(stream_csv(frames))
        (stage / SIDECAR_FILE).write_text(sidecar_toml(
            scene, name, device, rate_hz, frames, time.strftime("%Y-%m-%dT%H:%M:%SZ", now)))
        pen = penetration_summary(frames)
        try:
            rep, demo, seg = check_folder(stage, cfg)
        except InputError as exc:
            refused = recordings / REFUSED_DIR / name
            if refused.exists():
                shutil.rmtree(refused)
            os.replace(stage, refused)
            return {"ok": False, "name": name, "folder": str(refused), "penetration": pen,
                    "error": str(exc).replace(str(stage), str(refused))}
        os.replace(stage, recordings / name)
        out = result_view(rep, demo, seg)
        return out | {"name": name, "folder": str(recordings / name), "penetration": pen}
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


def warm_up(scene: Mapping[str, Any], cfg: Mapping[str, Any]) -> None:
    """Check a 1 s straight take O1 -> O2 in a temporary folder and throw it away: imports the
    ingest and segment code and loads numba's kernels, so the first real save is quick."""
    from stages.common import se3

    T1 = se3.make_T(se3.R_from_quat_wxyz(np.asarray(scene["O1"]["quat_wxyz"], dtype=float)),
                    np.asarray(scene["O1"]["position_m"], dtype=float))
    T2 = se3.make_T(se3.R_from_quat_wxyz(np.asarray(scene["O2"]["quat_wxyz"], dtype=float)),
                    np.asarray(scene["O2"]["position_m"], dtype=float))
    T = se3.sclerp(T1, T2, np.linspace(0.0, 1.0, 72))
    rows = np.zeros((len(T), len(COLUMNS)))
    rows[:, 0] = np.arange(len(T)) * 1000.0 / 72.0
    rows[:, 1:4] = T[:, :3, 3]
    q = np.array([se3.quat_wxyz_from_R(R) for R in T[:, :3, :3]])
    rows[:, 4:7], rows[:, 7] = q[:, 1:], q[:, 0]
    with tempfile.TemporaryDirectory(prefix="record-warm-") as tmp:
        try:
            save_take(Path(tmp), scene, rows, cfg, "warm-up", 72.0, name="warm")
        except Exception:  # noqa: BLE001 - a warm-up failure only costs time later
            pass
