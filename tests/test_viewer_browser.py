"""The views a user opens, in a real browser: Rerun's web viewer and the HTML report.

One headless Chromium session (Debian's ``chromium`` driven by PyPI's ``playwright``; never
``playwright install``) on the smoke suite's outputs:

* the wall activity's recordings (instances, plan, simulate of ``sclerp_sew``: one recording
  id, merged into one file) open in Rerun's web viewer with a blueprint of one 3D view per
  stage; in each view the screenshot must show the robot (light-grey mesh pixels; the
  instances view has no robot) and the bricks (brick-red pixels) on the viewer's dark
  background;
* the demonstration's ingest and segment recordings, merged likewise, show the demonstrated
  object in their 3D views;
* the report page renders at 1280 px without horizontal overflow, every figure loaded and
  captioned.

Slow (the viewer needs 45-140 s per recording on 2 cores on the software rasterizer); skipped
with the reason when chromium or playwright is absent (``.ci/run`` installs chromium).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--ignore-gpu-blocklist", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 900}
ACTIVITY = "smoke_wall-brick_demo_1"
PLANNER = "sclerp_sew"
#: Thresholds on the share of a view's pixels. Chosen by looking at screenshots of the
#: smoke *ceiling* activity (not checked here); generous so renderer details do not matter.
MIN_DRAWN = 0.01      # anything not background
MIN_ROBOT = 0.002     # light-grey / white mesh pixels
MIN_BRICK = 0.0005    # brick-red pixels
LOAD_TIMEOUT_S = 420.0


def _skip_loudly(reason: str) -> None:
    warnings.warn(f"browser views NOT checked: {reason}", stacklevel=2)
    pytest.skip(reason)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rerun_exe() -> str:
    try:
        import rerun_cli
    except ImportError:  # pragma: no cover - rerun-sdk always ships it
        return shutil.which("rerun") or "rerun"
    return str(Path(rerun_cli.__file__).with_name("rerun"))


def _merge(files: list[Path], out: Path) -> Path:
    subprocess.run([_rerun_exe(), "rrd", "merge", *map(str, files), "-o", str(out)],
                   check=True, capture_output=True, timeout=300)
    opt = out.with_name(out.stem + "_opt.rrd")
    subprocess.run([_rerun_exe(), "rrd", "optimize", "--max-rows", "200000", "--max-size",
                    "64MiB", str(out), "-o", str(opt)], check=True, capture_output=True,
                   timeout=300)
    return opt


def _grid_blueprint(path: Path, views: list[tuple[str, list[str]]], timeline: str) -> Path:
    """A test blueprint: one 3D view per (name, contents), side by side, panels collapsed."""
    import rerun.blueprint as rrb

    from pipeline.artifacts import RERUN_APP_ID

    bp = rrb.Blueprint(
        rrb.Horizontal(*[rrb.Spatial3DView(name=n, origin="/", contents=c) for n, c in views]),
        rrb.TimePanel(timeline=timeline), collapse_panels=True)
    bp.save(RERUN_APP_ID, str(path))
    return path


class Viewer:
    """``rerun FILES --web-viewer`` on free ports (the binary itself, so stopping frees them)."""

    def __init__(self, files: list[Path], home: Path) -> None:
        self.grpc, self.web = _free_port(), _free_port()
        env = dict(os.environ, HOME=str(home), BROWSER="true", CI="true",
                   RERUN_TELEMETRY="0")
        self.proc = subprocess.Popen(
            [_rerun_exe(), *map(str, files), "--web-viewer", "--bind", "127.0.0.1",
             "--port", str(self.grpc), "--web-viewer-port", str(self.web),
             "--hide-welcome-screen"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:  # until the web server answers
            if self.proc.poll() is not None:
                raise RuntimeError(f"the rerun viewer exited with {self.proc.returncode}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.web)) == 0:
                    break
            time.sleep(0.5)

    @property
    def url(self) -> str:
        proxy = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{self.grpc}%2Fproxy"
        return f"http://127.0.0.1:{self.web}/?url={proxy}&renderer=webgl"

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _shares(img: np.ndarray) -> dict[str, float]:
    """Pixel shares of one view's crop: drawn (not the dark background), robot-grey, brick."""
    rgb = img[..., :3].astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    bright = rgb.max(axis=-1)
    drawn = bright > 70
    grey = (bright > 150) & (np.ptp(rgb, axis=-1) < 30)
    brick = (r > 120) & (r > g + 50) & (r > b + 50)
    n = float(drawn.size)
    return {"drawn": drawn.sum() / n, "robot": grey.sum() / n, "brick": brick.sum() / n}


def _view_crops(shot: np.ndarray, k: int) -> list[np.ndarray]:
    """``k`` side-by-side views: the middle of each column, below the top bar and above the
    time panel (the margins leave out titles, toolbars and the time panel)."""
    H, W = shot.shape[:2]
    top, bottom = int(0.08 * H), int(0.78 * H)
    out = []
    for i in range(k):
        x0, x1 = int(W * i / k), int(W * (i + 1) / k)
        pad = int(0.06 * (x1 - x0))
        out.append(shot[top:bottom, x0 + pad:x1 - pad])
    return out


def _wait_drawn(page, k: int, needs: list[dict[str, float]], deadline_s: float,
                out_png: Path) -> list[dict[str, float]]:
    """Screenshot every 10 s until every view meets its needs (or the deadline)."""
    from PIL import Image

    t0 = time.monotonic()
    shares: list[dict[str, float]] = []
    while time.monotonic() - t0 < deadline_s:
        page.wait_for_timeout(10_000)
        page.screenshot(path=str(out_png))
        shot = np.asarray(Image.open(out_png).convert("RGB"))
        shares = [_shares(c) for c in _view_crops(shot, k)]
        if all(all(s[key] >= v for key, v in need.items())
               for s, need in zip(shares, needs, strict=True)):
            break
    return shares


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_recordings_and_report_render_in_a_browser(smoke_reference: Path,
                                                    tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        _skip_loudly("chromium is not installed (apt-get install chromium; .ci/run does it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _skip_loudly("playwright is not installed (pip install -e '.[dev]')")
    proj = smoke_reference
    act = [proj / f"outputs/instances/{ACTIVITY}.rrd",
           proj / f"outputs/plan/{ACTIVITY}/{PLANNER}.rrd",
           proj / f"outputs/simulate/{ACTIVITY}/{PLANNER}.rrd"]
    demo = [proj / "outputs/ingest/brick_demo_1.rrd", proj / "outputs/segment/brick_demo_1.rrd"]
    report = proj / "outputs/report/smoke/index.html"
    for f in [*act, *demo, report]:
        assert f.is_file(), f
    home = tmp_path / "home"
    home.mkdir()
    act_bp = _grid_blueprint(tmp_path / "act.rbl", [
        ("instances", ["/world/**"]),
        ("plan", [f"/{PLANNER}/plan/**", f"/{PLANNER}/panda_plan/**"]),
        ("simulate", [f"/{PLANNER}/sim/**", f"/{PLANNER}/panda_sim/**"])], "plan_step")
    demo_bp = _grid_blueprint(tmp_path / "demo.rbl", [
        ("ingest", ["/world/clean/**", "/world/object/**", "/world/scene/**"]),
        ("segment", ["/world/segment/**", "/world/object/**"])], "demo_time")
    merged_act = _merge(act, tmp_path / "activity.rrd")
    merged_demo = _merge(demo, tmp_path / "demo.rrd")

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            # the report first (fast): no horizontal overflow, figures loaded and captioned
            page.goto(report.as_uri())
            dims = page.evaluate("""() => ({
                scroll: document.documentElement.scrollWidth, inner: window.innerWidth,
                imgs: [...document.images].map(i => i.naturalWidth),
                captions: document.querySelectorAll('figure figcaption').length,
                widest: Math.max(...[...document.querySelectorAll('table')].map(
                    t => t.getBoundingClientRect().right))})""")
            assert dims["scroll"] <= dims["inner"], dims
            assert dims["widest"] <= dims["inner"], dims
            assert dims["imgs"] and all(w > 0 for w in dims["imgs"]), dims
            assert dims["captions"] == len(dims["imgs"]), dims

            # the wall activity: instances, plan, simulate side by side
            viewer = Viewer([merged_act, act_bp], home)
            try:
                page.goto(viewer.url)
                needs = [{"drawn": MIN_DRAWN, "brick": MIN_BRICK},
                         {"drawn": MIN_DRAWN, "robot": MIN_ROBOT, "brick": MIN_BRICK},
                         {"drawn": MIN_DRAWN, "robot": MIN_ROBOT, "brick": MIN_BRICK}]
                shares = _wait_drawn(page, 3, needs, LOAD_TIMEOUT_S, tmp_path / "activity.png")
            finally:
                viewer.close()
            for name, s, need in zip(("instances", "plan", "simulate"), shares, needs,
                                     strict=True):
                for key, v in need.items():
                    assert s[key] >= v, (name, key, s, tmp_path / "activity.png")

            # the demonstration: ingest and segment side by side
            viewer = Viewer([merged_demo, demo_bp], home)
            try:
                page.goto(viewer.url)
                needs = [{"drawn": MIN_DRAWN}, {"drawn": MIN_DRAWN}]
                shares = _wait_drawn(page, 2, needs, LOAD_TIMEOUT_S, tmp_path / "demo.png")
            finally:
                viewer.close()
            for name, s in zip(("ingest", "segment"), shares, strict=True):
                assert s["drawn"] >= MIN_DRAWN, (name, s, tmp_path / "demo.png")
        finally:
            browser.close()
