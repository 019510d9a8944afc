"""MCAP write/read round trips, determinism, damage handling, and Rerun files read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import McapReader, dumps_canonical, open_rrd, to_jsonable
from pipeline.errors import InputError
from stages.common import se3
from stages.common.scene import SceneWriter


def _write(path: Path) -> None:
    T = se3.make_T(se3.exp_so3(np.array([0.1, -0.2, 0.3])), np.array([1.0, 2.0, 3.0]))
    with SceneWriter(path, meta={"stage": "t", "params": {"a": 1.5}}) as w:
        for i in range(5):
            t_ns = i * 10_000_000
            w.json("/rec", {"i": i, "arr": np.arange(3.0) * i, "h": np.inf}, t_ns, "t.Rec",
                   {"type": "object"})
            w.pose("/pose", t_ns, "world", T)
            w.frame_transforms("/tf", t_ns, [("world", "obj", T)])
            w.boxes("/boxes", t_ns, "world", [{"id": "b0", "T": T, "size_m": (0.1, 0.05, 0.05)}])
            w.joint_states("/js", t_ns, ["j1", "j2"], [0.1, 0.2])
        w.metadata("extra", {"k": "v", "n": 3})


def test_round_trip_and_determinism(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write(a)
    _write(b)
    assert a.read_bytes() == b.read_bytes()
    r = McapReader(a)
    s = r.summary()
    assert s["messages"] == 25
    assert {c["topic"]: c["schema"] for c in s["channels"]} == {
        "/rec": "t.Rec", "/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransforms",
        "/boxes": "foxglove.SceneUpdate", "/js": "foxglove.JointStates"}
    assert s["start_time_ns"] == 0 and s["end_time_ns"] == 40_000_000
    md = r.metadata()
    assert md["pipeline"] == {"stage": "t", "params": '{"a":1.5}'}
    assert md["extra"] == {"k": "v", "n": "3"}
    recs = r.json("/rec")
    assert [t for t, _ in recs] == [i * 10_000_000 for i in range(5)]
    assert recs[2][1] == {"i": 2, "arr": [0.0, 2.0, 4.0], "h": None}
    t, pose = r.messages("/pose")[1]
    T = se3.make_T(se3.exp_so3(np.array([0.1, -0.2, 0.3])), np.array([1.0, 2.0, 3.0]))
    q = se3.quat_xyzw_from_R(T[:3, :3])
    assert pose.frame_id == "world" and pose.pose.position.y == 2.0
    assert np.allclose([pose.pose.orientation.x, pose.pose.orientation.y,
                        pose.pose.orientation.z, pose.pose.orientation.w], q)


def test_damaged_files(tmp_path: Path) -> None:
    a = tmp_path / "a.mcap"
    _write(a)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(a.read_bytes()[: len(a.read_bytes()) // 2])
    with pytest.raises(InputError, match="damaged MCAP"):
        McapReader(cut).summary()
    assert isinstance(McapReader(cut).recover(), list)
    empty = tmp_path / "e.mcap"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty file"):
        McapReader(empty)
    txt = tmp_path / "t.mcap"
    txt.write_text("hello world, not mcap")
    with pytest.raises(InputError, match="not an MCAP file"):
        McapReader(txt)


def test_canonical_json() -> None:
    assert dumps_canonical({"b": 1, "a": np.float64(0.5)}) == b'{"a":0.5,"b":1}'
    assert to_jsonable([np.nan, 1.0]) == [None, 1.0]


def test_rrd_written_and_read_back(tmp_path: Path) -> None:
    import rerun as rr
    from rerun.chunk import RrdReader

    p = tmp_path / "x.rrd"
    with open_rrd(p, "unit_1") as rec:
        t = np.arange(100) * 0.01
        rec.send_columns("/obj/pos", indexes=[rr.TimeColumn("demo_time", duration=t)],
                         columns=rr.Points3D.columns(positions=np.c_[t, t, t]))
        rec.log("/events", rr.TextLog("hello"), static=True)
    ents = {str(c.entity_path) for c in RrdReader(str(p)).store().stream()}
    assert "/obj/pos" in ents and "/events" in ents


def test_to_jsonable_fast_paths_keep_every_type_rule():
    """Plain floats, ints, bools, lists and dicts (the fast paths) and their numpy and
    Mapping relatives (the general path) convert as they always did."""
    from collections import OrderedDict
    from pathlib import Path

    rec = {1: (np.float64(0.5), float("inf"), -0.0, True, np.bool_(False), None),
           "m": OrderedDict(b=np.int64(2), a=[np.nan, 3]), "p": Path("x/y"),
           "a": np.arange(3.0), "s": "t", "nested": [[1.5, [float("-inf")]], ()]}
    out = to_jsonable(rec)
    assert out == {"1": [0.5, None, -0.0, True, False, None], "m": {"b": 2, "a": [None, 3]},
                   "p": "x/y", "a": [0.0, 1.0, 2.0], "s": "t",
                   "nested": [[1.5, [None]], []]}
    assert type(out["1"][0]) is float and type(out["m"]["b"]) is int
    assert type(out["1"][4]) is bool
    assert dumps_canonical(rec) == dumps_canonical(out)
