"""Every reader on good files: known poses come back in the canonical frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError
from stages.common import se3
from stages.ingest.model import poses_from_pq
from stages.ingest.readers import read_stream
from stages.ingest.readers.ros2_cdr import (
    POSE_STAMPED_NAME,
    POSE_STAMPED_SCHEMA,
    encode_pose_stamped,
)
from stages.ingest.sidecar import SourceSpec

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
QUEST = REAL / "quest_headset_vs_optitrack_ismar2024"
KUL = REAL / "kuleuven_pouring_segmentation_icra2024"


def spec(file: Path, fmt: str, **kw: object) -> SourceSpec:
    from stages.ingest.sidecar import FORMAT_DEFAULTS

    d = dict(FORMAT_DEFAULTS[fmt])
    d.update({k: v for k, v in kw.items() if k in ("frame", "length_unit", "time_unit")})
    rest = {k: v for k, v in kw.items() if k not in ("frame", "length_unit", "time_unit")}
    return SourceSpec(file=file, format=fmt, frame=d["frame"], length_unit=d["length_unit"],
                      time_unit=d["time_unit"], **rest)  # type: ignore[arg-type]


def T_of(stream, k: int = 0) -> np.ndarray:
    return poses_from_pq(stream.position_m, stream.quat_wxyz)[k]


def test_csv_custom_columns_units_and_wxyz(tmp_path: Path) -> None:
    f = tmp_path / "p.csv"
    q = se3.quat_wxyz_from_R(se3.rot_z(0.3)[:3, :3])
    f.write_text("time_ms,X,Y,Z,W,QX,QY,QZ\n"
                 f"0,100,200,300,{q[0]},{q[1]},{q[2]},{q[3]}\n"
                 f"11.5,110,200,300,{q[0]},{q[1]},{q[2]},{q[3]}\n")
    s = read_stream(spec(f, "csv", length_unit="mm", time_unit="ms", columns={
        "t": "time_ms", "x": "X", "y": "Y", "z": "Z", "qw": "W", "qx": "QX", "qy": "QY",
        "qz": "QZ"}))
    assert s.t_s.tolist() == [0.0, 0.0115]
    np.testing.assert_allclose(s.position_m[1], [0.11, 0.2, 0.3])
    np.testing.assert_allclose(T_of(s)[:3, :3], se3.rot_z(0.3)[:3, :3], atol=1e-12)
    assert s.line.tolist() == [2, 3]


def test_csv_headerless_wxyz_and_comments(tmp_path: Path) -> None:
    f = tmp_path / "p.csv"
    f.write_text("# a comment\n\n0.0,1,2,3,1,0,0,0\n0.5,1,2,4,0,1,0,0\n")
    s = read_stream(spec(f, "csv", header=False, quaternion_order="wxyz"))
    assert s.line.tolist() == [3, 4]
    np.testing.assert_allclose(T_of(s, 1)[:3, :3], se3.rot_x(np.pi)[:3, :3], atol=1e-12)


def test_unity_log_left_handed_y_up(tmp_path: Path) -> None:
    """Unity: +90 deg about its up axis (Y) turns forward (Z) toward right (X): clockwise seen
    from above, i.e. rot_z(-90 deg) in the canonical frame; position (x, y, z) -> (x, z, y)."""
    f = tmp_path / "log.txt"
    s45 = np.sin(np.pi / 4)
    ticks = 638423032246286760
    rows = [f"{ticks + 20 + k * 138889},{ticks + k * 138889},2024,1,31,13,7,4,628,"
            f"1,2,3,0,{s45:.7G},0,{s45:.7G}" for k in range(3)]
    f.write_text("\n".join(rows) + "\n" + rows[0][:40])  # plus a cut-off last line
    s = read_stream(spec(f, "unity_log"))
    assert len(s) == 3 and s.dropped_lines == (4,)
    assert "truncated last line dropped" in s.warnings[0]
    np.testing.assert_allclose(s.t_s, [0.0, 0.0138889, 0.0277778])
    np.testing.assert_allclose(s.position_m[0], [1.0, 3.0, 2.0])
    np.testing.assert_allclose(T_of(s)[:3, :3], se3.rot_z(-np.pi / 2)[:3, :3], atol=1e-6)


@pytest.mark.parametrize(("pyr", "expected"), [
    ((0.0, 90.0, 0.0), se3.rot_z(-np.pi / 2)),    # yaw right: forward -> UE +Y = canonical -y
    ((30.0, 0.0, 0.0), se3.rot_y(-np.pi / 6)),    # nose up: forward -> +z
    ((0.0, 0.0, 30.0), se3.rot_x(np.pi / 6)),     # right wing down = left wing (+y) up
])
def test_unreal_rotator_semantics(tmp_path: Path, pyr: tuple, expected: np.ndarray) -> None:
    f = tmp_path / "take.csv"
    p, y, r = pyr
    f.write_text("Frame,Time,LocX,LocY,LocZ,Pitch,Yaw,Roll\n"
                 f"1,10.0,100,200,300,{p},{y},{r}\n2,10.011,100,200,300,{p},{y},{r}\n")
    s = read_stream(spec(f, "unreal_csv"))
    np.testing.assert_allclose(s.position_m[0], [1.0, -2.0, 3.0])
    np.testing.assert_allclose(T_of(s)[:3, :3], expected[:3, :3], atol=1e-12)
    np.testing.assert_allclose(s.t_s, [10.0, 10.011])


def test_unreal_quaternion_matches_rotator(tmp_path: Path) -> None:
    from stages.ingest.frames import unreal_rotator_to_quat_wxyz

    q = unreal_rotator_to_quat_wxyz(np.array([12.0]), np.array([-70.0]),
                                    np.array([5.0]))[0].tolist()
    f1, f2 = tmp_path / "a.csv", tmp_path / "b.csv"
    f1.write_text("Time,LocX,LocY,LocZ,Pitch,Yaw,Roll\n0,1,2,3,12,-70,5\n")
    f2.write_text(f"Time,LocX,LocY,LocZ,QuatX,QuatY,QuatZ,QuatW\n0,1,2,3,{q[1]!r},{q[2]!r},"
                  f"{q[3]!r},{q[0]!r}\n")
    a, b = read_stream(spec(f1, "unreal_csv")), read_stream(spec(f2, "unreal_csv"))
    np.testing.assert_allclose(T_of(a), T_of(b), atol=1e-12)


def test_tum(tmp_path: Path) -> None:
    f = tmp_path / "t.txt"
    f.write_text("# timestamp tx ty tz qx qy qz qw\n1706706408.5 1 2 3 0 0 1 0\n"
                 "1706706408.6  1 2 3.5 0 0 1 0\n")
    s = read_stream(spec(f, "tum"))
    np.testing.assert_allclose(s.t_s - s.t_s[0], [0.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(T_of(s)[:3, :3], se3.rot_z(np.pi)[:3, :3], atol=1e-12)


def _poses(n: int = 20) -> np.ndarray:
    return np.stack([se3.trans(0.1 * k, 0.2, 0.3) @ se3.rot_z(0.05 * k) for k in range(n)])


def test_mcap_pose_in_frame_written_by_foxglove_sdk(tmp_path: Path) -> None:
    from stages.common.scene import SceneWriter

    f = tmp_path / "p.mcap"
    T = _poses()
    with SceneWriter(f) as w:
        for k in range(len(T)):
            w.pose("/tracked/brick", 5_000_000_000 + k * 11_111_111, "world", T[k])
        w.json("/other", {"a": 1}, 0, "other")
    s = read_stream(spec(f, "mcap"))
    assert s.unit_label == "message" and len(s) == 20
    np.testing.assert_allclose(s.t_s[1], 0.011111111)
    np.testing.assert_allclose(poses_from_pq(s.position_m, s.quat_wxyz), T, atol=1e-12)


def test_mcap_ros2_pose_stamped(tmp_path: Path) -> None:
    from mcap.writer import Writer

    f = tmp_path / "p.mcap"
    T = _poses()
    with open(f, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema(POSE_STAMPED_NAME, "ros2msg", POSE_STAMPED_SCHEMA.encode())
        a = w.register_channel("/a", "cdr", sid)
        b = w.register_channel("/b", "cdr", sid)
        for k in range(len(T)):
            q = se3.quat_xyzw_from_R(T[k, :3, :3])
            data = encode_pose_stamped(100 + k, 500, "world", tuple(T[k, :3, 3]), tuple(q))
            w.add_message(a, log_time=k, data=data, publish_time=k)
            w.add_message(b, log_time=k, data=data, publish_time=k)
        w.finish()
    with pytest.raises(InputError, match="2 pose channels"):
        read_stream(spec(f, "mcap"))
    s = read_stream(spec(f, "mcap", topic="/b"))
    np.testing.assert_allclose(s.t_s, np.arange(20.0))
    np.testing.assert_allclose(poses_from_pq(s.position_m, s.quat_wxyz), T, atol=1e-12)
    s_log = read_stream(spec(f, "mcap", topic="/a", time_source="log_time"))
    np.testing.assert_allclose(s_log.t_s, np.arange(20.0) * 1e-9)


# ----------------------------------------------------------------------------- real files
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/ not present")


@needs_real
@pytest.mark.parametrize("device", ["quest2", "quest_pro"])
def test_real_quest_log(device: str) -> None:
    from stages.ingest.clean import clean
    from stages.ingest.params import Params

    f = QUEST / device / "center_eye_data" / "traj1.txt"
    s = read_stream(spec(f, "unity_log"))
    n_lines = f.read_bytes().count(b"\n")
    assert len(s) == n_lines and s.dropped_lines == (n_lines + 1,)
    assert "truncated last line dropped" in s.warnings[0]
    c = clean(s, Params())
    rate = 1.0 / c.counts["nominal_dt_s"]
    assert 70.0 < rate < 74.0                      # Quest display rate, ~72 Hz
    assert 130.0 < c.t_s[-1] - c.t_s[0] < 138.0    # SOURCE.txt: 130-137 s
    # Headset height in Unity's Y becomes canonical z (about 1.7 m above the floor origin).
    assert 1.5 < float(np.median(s.position_m[:, 2])) < 1.9


@needs_real
def test_real_kuleuven_repeated_poses_and_sign_flips() -> None:
    from stages.ingest.clean import clean
    from stages.ingest.params import Params

    f = KUL / "pouring_motions" / "Trial1_coffee_kettle_ref_CoM.csv"
    s = read_stream(spec(f, "csv", header=False, frame="rh_y_up"))
    c = clean(s, Params())
    n = len(s)
    assert c.counts["repeated_poses_dropped"] == n // 2   # every pose logged twice
    assert c.counts["sign_flips"] > 0                     # README: quaternion sign flips
    assert 29.0 < 1.0 / c.counts["nominal_dt_s"] < 31.0   # 60 Hz log, 30 Hz poses
    d = np.einsum("ij,ij->i", c.quat_wxyz[1:], c.quat_wxyz[:-1])
    assert np.all(d >= 0.0)


@needs_real
def test_real_tum_ground_truth() -> None:
    s = read_stream(spec(QUEST / "linked_tum" / "traj1_tool1_gt.txt", "tum"))
    assert len(s) == 4731
    assert np.all(np.diff(s.t_s) > 0)


def test_csv_with_bom_crlf_and_semicolons(tmp_path: Path) -> None:
    f = tmp_path / "p.csv"
    f.write_bytes(b"\xef\xbb\xbft;x;y;z;qx;qy;qz;qw\r\n0;1;2;3;0;0;0;1\r\n0.1;1;2;3.5;0;0;0;1\r\n")
    s = read_stream(spec(f, "csv", delimiter=";"))
    np.testing.assert_allclose(s.position_m[:, 2], [3.0, 3.5])
    assert s.line.tolist() == [2, 3]
