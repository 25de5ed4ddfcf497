"""The demo server: topology and binary frames over /ws, the probe, the
controls, bad input of every kind, a second client, uploads.

Runs a real uvicorn server on a free loopback port, with a WebSocket client."""
import json
import time

import numpy as np
import pytest

websockets_sync = pytest.importorskip("websockets.sync.client")
httpx = pytest.importorskip("httpx")

import volspring as vs  # noqa: E402
from volspring.apps import server  # noqa: E402
from volspring.apps.server import HEADER_BYTES, ServerThread, create_app, parse_frame  # noqa: E402

BACKEND = None  # the real engine (volspring.Model / Material / Realtime)


@pytest.fixture(scope="module")
def srv():
    app = create_app("cube", backend=BACKEND, E=3000.0)
    with ServerThread(app) as s:
        yield s


def connect(s):
    return websockets_sync.connect(s.url.replace("http", "ws") + "ws", max_size=2**24, open_timeout=10)


class Conn:
    """A client that sorts what it receives into JSON messages and frames."""

    def __init__(self, s):
        self._cm = connect(s)
        self.ws = self._cm.__enter__()
        self.texts = []

    def send(self, obj):
        self.ws.send(obj if isinstance(obj, (str, bytes)) else json.dumps(obj))

    def recv(self, timeout=10.0):
        m = self.ws.recv(timeout=timeout)
        if isinstance(m, str):
            m = json.loads(m)
            self.texts.append(m)
        return m

    def text(self, kind, timeout=20.0):
        """The next text message of type ``kind`` (skipping frames and others)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            m = self.recv(timeout)
            if isinstance(m, dict) and m["type"] == kind:
                return m
        raise AssertionError(f"no {kind!r} message in {timeout} s")

    def frame(self, timeout=10.0):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            m = self.recv(timeout)
            if isinstance(m, bytes):
                return parse_frame(m)
        raise AssertionError("no binary frame")

    def settle(self, seconds):
        t0 = time.monotonic()
        f = None
        while time.monotonic() - t0 < seconds:
            f = self.frame()
        return f

    def close(self):
        self._cm.__exit__(None, None, None)

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()


def test_topology_then_frames_of_the_right_size(srv):
    with Conn(srv) as c:
        topo = c.recv()
        assert topo["type"] == "topology"
        n = topo["n"]
        assert n > 100 and len(topo["rest"]) == 3 * n and len(topo["fixed"]) == n
        tri = np.array(topo["triangles"]).reshape(-1, 3)
        assert tri.min() == 0 and tri.max() == n - 1
        assert 0 < sum(topo["fixed"]) < n
        raw = None
        while raw is None:
            m = c.ws.recv(timeout=10)
            if isinstance(m, bytes):
                raw = m
        assert raw[:4] == b"VSPF" and len(raw) == HEADER_BYTES + 12 * n
        f = parse_frame(raw)
        assert f["n"] == n and np.all(np.isfinite(f["positions"]))
        # frames come at about the stream rate
        t0, k0 = time.monotonic(), f["counter"]
        f = c.settle(1.0)
        rate = (f["counter"] - k0) / (time.monotonic() - t0)
        assert 20 < rate < 90, rate
        assert c.text("state", timeout=5)["n"] == n


def press(c, topo, depth=0.01, tip_radius=0.008):
    """Press the top centre of the cube ``depth`` metres down with the
    sphere tool (the probe position is its centre); returns the frame."""
    rest = np.array(topo["rest"]).reshape(-1, 3)
    top = rest[:, 2].max()
    target = np.array([0.0, 0.0, top + tip_radius])
    c.send({"type": "probe", "position": target.tolist()})
    time.sleep(0.05)
    for k in range(1, 11):  # push in gradually, as a hand would
        c.send({"type": "probe", "position": (target - [0, 0, depth * k / 10]).tolist()})
        time.sleep(0.02)
    return c.settle(1.0), rest


def test_probe_moves_the_tissue_and_gives_a_force(srv):
    with Conn(srv) as c:
        topo = c.text("topology")
        before = c.settle(0.5)
        f, rest = press(c, topo)
        assert f["contact"] and f["contact_point"] is not None
        moved = np.linalg.norm(f["positions"] - before["positions"], axis=1).max()
        assert moved > 2e-3, moved
        assert np.linalg.norm(f["force"]) > 1e-3
        assert f["force"][2] > 0, "pressing down must push the device back up"
        c.send({"type": "release"})
        f = c.settle(1.0)
        assert not f["contact"]


def test_stiffer_material_moves_less_and_pushes_back_harder(srv):
    out = {}
    with Conn(srv) as c:
        topo = c.text("topology")
        for E in (2000.0, 8000.0):
            c.send({"type": "material", "E": E})
            topo = c.text("topology")
            st = c.text("state")
            assert st["E"] == E
            f, rest = press(c, topo, depth=0.01)
            top = rest[:, 2] > rest[:, 2].max() - 1e-9
            disp = np.linalg.norm(f["positions"] - rest, axis=1)
            out[E] = (disp[top].mean(), np.linalg.norm(f["force"]))
            c.send({"type": "release"})
        c.send({"type": "material", "E": 3000.0})
        c.text("topology")
    (d_soft, f_soft), (d_stiff, f_stiff) = out[2000.0], out[8000.0]
    assert d_stiff < d_soft, out
    assert f_stiff > f_soft, out


def test_controls_rebuild_or_update_without_restarting(srv):
    with Conn(srv) as c:
        g0 = c.text("topology")["generation"]
        c.send({"type": "scheme", "scheme": "A"})
        t = c.text("topology")
        assert t["generation"] > g0
        assert c.text("state")["scheme"] == "A"
        c.send({"type": "gravity", "on": False})
        c.text("topology")
        assert c.text("state")["gravity"] is False
        c.send({"type": "weights", "mode": "uniform"})
        assert c.text("state")["weights"] == "uniform"
        c.send({"type": "radius", "r": 0.03})
        assert c.text("state")["radius"] == 0.03
        c.send({"type": "reset"})
        c.text("topology")
        for m in ({"type": "scheme", "scheme": "B"}, {"type": "gravity", "on": True},
                  {"type": "weights", "mode": "runtime"}, {"type": "radius", "r": 0.02}):
            c.send(m)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            st = c.text("state")
            if (st["scheme"], st["gravity"], st["weights"], st["radius"]) == ("B", True, "runtime", 0.02):
                break
        else:
            raise AssertionError("settings did not come back")
        assert not [m for m in c.texts if m["type"] == "error"]


BAD = [
    ("{not json", "malformed JSON"),
    ("[1, 2, 3]", "JSON object"),
    ('{"kind": "probe"}', "'type'"),
    ('{"type": "teleport"}', "unknown message type"),
    ('{"type": "probe", "position": [0, 0]}', "three numbers"),
    ('{"type": "probe", "position": "here"}', "three numbers"),
    ('{"type": "probe", "position": [0, 0, NaN]}', "non-finite"),
    ('{"type": "probe", "position": [0, 0, Infinity]}', "non-finite"),
    ('{"type": "probe", "position": [0, 0, null]}', "must be a number"),
    ('{"type": "probe", "position": [0, 0, 1e300]}', "10 m"),
    ('{"type": "material", "E": "soft"}', "must be a number"),
    ('{"type": "material", "E": -5}', "out of range"),
    ('{"type": "material", "nu": 0.5}', "out of range"),
    ('{"type": "material"}', "at least one"),
    ('{"type": "scheme", "scheme": "C"}', "\"A\" or \"B\""),
    ('{"type": "weights", "mode": 3}', "uniform"),
    ('{"type": "radius", "r": true}', "must be a number"),
    ('{"type": "gravity", "on": "yes"}', "true or false"),
    ('{"type": "probe", "position": ' + "[" * 5000 + "]" * 5000 + "}", ""),
    (json.dumps({"type": "ping", "pad": "x" * (server.MAX_MESSAGE_BYTES + 10)}), "too large"),
    (b"\x00\x01binary", "binary messages"),
]


def test_bad_messages_get_errors_and_the_server_keeps_serving(srv):
    with Conn(srv) as c:
        c.text("topology")
        for raw, why in BAD:
            c.send(raw)
            err = c.text("error")
            assert why in err["message"], (raw[:60], err)
        # the connection still works
        c.send({"type": "ping"})
        c.text("pong")
        assert c.frame()["n"] > 0
    # a message beyond the hard transport limit closes that connection cleanly ...
    with Conn(srv) as c:
        c.text("topology")
        c.send("x" * (4 * server.MAX_MESSAGE_BYTES + 100))
        with pytest.raises(Exception):
            for _ in range(1000):
                c.recv(timeout=5)
    # ... and the server goes on
    with Conn(srv) as c:
        assert c.text("topology")["n"] > 0
        assert c.frame()["n"] > 0


def test_two_clients_and_one_that_vanishes_mid_stream(srv):
    a, b = Conn(srv), Conn(srv)
    try:
        topo = a.text("topology")
        b.text("topology")
        # a client that goes away without a close handshake
        ghost = connect(srv).__enter__()
        ghost.recv(timeout=5)
        ghost.socket.close()
        time.sleep(0.3)
        # the other two keep receiving the same simulation; b sees a's probe
        f, rest = press(a, topo)
        fb = b.settle(0.5)
        assert fb["contact"]
        assert np.linalg.norm(fb["positions"] - rest, axis=1).max() > 2e-3
        a.close()  # the probing client leaves: the probe is lifted
        fb = b.settle(1.0)
        assert not fb["contact"]
        r = httpx.get(srv.url + "health", timeout=10).json()
        assert r["clients"] == 1
    finally:
        b.close()


def test_static_files_and_three_are_served(srv):
    r = httpx.get(srv.url, timeout=10)
    assert r.status_code == 200 and "importmap" in r.text
    for path in ("main.js", "style.css", "node_modules/three/build/three.module.js",
                 "node_modules/three/examples/jsm/controls/OrbitControls.js"):
        assert httpx.get(srv.url + path, timeout=10).status_code == 200, path


def test_bad_uploads_give_clear_errors(srv, tmp_path):
    up = srv.url + "upload"
    r = httpx.post(up, params={"filename": "x.stl"}, content=b"solid nothing here\n garbage", timeout=30)
    assert r.status_code == 400 and not r.json()["ok"]
    msg = r.json()["error"]
    assert "x.stl" in msg and "tmp" not in msg.lower(), msg
    r = httpx.post(up, params={"filename": "x.docx"}, content=b"abc", timeout=30)
    assert r.status_code == 400 and ".stl" in r.json()["error"]
    r = httpx.post(up, params={"filename": "x.stl"}, content=b"", timeout=30)
    assert r.status_code == 400 and "empty" in r.json()["error"]
    # an open surface: the MeshError text comes back
    open_box = vs.shapes.cube(n=4, size=0.05)
    open_box = vs.Mesh(open_box.vertices, open_box.faces[:-2])
    p = tmp_path / "open.obj"
    vs.save(open_box, p)
    r = httpx.post(up, params={"filename": "open.obj"}, content=p.read_bytes(), timeout=30)
    assert r.status_code == 400 and "closed" in r.json()["error"], r.json()
    # a good mesh with a cutting plane below it: nothing would be fixed
    good = tmp_path / "ball.stl"
    vs.save(vs.shapes.icosphere(subdivisions=2, radius=0.03), good)
    r = httpx.post(up, params={"filename": "ball.stl", "fixed": "plane", "value": "-1"},
                   content=good.read_bytes(), timeout=30)
    assert r.status_code == 400 and "no node" in r.json()["error"]
    assert httpx.get(srv.url + "health", timeout=10).json()["label"] == "cube"


def test_good_upload_replaces_the_model_for_every_client(tmp_path):
    good = tmp_path / "ball.stl"
    vs.save(vs.shapes.icosphere(subdivisions=2, radius=0.03), good)
    with ServerThread(create_app("cube", backend=BACKEND)) as s:
        with Conn(s) as c:
            n0 = c.text("topology")["n"]
            r = httpx.post(s.url + "upload", params={"filename": "ball.stl", "fixed": "fraction", "value": "0.2"},
                           content=good.read_bytes(), timeout=60)
            assert r.status_code == 200, r.text
            assert r.json()["ok"] and r.json()["n"] == 162
            t = c.text("topology")
            assert t["n"] == 162 != n0 and t["label"] == "ball.stl"
            assert 0 < sum(t["fixed"]) < 162
            f = c.frame()
            assert f["n"] == 162


def test_create_app_rejects_unknown_parameters():
    with pytest.raises(TypeError):
        create_app("cube", backend=BACKEND, stifness=3)


def test_fixed_region_choices():
    v = np.array([[0, 0, 0.0], [0, 0, 0.5], [0, 0, 1.0]])
    assert server.fixed_region(v, "fraction", 0.1).tolist() == [True, False, False]
    assert server.fixed_region(v, "plane", 0.6).tolist() == [True, True, False]
    for args in (("fraction", 1.5), ("plane", 2.0), ("plane", -1.0), ("wedge", 0.1)):
        with pytest.raises(server.BadMessage):
            server.fixed_region(v, *args)


# --------------------------------------------------------------------------- hardening (issue 9, items 1-5)

def raw_ws(s, headers=None, rcvbuf=None):
    """Open a WebSocket handshake by hand (any Host and Origin); returns
    (HTTP status, the open socket)."""
    import base64
    import os
    import socket

    sock = socket.socket()
    if rcvbuf:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(10)
    sock.connect((s.host, s.port))
    h = {"Host": f"{s.host}:{s.port}", "Upgrade": "websocket", "Connection": "Upgrade",
         "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(), "Sec-WebSocket-Version": "13"}
    h.update(headers or {})
    sock.sendall((f"GET /ws HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in h.items()) + "\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(1)
        if not chunk:
            break
        head += chunk
    return int(head.split(b" ", 2)[1]), sock


def test_websocket_accepts_only_its_own_origin_and_allowed_ones():
    app = create_app("cube", backend=BACKEND, allow_origins=["http://localhost:3000"])
    with ServerThread(app) as s:
        own = f"http://{s.host}:{s.port}"
        for origin, status in (("http://evil.example", 403), (f"http://{s.host}:{s.port + 1}", 403),
                               ("null", 403), (own, 101), ("http://localhost:3000", 101)):
            code, sock = raw_ws(s, {"Origin": origin})
            sock.close()
            assert code == status, (origin, code)
        # a foreign page cannot change the material: its socket never opens
        with pytest.raises(Exception) as exc:
            websockets_sync.connect(s.url.replace("http", "ws") + "ws", origin="http://evil.example",
                                    open_timeout=10)
        assert "403" in str(exc.value)
        # clients that are not browsers send no Origin and are served
        with Conn(s) as c:
            assert c.text("topology")["n"] > 0
    with pytest.raises(ValueError, match="not an origin"):
        create_app("cube", backend=BACKEND, allow_origins=["localhost:3000/path"])


def test_foreign_upload_is_refused_before_the_body_is_read(tmp_path):
    import asyncio

    app = create_app("cube", backend=BACKEND)
    reads = []

    async def receive():
        reads.append(1)
        return {"type": "http.request", "body": b"solid x\nendsolid x\n", "more_body": False}

    async def call(origin):
        sent = []

        async def send(m):
            sent.append(m)
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
                 "scheme": "http", "path": "/upload", "raw_path": b"/upload", "root_path": "",
                 "query_string": b"filename=ball.stl", "server": ("127.0.0.1", 8000),
                 "client": ("127.0.0.1", 50000),
                 "headers": [(b"host", b"127.0.0.1:8000"), (b"origin", origin.encode()),
                             (b"content-type", b"text/plain")]}
        await app(scope, receive, send)
        return sent[0]["status"], json.loads(b"".join(m.get("body", b"") for m in sent[1:]))

    status, body = asyncio.run(call("http://evil.example"))
    assert status == 403 and not reads, (status, reads)
    assert "http://evil.example" in body["error"] and "--allow-origin" in body["error"]
    # over the network: refused, and the model stays
    path = tmp_path / "ball.stl"
    vs.save(vs.shapes.icosphere(subdivisions=2, radius=0.03), path)
    data = path.read_bytes()
    with ServerThread(create_app("cube", backend=BACKEND)) as s:
        r = httpx.post(s.url + "upload", params={"filename": "ball.stl"}, content=data, timeout=30,
                       headers={"Origin": "http://evil.example", "Content-Type": "text/plain"})
        assert r.status_code == 403 and not r.json()["ok"]
        assert httpx.get(s.url + "health", timeout=10).json()["label"] == "cube"
        # the page's own origin may upload
        r = httpx.post(s.url + "upload", params={"filename": "ball.stl"}, content=data, timeout=60,
                       headers={"Origin": f"http://{s.host}:{s.port}"})
        assert r.status_code == 200 and r.json()["n"] == 162, r.text


def test_only_local_host_names_are_served(srv):
    port = srv.port
    for host, status in (("evil.example", 400), (f"evil.example:{port}", 400), ("127.0.0.2", 400),
                         (f"127.0.0.1:{port}", 200), (f"localhost:{port}", 200), (f"[::1]:{port}", 200),
                         ("localhost", 200)):
        r = httpx.get(srv.url + "health", headers={"Host": host}, timeout=10)
        assert r.status_code == status, (host, r.status_code)
        if status == 400:
            assert "host name" in r.json()["error"] and "127.0.0.1" in r.json()["error"]
    code, sock = raw_ws(srv, {"Host": f"evil.example:{port}"})
    sock.close()
    assert code == 403
    # the --host the server was started on is served too
    app = create_app("cube", backend=BACKEND, host="my-box.lan")
    with ServerThread(app) as s:
        assert httpx.get(s.url + "health", headers={"Host": f"my-box.lan:{s.port}"}, timeout=10).status_code == 200
        assert httpx.get(s.url + "health", headers={"Host": "other.lan"}, timeout=10).status_code == 400


def test_a_client_queue_stays_bounded_and_a_stuck_client_is_dropped():
    import asyncio

    class StuckSocket:  # a page that never reads: every send blocks
        async def send_text(self, t):
            await asyncio.Event().wait()

        async def send_bytes(self, b):
            await asyncio.Event().wait()

    async def scenario():
        c = server.app._Client(StuckSocket())
        c.send_timeout = 0.5
        sender = asyncio.create_task(c.sender())
        big = {"type": "topology", "rest": [0.123456] * 100_000}  # ~1 MB of JSON
        for _ in range(50):  # fifty model resets
            c.send_text(big)
            c.send_text({"type": "state", "E": 1.0})
            await asyncio.sleep(0)
        queued = sum(len(m if isinstance(m, str) else m[1]) for m in c.text)
        await asyncio.sleep(1.5)
        sender.cancel()
        return queued, c.alive

    queued, alive = asyncio.run(scenario())
    assert queued < 3 * 2**20, f"{queued / 2**20:.0f} MiB queued for one client"
    assert not alive, "a client that takes no message for the send timeout must be dropped"


def test_an_idle_socket_is_dropped_and_the_others_go_on():
    app = create_app("cube", backend=BACKEND, stream_hz=200.0, send_timeout=1.0)
    demo = app.state.demo
    with ServerThread(app) as s:
        code, idle = raw_ws(s, rcvbuf=4096)  # handshake done, then never reads
        assert code == 101
        try:
            with Conn(s) as c:
                c.text("topology")
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    c.send({"type": "reset"})
                    c.text("topology")
                    assert all(cl.queued <= server.MAX_QUEUED_BYTES for cl in list(demo.clients))
                    if httpx.get(s.url + "health", timeout=10).json()["clients"] == 1:
                        break
                else:
                    raise AssertionError("the client that never reads was not dropped")
                assert c.frame()["n"] > 0
        finally:
            idle.close()


def _slow_backend(delay):
    """volspring with a Model constructor that takes ``delay`` s more once armed."""
    import threading
    import types

    armed = threading.Event()

    def Model(*a, **k):
        if armed.is_set():
            time.sleep(delay)
        return vs.Model(*a, **k)
    b = types.SimpleNamespace(**{k: getattr(vs, k) for k in dir(vs) if not k.startswith("__")})
    b.Model = Model
    return b, armed


def test_model_changes_are_built_while_the_others_keep_streaming(tmp_path):
    backend, armed = _slow_backend(2.0)
    good = tmp_path / "ball.stl"
    vs.save(vs.shapes.icosphere(subdivisions=2, radius=0.03), good)
    with ServerThread(create_app("cube", backend=backend)) as s:
        with Conn(s) as a, Conn(s) as b:
            topo = a.text("topology")
            b.text("topology")
            armed.set()
            for change in ("material", "upload"):
                if change == "material":
                    a.send({"type": "material", "E": 5000.0})
                    pending = None
                else:
                    import threading
                    pending = threading.Thread(target=lambda: httpx.post(
                        s.url + "upload", params={"filename": "ball.stl"}, content=good.read_bytes(), timeout=60))
                    pending.start()
                time.sleep(0.3)
                # while the new model is built, b still gets fresh frames of the old one
                t0, k0 = time.monotonic(), b.frame()["counter"]
                f = b.settle(1.0)
                assert f["counter"] - k0 > 20, f"{f['counter'] - k0} frames in {time.monotonic() - t0:.1f} s"
                assert f["n"] == topo["n"]
                new = b.text("topology", timeout=30)
                assert new["generation"] > topo["generation"]
                topo = new
                if pending is not None:
                    pending.join(60)
            assert topo["n"] == 162 and topo["label"] == "ball.stl"


def test_uploads_over_the_node_cap_are_refused_with_the_limit(tmp_path):
    ball = tmp_path / "ball.stl"
    vs.save(vs.shapes.icosphere(subdivisions=3, radius=0.03), ball)  # 642 nodes
    with ServerThread(create_app("cube", backend=BACKEND, max_upload_nodes=500)) as s:
        r = httpx.post(s.url + "upload", params={"filename": "ball.stl"}, content=ball.read_bytes(), timeout=60)
        assert r.status_code == 413, r.text
        msg = r.json()["error"]
        assert "642" in msg and "500" in msg and "decimate" in msg, msg
        assert httpx.get(s.url + "health", timeout=10).json()["label"] == "cube"
    # 200k triangles at the default cap: refused from the header, at once
    assert server.MAX_UPLOAD_NODES == 10_000
    tris = 200_000
    huge = b"\0" * 80 + tris.to_bytes(4, "little") + b"\0" * (50 * tris)
    with ServerThread(create_app("cube", backend=BACKEND)) as s:
        t0 = time.monotonic()
        r = httpx.post(s.url + "upload", params={"filename": "huge.stl"}, content=huge, timeout=60)
        assert r.status_code == 413 and "100,002" in r.json()["error"], r.text
        assert time.monotonic() - t0 < 2.0
        with Conn(s) as c:
            assert c.text("topology")["label"] == "cube"


def test_node_estimates_from_file_headers():
    est = server.app._estimate_nodes
    assert est(b"\0" * 80 + (10).to_bytes(4, "little") + b"\0" * 500, ".stl") == 7
    assert est(b"solid a\n" + b"facet normal 0 0 1\n" * 8, ".stl") == 6
    assert est(b"v 0 0 0\nv 1 0 0\nvn 0 0 1\nv 0 1 0\nf 1 2 3\n", ".obj") == 3
    assert est(b"ply\nformat ascii 1.0\nelement vertex 12\nend_header\n", ".ply") == 12
    assert est(b"OFF\n# c\n8 12 0\n", ".off") == 8
    assert est(b"garbage", ".ply") is None


def test_a_bad_message_changes_nothing(srv):
    with Conn(srv) as c:
        c.text("topology")
        before = c.text("state")
        for raw in ('{"type": "material", "E": 5000, "nu": 0.7}', '{"type": "material", "E": 5000, "mass": "x"}',
                    '{"type": "scheme", "scheme": "a"}', '{"type": "radius", "r": 9}', '{"type": "gravity", "on": 0}'):
            c.send(raw)
            assert c.text("error")["message"]
        c.send({"type": "ping"})
        c.text("pong")
        after = c.text("state")
        keys = ("generation", "E", "nu", "mass", "scheme", "gravity", "weights", "radius", "label")
        assert {k: after[k] for k in keys} == {k: before[k] for k in keys}


def test_the_bundled_viewer_serves_every_module_the_page_imports():
    """The copy of the viewer that wheels carry (scripts/bundle_viewer.py):
    the page and every file it loads come from it, with no npm folder."""
    bundled = server.app.BUNDLED_VIEWER
    if not (bundled / "index.html").is_file():
        pytest.skip("no bundled viewer: run python scripts/bundle_viewer.py (make wheel does)")
    import importlib.util
    import pathlib

    spec = importlib.util.spec_from_file_location(
        "bundle_viewer", pathlib.Path(__file__).resolve().parents[1] / "scripts" / "bundle_viewer.py")
    bv = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bv)
    if bv.main(["--check"]) != 0:
        pytest.skip("the bundled viewer is older than web/ (make wheel bundles it afresh)")
    with ServerThread(create_app("cube", backend=BACKEND, web_dir=bundled)) as s:
        for rel in bv.needed_files():
            r = httpx.get(s.url + ("" if rel == "index.html" else rel), timeout=10)
            assert r.status_code == 200 and r.content == (bundled / rel).read_bytes(), rel

