"""The browser demo: a local web server around a real-time simulation.

``serve()`` starts one :class:`volspring.Realtime` loop (1 kHz, in the
engine's own thread) on a model (:class:`.host.SimulationHost`) and a
Starlette app under uvicorn that

- serves the viewer (``web/``) and three.js from ``web/node_modules/three``;
- streams the positions over the WebSocket ``/ws`` as binary frames at
  display rate, with JSON text messages for the topology (on connect and
  after any model change), the state and errors (the wire format is in
  :mod:`.protocol`);
- takes the probe input and the controls as JSON messages from the page;
- takes a user's STL/OBJ/PLY file on ``POST /upload``.

Every bad input (malformed or oversized message, unknown type, wrong or
non-finite value, unreadable upload, a model the engine refuses) gets an
error message to the one client that sent it; the server and the other
clients carry on.
"""
from __future__ import annotations

import asyncio
import collections
import json
import os
import tempfile
import threading
import time
import webbrowser
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from .host import DEFAULTS, SimulationHost, builtin_model, fixed_region
from .protocol import MAX_MESSAGE_BYTES, BadMessage, parse_message

__all__ = ["create_app", "serve", "free_port", "ServerThread", "WEB_DIR", "MAX_UPLOAD_BYTES",
           "STREAM_HZ", "FRAME_WINDOW"]

#: Largest mesh file accepted on /upload.
MAX_UPLOAD_BYTES = 32 * 1024 * 1024
#: Unacknowledged frames allowed in flight to a page that sends acks.
FRAME_WINDOW = 2
#: Stream rate (frames per second).
STREAM_HZ = 60.0
#: The viewer's files in a source checkout.
WEB_DIR = Path(__file__).resolve().parents[4] / "web"
#: File types /upload accepts.
UPLOAD_TYPES = (".stl", ".obj", ".ply", ".off")


def _error(status: int, message: str):
    from starlette.responses import JSONResponse
    return JSONResponse(dict(ok=False, error=message), status_code=status)


class _Client:
    """One connected page: a sender task drains its text queue and sends
    the latest frame (older frames are dropped for a slow client)."""

    def __init__(self, ws):
        self.ws = ws
        self.text = collections.deque()
        self.frame = None
        self.wake = asyncio.Event()
        self.alive = True
        # flow control: a page that acknowledges frames ({"type": "ack"}) gets at
        # most FRAME_WINDOW unacknowledged ones, so a slow page sees fresh frames
        # instead of a backlog queued in the socket buffers
        self.acks = False
        self.unacked = 0

    def send_text(self, obj):
        if self.alive:
            self.text.append(json.dumps(obj))
            self.wake.set()

    def send_frame(self, data):
        if self.alive and not (self.acks and self.unacked >= FRAME_WINDOW):
            self.frame = data
            self.wake.set()

    def close(self):
        self.alive = False
        self.wake.set()

    async def sender(self):
        try:
            while self.alive:
                await self.wake.wait()
                self.wake.clear()
                while self.text:
                    await self.ws.send_text(self.text.popleft())
                if self.frame is not None:
                    data, self.frame = self.frame, None
                    self.unacked += 1
                    await self.ws.send_bytes(data)
        except Exception:  # the client went away; the receiver notices too
            self.alive = False


class _Demo:
    """The state and the handlers behind one app: the hosted simulation,
    the connected clients, the broadcast task."""

    def __init__(self, model, backend, stream_hz, params, fixed):
        self.model_spec, self.backend, self.stream_hz = model, backend, stream_hz
        self.params, self.fixed_mask = params, fixed
        self.sim: Optional[SimulationHost] = None
        self.clients: set = set()
        self.counter = 0
        self.task = None
        self.probe_owner = None
        self.busy: Optional[asyncio.Lock] = None  # held while the model is rebuilt

    # ------------------------------------------------------------------ lifetime
    async def startup(self):
        if hasattr(self.model_spec, "vertices"):  # a Mesh object
            mesh, label = self.model_spec, "mesh"
            fixed = (self.fixed_mask if self.fixed_mask is not None
                     else fixed_region(np.asarray(mesh.vertices)))
        else:
            mesh, fixed, label = await asyncio.to_thread(builtin_model, self.backend, str(self.model_spec))
        self.sim = await asyncio.to_thread(SimulationHost, self.backend, mesh, fixed, label, **self.params)
        self.busy = asyncio.Lock()
        self.task = asyncio.create_task(self.broadcast())

    async def shutdown(self):
        if self.task is not None:
            self.task.cancel()
            try:
                await self.task
            except (asyncio.CancelledError, Exception):
                pass
        for c in list(self.clients):
            c.close()
        if self.sim is not None:
            await asyncio.to_thread(self.sim.stop)

    # ------------------------------------------------------------------ output
    def everyone(self, obj):
        for c in list(self.clients):
            c.send_text(obj)

    def announce_model(self):
        """After a model change: the probe is free, every page gets the new
        topology and state."""
        self.probe_owner = None
        self.everyone(self.sim.topology())
        self.everyone(self.sim.state())

    def _broadcast_once(self, last_state):
        clients = [c for c in self.clients if c.alive]
        if not clients or self.busy.locked():
            return last_state
        self.counter += 1
        data = self.sim.frame(self.counter)
        if data is not None:
            for c in clients:
                c.send_frame(data)
        now = time.perf_counter()
        if now - last_state > 1.0:
            st = self.sim.state()
            for c in clients:
                c.send_text(st)
            return now
        return last_state

    async def broadcast(self):
        period = 1.0 / self.stream_hz
        last_state = 0.0
        nxt = time.perf_counter()
        while True:
            nxt += period
            try:
                last_state = self._broadcast_once(last_state)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # never let one bad frame end the stream
                self.everyone(dict(type="error", message=f"stream: {type(exc).__name__}: {exc}"))
            delay = nxt - time.perf_counter()
            if delay < -period:  # fell behind: do not try to catch up
                nxt = time.perf_counter()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))

    # ------------------------------------------------------------------ messages
    async def model_change(self, client, fn, *args, **kw):
        async with self.busy:
            try:
                await asyncio.to_thread(fn, *args, **kw)
            except BadMessage:
                raise
            except Exception as exc:
                client.send_text(dict(type="error", message=f"the model could not be rebuilt: {exc}"))
                return
        self.announce_model()

    async def handle(self, client, msg):
        sim = self.sim
        kind = msg["type"]
        if kind == "probe":
            if self.busy.locked():
                return
            self.probe_owner = client
            sim.probe(msg["position"])
        elif kind == "release":
            if self.probe_owner in (client, None):
                self.probe_owner = None
                sim.release()
        elif kind == "ack":
            client.acks = True
            client.unacked = max(0, client.unacked - 1)
        elif kind == "ping":
            client.send_text(dict(type="pong"))
        elif kind == "material":
            await self.model_change(client, sim.rebuild, **{k: v for k, v in msg.items() if k != "type"})
        elif kind == "scheme":
            await self.model_change(client, sim.rebuild, scheme=msg["scheme"])
        elif kind == "gravity":
            await self.model_change(client, sim.rebuild, gravity=msg["on"])
        elif kind == "reset":
            await self.model_change(client, sim.rebuild)
        elif kind == "weights":
            sim.set_weights(msg["mode"])
            self.everyone(sim.state())
        elif kind == "radius":
            sim.set_radius(msg["r"])
            self.everyone(sim.state())

    async def _receive(self, client):
        from starlette.websockets import WebSocketDisconnect
        try:
            while client.alive:
                m = await client.ws.receive()
                if m["type"] == "websocket.disconnect":
                    break
                text = m.get("text")
                if text is None:
                    client.send_text(dict(type="error", message="binary messages are not accepted; send JSON text"))
                    continue
                try:
                    await self.handle(client, parse_message(text))
                except BadMessage as exc:
                    client.send_text(dict(type="error", message=str(exc)))
                except Exception as exc:  # an engine error on one message
                    client.send_text(dict(type="error", message=f"{type(exc).__name__}: {exc}"))
        except WebSocketDisconnect:
            pass

    def _leave(self, client):
        client.close()
        self.clients.discard(client)
        if self.probe_owner is client:
            self.probe_owner = None
            try:
                self.sim.release()
            except Exception:
                pass

    async def ws_endpoint(self, ws):
        await ws.accept()
        client = _Client(ws)
        async with self.busy:  # not in the middle of a rebuild
            client.send_text(self.sim.topology())
            client.send_text(self.sim.state())
            self.clients.add(client)
        sender = asyncio.create_task(client.sender())
        try:
            await self._receive(client)
        finally:
            self._leave(client)
            sender.cancel()

    # ------------------------------------------------------------------ upload
    @staticmethod
    def _upload_options(q):
        """(file name, extension, fixed mode, value, axis) from the query, or raise BadMessage."""
        name = Path(q.get("filename", "")).name
        ext = Path(name).suffix.lower()
        if ext not in UPLOAD_TYPES:
            raise BadMessage(f"unsupported file type {ext or '(none)'!r}: upload an .stl, .obj or .ply file")
        try:
            value = float(q.get("value", "0.1"))
        except ValueError:
            raise BadMessage("'value' must be a number") from None
        return name, ext, q.get("fixed", "fraction"), value, q.get("axis", "z")

    @staticmethod
    async def _read_body(request):
        """The request body, at most MAX_UPLOAD_BYTES; None when larger."""
        size, chunks = 0, []
        async for chunk in request.stream():
            size += len(chunk)
            if size > MAX_UPLOAD_BYTES:
                return None
            chunks.append(chunk)
        return b"".join(chunks)

    def _load_mesh(self, data: bytes, name: str, ext: str):
        """Read an uploaded file; MeshError texts name the upload, not the temporary file."""
        fd, tmp = tempfile.mkstemp(suffix=ext)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            try:
                return self.backend.load(tmp)
            except self.backend.MeshError as exc:
                raise BadMessage(str(exc).replace(repr(tmp), repr(name)).replace(tmp, name)) from None
        finally:
            os.unlink(tmp)

    async def upload(self, request):
        from starlette.responses import JSONResponse
        try:
            name, ext, mode, value, axis = self._upload_options(request.query_params)
        except BadMessage as exc:
            return _error(400, str(exc))
        data = await self._read_body(request)
        if data is None:
            return _error(413, f"file too large (limit {MAX_UPLOAD_BYTES // 2**20} MiB)")
        if not data:
            return _error(400, "empty upload: send the file's bytes as the request body")

        def load_and_install():
            mesh = self._load_mesh(data, name, ext)
            fixed = fixed_region(np.asarray(mesh.vertices), mode, value, axis)
            self.sim.replace_mesh(mesh, fixed, name)
            return int(len(mesh.vertices)), int(fixed.sum())

        async with self.busy:
            try:
                n, nfixed = await asyncio.to_thread(load_and_install)
            except BadMessage as exc:
                return _error(400, str(exc))
            except Exception as exc:
                return _error(400, f"the model could not be built from {name}: {type(exc).__name__}: {exc}")
        self.announce_model()
        return JSONResponse(dict(ok=True, n=n, fixed=nfixed, label=name))

    # ------------------------------------------------------------------ pages
    async def health(self, request):
        from starlette.responses import JSONResponse
        sim = self.sim
        return JSONResponse(dict(ok=sim is not None, clients=len(self.clients),
                                 frames=self.counter, **({} if sim is None else sim.state())))


def _routes(demo: _Demo, web: Path):
    from starlette.responses import FileResponse
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles

    async def index(request):
        return FileResponse(web / "index.html")

    routes = [
        Route("/", index),
        Route("/health", demo.health),
        Route("/upload", demo.upload, methods=["POST"]),
        WebSocketRoute("/ws", demo.ws_endpoint),
    ]
    three = web / "node_modules" / "three"
    if three.is_dir():
        routes.append(Mount("/node_modules/three", StaticFiles(directory=three), name="three"))
    routes.append(Mount("/", StaticFiles(directory=web), name="web"))
    return routes


def create_app(model="breast", backend=None, stream_hz: float = STREAM_HZ, web_dir=None,
               **params):
    """The Starlette app for a model: ``"breast"``, ``"cube"``, ``"sphere"``
    or a mesh file path (lowest 10% along z held fixed). ``backend``
    defaults to the ``volspring`` module; ``params`` override the starting
    parameters (E, nu, mass, scheme, gravity, weights, radius, rate_hz).
    The simulation starts when the app starts and stops when it stops."""
    from starlette.applications import Starlette

    if backend is None:
        import volspring as backend  # noqa: F811
    fixed = params.pop("fixed", None)
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown parameters {sorted(unknown)}; known: {sorted(DEFAULTS)}")
    demo = _Demo(model, backend, stream_hz, params, fixed)
    web = Path(web_dir) if web_dir is not None else WEB_DIR

    @asynccontextmanager
    async def lifespan(app):
        await demo.startup()
        try:
            yield
        finally:
            await demo.shutdown()

    app = Starlette(routes=_routes(demo, web), lifespan=lifespan)
    app.state.demo = demo
    return app


def serve(model: str = "breast", host: str = "127.0.0.1", port: int = 8000,
          open_browser: bool = True, **params) -> None:
    """Run the demo until interrupted: print the URL, open a browser unless
    ``open_browser=False``. ``model`` is ``"breast"``, ``"cube"``,
    ``"sphere"`` or a mesh file path."""
    import uvicorn

    if not (WEB_DIR / "node_modules" / "three" / "build" / "three.module.js").is_file():
        raise SystemExit(f"three.js is missing: run `npm install` in {WEB_DIR} (or `make setup`)")
    app = create_app(model, **params)
    url = f"http://{'[' + host + ']' if ':' in host else host}:{port}/"
    print(f"volspring demo on {url} (model: {model}); Ctrl+C to stop", flush=True)
    if open_browser:
        threading.Timer(1.0, lambda: webbrowser.open(url)).start()
    uvicorn.run(app, host=host, port=port, log_level="warning", ws_max_size=4 * MAX_MESSAGE_BYTES)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class ServerThread:
    """Run an app under uvicorn in a background thread (tests, notebooks)::

        with ServerThread(create_app("cube")) as srv:
            print(srv.url)
    """

    def __init__(self, app, host: str = "127.0.0.1", port: Optional[int] = None):
        import uvicorn

        self.host, self.port = host, port or free_port(host)
        self.url = f"http://{host}:{self.port}/"
        config = uvicorn.Config(app, host=host, port=self.port, log_level="warning",
                                ws_max_size=4 * MAX_MESSAGE_BYTES, lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="volspring-server", daemon=True)

    def start(self, timeout: float = 60.0):
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            if not self.thread.is_alive():
                raise RuntimeError("the server thread ended before it started serving")
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("the server did not start in time")
            time.sleep(0.05)
        return self

    def stop(self, timeout: float = 30.0):
        self.server.should_exit = True
        self.thread.join(timeout)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
