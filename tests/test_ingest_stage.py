"""The ingest shell: MCAP + .rrd written and read back, determinism, stage units."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import McapReader
from pipeline.stage import Project, UnitIO
from stages.ingest.io import DEMO_TOPIC, POSE_TOPIC, REPORT_TOPIC, SCENE_TOPIC, read_demonstration
from stages.ingest.params import Params
from stages.ingest.stage import IngestStage, _run_core, check_recording

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"


@pytest.fixture(scope="module")
def tile_mcap(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("ingest") / "tile_demo_1.mcap"
    rep = check_recording(RECORDINGS / "tile_demo_1", out)
    return out, rep


def test_report_is_printable_and_json(tile_mcap) -> None:
    import json

    out, rep = tile_mcap
    text = str(rep)
    assert "tile_demo_1" in text and text.endswith("OK")
    assert "truncated last line dropped" in text
    d = json.loads(json.dumps(rep))
    assert d["source_format"] == "unity_log" and d["written"] == str(out)
    assert d["samples_out"] > 1000


def test_demonstration_round_trip_is_exact(tile_mcap) -> None:
    out, _ = tile_mcap
    _sc, result, _rep = _run_core(RECORDINGS / "tile_demo_1", Params())
    demo = read_demonstration(out)
    ref = result.demo
    assert demo.name == ref.name and demo.task_kind == "tile"
    np.testing.assert_array_equal(demo.t_s, ref.t_s)
    np.testing.assert_array_equal(demo.T_world_obj, ref.T_world_obj)
    np.testing.assert_array_equal(demo.T_world_O2, ref.T_world_O2)
    assert demo.frame == ref.frame and demo.frame["pitch_m"] == 0.314
    assert demo.cleaning == ref.cleaning
    assert demo.t_s[0] == 0.0


def test_mcap_channels_and_metadata(tile_mcap) -> None:
    out, rep = tile_mcap
    r = McapReader(out)
    summ = {c["topic"]: c for c in r.summary()["channels"]}
    assert summ[DEMO_TOPIC]["messages"] == 1 and summ[REPORT_TOPIC]["messages"] == 1
    assert summ[POSE_TOPIC]["schema"] == "foxglove.PoseInFrame"
    stride = Params().mcap_pose_stride
    assert summ[POSE_TOPIC]["messages"] == -(-rep["samples_out"] // stride)  # ceil
    assert summ[SCENE_TOPIC]["schema"] == "foxglove.SceneUpdate"
    meta = r.metadata()
    assert int(meta["ingest_cleaning"]["samples_out"]) == rep["samples_out"]
    assert meta["ingest_source"]["format"] == "unity_log"
    report = r.one_json(REPORT_TOPIC)
    assert report["source_file"] == "object_pose.txt"       # no absolute paths in artifacts
    assert len(report["filled_indices"]) == rep["cleaning"]["samples_filled"]
    # Foxglove poses carry demo time and the same positions as /demonstration.
    demo = read_demonstration(out)
    t_ns, msg = r.messages(POSE_TOPIC)[100]  # every stride-th sample
    assert t_ns == round(demo.t_s[100 * stride] * 1e9)
    assert msg.pose.position.z == pytest.approx(demo.T_world_obj[100 * stride, 2, 3])


def test_mcap_is_byte_identical_for_identical_input(tmp_path: Path, tile_mcap) -> None:
    out, _ = tile_mcap
    again = tmp_path / "again.mcap"
    check_recording(RECORDINGS / "tile_demo_1", again)
    assert again.read_bytes() == out.read_bytes()


def _project(tmp_path: Path, names: list[str]) -> Project:
    for n in names:
        shutil.copytree(RECORDINGS / n, tmp_path / "recordings" / n)
    (tmp_path / "recordings" / "not_a_recording").mkdir()
    return Project(root=tmp_path, config={}, suite="default", activities=())


def test_stage_units_and_run_write_mcap_and_rrd(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    project = _project(tmp_path, ["brick_demo_2"])
    stage = IngestStage()
    units = stage.units(project, Params())
    assert [u.unit_id for u in units] == ["brick_demo_2"]
    u = units[0]
    assert u.deps == ("recordings/brick_demo_2/BrickTake.csv",
                      "recordings/brick_demo_2/recording.toml")
    assert u.outs == ("outputs/ingest/brick_demo_2.mcap", "outputs/ingest/brick_demo_2.rrd")
    (tmp_path / "tmp").mkdir()
    tmp_outs = {rel: tmp_path / "tmp" / Path(rel).name for rel in u.outs}
    io = UnitIO(project, u, {"stage": "ingest", "unit": u.unit_id}, tmp_outs,
                logging.getLogger("test"))
    summary = stage.run(u, Params(), io)
    assert summary["source_format"] == "unreal_csv" and summary["samples_out"] > 500
    demo = read_demonstration(tmp_outs[u.outs[0]])
    assert demo.source_format == "unreal_csv"
    assert McapReader(tmp_outs[u.outs[0]]).metadata()["pipeline"]["unit"] == "brick_demo_2"
    table = stage.summarize(tmp_outs[u.outs[0]])
    assert table["recording"][0]["samples_out"] == summary["samples_out"]
    assert {"step": "holds_kept", "value": 2} in table["cleaning"]
    # The .rrd holds the object moving on demo_time, the raw and clean paths, O1/O2/ref.
    entities: dict[str, list] = {}
    for chunk in RrdReader(tmp_outs[u.outs[1]]).store().stream():
        entities.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    for e in ("/world/object", "/world/object/box", "/world/raw/path", "/world/clean/path",
              "/world/raw/dropped", "/world/scene/O1", "/world/scene/reference",
              "/plots/speed_m_s"):
        assert e in entities, sorted(entities)
    rows = sum(b.num_rows for b in entities["/world/object"])
    assert rows == summary["samples_out"]
    cols = {f.name for b in entities["/world/object"] for f in b.schema}
    assert "demo_time" in cols and "sample" in cols


def test_cli_ingest_report_and_one_line_error(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from pipeline.cli import cli

    runner = CliRunner()
    ok = runner.invoke(cli, ["ingest", str(RECORDINGS / "brick_demo_4"), "--out",
                             str(tmp_path / "b4.mcap")])
    assert ok.exit_code == 0, ok.output
    assert "brick_demo_4" in ok.output and ok.output.strip().endswith("OK")
    assert read_demonstration(tmp_path / "b4.mcap").source_format == "tum"
    bad = runner.invoke(cli, ["ingest", str(ROOT / "tests/data/broken/csv_time_backwards")])
    assert bad.exit_code == 2
    err = bad.stderr if hasattr(bad, "stderr") else bad.output
    assert "line 22: time goes backwards" in err and "Traceback" not in err


def test_yaml_sidecar_reads_like_toml(tmp_path: Path) -> None:
    import tomllib

    yaml = pytest.importorskip("yaml")
    from pipeline.errors import InputError

    folder = tmp_path / "b4"
    shutil.copytree(RECORDINGS / "brick_demo_4", folder)
    doc = tomllib.loads((folder / "recording.toml").read_text())
    (folder / "recording.toml").unlink()
    (folder / "recording.yaml").write_text(yaml.safe_dump(doc))
    a = _run_core(RECORDINGS / "brick_demo_4", Params())[1].demo
    b = _run_core(folder, Params())[1].demo
    np.testing.assert_array_equal(a.T_world_obj, b.T_world_obj)
    np.testing.assert_array_equal(a.T_world_O2, b.T_world_O2)
    project = Project(root=tmp_path, config={}, suite="default", activities=())
    (tmp_path / "recordings").mkdir()
    shutil.move(str(folder), tmp_path / "recordings" / "b4")
    assert "recordings/b4/recording.yaml" in IngestStage().units(project, Params())[0].deps
    (tmp_path / "recordings" / "b4" / "recording.yaml").write_text("task_kind: [\n")
    with pytest.raises(InputError, match="invalid YAML"):
        check_recording(tmp_path / "recordings" / "b4")
