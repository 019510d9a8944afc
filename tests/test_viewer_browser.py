"""The views a user opens, in a real browser: Rerun's web viewer and the HTML report.

One headless Chromium session (Debian's ``chromium`` driven by PyPI's ``playwright``; never
``playwright install``) on the smoke suite's outputs:

* the report page renders at 1280 px without horizontal overflow, every figure loaded and
  captioned;
* the wall activity's instances and simulate recordings (one recording id, merged into one
  file) open in Rerun's web viewer. A test blueprint, sent to the viewer over gRPC, splits
  the 3D scene in two views on a black background: one draws only the robot (its meshes
  and transforms), the other only the objects (bricks, goal ghosts, piles, instances view).
  Each must cover a share of its view: the robot and the objects are on screen;
* the demonstration's segment recording shows the demonstrated path and object.

The plan recording uses the same robot and box helpers (stages.common.scene) and is left out:
each robot's meshes cost the viewer about a minute on 2 cores. Slow (45-300 s per load on the
software rasterizer); skipped with the reason when chromium or playwright is absent
(``.ci/run`` installs chromium).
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
#: Least share of a view's pixels that must be drawn (not the black background). Chosen on
#: screenshots of the smoke *ceiling* activity (not the one checked here), well below what
#: they showed, so camera and renderer details do not matter.
MIN_DRAWN = 0.005
LOAD_TIMEOUT_S = 600.0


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


def _views_blueprint(views: list[tuple[str, list[str]]]):
    """A test blueprint: one 3D view per (name, contents), side by side, black background."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(*[rrb.Spatial3DView(name=n, origin="/", contents=c,
                                           background=rrb.Background(color=[0, 0, 0]))
                         for n, c in views]),
        collapse_panels=True)


def _send_blueprint(viewer: Viewer, recording_id: str, bp) -> None:
    """Make ``bp`` the active blueprint of the viewer (it beats the files' defaults)."""
    import rerun as rr

    from pipeline.artifacts import RERUN_APP_ID

    rec = rr.RecordingStream(RERUN_APP_ID, recording_id=recording_id)
    rec.connect_grpc(f"rerun+http://127.0.0.1:{viewer.grpc}/proxy")
    rec.send_blueprint(bp, make_active=True, make_default=False)
    rec.flush()
    rec.disconnect()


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


def _drawn_share(img: np.ndarray) -> float:
    """Share of a crop's pixels drawn on the black background; 0 unless at least a third of
    the crop is that background (so the welcome page or a light default layout never
    passes: only the test blueprint's black 3D views count)."""
    bright = img[..., :3].astype(int).max(axis=-1)
    if (bright < 25).mean() < 0.33:
        return 0.0
    return float((bright > 40).mean())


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


def _wait_drawn(page, k: int, deadline_s: float, out_png: Path,
                resend=None) -> list[float]:
    """Screenshot every 10 s until every one of the ``k`` views is drawn (or the deadline);
    ``resend()`` re-sends the test blueprint each round (files may still be loading theirs)."""
    from PIL import Image

    t0 = time.monotonic()
    shares: list[float] = []
    while time.monotonic() - t0 < deadline_s:
        page.wait_for_timeout(10_000)
        if resend is not None:
            resend()
        try:
            page.screenshot(path=str(out_png), timeout=60_000)
        except Exception:  # noqa: BLE001 - the viewer is busy loading: try again
            continue
        shot = np.asarray(Image.open(out_png).convert("RGB"))
        shares = [_drawn_share(c) for c in _view_crops(shot, k)]
        if all(v >= MIN_DRAWN for v in shares):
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
           proj / f"outputs/simulate/{ACTIVITY}/{PLANNER}.rrd"]
    demo = proj / "outputs/segment/brick_demo_1.rrd"
    report = proj / "outputs/report/smoke/index.html"
    for f in [*act, demo, report]:
        assert f.is_file(), f
    home = tmp_path / "home"
    home.mkdir()
    root = f"/{PLANNER}/sim"
    act_bp = _views_blueprint([
        ("robot", [f"/{PLANNER}/panda_sim/**", f"{root}/robot_base", f"{root}/robot_tf/**",
                   f"{root}/robot_tf_static/**"]),
        ("objects", [f"{root}/objects/**", f"{root}/goals", f"{root}/static", "/world/**"])])
    demo_bp = _views_blueprint([("segment", ["/world/segment/**", "/world/object/**"])])
    merged_act = _merge(act, tmp_path / "activity.rrd")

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

            for files, rid, bp, names in (
                    ([merged_act], ACTIVITY, act_bp, ("robot", "objects")),
                    ([demo], "brick_demo_1", demo_bp, ("segment",))):
                viewer = Viewer(files, home)
                try:
                    page.goto(viewer.url)
                    png = tmp_path / f"{rid}.png"
                    shares = _wait_drawn(page, len(names), LOAD_TIMEOUT_S, png,
                                         resend=lambda v=viewer, r=rid, b=bp:
                                         _send_blueprint(v, r, b))
                finally:
                    viewer.close()
                assert len(shares) == len(names), ("no screenshot", png)
                for name, share in zip(names, shares, strict=True):
                    assert share >= MIN_DRAWN, (name, share, png)
        finally:
            browser.close()
