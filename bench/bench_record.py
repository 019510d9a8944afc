"""Benchmark: ``pipeline record`` in headless Chromium with IWER's emulated Quest 3.

1. Stream completeness, at 72 Hz and at 90 Hz: a 60 s scripted demonstration (pick, carry
   along an arc, place; slowed down to 60 s) on the emulated headset's display clock (every frame of
   the 60 s is rendered, however slowly: the page's clock advances 1/hz a frame), then "save";
   and a real-time run (``--realtime-seconds``, the frame loop paced by the wall clock at hz).
   Prints frames received by the server / frames rendered by the page (target >= 99 %),
   frames rendered / hz x duration (software WebGL on a shared 2-core machine does not keep
   72 Hz in real time) and whether the take was accepted.
2. Save -> segments shown: a 20 s demonstration at 72 Hz saved ``--takes`` times (after a
   6 s warm-up take, not reported: numba compiles the segment kernels on first use); the time
   from the "save" click to the first frame drawn after the result arrived (the page's wall
   clock), median and max, with the server's share (write + ingest + segment). Target < 2 s.

The scene is layout 1's (``wall_l1_straight_x``); takes go to a temporary folder.
Run: ``python bench/bench_record.py [--seconds 60] [--viewport 320x180]``;
``--screenshot docs/img/record.png`` takes the README's screenshot instead.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import config  # noqa: E402
from stages.record import emulate, server  # noqa: E402
from stages.record.scene import build_scene  # noqa: E402


def scaled(spec: dict, total_s: float) -> dict:
    """The scripted demonstration slowed down to last ``total_s`` (every leg in proportion:
    the object moves in most frames, the samples survive the ingest's cleaning)."""
    k = total_s / sum(spec["durs"])
    return {**spec, "durs": [d * k for d in spec["durs"]]}


def screenshot(cfg: dict, scene: dict, spec: dict, path: Path) -> None:
    """The page in the emulated headset after a saved take (segments and guiding poses)."""
    with tempfile.TemporaryDirectory(prefix="bench-record-") as tmp:
        srv = server.start(scene, cfg, Path(tmp))
        try:
            with emulate.chromium((1200, 700)) as page:
                emulate.open_session(page, srv.url, hz=72, virtual_clock=True)
                res = emulate.run_script(page, spec, 72)
                page.wait_for_timeout(500)
                path.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(path))
        finally:
            srv.stop()
    print(f"wrote {path} ({len(res['segments'])} segments shown)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--realtime-seconds", type=float, default=10.0)
    ap.add_argument("--takes", type=int, default=2)
    ap.add_argument("--skip-stream", action="store_true", help="Only the save -> shown part.")
    ap.add_argument("--viewport", default="320x180")
    ap.add_argument("--screenshot", type=Path, default=None,
                    help="Only take the README's screenshot (a saved take, emulated headset).")
    args = ap.parse_args()
    problem = emulate.browser_problem()
    if problem:
        sys.exit(f"bench_record: {problem}")
    vp = tuple(int(v) for v in args.viewport.split("x"))
    cfg = config.load(ROOT)
    scene = build_scene(cfg, layout="wall_l1_straight_x")
    base = emulate.pick_and_place_vias(scene)
    if args.screenshot is not None:
        screenshot(cfg, scene, base, args.screenshot)
        return
    with tempfile.TemporaryDirectory(prefix="bench-record-") as tmp:
        srv = server.start(scene, cfg, Path(tmp))
        try:
            print(f"stream completeness, {args.seconds:.0f} s emulated demonstration "
                  f"(viewport {vp[0]}x{vp[1]}, software WebGL)")
            for hz in () if args.skip_stream else (72, 90):
                for virtual, secs in ((True, args.seconds), (False, args.realtime_seconds)):
                    with emulate.chromium(vp) as page:  # type: ignore[arg-type]
                        emulate.open_session(page, srv.url, hz=hz, virtual_clock=virtual)
                        page.evaluate("() => { document.getElementById('retry').click(); }")
                        t0 = page.evaluate("performance.now()")
                        res = emulate.run_script(page, scaled(base, secs), hz,
                                                 realtime=not virtual, timeout_ms=1800000)
                        st = emulate.stream_stats(page)
                        span_s = (page.evaluate("rec.saveClickedAt") - t0) / 1e3
                    clock = "emulated display clock" if virtual else "real time"
                    print(f"  {hz} Hz, {clock}, {span_s:.1f} s: received {res['received']} / "
                          f"rendered {res['rendered']} = "
                          f"{100 * res['received'] / max(res['rendered'], 1):.2f} %; "
                          f"rendered {st['rendered']} = {100 * st['rendered'] / (hz * span_s):.1f}"
                          f" % of {hz} Hz; saved: "
                          + (f"{len(res['segments'])} segments" if res["ok"]
                             else f"refused ({res['error'][-90:]})"))
            print("save -> segments shown, 20 s demonstration at 72 Hz")
            shown, server_s = [], []
            with emulate.chromium(vp) as page:  # type: ignore[arg-type]
                emulate.open_session(page, srv.url, hz=72, virtual_clock=True)
                for i in range(args.takes + 1):
                    page.evaluate("() => { document.getElementById('retry').click(); }")
                    res = emulate.run_script(page, scaled(base, 20.0 if i else 6.0), 72,
                                             timeout_ms=1800000)
                    st = emulate.stream_stats(page)
                    if not res["ok"]:
                        sys.exit(f"bench_record: take refused: {res['error']}")
                    if i == 0:
                        print(f"  warm-up take (not reported): {st['saveToShown_ms']:.0f} ms")
                        continue
                    shown.append(st["saveToShown_ms"] / 1e3)
                    server_s.append(res["check_s"])
                    print(f"  take {i}: {res['samples']} samples, {len(res['segments'])} "
                          f"segments: shown after {shown[-1]:.3f} s (server {server_s[-1]:.3f} s)")
            print(f"  median {statistics.median(shown):.3f} s, max {max(shown):.3f} s "
                  f"(target < 2 s); server median {statistics.median(server_s):.3f} s")
        finally:
            srv.stop()


if __name__ == "__main__":
    main()
