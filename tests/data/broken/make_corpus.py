"""Regenerate the broken-recording corpus: one folder per case, each with ``expect.toml``.

Every case is a recording folder (a ``recording.toml`` and a pose stream) with one thing wrong,
and ``expect.toml`` names the error it must give: ``file`` (the file name the error points
at), ``where`` (the place, e.g. ``line 5``) and ``problem`` (a substring of the message).
``tests/test_ingest_broken.py`` runs ``check_recording`` on each and checks all three.

Run: ``python tests/data/broken/make_corpus.py`` (deterministic; the files are committed).
"""

from __future__ import annotations

import io
import shutil
from pathlib import Path

HERE = Path(__file__).resolve().parent

BRICK = "[0.1016, 0.0508, 0.0508]"
TILE = "[0.302, 0.302, 0.014]"
O1 = (0.40, -0.30, 0.0254)
O2 = (0.50, 0.10, 0.0254)


def task(o1: tuple = O1, o2: tuple = O2, ref: tuple = (0.388, 0.10, 0.0254)) -> str:
    return (f"[task.O1]\nposition_m = {list(o1)}\nquat_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n"
            f"[task.O2]\nposition_m = {list(o2)}\nquat_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n"
            f"[task.reference]\nkind = \"brick\"\nposition_m = {list(ref)}\n"
            "quat_wxyz = [1.0, 0.0, 0.0, 0.0]\n")


def sidecar(source: str, size: str = BRICK, kind: str = "brick", task_toml: str | None = None,
            extra: str = "") -> str:
    return (f'task_kind = "{kind}"\nobject_size_m = {size}\n{extra}\n[source]\n{source}\n'
            + (task_toml if task_toml is not None else task()))


CSV_SRC = 'file = "poses.csv"\nformat = "csv"\n'


def rows(n: int = 40, rate_hz: float = 90.0, scale: float = 1.0, o1: tuple = O1,
         o2: tuple = O2) -> list[list[float]]:
    """A straight move O1 -> O2 with identity orientation: t, x, y, z, qx, qy, qz, qw."""
    out = []
    for k in range(n):
        s = k / (n - 1)
        s = s * s * (3 - 2 * s)
        p = [scale * (a + (b - a) * s) for a, b in zip(o1, o2, strict=True)]
        out.append([k / rate_hz, *p, 0.0, 0.0, 0.0, 1.0])
    return out


def csv_text(rs: list[list[object]], header: str = "t,x,y,z,qx,qy,qz,qw") -> str:
    buf = io.StringIO()
    if header:
        buf.write(header + "\n")
    for r in rs:
        buf.write(",".join(v if isinstance(v, str) else f"{v:.6f}" for v in r) + "\n")
    return buf.getvalue()


def case(name: str, files: dict[str, str | bytes], file: str, where: str, problem: str) -> None:
    d = HERE / name
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for fname, data in files.items():
        (d / fname).write_bytes(data.encode() if isinstance(data, str) else data)
    (d / "expect.toml").write_text(
        f'file = "{file}"\nwhere = "{where}"\nproblem = "{problem}"\n')


def edited(k: int, col: int, value: object) -> list[list[object]]:
    rs: list[list[object]] = [list(r) for r in rows()]
    rs[k][col] = value
    return rs


def main() -> None:
    for d in HERE.iterdir():
        if d.is_dir():
            shutil.rmtree(d)
    good = csv_text(rows())
    sc = sidecar(CSV_SRC)
    case("csv_missing_column", {"recording.toml": sc,
                                "poses.csv": csv_text([r[:7] for r in rows()],
                                                      "t,x,y,z,qx,qy,qz")},
         "poses.csv", "line 1 (header)", "missing column 'qw'")
    case("csv_non_numeric", {"recording.toml": sc, "poses.csv": csv_text(edited(3, 2, "abc"))},
         "poses.csv", "line 5", "non-numeric value 'abc'")
    case("csv_nan", {"recording.toml": sc, "poses.csv": csv_text(edited(7, 1, "nan"))},
         "poses.csv", "line 9", "non-finite value 'nan'")
    case("csv_inf", {"recording.toml": sc, "poses.csv": csv_text(edited(10, 5, "inf"))},
         "poses.csv", "line 12", "non-finite value 'inf'")
    case("csv_missing_value", {"recording.toml": sc, "poses.csv": csv_text(edited(4, 3, ""))},
         "poses.csv", "line 6", "missing value")
    case("csv_empty_file", {"recording.toml": sc, "poses.csv": ""},
         "poses.csv", "", "empty file")
    case("csv_header_only", {"recording.toml": sc, "poses.csv": "t,x,y,z,qx,qy,qz,qw\n"},
         "poses.csv", "", "a header but no data rows")
    rs = rows()
    rs[20][0] = rs[18][0]
    case("csv_time_backwards", {"recording.toml": sc, "poses.csv": csv_text(rs)},
         "poses.csv", "line 22", "time goes backwards")
    rs = rows()
    rs[15][0] = rs[14][0]
    case("csv_same_time_two_poses", {"recording.toml": sc, "poses.csv": csv_text(rs)},
         "poses.csv", "line 17", "two different poses at the same time")
    rs = [list(r) for r in rows()]
    rs[12][4:8] = [0.0, 0.0, 0.0, 0.0]
    case("csv_zero_norm_quaternion", {"recording.toml": sc, "poses.csv": csv_text(rs)},
         "poses.csv", "line 14", "zero-norm quaternion")
    rs = [list(r) for r in rows()]
    rs[9][4:8] = [0.0, 0.0, 0.0, 0.5]
    case("csv_quaternion_not_unit", {"recording.toml": sc, "poses.csv": csv_text(rs)},
         "poses.csv", "line 11", "quaternion norm 0.5")
    text = good.splitlines()
    text[5] = ",".join(text[5].split(",")[:6])
    case("csv_wrong_field_count", {"recording.toml": sc, "poses.csv": "\n".join(text) + "\n"},
         "poses.csv", "line 6", "expected 8 fields, got 6")
    rs = [list(r) for r in rows(60)]
    for r in rs[30:]:
        r[0] += 0.8
    case("csv_gap_too_long", {"recording.toml": sc, "poses.csv": csv_text(rs)},
         "poses.csv", "line 32", "gap of 0.8")
    case("csv_too_few_samples", {"recording.toml": sc, "poses.csv": csv_text(rows(4))},
         "poses.csv", "", "only 4 samples after cleaning")
    case("sidecar_unknown_format", {"recording.toml": sidecar('file = "poses.csv"\n'
                                                              'format = "fbx"\n'),
                                    "poses.csv": good},
         "recording.toml", "[source] format", "unknown format 'fbx'")
    case("sidecar_size_in_cm", {"recording.toml": sidecar(CSV_SRC, size="[10.16, 5.08, 5.08]"),
                                "poses.csv": good},
         "recording.toml", "object_size_m", "centimetres taken for metres")
    case("sidecar_size_in_mm", {"recording.toml": sidecar(CSV_SRC, size="[101.6, 50.8, 50.8]"),
                                "poses.csv": good},
         "recording.toml", "object_size_m", "millimetres taken for metres")
    case("data_in_cm_declared_m", {"recording.toml": sc,
                                   "poses.csv": csv_text(rows(scale=100.0))},
         "recording.toml", "[task.O1]", "looks like centimetres read as metres")
    case("data_in_mm_declared_m", {"recording.toml": sc,
                                   "poses.csv": csv_text(rows(scale=1000.0))},
         "recording.toml", "[task.O1]", "looks like millimetres read as metres")
    cm = tuple(100.0 * v for v in O1)
    case("sidecar_O1_in_cm", {"recording.toml": sidecar(CSV_SRC, task_toml=task(o1=cm)),
                              "poses.csv": good},
         "recording.toml", "[task.O1]", "its positions look like centimetres")
    case("sidecar_O2_wrong", {"recording.toml": sidecar(CSV_SRC, task_toml=task(
        o2=(0.60, 0.10, 0.0254))), "poses.csv": good},
         "recording.toml", "[task.O2]", "contradicts the data")
    case("sidecar_unknown_key", {"recording.toml": sidecar(CSV_SRC + 'lenght_unit = "m"\n'),
                                 "poses.csv": good},
         "recording.toml", "[source]", "unknown key 'lenght_unit'")
    case("sidecar_invalid_toml", {"recording.toml": "task_kind = brick\n", "poses.csv": good},
         "recording.toml", "", "invalid TOML")
    case("sidecar_missing", {"poses.csv": good},
         "recording.toml", "", "recording sidecar not found")
    case("sidecar_unknown_frame", {"recording.toml": sidecar(CSV_SRC + 'frame = "x,x,z"\n'),
                                   "poses.csv": good},
         "recording.toml", "[source] frame", "unknown frame convention")
    case("stream_file_missing", {"recording.toml": sidecar('file = "nothere.csv"\n'
                                                           'format = "csv"\n')},
         "nothere.csv", "", "pose stream file not found")
    # A Y-up file declared Z-up: the first pose is far from O1 (y and z swapped).
    yup = [[r[0], r[1], r[3], -r[2], *r[4:]] for r in rows()]
    case("frame_convention_wrong", {"recording.toml": sc, "poses.csv": csv_text(yup)},
         "recording.toml", "[task.O1]", "contradicts the data")
    # Unity log with a non-integer tick count.
    unity = []
    for k, r in enumerate(rows()):
        ticks = 638423032246286760 + k * 111111
        unity.append(f"{ticks + 20},{ticks},2024,1,31,13,7,4,628,{r[1]:.7G},{r[3]:.7G},"
                     f"{r[2]:.7G},0,0,0,1")
    bad = list(unity)
    bad[6] = bad[6].replace(",", ".5,", 2).replace(".5,", ",", 1)
    case("unity_non_integer_ticks", {
        "recording.toml": sidecar('file = "log.txt"\nformat = "unity_log"\n'),
        "log.txt": "\n".join(bad) + "\n"},
        "log.txt", "line 7", "non-integer value")
    short = list(unity)
    short[3] = ",".join(short[3].split(",")[:12])
    case("unity_short_row", {
        "recording.toml": sidecar('file = "log.txt"\nformat = "unity_log"\n'),
        "log.txt": "\n".join(short) + "\n"},
        "log.txt", "line 4", "expected 16 fields, got 12")
    ue = "Frame,Time,LocX,LocY,LocZ,Pitch,Yaw\n" + "".join(
        f"{k},{r[0]:.5f},{100 * r[1]:.4f},{-100 * r[2]:.4f},{100 * r[3]:.4f},0,0\n"
        for k, r in enumerate(rows()))
    case("unreal_missing_roll", {
        "recording.toml": sidecar('file = "take.csv"\nformat = "unreal_csv"\n'
                                  'rotation = "rotator"\n'), "take.csv": ue},
        "take.csv", "line 1 (header)", "missing column 'Roll'")
    tum = "".join(" ".join(f"{v:.6f}" for v in r[:7]) + "\n" for r in rows())
    case("tum_seven_fields", {"recording.toml": sidecar('file = "traj.txt"\nformat = "tum"\n'),
                              "traj.txt": tum},
         "traj.txt", "line 1", "expected 8 fields, got 7")
    case("mcap_not_mcap", {"recording.toml": sidecar('file = "poses.mcap"\nformat = "mcap"\n'),
                           "poses.mcap": b"this is not an mcap file\n" * 4},
         "poses.mcap", "", "not a readable MCAP file")
    case("mcap_no_pose_topic", {
        "recording.toml": sidecar('file = "poses.mcap"\nformat = "mcap"\n'),
        "poses.mcap": _mcap_without_poses()},
        "poses.mcap", "channels", "no pose channels")
    tile_task = (
        "[task.O1]\nposition_m = [0.40, -0.30, 0.0254]\nquat_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n"
        "[task.O2]\nposition_m = [0.50, 0.10, 0.0254]\nquat_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n"
        "[task.reference]\nkind = \"ceiling_frame\"\nposition_m = [0.50, 0.20, 0.0154]\n"
        "quat_wxyz = [1.0, 0.0, 0.0, 0.0]\n\n[task.frame]\npitch_m = 0.31\n")
    case("tile_O2_not_seated", {"recording.toml": sidecar(CSV_SRC, size=TILE, kind="tile",
                                                          task_toml=tile_task),
                                "poses.csv": good},
         "recording.toml", "[task.O2]", "from the seat of cell (0, 0)")
    _issue15_cases(good)
    print(f"wrote {sum(1 for d in HERE.iterdir() if d.is_dir())} cases to {HERE}")


def _issue15_cases(good: str) -> None:
    """Real-world oddities that must be refused with the reason (issues 15 and 16)."""
    case("sidecar_delimiter_regex", {
        "recording.toml": sidecar(CSV_SRC + 'delimiter = ";;"\n'), "poses.csv": good},
        "recording.toml", "[source] delimiter", "must be one character or")
    case("tum_quaternion_order_unused", {
        "recording.toml": sidecar('file = "traj.txt"\nformat = "tum"\n'
                                  'quaternion_order = "wxyz"\n'),
        "traj.txt": "\n".join(" ".join(f"{v:.6f}" for v in r) for r in rows()) + "\n"},
        "recording.toml", "[source] quaternion_order", "not used by format 'tum'")
    case("csv_quaternion_order_with_header", {
        "recording.toml": sidecar(CSV_SRC + 'quaternion_order = "wxyz"\n'), "poses.csv": good},
        "recording.toml", "[source] quaternion_order", "only used without a header")
    case("csv_euler_without_order", {
        "recording.toml": sidecar(CSV_SRC + '[source.columns]\nroll = "r"\npitch = "p"\n'
                                  'yaw = "y"\n'), "poses.csv": good},
        "recording.toml", "[source.columns]", "need [source] euler_order")
    rs = rows()
    norm = [[k / (len(rs) - 1), *r[1:]] for k, r in enumerate(rs)]
    case("csv_normalised_time", {"recording.toml": sidecar(CSV_SRC),
                                 "poses.csv": csv_text(norm)},
         "poses.csv", "line 41", "normalised time")
    case("csv_duration_without_normalised_time", {
        "recording.toml": sidecar(CSV_SRC + "duration_s = 4.0\n"), "poses.csv": good},
        "recording.toml", "[source] duration_s", "not from 0 to 1")
    qualisys = ("NO_OF_FRAMES\t40\nNO_OF_CAMERAS\t8\nNO_OF_MARKERS\t2\nFREQUENCY\t100\n"
                "NO_OF_ANALOG\t0\nDESCRIPTION\t--\nTIME_STAMP\t2024-01-31, 13:07:04\n"
                "DATA_INCLUDED\t3D\nMARKER_NAMES\tm1\tm2\n"
                + "".join(f"{k + 1}\t{k / 100:.3f}\t{400 + k:.1f}\t-300.0\t25.4\t"
                          f"{500 + k:.1f}\t-300.0\t25.4\n" for k in range(40)))
    case("qualisys_marker_only", {
        "recording.toml": sidecar('file = "markers.tsv"\nformat = "csv"\n'
                                  'delimiter = "\\t"\nlength_unit = "mm"\n'),
        "markers.tsv": qualisys},
        "markers.tsv", "line 3", "this file has no orientation")
    pos_only = "\n".join(["t,x,y,z"] + [",".join(f"{v:.6f}" for v in r[:4]) for r in rows()])
    case("csv_positions_only", {"recording.toml": sidecar(CSV_SRC), "poses.csv": pos_only + "\n"},
         "poses.csv", "line 1 (header)", "this file has no orientation")
    case("stream_file_outside_folder", {
        "recording.toml": sidecar('file = "../csv_gap_too_long/poses.csv"\nformat = "csv"\n')},
        "recording.toml", "[source] file", "outside the recording folder")
    case("stream_file_absolute", {
        "recording.toml": sidecar('file = "/etc/hostname"\nformat = "csv"\n')},
        "recording.toml", "[source] file", "outside the recording folder")
    # a real 1 ms speed glitch is still refused when it lasts (mm read as m: x1000 everywhere)
    case("csv_sustained_speed", {
        "recording.toml": sidecar(CSV_SRC, task_toml=task(o2=(40.0, 0.10, 0.0254))),
        "poses.csv": csv_text(rows(o2=(40.0, 0.10, 0.0254)))},
        "poses.csv", "line 24", "wrong length unit or a tracking glitch")


def _mcap_without_poses() -> bytes:
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start(profile="", library="make_corpus")
    sid = w.register_schema("notes", "jsonschema", b'{"type": "object"}')
    cid = w.register_channel("/notes", "json", sid)
    w.add_message(cid, log_time=1, data=b'{"text": "no poses here"}', publish_time=1)
    w.finish()
    return buf.getvalue()


if __name__ == "__main__":
    main()
