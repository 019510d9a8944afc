"""pipeline record in a real browser: headless system Chromium (Playwright) with IWER's
emulated Quest 3. A scripted controller makes the demonstration; the saved folder goes through
the ingest and segment checks, and (slow) the real pipeline plans and simulates a short
layout-1 wall from it. Skips LOUDLY when no browser is available."""

from __future__ import annotations

import csv
import shutil
import tomllib
from pathlib import Path

import pytest
from conftest import run_suite_subprocess

from pipeline import config
from stages.record import emulate, server
from stages.record.scene import build_scene

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = emulate.browser_problem()
pytestmark = pytest.mark.skipif(PROBLEM is not None, reason=f"BROWSER TESTS SKIPPED: {PROBLEM}")
HZ = 72
VIEWPORT = (480, 300)  # small: software rendering cost, not what is tested


@pytest.fixture(scope="module")
def cfg() -> dict:
    return config.load(ROOT)


@pytest.fixture(scope="module")
def layout1_scene(cfg: dict) -> dict:
    return build_scene(cfg, layout="wall_l1_straight_x")


def record(cfg: dict, scene: dict, recordings: Path, through: bool) -> tuple[dict, dict]:
    srv = server.start(scene, cfg, recordings)
    try:
        with emulate.chromium(VIEWPORT) as page:
            emulate.open_session(page, srv.url, hz=HZ, virtual_clock=True)
            spec = emulate.pick_and_place_vias(scene, through=through)
            result = emulate.run_script(page, spec, HZ)
            stats = emulate.stream_stats(page)
            assert not page.errors, page.errors
    finally:
        srv.stop()
    return result, stats


@pytest.mark.slow(seconds=76)
def test_pick_and_place_in_vr_becomes_a_wall(cfg: dict, layout1_scene: dict,
                                             tmp_path: Path) -> None:
    project = tmp_path / "project"
    (project / "recordings").mkdir(parents=True)
    result, stats = record(cfg, layout1_scene, project / "recordings", through=False)
    assert result["ok"], result.get("error")
    # every rendered frame reached the server, and the saved stream holds them all
    assert result["received"] == result["rendered"] == stats["rendered"] > 0.9 * HZ * 5
    folder = Path(result["folder"])
    with (folder / "object_pose.csv").open() as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    assert len(rows) - 1 == result["received"]
    side = tomllib.loads((folder / "recording.toml").read_text())
    assert side["synthetic"] is False and side["generator"]["rate_hz"] == HZ
    assert "emulated" in side["generator"]["device"]
    # lift, carry, lower (and the settle): a plausible number of constant-screw segments
    assert 3 <= len(result["segments"]) <= 10, [s["kind"] for s in result["segments"]]
    assert {g["object"] for g in result["guiding"]} == {"O1", "O2"}
    assert result["penetration"]["frames"] == stats["penFrames"] == 0
    # the real pipeline on this recording alone: a short layout-1 wall (2 bricks)
    name = folder.name
    shutil.copy(ROOT / "pipeline.toml", project / "pipeline.toml")
    with (project / "pipeline.toml").open("a") as f:
        f.write(f'\n[suites.vr]\ndescription = "the VR take on a short layout-1 wall"\n'
                f'[[suites.vr.activities]]\nname = "vr_wall"\nrecording = "{name}"\n'
                f'layout = "wall_smoke_short"\nplanners = ["sclerp_sew"]\n')
    run_suite_subprocess(project, "vr")
    from stages.simulate.io import read_results

    res = read_results(project / "outputs/simulate/vr_wall/sclerp_sew.mcap")
    placed = [r for r in res if r.status == "success"]
    assert len(res) == 2 and len(placed) >= 1, [(r.status, r.reason) for r in res]


@pytest.mark.slow(seconds=58)
def test_pushing_through_the_reference_is_shown_and_recorded(cfg: dict, layout1_scene: dict,
                                                             tmp_path: Path) -> None:
    result, stats = record(cfg, layout1_scene, tmp_path, through=True)
    # shown: the object was drawn red on those frames; recorded: in the stream and sidecar
    assert stats["redFrames"] == stats["penFrames"] > 10
    pen = result["penetration"]
    assert pen["frames"] == stats["penFrames"] and pen["max_m"] > 0.02
    folder = Path(result["folder"])
    with (folder / "object_pose.csv").open() as f:
        rows = [r for r in csv.DictReader(r for r in f if not r.startswith("#"))]
    assert sum(float(r["penetration_m"]) > 0.001 for r in rows) == pen["frames"]
    side = tomllib.loads((folder / "recording.toml").read_text())
    assert side["generator"]["penetration_frames"] == pen["frames"]
    assert side["generator"]["penetration_max_m"] == pytest.approx(pen["max_m"], abs=1e-6)
