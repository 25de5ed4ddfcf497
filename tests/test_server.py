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


def press(c, topo, depth=0.01):
    """Press the top centre of the cube ``depth`` metres down; returns the frame."""
    rest = np.array(topo["rest"]).reshape(-1, 3)
    top = rest[:, 2].max()
    target = np.array([0.0, 0.0, top])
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
