"""The ingest stage shell: recording folder -> ``outputs/ingest/<rec>.mcap`` + ``.rrd``.

``pipeline ingest PATH [--out FILE]`` calls :func:`check_recording`, the same code path as the
stage, on any recording folder, with the project's ``pipeline.toml`` [stages.ingest];
``pipeline ingest PATH --init`` drafts the folder's sidecar (:func:`init_recording`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import RECORDINGS_DIR
from pipeline.stage import Project, Stage, Unit, UnitIO
from stages.common.scene import DEMO_TIMELINE, SAMPLE_TIMELINE
from stages.ingest.params import Params

#: Rerun timelines (one definition: :mod:`stages.common.scene`).
TIMELINE_TIME = DEMO_TIMELINE
TIMELINE_SAMPLE = SAMPLE_TIMELINE


class IngestReport(dict):
    """The validation report: a dict (JSON-able) that prints as a readable summary."""

    def __str__(self) -> str:
        c = self.get("cleaning", {})
        ch = self.get("checks", {})
        lines = [
            f"recording   {self.get('recording')}  ({self.get('task_kind')}, "
            f"{self.get('source_format')}, frame {self.get('frame_convention')}, "
            f"{self.get('length_unit')})" + ("  [synthetic]" if self.get("synthetic") else ""),
            f"file        {self.get('source_file')}",
            f"samples     {self.get('samples_read')} read -> {self.get('samples_out')} clean, "
            f"{self.get('duration_s'):.2f} s at {self.get('rate_hz'):.1f} Hz",
            "cleaning    " + ", ".join(
                f"{k} {c[k]}" for k in ("truncated_lines_dropped", "duplicate_rows_dropped",
                                        "repeated_poses_dropped", "holds_kept", "sign_flips",
                                        "quaternions_renormalised", "gaps_filled",
                                        "samples_filled") if k in c),
            "checks      " + ", ".join(
                f"{k} {v:.4g}" for k, v in ch.items()),
        ]
        lines += [f"warning     {w}" for w in self.get("warnings", [])]
        if self.get("params"):
            lines.append(f"params      {self['params']}")
        if self.get("written"):
            lines.append(f"written     {self['written']}")
        lines.append("OK")
        return "\n".join(lines)


def check_stream_size(path: Path, params: Params) -> None:
    """Refuse a stream file larger than ``params.max_stream_mb`` (before reading it)."""
    from pipeline.errors import InputError

    if params.max_stream_mb <= 0 or not path.is_file():
        return
    mb = path.stat().st_size / 2**20
    if mb > params.max_stream_mb:
        raise InputError(path, None, f"{mb:.0f} MB is larger than max_stream_mb "
                         f"{params.max_stream_mb:g} ([stages.ingest] in pipeline.toml): ingest "
                         "needs about 300 bytes of memory per sample plus the file while "
                         "parsing; split the recording or raise the limit")


def _run_core(folder: Path, params: Params) -> tuple[Any, Any, IngestReport]:
    from stages.ingest.core import ingest, report
    from stages.ingest.readers import read_stream
    from stages.ingest.sidecar import read_sidecar

    sidecar = read_sidecar(folder, size_ratio_max=params.size_ratio_max)
    check_stream_size(sidecar.source.file, params)
    stream = read_stream(sidecar.source)
    result = ingest(sidecar, stream, params)
    rep = IngestReport(report(result, sidecar))
    return sidecar, result, rep


def _extras(result: Any) -> dict[str, Any]:
    c = result.cleaned
    return {
        "dropped_lines": sorted(int(result.raw.line[i]) for i in c.dropped_index)
        + list(result.raw.dropped_lines),
        "filled_indices": np.flatnonzero(c.filled).tolist(),
        "t0_source_s": result.t0_s,
    }


def _mcap_report(rep: Mapping[str, Any]) -> dict[str, Any]:
    """The report without absolute paths (artifacts must not depend on where the project is)."""
    out = dict(rep)
    out["sidecar"] = Path(str(rep["sidecar"])).name
    out["source_file"] = Path(str(rep["source_file"])).name
    out.pop("written", None)
    return out


def write_outputs(sidecar: Any, result: Any, rep: Mapping[str, Any], params: Params,
                  mcap_path: Path, rrd_path: Path | None, meta: Mapping[str, Any] | None,
                  recording_id: str) -> None:
    """Write the MCAP (and optionally the .rrd) of one ingested recording."""
    from stages.ingest.io import write_ingest_mcap

    write_ingest_mcap(mcap_path, result.demo, result.cleaned.quat_wxyz, _mcap_report(rep),
                      _extras(result), meta, sidecar.frame_grid, params.mcap_pose_stride)
    if rrd_path is not None:
        log_rerun(rrd_path, recording_id, sidecar, result)


def check_recording(path: Path, out: Path | None = None, params: Params | None = None
                    ) -> IngestReport:
    """Check (and with ``out``, convert) one recording folder anywhere on disk.

    The same code path as the ingest stage. Prints nothing; the CLI prints ``str(report)``
    (or the dict as JSON).

    Args:
        path: a recording folder (or its ``recording.toml``).
        out: if given, write the ingest MCAP there (atomically).
        params: ingest parameters (default: the dataclass defaults; the CLI passes the
            project's ``pipeline.toml`` [stages.ingest], see :func:`project_params`).

    Returns:
        The validation report.

    Raises:
        pipeline.errors.InputError: bad recording (one line: file, place, problem); nothing
            is written then.
    """
    params = params or Params()
    sidecar, result, rep = _run_core(Path(path), params)
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        write_outputs(sidecar, result, rep, params, tmp, None,
                      {"stage": "ingest", "tool": "pipeline ingest", "params": params.__dict__},
                      sidecar.name)
        os.replace(tmp, out)
        rep["written"] = str(out)
    return rep


def project_params(root: Path | None) -> tuple[Params, str]:
    """The ingest parameters of a project's ``pipeline.toml`` ``[stages.ingest]``.

    Args:
        root: the project root (None or no ``pipeline.toml``: the built-in defaults).

    Returns:
        ``(params, where)``: ``where`` names the source, for the report.

    Raises:
        pipeline.errors.ConfigError: an invalid ``pipeline.toml``.
    """
    from pipeline.config import CONFIG_NAME, build_params, load

    if root is None or not (Path(root) / CONFIG_NAME).is_file():
        return Params(), "built-in defaults (no pipeline.toml)"
    cfg = load(Path(root))
    section = cfg.get("stages", {}).get("ingest")
    params = build_params(Params, section, f"{Path(root) / CONFIG_NAME}: [stages.ingest]")
    return params, f"{Path(root) / CONFIG_NAME} [stages.ingest]"


def init_recording(path: Path, params: Params | None = None, write: bool = True) -> str:
    """``pipeline ingest PATH --init``: draft ``PATH/recording.toml`` from the stream file.

    Args:
        path: a folder holding one pose stream file (or that file).
        params: ingest parameters (for the cleaning that finds the first / last pose).
        write: write the draft (refused when a sidecar exists); False: only return it.

    Returns:
        The draft's text.

    Raises:
        pipeline.errors.InputError: a sidecar already exists, or the guesses cannot read it.
    """
    from pipeline.errors import InputError
    from stages.ingest.sidecar import find_sidecar
    from stages.ingest.sniff import draft_sidecar

    folder = Path(path).parent if Path(path).is_file() else Path(path)
    if not folder.is_dir():
        raise InputError(folder, None, "not a folder")
    existing = find_sidecar(folder)
    if write and existing is not None:
        raise InputError(existing, None, "already exists; --init does not overwrite a sidecar "
                                         "(move it away to draft a new one)")
    text = draft_sidecar(folder, params or Params())
    if write:
        tmp = folder / ".recording.toml.tmp"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, folder / "recording.toml")
    return text


class IngestStage(Stage):
    """One unit per recording folder under ``recordings/`` (a folder with a sidecar)."""

    name = "ingest"
    params_cls = Params
    upstream = ()

    def units(self, project: Project, params: Params) -> list[Unit]:
        root = project.path(RECORDINGS_DIR)
        units: list[Unit] = []
        if not root.is_dir():
            return units
        from stages.ingest.sidecar import find_sidecar

        for folder in sorted(p for p in root.iterdir() if p.is_dir() and find_sidecar(p)):
            deps = tuple(sorted(
                f"{RECORDINGS_DIR}/{folder.name}/{f.name}" for f in folder.iterdir()
                if f.is_file() and not f.name.startswith(".")))
            rec = folder.name
            units.append(Unit(
                unit_id=rec, deps=deps,
                outs=(f"outputs/ingest/{rec}.mcap", f"outputs/ingest/{rec}.rrd"),
                spec={"recording": rec}, recording_id=rec,
            ))
        return units

    def run(self, unit: Unit, params: Params, io: UnitIO) -> dict[str, Any]:
        rec = unit.spec["recording"]
        folder = io.dep(unit.deps[0]).parent  # every dep lives in the recording folder
        sidecar, result, rep = _run_core(folder, params)
        for w in rep["warnings"]:
            io.log.warning("%s: %s", rec, w)
        write_outputs(sidecar, result, rep, params, io.out(unit.outs[0]), io.out(unit.outs[1]),
                      io.meta, unit.recording_id)
        return {"samples_out": rep["samples_out"], "duration_s": rep["duration_s"],
                "source_format": rep["source_format"],
                "cleaning": {k: v for k, v in rep["cleaning"].items() if isinstance(v, int)}}

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        """Tables for ``pipeline show``: the recording, the cleaning counts, the checks."""
        from stages.ingest.io import read_report

        if path.suffix != ".mcap":
            return None
        rep = read_report(path)
        head = {k: rep.get(k) for k in ("recording", "task_kind", "source_format",
                                         "samples_read", "samples_out", "duration_s",
                                         "rate_hz")}
        tables: dict[str, Any] = {
            "recording": [head],
            "cleaning": [{"step": k, "value": v} for k, v in rep.get("cleaning", {}).items()],
            "checks": [{"check": k, "value": v} for k, v in rep.get("checks", {}).items()],
        }
        if rep.get("warnings"):
            tables["warnings"] = [{"warning": w} for w in rep["warnings"]]
        return tables


def log_rerun(path: Path, recording_id: str, sidecar: Any, result: Any) -> None:
    """Rerun view: raw and cleaned paths, the object box on ``demo_time``, dropped and filled
    samples marked, O1 / O2 / the reference (brick or ceiling frame) as static boxes."""
    import rerun as rr

    from pipeline.artifacts import open_rrd
    from stages.common import se3
    from stages.ingest.io import scene_boxes

    demo, raw, cl = result.demo, result.raw, result.cleaned
    half = (demo.object_size_m / 2.0).tolist()
    from stages.common.scene import demo_blueprint

    bp = demo_blueprint(f"ingest {demo.name}", cl.position_m, TIMELINE_TIME, ["$origin/**"],
                        "/plots", "/log")
    with open_rrd(path, recording_id, blueprint=bp) as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/raw/path", rr.LineStrips3D([raw.position_m], colors=[(150, 150, 150)],
                                                   radii=0.0008), static=True)
        rec.log("world/clean/path", rr.LineStrips3D([cl.position_m], colors=[(40, 120, 255)],
                                                     radii=0.001), static=True)
        if cl.dropped_index.size:
            rec.log("world/raw/dropped", rr.Points3D(raw.position_m[cl.dropped_index],
                                                     colors=[(230, 40, 40)], radii=0.002),
                    static=True)
        if np.any(cl.filled):
            rec.log("world/clean/filled", rr.Points3D(cl.position_m[cl.filled],
                                                      colors=[(255, 160, 0)], radii=0.0025),
                    static=True)
        for b in scene_boxes(demo, sidecar.frame_grid):
            T = np.asarray(b["T"])
            q = se3.quat_xyzw_from_R(T[:3, :3])
            rgba = tuple(int(round(255 * c)) for c in b["rgba"])
            rec.log(f"world/scene/{b['id']}", rr.Boxes3D(
                centers=[T[:3, 3]], half_sizes=[[s / 2.0 for s in b["size_m"]]],
                quaternions=[rr.Quaternion(xyzw=q)], colors=[rgba]), static=True)
        rec.log("world/object/box", rr.Boxes3D(half_sizes=[half], colors=[(230, 140, 60)],
                                               fill_mode="solid"), static=True)
        q_xyzw = np.roll(cl.quat_wxyz, -1, axis=1)
        idx = [rr.TimeColumn(TIMELINE_TIME, duration=demo.t_s),
               rr.TimeColumn(TIMELINE_SAMPLE, sequence=np.arange(len(demo.t_s)))]
        rec.send_columns("world/object", indexes=idx, columns=rr.Transform3D.columns(
            translation=cl.position_m, quaternion=q_xyzw))
        speed = np.zeros(len(demo.t_s))
        if len(demo.t_s) > 1:
            speed[1:] = np.linalg.norm(np.diff(cl.position_m, axis=0), axis=1) / np.diff(demo.t_s)
        rec.send_columns("plots/speed_m_s", indexes=idx,
                         columns=rr.Scalars.columns(scalars=speed))
        rec.send_columns("plots/filled", indexes=idx,
                         columns=rr.Scalars.columns(scalars=cl.filled.astype(float)))
        counts = ", ".join(f"{k}={v}" for k, v in demo.cleaning.items()
                           if isinstance(v, (int, float, str, bool)))
        n = len(demo.t_s)
        rec.set_time(TIMELINE_TIME, duration=float(demo.t_s[0]) if n else 0.0)
        rec.log("log", rr.TextLog(
            f"ingest {demo.name}: {n} samples over "
            f"{float(demo.t_s[-1] - demo.t_s[0]) if n else 0.0:.2f} s, "
            f"{int(cl.dropped_index.size)} dropped, {int(np.sum(cl.filled))} filled"
            + (f"; {counts}" if counts else "")))
