"""Benchmark: ``pipeline record`` in headless Chromium with IWER's emulated Quest 3.

1. Stream completeness: a 60 s scripted demonstration (pick, carry along an arc, place, with
   long holds) on the display clock of an emulated headset at 72 Hz and at 90 Hz (real time:
   the page's frame loop runs at that rate), then "save". Prints frames received by the server /
   frames rendered by the page (target >= 99 %) and, for information, frames rendered / the
   nominal count (rate x duration: software WebGL on a shared machine may not keep 90 Hz).
2. Save -> segments shown: a 20 s demonstration saved 3 times (a warm-up take first, not
   reported: numba compiles the segment kernels on first use); the time from the "save" click
   to the first frame drawn after the result arrived (the page's wall clock), median and max,
   with the server's share (write + ingest + segment). Target < 2 s.

The scene is layout 1's (``wall_l1_straight_x``); takes go to a temporary folder.
Run: ``python bench/bench_record.py [--seconds 60] [--viewport 960x540]``.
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
    """The scripted demonstration stretched to ``total_s`` (the holds take the extra time)."""
    durs = list(spec["durs"])
    extra = total_s - sum(durs)
    if extra > 0:
        durs[0] += extra / 2
        durs[-1] += extra / 2
    return {**spec, "durs": durs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--viewport", default="960x540")
    args = ap.parse_args()
    problem = emulate.browser_problem()
    if problem:
        sys.exit(f"bench_record: {problem}")
    vp = tuple(int(v) for v in args.viewport.split("x"))
    cfg = config.load(ROOT)
    scene = build_scene(cfg, layout="wall_l1_straight_x")
    base = emulate.pick_and_place_vias(scene)
    with tempfile.TemporaryDirectory(prefix="bench-record-") as tmp:
        srv = server.start(scene, cfg, Path(tmp))
        try:
            print(f"stream completeness, {args.seconds:.0f} s emulated demonstration "
                  f"(viewport {vp[0]}x{vp[1]}, software WebGL)")
            for hz in (72, 90):
                with emulate.chromium(vp) as page:  # type: ignore[arg-type]
                    emulate.open_session(page, srv.url, hz=hz, virtual_clock=False)
                    page.evaluate("() => { document.getElementById('retry').click(); }")
                    spec = scaled(base, args.seconds)
                    t0 = page.evaluate("performance.now()")
                    res = emulate.run_script(page, spec, hz)
                    st = emulate.stream_stats(page)
                    wall_s = (page.evaluate("rec.saveClickedAt") - t0) / 1e3
                nominal = hz * wall_s
                print(f"  {hz} Hz: received {res['received']} / rendered {res['rendered']} = "
                      f"{100 * res['received'] / max(res['rendered'], 1):.2f} %  "
                      f"(rendered {st['rendered']} in {wall_s:.1f} s = "
                      f"{100 * st['rendered'] / nominal:.1f} % of {hz} Hz; "
                      f"saved ok={res['ok']}, {len(res.get('segments', []))} segments)")
            print("save -> segments shown, 20 s demonstration at 72 Hz")
            shown, server_s = [], []
            with emulate.chromium(vp) as page:  # type: ignore[arg-type]
                emulate.open_session(page, srv.url, hz=72, virtual_clock=True)
                for i in range(4):
                    page.evaluate("() => { document.getElementById('retry').click(); }")
                    res = emulate.run_script(page, scaled(base, 20.0), 72)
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
