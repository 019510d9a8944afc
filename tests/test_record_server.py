"""The record server without a browser: 127.0.0.1 only, the token on every route but the
static files, the WebSocket protocol (begin, frames, save) writing a checked recording, and
--lan serving HTTPS with a certificate made at start-up."""

from __future__ import annotations

import asyncio
import ssl
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from pipeline import config
from pipeline.errors import InputError
from stages.record import server
from stages.record.scene import build_scene

sys.path.insert(0, str(Path(__file__).parent))
from test_record_take import scripted_take  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cfg() -> dict:
    return config.load(ROOT)


@pytest.fixture(scope="module")
def scene(cfg: dict) -> dict:
    return build_scene(cfg, layout="wall_l1_straight_x")


def status(url: str, ctx: ssl.SSLContext | None = None) -> int:
    try:
        with urllib.request.urlopen(url, timeout=10, context=ctx) as r:
            return int(r.status)
    except urllib.error.HTTPError as e:
        return int(e.code)


def test_local_only_and_token_required(cfg: dict, scene: dict, tmp_path: Path) -> None:
    srv = server.start(scene, cfg, tmp_path)
    try:
        assert srv.url.startswith("http://127.0.0.1:")
        base = f"http://127.0.0.1:{srv.port}"
        assert status(srv.url) == 200
        assert status(f"{base}/") == 403
        assert status(f"{base}/?token=wrong") == 403
        assert status(f"{base}/api/scene") == 403
        assert status(f"{base}/ws") == 403
        assert status(f"{base}/api/scene?token={srv.token}") == 200
        assert status(f"{base}/static/vendor/three/three.module.js") == 200
        assert status(f"{base}/static/vendor/iwer/iwer.module.min.js") == 200
    finally:
        srv.stop()


def test_websocket_take_is_saved_and_checked(cfg: dict, scene: dict, tmp_path: Path) -> None:
    import aiohttp

    rows = scripted_take(scene)
    srv = server.start(scene, cfg, tmp_path, name="ws_take")

    async def go() -> dict:
        async with aiohttp.ClientSession() as s:
            async with s.ws_connect(f"http://127.0.0.1:{srv.port}/ws?token={srv.token}") as ws:
                await ws.send_json({"type": "begin", "device": "unit test", "rate_hz": 72})
                assert (await ws.receive_json())["type"] == "begun"
                for r in rows:
                    await ws.send_json(r.tolist())
                await ws.send_json({"type": "save", "rendered": len(rows)})
                return await ws.receive_json(timeout=120)

    try:
        out = asyncio.run(go())
    finally:
        srv.stop()
    assert out["ok"], out.get("error")
    assert out["received"] == out["rendered"] == len(rows)
    assert out["name"] == "ws_take" and (tmp_path / "ws_take" / "recording.toml").is_file()
    assert srv.saved and srv.saved[0]["name"] == "ws_take"


def test_existing_name_refused_before_serving(cfg: dict, scene: dict, tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="exists already"):
        server.start(scene, cfg, tmp_path, name="taken")


def test_lan_serves_https_with_a_fresh_certificate(cfg: dict, scene: dict, tmp_path: Path
                                                   ) -> None:
    srv = server.start(scene, cfg, tmp_path, lan=True)
    try:
        assert srv.url.startswith("https://") and f"token={srv.token}" in srv.url
        ctx = ssl.create_default_context()
        ctx.check_hostname = False
        ctx.verify_mode = ssl.CERT_NONE
        assert status(f"https://127.0.0.1:{srv.port}/?token={srv.token}", ctx) == 200
        assert status(f"https://127.0.0.1:{srv.port}/", ctx) == 403
    finally:
        srv.stop()


@pytest.mark.parametrize("args, msg", [
    (["--layout", "nope"], "unknown layout 'nope'"),
    (["--layout", "wall_l1_straight_x", "--task", "tile"], "not 'tile'"),
    (["--name", "brick_demo_1", "--port", "0"], "exists already"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args: list[str], msg: str) -> None:
    from click.testing import CliRunner

    from pipeline.cli import cli

    r = CliRunner().invoke(cli, ["--root", str(ROOT), "record", *args])
    assert r.exit_code == 2 and msg in r.output and r.output.count("\n") == 1, r.output
