"""Drive the record page in headless Chromium with IWER (tests and ``bench/bench_record.py``).

Needs the dev extra's ``playwright`` and a system Chromium (Debian's ``chromium``; browsers are
never downloaded). :func:`browser_problem` says why a browser cannot be used here, so tests can
skip with that reason.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

from stages.common.task import task_kind

#: Chromium flags: headless, no sandbox (root in CI), software WebGL, nothing phoned home.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader")
CHROMIUM_PATHS = ("/usr/bin/chromium", "/usr/bin/chromium-browser")

# A scripted right controller: minimum-jerk legs between world-frame via-points (object-centre
# positions: the grip starts at the object's centre), each with a duration and the squeeze
# state, a 0.3 mm 9 Hz tremor, then {done, save}. Time is the frame index / hz (with the
# virtual display clock the same as the emulated headset's time), or with ``realtime`` the
# page's clock (the demonstration lasts its duration however many frames are rendered).
_SCRIPT_JS = """
(spec) => {
  const legs = [];
  let t0 = 0;
  for (let k = 0; k + 1 < spec.vias.length; k++) {
    const t1 = t0 + spec.durs[k];
    legs.push({a: spec.vias[k], b: spec.vias[k + 1], t0, t1, sq: spec.squeeze[k]});
    t0 += spec.durs[k];
  }
  const end = t0;
  const start = performance.now();
  window.rec.script = (i) => {
    const t = spec.realtime ? (performance.now() - start) / 1000 : i / spec.hz;
    const leg = legs.find((l) => t < l.t1) || legs[legs.length - 1];
    const s = Math.min(1, Math.max(0, (t - leg.t0) / (leg.t1 - leg.t0)));
    const e = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5;
    const tr = 0.0003 * Math.sin(2 * Math.PI * 9 * t);
    const p = leg.a.map((v, j) => v + (leg.b[j] - v) * e + (j === 2 ? tr : 0));
    return {p, squeeze: leg.sq, done: t >= end, save: spec.save};
  };
  window.rec.scriptFrame = 0;
}
"""


def browser_problem() -> str | None:
    """Why the browser tests cannot run here (None when they can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return ("playwright is not installed (pip install -c constraints.txt -e '.[dev]'); "
                "the WebXR page is NOT tested")
    if not any(os.path.exists(p) for p in CHROMIUM_PATHS) and not shutil.which("chromium"):
        return ("no system Chromium (apt-get install chromium; .ci/run does it); the WebXR page "
                "is NOT tested")
    return None


@contextmanager
def chromium(viewport: tuple[int, int] = (960, 600)) -> Iterator[Any]:
    """A headless system-Chromium page (Playwright)."""
    from playwright.sync_api import sync_playwright

    exe = next((p for p in CHROMIUM_PATHS if os.path.exists(p)), shutil.which("chromium"))
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_FLAGS),
                                     headless=True)
        try:
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.errors = errors  # type: ignore[attr-defined]
            yield page
        finally:
            browser.close()


def open_session(page: Any, url: str, hz: int = 72, virtual_clock: bool = True,
                 timeout_ms: int = 60000) -> None:
    """Load the page with IWER at ``hz`` and enter the immersive-vr session."""
    q = f"&emulate=quest&hz={hz}" + ("&clock=virtual" if virtual_clock else "")
    page.goto(url + q)
    page.wait_for_function("window.rec && window.rec.ready", timeout=timeout_ms)
    page.click("#enter")
    page.wait_for_function("window.rec.session && window.rec.rendered > 2", timeout=timeout_ms)


def pick_and_place_vias(scene: Mapping[str, Any], lift_m: float = 0.15, arc_m: float = 0.25,
                        through: bool = False, hold_s: float = 0.6) -> dict[str, Any]:
    """Via-points of a scripted demonstration: pick at O1, lift, carry along an arc bulging
    ``arc_m`` away from the robot (a straight carry passes next to the Panda's base, where the
    transferred plan meets joint limits), over the goal, lower to 5 mm above it and release (it
    settles into the goal); with ``through``, carry it at the reference's height straight
    through the reference brick instead."""
    o1 = list(scene["O1"]["position_m"])
    o2 = list(scene["O2"]["position_m"])
    up = -lift_m if task_kind(scene["kind"]).in_frame else lift_m  # a tile goes up from below
    lift = [o1[0], o1[1], o1[2] + up]
    above = [o2[0], o2[1], o2[2] + up]
    near = [o2[0], o2[1], o2[2] + 0.005]
    if through:
        ref = list(scene["reference"]["position_m"])
        d = [ref[i] - o2[i] for i in range(3)]
        before = [ref[0] + d[0], ref[1] + d[1], ref[2] + 0.005]
        vias = [o1, o1, o1, lift, [before[0], before[1], lift[2]], before, near, near]
        durs = [hold_s, 0.3, 1.0, 1.6, 0.8, 2.0, hold_s]
        squeeze = [False, True, True, True, True, True, False]
    else:
        b = scene["base"]["position_m"]
        mid = [(o1[i] + o2[i]) / 2 for i in range(2)]
        r = max(((mid[0] - b[0]) ** 2 + (mid[1] - b[1]) ** 2) ** 0.5, 1e-9)
        arc = [mid[0] + arc_m * (mid[0] - b[0]) / r, mid[1] + arc_m * (mid[1] - b[1]) / r,
               (lift[2] + above[2]) / 2]
        vias = [o1, o1, o1, lift, arc, above, near, near]
        durs = [hold_s, 0.3, 1.0, 1.2, 1.2, 1.0, hold_s]
        squeeze = [False, True, True, True, True, True, False]
    return {"vias": vias, "durs": durs, "squeeze": squeeze}


def run_script(page: Any, spec: Mapping[str, Any], hz: int, save: bool = True,
               timeout_ms: int = 240000, realtime: bool = False) -> dict[str, Any] | None:
    """Run a scripted demonstration (:func:`pick_and_place_vias`) and, with ``save``, wait
    for the server's result (also left in ``window.rec.lastResult``)."""
    page.evaluate("() => { window.rec.lastResult = null; window.rec.shownAt = 0; }")
    page.evaluate(_SCRIPT_JS, {**spec, "hz": hz, "save": save, "realtime": realtime})
    if not save:
        page.wait_for_function("window.rec.script === null", timeout=timeout_ms)
        return None
    page.wait_for_function("window.rec.lastResult !== null && window.rec.shownAt > 0",
                           timeout=timeout_ms)
    return dict(page.evaluate("window.rec.lastResult"))


def stream_stats(page: Any) -> dict[str, Any]:
    """The page's counters: frames rendered / sent in the take, penetration, red frames."""
    return dict(page.evaluate("({rendered: rec.rendered, sent: rec.sent, penFrames: rec.penFrames,"
                              " maxPen: rec.maxPen, redFrames: rec.redFrames,"
                              " saveToShown_ms: rec.shownReal - rec.saveClickedReal})"))


def vias_duration_s(spec: Mapping[str, Any]) -> float:
    """How long a scripted demonstration lasts [s]."""
    durs: Sequence[float] = spec["durs"]
    return float(sum(durs))
