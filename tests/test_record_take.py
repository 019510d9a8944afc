"""pipeline record without a browser: the scene from the config, a take written as a recording
folder that the ingest and segment stages accept (or refuse, with the folder kept aside)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pipeline import config
from pipeline.errors import ConfigError, InputError
from stages.common import se3
from stages.record import scene as rscene
from stages.record import take as rtake

ROOT = Path(__file__).resolve().parents[1]


def scripted_take(sc: dict, rate_hz: float = 72.0, lift_m: float = 0.12,
                  through: bool = False, arc_m: float = 0.0) -> np.ndarray:
    """Minimum-jerk legs O1 -> above O1 -> above O2 -> O2 (or straight through the reference)
    with 0.5 s holds, stamped at ``rate_hz``; the penetration column from the box check."""
    p1 = np.array(sc["O1"]["position_m"])
    p2 = np.array(sc["O2"]["position_m"])
    q1 = np.array(sc["O1"]["quat_wxyz"])
    T1 = se3.make_T(se3.R_from_quat_wxyz(q1), p1)
    T2 = se3.make_T(se3.R_from_quat_wxyz(np.array(sc["O2"]["quat_wxyz"])), p2)
    up = se3.trans(0, 0, lift_m)
    if through:
        pr = np.array(sc["reference"]["position_m"])
        Tr = se3.make_T(T2[:3, :3], pr)
        vias = [T1, up @ T1, up @ Tr, Tr, T2]
    else:
        mid = 0.5 * (p1 + p2)
        out = np.r_[mid[:2] - np.array(sc["base"]["position_m"][:2]), 0.0]
        out = out / np.linalg.norm(out)
        Tm = se3.make_T(T1[:3, :3], mid + arc_m * out)
        vias = [T1, up @ T1] + ([up @ Tm] if arc_m else []) + [up @ T2, T2]
    poses = [T1] * int(0.5 * rate_hz)
    for a, b in zip(vias[:-1], vias[1:], strict=True):
        n = int(1.2 * rate_hz)
        s = np.linspace(0, 1, n + 1)[1:]
        tau = 10 * s**3 - 15 * s**4 + 6 * s**5
        poses += list(se3.sclerp(a, b, tau))
    poses += [T2] * int(0.5 * rate_hz)
    T = np.stack(poses)
    rows = np.zeros((len(T), 9))
    rows[:, 0] = 1000.0 + np.arange(len(T)) * 1000.0 / rate_hz
    rows[:, 1:4] = T[:, :3, 3]
    q = np.array([se3.quat_wxyz_from_R(R) for R in T[:, :3, :3]])
    rows[:, 4:7], rows[:, 7] = q[:, 1:], q[:, 0]
    if through:
        half = np.array(sc["object_size_m"]) / 2
        d = np.abs(T[:, :3, 3] - np.array(sc["reference"]["position_m"]))
        rows[:, 8] = np.clip(np.min(2 * half - d, axis=1), 0, None) * np.all(d < 2 * half, 1)
    return rows


@pytest.fixture(scope="module")
def cfg() -> dict:
    return config.load(ROOT)


def test_brick_scene_from_layout_1(cfg: dict) -> None:
    sc = rscene.build_scene(cfg, layout="wall_l1_straight_x")
    assert sc["kind"] == "brick" and sc["reference"]["kind"] == "brick"
    ref, goal = np.array(sc["reference"]["position_m"]), np.array(sc["O2"]["position_m"])
    # the goal is the next brick of the first course: one length plus the layout's gap
    assert goal - ref == pytest.approx([0.1016 + 0.002, 0.0, 0.0], abs=1e-9)
    assert sc["O1"]["position_m"][2] > 0.1  # on the pile
    assert sc["reach"]["radius_m"] == pytest.approx(0.855)
    for p in (ref, goal, np.array(sc["O1"]["position_m"])):  # the robot reaches the task
        assert np.linalg.norm(p - np.array(sc["reach"]["centre_m"])) < sc["reach"]["radius_m"]


def test_tile_scene_has_the_frame(cfg: dict) -> None:
    sc = rscene.build_scene(cfg, task="tile")
    assert sc["kind"] == "tile" and sc["reference"]["kind"] == "ceiling_frame"
    assert sc["frame"]["cell"] == [0, 0]
    assert any(b["solid"] and b["role"].startswith("frame_") for b in sc["boxes"])


def test_scene_errors_name_the_problem(cfg: dict) -> None:
    with pytest.raises(ConfigError, match="unknown layout 'nope'"):
        rscene.build_scene(cfg, layout="nope")
    with pytest.raises(ConfigError, match="unknown activity"):
        rscene.build_scene(cfg, activity="nope")
    with pytest.raises(ConfigError, match="not 'tile'"):
        rscene.build_scene(cfg, layout="wall_l1_straight_x", task="tile")


@pytest.mark.parametrize("kind", ["brick", "tile"])
def test_saved_take_ingests_and_segments(cfg: dict, tmp_path: Path, kind: str) -> None:
    sc = rscene.build_scene(cfg, task=kind)
    rows = scripted_take(sc, lift_m=0.12 if kind == "brick" else -0.12)
    out = rtake.save_take(tmp_path, sc, rtake.as_frames(rows), cfg, "test", 72.0,
                          name=f"vr_{kind}")
    assert out["ok"], out.get("error")
    folder = tmp_path / f"vr_{kind}"
    assert sorted(p.name for p in folder.iterdir()) == ["object_pose.csv", "recording.toml"]
    staging = tmp_path / rtake.REFUSED_DIR
    assert not [p for p in staging.iterdir() if p.name.startswith(".")]  # no staging left
    side = tomllib.loads((folder / "recording.toml").read_text())
    assert side["synthetic"] is False and side["generator"]["rate_hz"] == 72
    assert side["generator"]["samples"] == len(rows)
    assert 3 <= len(out["segments"]) <= 12, out["segments"]
    assert out["guiding"] and 0.5 * len(rows) < out["samples"] <= len(rows)
    assert out["penetration"]["frames"] == 0
    # the project's ingest stage enumerates it like any bundled recording
    from stages.ingest.stage import IngestStage

    class P:
        def path(self, rel: str) -> Path:
            return tmp_path if rel == "recordings" else tmp_path / rel

    units = IngestStage().units(P(), None)  # type: ignore[arg-type]
    assert [u.unit_id for u in units] == [f"vr_{kind}"]


def test_take_through_the_reference_is_recorded(cfg: dict, tmp_path: Path) -> None:
    sc = rscene.build_scene(cfg, layout="wall_l1_straight_x")
    rows = scripted_take(sc, through=True)
    out = rtake.save_take(tmp_path, sc, rtake.as_frames(rows), cfg, "test", 72.0, name="thru")
    assert out["penetration"]["frames"] > 10 and out["penetration"]["max_m"] > 0.02
    side = tomllib.loads((Path(out["folder"]) / "recording.toml").read_text())
    assert side["generator"]["penetration_frames"] == out["penetration"]["frames"]


def test_refused_take_is_kept_aside(cfg: dict, tmp_path: Path) -> None:
    sc = rscene.build_scene(cfg, layout="wall_l1_straight_x")
    rows = scripted_take(sc)
    rows[:, 1] += 0.2  # released 20 cm from the goal (and picked 20 cm from the pile)
    out = rtake.save_take(tmp_path, sc, rtake.as_frames(rows), cfg, "test", 72.0, name="off")
    assert not out["ok"] and ("O1" in out["error"] or "O2" in out["error"]), out
    assert "\n" not in out["error"]
    assert not (tmp_path / "off").exists()
    assert (tmp_path / rtake.REFUSED_DIR / "off" / "recording.toml").is_file()


def test_bad_frames_and_names(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="frame 1: predicted display time"):
        rtake.as_frames([[0.0] * 9, [0.0] * 9])
    with pytest.raises(InputError, match="rows of 9"):
        rtake.as_frames([[0.0] * 8])
    (tmp_path / "x").mkdir()
    with pytest.raises(InputError, match="exists already"):
        rtake.pick_name(tmp_path, "x", "brick", __import__("time").gmtime())
    with pytest.raises(InputError, match="a recording name"):
        rtake.pick_name(tmp_path, "../evil", "brick", __import__("time").gmtime())
