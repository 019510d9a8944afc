"""Odd files that real tools write, brought in as a new user would (issue 15; issue 16 items 2
and 9): whitespace tables with headers, metadata lines, quoted names, Euler columns,
normalised time, timing artefacts, sidecars without O1 / O2, ``pipeline ingest --init``, the
project's ``pipeline.toml``, YAML sidecars through segment, stream files outside the folder.

Refusals of the same families live in tests/data/broken (tests/test_ingest_broken.py).
"""

from __future__ import annotations

import os
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.errors import InputError
from pipeline.stage import Project
from stages.common import se3
from stages.ingest.params import Params
from stages.ingest.sniff import guess_source
from stages.ingest.stage import _run_core, check_recording, init_recording

ROOT = Path(__file__).resolve().parents[1]
#: ``../shared/data/real`` beside the repo; PIPELINE_REAL_DATA overrides (e.g. from a worktree).
REAL = Path(os.environ.get("PIPELINE_REAL_DATA", ROOT.parent / "shared" / "data" / "real"))

O1 = np.array([0.40, -0.30, 0.0254])
O2 = np.array([0.50, 0.10, 0.0254])


def motion(n: int = 120, rate_hz: float = 90.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t [s], positions [m] (a smooth move O1 -> O2 over an arc), quaternions wxyz (a yaw)."""
    t = np.arange(n) / rate_hz
    s = t / t[-1]
    s = s * s * (3 - 2 * s)
    p = O1 + (O2 - O1) * s[:, None]
    p[:, 2] += 0.15 * np.sin(np.pi * s)
    yaw = 0.6 * s
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    return t, p, q


def write_folder(folder: Path, stream_name: str, stream: str, source: str,
                 task: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / stream_name).write_text(stream)
    t, p, q = motion()
    poses = ""
    if task:
        for key, k in (("O1", 0), ("O2", -1)):
            poses += (f"[task.{key}]\nposition_m = {p[k].tolist()}\n"
                      f"quat_wxyz = {q[k].tolist()}\n\n")
    (folder / "recording.toml").write_text(
        'task_kind = "brick"\nobject_size_m = [0.1016, 0.0508, 0.0508]\n\n[source]\n'
        f'file = "{stream_name}"\n{source}\n{poses}'
        '[task.reference]\nkind = "brick"\nposition_m = [0.388, 0.1, 0.0254]\n')
    return folder


def y_up_rows(order: str = "wxyz") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The motion in a right-handed Y-up mocap world, in millimetres."""
    t, p, q = motion()
    C = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])      # canonical -> rh_y_up
    ps = p @ C.T * 1000.0
    qs = np.c_[q[:, :1], q[:, 1:] @ C.T]
    return t, ps, qs


def aligned_table(header: list[str], data: np.ndarray, quote: bool = False) -> str:
    names = [f'"{h}"' if quote else h for h in header]
    lines = ["".join(f"{h:>14s}" for h in names)]
    lines += ["".join(f"{v:14.6f}" for v in row) for row in data]
    return "\n".join(lines) + "\n"


def assert_is_the_motion(folder: Path, atol: float = 2e-6) -> None:
    _, res, _ = _run_core(folder, Params())
    t, p, q = motion()
    np.testing.assert_allclose(res.demo.t_s, t - t[0], atol=1e-6)
    np.testing.assert_allclose(res.demo.T_world_obj[:, :3, 3], p, atol=atol)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", res.cleaned.quat_wxyz, q)), 1.0,
                               atol=1e-6)


# --------------------------------------------------------------- readers (item 3)
@pytest.mark.parametrize("delimiter", ["whitespace", r"\s+", " "])
def test_whitespace_table_with_header_and_aligned_columns(tmp_path: Path, delimiter: str
                                                          ) -> None:
    t, ps, qs = y_up_rows()
    text = aligned_table(["time", "X", "Y", "Z", "QW", "QX", "QY", "QZ"], np.c_[t, ps, qs])
    folder = write_folder(tmp_path / "ws", "take.dat", text, (
        f'format = "csv"\ndelimiter = \'{delimiter}\'\nframe = "rh_y_up"\n'
        'length_unit = "mm"\n[source.columns]\nt = "time"\nx = "X"\ny = "Y"\nz = "Z"\n'
        'qw = "QW"\nqx = "QX"\nqy = "QY"\nqz = "QZ"\n'))
    assert_is_the_motion(folder)


def test_metadata_lines_and_quoted_header_names(tmp_path: Path) -> None:
    t, ps, qs = y_up_rows()
    meta = "TRAJECTORY EXPORT\nDate\t2024-01-31\nRate\t90 Hz\n"
    text = meta + aligned_table(["t", "x", "y", "z", "qw", "qx", "qy", "qz"],
                                np.c_[t, ps, qs], quote=True)
    folder = write_folder(tmp_path / "meta", "take.txt", text, (
        'format = "csv"\ndelimiter = "whitespace"\nskip_lines = 3\nframe = "rh_y_up"\n'
        'length_unit = "mm"\n'))
    assert_is_the_motion(folder)
    # without skip_lines the metadata is a wrong-field-count error naming the line
    (folder / "recording.toml").write_text(
        (folder / "recording.toml").read_text().replace("skip_lines = 3\n", ""))
    with pytest.raises(InputError, match="line 3: expected 2 fields, got 3"):
        check_recording(folder)


@pytest.mark.parametrize("order", ["xyz", "zyx"])
def test_euler_columns_with_stated_order_and_unit(tmp_path: Path, order: str) -> None:
    from scipy.spatial.transform import Rotation

    t, p, q = motion()
    R = Rotation.from_quat(np.c_[q[:, 1:], q[:, :1]])
    ang = R.as_euler(order, degrees=True)                      # angles in `order`
    by_axis = {ax: ang[:, i] for i, ax in enumerate(order)}
    data = np.c_[t, p, by_axis["x"], by_axis["y"], by_axis["z"]]
    text = "t,x,y,z,roll_deg,pitch_deg,yaw_deg\n" + "\n".join(
        ",".join(f"{v:.9f}" for v in r) for r in data) + "\n"
    folder = write_folder(tmp_path / order, "poses.csv", text, (
        f'format = "csv"\neuler_order = "{order}"\nangle_unit = "deg"\n[source.columns]\n'
        'roll = "roll_deg"\npitch = "pitch_deg"\nyaw = "yaw_deg"\n'))
    assert_is_the_motion(folder)


def test_normalised_time_with_a_duration(tmp_path: Path) -> None:
    t, p, q = motion()
    data = np.c_[t / t[-1], p, q[:, 1:], q[:, :1]]
    text = "t,x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(f"{v:.9f}" for v in r)
                                               for r in data) + "\n"
    folder = write_folder(tmp_path / "norm", "poses.csv", text,
                          f'format = "csv"\nduration_s = {float(t[-1])!r}\n')
    assert_is_the_motion(folder)


# --------------------------------------------------------------- speed (item 4)
def test_burst_after_a_stall_and_close_rows_are_warned_not_refused(tmp_path: Path) -> None:
    t, p, q = motion(n=240, rate_hz=300.0)
    t = t.copy()
    t[100:130] = t[100] + 0.187 + np.arange(30) * 0.0003     # a 187 ms stall, then a burst
    t[130:] = t[129] + 1 / 300.0 + (t[130:] - t[130])
    t[200] = t[199] + 93e-6                                   # two rows 93 us apart
    t[201:] = t[200] + 1 / 300.0 + (t[201:] - t[201])
    data = np.c_[t, p, q[:, 1:], q[:, :1]]
    text = "t,x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(f"{v:.9f}" for v in r)
                                               for r in data) + "\n"
    folder = write_folder(tmp_path / "burst", "poses.csv", text, 'format = "csv"\n',
                          task=False)
    rep = check_recording(folder, params=Params(max_gap_s=0.5))
    assert any("timing artefact" in w for w in rep["warnings"]), rep["warnings"]
    assert rep["checks"]["max_speed_m_s"] < 5.0


# --------------------------------------------------------------- O1 / O2 optional (item 2)
def test_task_poses_default_to_the_first_and_last_pose(tmp_path: Path) -> None:
    t, p, q = motion()
    data = np.c_[t, p, q[:, 1:], q[:, :1]]
    text = "t,x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(f"{v:.9f}" for v in r)
                                               for r in data) + "\n"
    folder = write_folder(tmp_path / "no_task", "poses.csv", text, 'format = "csv"\n',
                          task=False)
    _, res, rep = _run_core(folder, Params())
    np.testing.assert_allclose(res.demo.T_world_O1, res.demo.T_world_obj[0], atol=1e-12)
    np.testing.assert_allclose(res.demo.T_world_O2, res.demo.T_world_obj[-1], atol=1e-12)
    assert "O1_position_error_m" not in rep["checks"]
    assert any("[task.O1] not given" in w for w in rep["warnings"])
    # given, they are still checked
    bad = write_folder(tmp_path / "bad_O2", "poses.csv", text, 'format = "csv"\n')
    (bad / "recording.toml").write_text((bad / "recording.toml").read_text().replace(
        f"position_m = {p[-1].tolist()}", "position_m = [0.9, 0.1, 0.0254]"))
    with pytest.raises(InputError, match=r"\[task.O2\]: contradicts the data"):
        check_recording(bad)


# --------------------------------------------------------------- --init (item 2)
def _cli(*args: str) -> object:
    return CliRunner().invoke(cli, list(args))


def test_init_drafts_a_sidecar_that_ingests(tmp_path: Path) -> None:
    t, ps, qs = y_up_rows()
    # Y up, millimetres, scalar-first quaternion named with w, whitespace, metadata, quotes
    meta = "Exported by SomeMocap 3.1\nSubject: hand\n"
    text = meta + aligned_table(["Time", "PosX", "PosY", "PosZ", "RotW", "RotX", "RotY",
                                 "RotZ"], np.c_[t, ps + [0, 900.0, 0], qs], quote=True)
    folder = tmp_path / "draft"
    folder.mkdir()
    (folder / "take.dat").write_text(text)
    r = _cli("ingest", str(folder), "--init")
    assert r.exit_code == 0, r.output
    doc = tomllib.loads((folder / "recording.toml").read_text())
    src = doc["source"]
    assert (src["format"], src["delimiter"], src["skip_lines"], src["header"]) == (
        "csv", "whitespace", 2, True)
    assert (src["length_unit"], src["time_unit"], src["frame"]) == ("mm", "s", "rh_y_up")
    assert src["columns"]["qw"] == "RotW" and src["columns"]["t"] == "Time"
    assert "# " in (folder / "recording.toml").read_text().split("[source]")[1]  # commented
    ok = _cli("ingest", str(folder))
    assert ok.exit_code == 0 and ok.output.strip().endswith("OK"), ok.output
    # the drafted O1 / O2 are the data's first / last pose in the canonical frame
    _, p, _ = motion()
    np.testing.assert_allclose(doc["task"]["O1"]["position_m"], p[0] + [0, 0, 0.9], atol=1e-5)
    again = _cli("ingest", str(folder), "--init")
    assert again.exit_code == 2 and "already exists" in again.output


def test_init_finds_the_quaternion_and_time_unit_of_a_headerless_file(tmp_path: Path) -> None:
    t, p, q = motion()
    data = np.c_[t * 1000.0, p * 100.0, q[:, 1:], q[:, :1]]       # ms, cm, scalar last
    f = tmp_path / "x.csv"
    f.write_text("\n".join(",".join(f"{v:.7f}" for v in r) for r in data) + "\n")
    src, why = guess_source(f)
    assert (src["time_unit"], src["length_unit"], src["header"]) == ("ms", "cm", False)
    assert [src["columns"][r] for r in ("qx", "qy", "qz", "qw")] == [4, 5, 6, 7]
    assert "GUESS" in why["columns"]                 # the order cannot be read off the data


@pytest.mark.parametrize("name", ["brick_demo_1", "brick_demo_2", "brick_demo_3",
                                  "brick_demo_4", "tile_demo_3", "tile_demo_4"])
def test_init_guesses_the_bundled_recordings_conventions(name: str) -> None:
    """Six formats and conventions (Unity log, Unreal rotator / quaternion CSV, a Y-up mm / ms
    wxyz CSV, TUM, a headerless CSV): --init guesses what their sidecars say."""
    from stages.ingest.sidecar import FORMAT_DEFAULTS

    folder = ROOT / "recordings" / name
    sc = tomllib.loads((folder / "recording.toml").read_text())["source"]
    guess, _ = guess_source(folder / sc["file"])
    keys = ("format", "frame", "length_unit", "time_unit")
    d = FORMAT_DEFAULTS[sc["format"]]
    assert {k: guess.get(k) for k in keys} == {k: sc.get(k, d.get(k)) for k in keys}


def test_init_refuses_a_file_without_orientation(tmp_path: Path) -> None:
    t, p, _ = motion()
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "markers.csv").write_text(
        "\n".join(",".join(f"{v:.6f}" for v in np.r_[r, r + 0.1]) for r in np.c_[t, p]) + "\n")
    with pytest.raises(InputError, match="this file has no orientation"):
        init_recording(tmp_path / "m")
    assert not (tmp_path / "m" / "recording.toml").exists()


# --------------------------------------------------------------- pipeline.toml, YAML (item 5)
def test_cli_ingest_uses_the_projects_pipeline_toml(tmp_path: Path) -> None:
    rec = ROOT / "recordings" / "brick_demo_4"
    project = tmp_path / "proj"
    project.mkdir()
    (project / "pipeline.toml").write_text("[stages.ingest]\nmax_speed_m_s = 0.05\n")
    r = _cli("--root", str(project), "ingest", str(rec))
    assert r.exit_code == 2 and "max_speed_m_s 0.05" in r.output, r.output
    ok = _cli("--root", str(ROOT), "ingest", str(rec))
    assert ok.exit_code == 0 and "pipeline.toml [stages.ingest]" in ok.output, ok.output


def test_yaml_recording_reaches_the_segment_stage(tmp_path: Path) -> None:
    yaml = pytest.importorskip("yaml")
    from stages.segment.params import Params as SegmentParams
    from stages.segment.stage import SegmentStage

    folder = tmp_path / "recordings" / "b4"
    shutil.copytree(ROOT / "recordings" / "brick_demo_4", folder)
    doc = tomllib.loads((folder / "recording.toml").read_text())
    (folder / "recording.toml").unlink()
    (folder / "recording.yaml").write_text(yaml.safe_dump(doc))
    project = Project(root=tmp_path, config={}, suite="default", activities=())
    units = SegmentStage().units(project, SegmentParams())
    assert [u.unit_id for u in units] == ["b4"]


# --------------------------------------------------------------- issue 16 items 2 and 9
def test_a_symlink_out_of_the_folder_is_refused_without_its_content(tmp_path: Path) -> None:
    secret = tmp_path / "secret.csv"
    secret.write_text("TOP-SECRET-LINE,1,2\n")
    folder = write_folder(tmp_path / "rec", "poses.csv", "t,x\n", 'format = "csv"\n')
    (folder / "poses.csv").unlink()
    (folder / "poses.csv").symlink_to(secret)
    r = _cli("ingest", str(folder))
    assert r.exit_code == 2
    assert "outside the recording folder" in r.output and "TOP-SECRET" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_a_stream_larger_than_max_stream_mb_is_refused(tmp_path: Path) -> None:
    rec = ROOT / "recordings" / "brick_demo_3"
    with pytest.raises(InputError, match="larger than max_stream_mb"):
        check_recording(rec, params=Params(max_stream_mb=0.01))


# --------------------------------------------------------------- the real recordings
REAL_CASES = {
    "kul": ("kuleuven_pouring_segmentation_icra2024/pouring_motions/"
            "Trial2_coffee_kettle_ref_top.csv",
            {"format": "csv", "header": False, "frame": "rh_y_up", "length_unit": "m",
             "time_unit": "s"}),
    "quest": ("quest_headset_vs_optitrack_ismar2024/quest_pro/center_eye_data/traj1.txt",
              {"format": "unity_log"}),
    "tum": ("quest_headset_vs_optitrack_ismar2024/linked_tum/traj1_tool1_gt.txt",
            {"format": "tum", "length_unit": "m", "time_unit": "s"}),
}


@pytest.mark.skipif(not REAL.is_dir(), reason=f"LOUD SKIP: real recordings absent ({REAL})")
@pytest.mark.parametrize("name", sorted(REAL_CASES))
def test_init_on_the_real_recordings(tmp_path: Path, name: str) -> None:
    rel, expected = REAL_CASES[name]
    folder = tmp_path / name
    folder.mkdir()
    shutil.copy(REAL / rel, folder / Path(rel).name)        # a temporary copy, never the repo
    init_recording(folder)
    src = tomllib.loads((folder / "recording.toml").read_text())["source"]
    assert {k: src[k] for k in expected} == expected
    if name == "kul":                         # SOURCE.txt: t, x, y, z, qx, qy, qz, qw
        assert [src["columns"][r] for r in ("qx", "qy", "qz", "qw")] == [4, 5, 6, 7]
    rep = check_recording(folder)
    assert rep["checks"]["O1_position_error_m"] < 1e-5
    R = se3.R_from_quat_wxyz(np.asarray(
        tomllib.loads((folder / "recording.toml").read_text())["task"]["O1"]["quat_wxyz"]))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5)
