"""The views a user opens, in a real browser: Rerun's web viewer and the HTML report.

One headless Chromium session (Debian's ``chromium`` driven by PyPI's ``playwright``; never
``playwright install``) on the smoke suite's outputs, each recording with its own default
blueprint (what ``pipeline view`` shows):

* the report page renders at 1280 px without horizontal overflow, every figure loaded and
  captioned;
* the wall activity's simulate recording: in its 3D view (dark background, 3/4 of the
  width) the robot's meshes (white / grey shading) and the bricks (brick red) cover a share
  of the view;
* the plan recording of the suite's first planner failure, opened as its ``pipeline audit``
  command does (``pipeline view ACTIVITY/PLANNER --timeline plan_step --at S``): the stage's
  layout (its dark 3D view on the left 3/4: the blueprint file did not hand the layout to
  Rerun's automatic one) and the robot; the plan stopped there, so the view follows to the
  last step, the failure; a failure while carrying has the carried object logged (not
  cleared) at that step (read back from the .rrd: on screen a tile is as white as the
  robot's meshes);
* the demonstration's segment recording: its 3D view shows the path and the object.

Each robot's meshes cost the viewer up to a few minutes on 2 busy cores, so only one
simulate and one plan recording are opened. Seen while writing it: the time cursor of a
looping selection starts at the timeline's start (rerun 0.41's blueprint has no cursor
field, the web viewer ignores ``#when=`` on the proxy URL and refuses
``ViewerClient.set_time``), so only "following" puts it at a moment: the end. Slow; skipped
with the reason when chromium or playwright is absent (``.ci/run`` installs chromium).
"""

from __future__ import annotations

import os
import shlex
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
#: Least shares of the 3D view's pixels. Chosen on screenshots of the smoke *ceiling*
#: activity (not the one checked here; its tile is white, so the brick share was set from
#: the size of one brick on screen), well below what they showed, so camera and renderer
#: details do not matter.
MIN_DRAWN = 0.005
MIN_ROBOT = 0.01
MIN_BRICK = 0.0003
LOAD_TIMEOUT_S = 900.0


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


def _optimize(rrd: Path, out: Path) -> Path:
    """``rerun rrd optimize`` (same data; the viewer loads it about twice as fast)."""
    subprocess.run([_rerun_exe(), "rrd", "optimize", "--max-rows", "200000", "--max-size",
                    "64MiB", str(rrd), "-o", str(out)], check=True, capture_output=True,
                   timeout=300)
    return out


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
    """Pixel shares of the 3D view crop: ``background`` (the stage blueprints' dark view
    background), ``drawn`` (anything else), ``robot`` (neutral white / grey shading, the
    Panda's meshes), ``brick`` (brick red)."""
    from stages.common.scene import VIEW_BACKGROUND_RGB

    rgb = img[..., :3].astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    bright, spread = rgb.max(axis=-1), np.ptp(rgb, axis=-1)
    bg = np.abs(rgb - np.asarray(VIEW_BACKGROUND_RGB)).max(axis=-1) <= 12
    return {"background": float(bg.mean()), "drawn": float((~bg & (bright > 60)).mean()),
            "robot": float(((bright > 110) & (spread < 25)).mean()),
            "brick": float(((r > 110) & (r > g + 50) & (r > b + 50)).mean())}


def _view_crop(shot: np.ndarray) -> np.ndarray:
    """The stage blueprints' 3D view: the left 3/4, below its title bar, above the time
    panel (margins leave out the view's title, toolbar and edges)."""
    H, W = shot.shape[:2]
    return shot[int(0.09 * H):int(0.78 * H), int(0.02 * W):int(0.72 * W)]


def _wait_drawn(page, needs: dict[str, float], deadline_s: float, out_png: Path
                ) -> dict[str, float]:
    """Screenshot every 10 s until the 3D view shows its background and meets ``needs``
    (or the deadline); the last shares."""
    from PIL import Image

    t0 = time.monotonic()
    shares: dict[str, float] = {}
    while time.monotonic() - t0 < deadline_s:
        page.wait_for_timeout(10_000)
        try:
            page.screenshot(path=str(out_png), timeout=60_000)
        except Exception:  # noqa: BLE001 - the viewer is busy loading: try again
            continue
        shares = _shares(_view_crop(np.asarray(Image.open(out_png).convert("RGB"))))
        if shares["background"] >= 0.2 and all(shares[k] >= v for k, v in needs.items()):
            break
    return shares


def _carried_at(rrd: Path, entity: str, step: int) -> bool:
    """Whether the carried object (``entity``, logged at grasp, cleared at release) is
    drawn at ``step`` of ``plan_step``: its last row at or before the step is not a Clear."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(rrd).store().stream():
        if str(chunk.entity_path) == entity:
            for row in chunk.to_record_batch().to_pylist():
                t = row.get("plan_step")
                if t is not None and int(t) <= step:
                    cleared = any(k.startswith("Clear:") and v is not None
                                  for k, v in row.items())
                    rows.append((int(t), cleared))
    return bool(rows) and not max(rows)[1]


def _plan_failure_view(proj: Path, tmp_path: Path) -> tuple[list[Path], str]:
    """What the first planner failure's ``pipeline audit`` command opens (``pipeline view
    ACTIVITY/PLANNER --timeline plan_step --at S``), the recording optimized for loading;
    and the planner. A plan stopped by its failure ends there, so the view follows to its
    last step: the cursor is at the failure."""
    from pipeline import view
    from stages.report.audit import audit

    rows = [r for r in audit(proj, "smoke") if "--timeline plan_step" in r["view"]
            and r["plan_status"] == "failed"]
    assert rows, "the smoke suite has no planner failure (its baseline tile used to stop)"
    r = rows[0]
    words = shlex.split(r["view"])
    at = float(words[words.index("--at") + 1])
    cmd = view.command(proj, words[2], False, "plan_step", at)
    rrd, rbl = (Path(f) for f in cmd[1:])
    assert rrd == proj / f"outputs/plan/{r['activity']}/{r['planner']}.rrd" and rbl.suffix == ".rbl"
    if r["leg"] and str(r["leg"]).startswith("guide"):  # failed while carrying: still held
        assert _carried_at(rrd, f"/{r['planner']}/plan/tcp/carried", round(at)), r
    return [_optimize(rrd, tmp_path / "plan.rrd"), rbl], r["planner"]


@pytest.mark.slow(seconds=280)
@pytest.mark.timeout(2400)
def test_recordings_and_report_render_in_a_browser(smoke_reference: Path,
                                                    tmp_path: Path) -> None:
    if not Path(CHROMIUM).exists():
        _skip_loudly("chromium is not installed (apt-get install chromium; .ci/run does it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _skip_loudly("playwright is not installed (pip install -e '.[dev]')")
    proj = smoke_reference
    sim = proj / f"outputs/simulate/{ACTIVITY}/{PLANNER}.rrd"
    seg = proj / "outputs/segment/brick_demo_1.rrd"
    report = proj / "outputs/report/smoke/index.html"
    for f in (sim, seg, report):
        assert f.is_file(), f
    home = tmp_path / "home"
    home.mkdir()
    sim_opt = _optimize(sim, tmp_path / "sim.rrd")
    plan_files, _ = _plan_failure_view(proj, tmp_path)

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

            robot_and_brick = {"drawn": MIN_DRAWN, "robot": MIN_ROBOT, "brick": MIN_BRICK}
            for files, needs in (([sim_opt], robot_and_brick),
                                 (plan_files, {"drawn": MIN_DRAWN, "robot": MIN_ROBOT}),
                                 ([seg], {"drawn": MIN_DRAWN})):
                rrd = files[0]
                t0 = time.monotonic()
                viewer = Viewer(files, home)
                png = tmp_path / f"{rrd.stem}.png"
                try:
                    page.goto(viewer.url)
                    shares = _wait_drawn(page, needs, LOAD_TIMEOUT_S, png)
                finally:
                    viewer.close()
                print(f"{rrd.name}: 3D view pixel shares {shares} after "  # shown with -s
                      f"{time.monotonic() - t0:.0f} s")
                assert shares.get("background", 0.0) >= 0.2, ("3D view not shown", shares, png)
                for k, v in needs.items():
                    assert shares[k] >= v, (rrd.name, k, shares, png)
        finally:
            browser.close()
