"""The thin aiohttp shell of ``pipeline record``: serves the WebXR page and takes the stream.

Routes (every one but the static files needs the run's one-time ``token``):

- ``GET /?token=T[&emulate=quest][&hz=72|90]``: the page (``static/index.html``).
- ``GET /static/...``: the page's code and the vendored three.js / IWER builds.
- ``GET /api/scene?token=T``: the task scene (:func:`stages.record.scene.build_scene`).
- ``GET /ws?token=T``: the WebSocket. Client messages are JSON: ``{"type": "begin",
  "device", "rate_hz"}`` starts a take, a bare 9-number array is one frame (see
  :mod:`stages.record.take`), ``{"type": "save", "rendered", "name"?}`` saves the take
  (frames sent before it have all arrived: one ordered stream) and answers ``{"type":
  "result", ...}`` with the frames received; ``{"type": "retry"}`` drops the take.

Nothing listens beyond 127.0.0.1 unless ``lan`` (then HTTPS with a self-signed certificate made
at start-up).
"""

from __future__ import annotations

import asyncio
import json
import secrets
import socket
import ssl
import subprocess
import tempfile
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.errors import InputError, PipelineError

STATIC_DIR = Path(__file__).resolve().parent / "static"


@dataclass
class Take:
    """The frames of the take being recorded on one connection."""

    device: str = "unknown"
    rate_hz: float = 0.0
    frames: list[list[float]] = field(default_factory=list)
    started_s: float = 0.0


@dataclass
class RecordServer:
    """A running record server (see :func:`start`)."""

    url: str
    port: int
    token: str
    recordings: Path
    saved: list[dict[str, Any]]
    _loop: asyncio.AbstractEventLoop
    _runner: Any
    _thread: threading.Thread | None = None

    def stop(self) -> None:
        """Shut the server down (idempotent)."""
        if self._loop.is_closed():
            return
        fut = asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop)
        fut.result(timeout=10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=10)


def make_app(scene: Mapping[str, Any], cfg: Mapping[str, Any], recordings: Path, token: str,
             name: str | None, saved: list[dict[str, Any]]) -> Any:
    """The aiohttp application (no I/O until it is run)."""
    from aiohttp import WSMsgType, web

    from stages.record.take import as_frames, save_take

    names = iter([name] + [f"{name}_{i}" for i in range(2, 1000)]) if name else None

    def authorised(request: web.Request) -> None:
        if not secrets.compare_digest(request.query.get("token", ""), token):
            raise web.HTTPForbidden(text="missing or wrong token: use the URL pipeline record "
                                         "printed")

    async def index(request: web.Request) -> web.StreamResponse:
        authorised(request)
        return web.FileResponse(STATIC_DIR / "index.html",
                                headers={"Cache-Control": "no-store"})

    async def scene_json(request: web.Request) -> web.Response:
        authorised(request)
        return web.json_response(dict(scene))

    async def ws_handler(request: web.Request) -> web.WebSocketResponse:
        authorised(request)
        ws = web.WebSocketResponse(max_msg_size=1 << 20, heartbeat=30)
        await ws.prepare(request)
        take: Take | None = None
        async for msg in ws:
            if msg.type != WSMsgType.TEXT:
                continue
            data = json.loads(msg.data)
            if isinstance(data, list):
                if take is not None:
                    take.frames.append(data)
                continue
            kind = data.get("type")
            if kind == "begin":
                take = Take(device=str(data.get("device", "unknown"))[:200],
                            rate_hz=float(data.get("rate_hz") or 0.0), started_s=time.time())
                await ws.send_json({"type": "begun"})
            elif kind == "retry":
                take = None
                await ws.send_json({"type": "retried"})
            elif kind == "save":
                t0 = time.perf_counter()
                received = len(take.frames) if take else 0
                base = {"type": "result", "received": received,
                        "rendered": int(data.get("rendered", 0))}
                if take is None or received < 2:
                    await ws.send_json(base | {"ok": False, "error": "nothing recorded yet: "
                                               "grab the object and move it first"})
                    continue
                want = data.get("name") or (next(names) if names else None)
                try:
                    frames = as_frames(take.frames, "stream")
                    out = await asyncio.get_running_loop().run_in_executor(
                        None, save_take, recordings, scene, frames, cfg, take.device,
                        take.rate_hz, want)
                except PipelineError as exc:
                    out = {"ok": False, "error": str(exc)}
                out = base | out | {"check_s": round(time.perf_counter() - t0, 4)}
                if out.get("ok"):
                    saved.append(out)
                    take = None
                await ws.send_json(out)
        return ws

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/api/scene", scene_json)
    app.router.add_get("/ws", ws_handler)
    app.router.add_static("/static/", STATIC_DIR, show_index=False)
    return app


def lan_address() -> str:
    """This machine's address on the LAN (the interface of the default route; no packet sent)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("10.255.255.255", 1))
        return str(s.getsockname()[0])
    except OSError:
        return "127.0.0.1"
    finally:
        s.close()


def self_signed_context(host: str, workdir: Path) -> ssl.SSLContext:
    """A TLS context with a certificate made now (``cryptography`` if installed, else the
    ``openssl`` command line)."""
    cert, key = workdir / "cert.pem", workdir / "key.pem"
    try:
        import datetime as dt
        import ipaddress

        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        k = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "pipeline record")])
        now = dt.datetime.now(dt.UTC)
        alt = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address(host))]
        c = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
             .public_key(k.public_key()).serial_number(x509.random_serial_number())
             .not_valid_before(now - dt.timedelta(minutes=5))
             .not_valid_after(now + dt.timedelta(days=1))
             .add_extension(x509.SubjectAlternativeName(alt), critical=False)
             .sign(k, hashes.SHA256()))
        cert.write_bytes(c.public_bytes(serialization.Encoding.PEM))
        key.write_bytes(k.private_bytes(serialization.Encoding.PEM,
                                        serialization.PrivateFormat.PKCS8,
                                        serialization.NoEncryption()))
    except ImportError:
        r = subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes",
                            "-days", "1", "-subj", "/CN=pipeline record",
                            "-addext", f"subjectAltName=DNS:localhost,IP:{host}",
                            "-keyout", str(key), "-out", str(cert)],
                           capture_output=True, text=True, check=False)
        if r.returncode != 0:
            raise PipelineError("--lan needs the 'cryptography' package or the openssl "
                                f"command to make a certificate: {r.stderr.strip()[:200]}"
                                ) from None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    ctx.load_cert_chain(cert, key)
    return ctx


def start(scene: Mapping[str, Any], cfg: Mapping[str, Any], recordings: Path, port: int = 0,
          lan: bool = False, name: str | None = None, background: bool = True) -> RecordServer:
    """Start the server; ``background`` runs its event loop in a daemon thread.

    Args:
        scene: the task scene.
        cfg: the project's parsed ``pipeline.toml`` (the ingest / segment parameters).
        recordings: where saved takes go (the project's ``recordings/``).
        port: TCP port (0: any free one).
        lan: listen on every interface with HTTPS (else 127.0.0.1, HTTP).
        name: the first saved take's folder name (later ones get ``_2``, ``_3``, ...).
        background: False leaves the loop to the caller (``serve_forever``).

    Raises:
        InputError: ``name`` exists already in ``recordings``.
    """
    from aiohttp import web

    if name is not None and (recordings / name).exists():
        raise InputError(recordings, name, "a recording of this name exists already")
    token = secrets.token_urlsafe(16)
    saved: list[dict[str, Any]] = []
    app = make_app(scene, cfg, recordings, token, name, saved)
    loop = asyncio.new_event_loop()
    runner = web.AppRunner(app, access_log=None)
    loop.run_until_complete(runner.setup())
    host = "0.0.0.0" if lan else "127.0.0.1"
    ctx = None
    shown = "127.0.0.1"
    if lan:
        shown = lan_address()
        ctx = self_signed_context(shown, Path(tempfile.mkdtemp(prefix="record-tls-")))
    site = web.TCPSite(runner, host, port, ssl_context=ctx)
    try:
        loop.run_until_complete(site.start())
    except OSError as exc:
        loop.run_until_complete(runner.cleanup())
        raise PipelineError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    real_port = int(site._server.sockets[0].getsockname()[1])  # type: ignore[union-attr]
    url = f"{'https' if lan else 'http'}://{shown}:{real_port}/?token={token}"
    srv = RecordServer(url=url, port=real_port, token=token, recordings=recordings, saved=saved,
                       _loop=loop, _runner=runner)
    if background:
        srv._thread = threading.Thread(target=loop.run_forever, name="record-server",
                                       daemon=True)
        srv._thread.start()
    return srv


def serve_forever(srv: RecordServer) -> None:
    """Run a server started with ``background=False`` until Ctrl-C."""
    try:
        srv._loop.run_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv._loop.run_until_complete(srv._runner.cleanup())
        srv._loop.close()


def run_cli(root: Path, activity: str | None, layout: str | None, task: str | None,
            name: str | None, port: int, lan: bool) -> None:
    """``pipeline record``: build the scene, start the server, print the URL, serve."""
    import sys

    from pipeline import config
    from stages.record.scene import build_scene

    cfg = config.load(root)
    scene = build_scene(cfg, activity, layout, task)
    srv = start(scene, cfg, root / "recordings", port=port, lan=lan, name=name,
                background=False)
    from stages.record.take import warm_up

    threading.Thread(target=warm_up, args=(scene, cfg), name="record-warm-up",
                     daemon=True).start()
    print(f"{scene['kind']} scene of {scene['activity']} (layout {scene['layout']})",
          file=sys.stderr)
    print(srv.url, flush=True)
    print(f"no headset: {srv.url}&emulate=quest   |   Quest over USB: adb reverse "
          f"tcp:{srv.port} tcp:{srv.port}   |   Ctrl-C stops", file=sys.stderr, flush=True)
    serve_forever(srv)
