"""Smoke test of an INSTALLED volspring wheel: run by scripts/test_wheel.sh
with a fresh virtual environment's Python, outside the checkout (-I).

Checks that the package comes from site-packages, builds and solves a small
model, meshes it with gmsh, reads a non-UTF-8 OBJ (the declared reader
dependencies), serves the bundled viewer and three.js in-process, streams
over /ws, and that `volspring demo` serves the page with no npm anywhere."""
import json
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

import volspring as vs
from volspring.apps import server


def check(ok, what):
    if not ok:
        sys.exit(f"wheel smoke test failed: {what}")


def get(url):
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read()


pkg = Path(vs.__file__).resolve().parent
check("site-packages" in pkg.parts, f"volspring was imported from {pkg}, not from an installed wheel")
check(server.WEB_DIR == pkg / "apps" / "viewer",
      f"the demo serves the viewer from {server.WEB_DIR}, not from the copy bundled in the wheel")

# the library
mesh = vs.shapes.cube(n=4, size=0.1)
z = mesh.vertices[:, 2]
model = vs.Model(mesh, vs.Material(E=100.0, nu=0.3, mass=0.1), fixed=z < z.min() + 1e-9)
forces = np.zeros((model.n_nodes, 3))
top = z > z.max() - 1e-9
forces[top, 2] = -1e-4
u = model.solve_static(forces)
check(np.isfinite(u).all() and u[top, 2].mean() < 0, "a pressed cube did not move down")
P, T = vs.geometry.tet_mesh_from_surface(mesh.vertices, mesh.faces)
check(len(T) > 0 and np.allclose(P[:mesh.n_vertices], mesh.vertices), "gmsh gave no tetrahedra")
with tempfile.TemporaryDirectory() as tmp:
    plain, latin = Path(tmp) / "plain.obj", Path(tmp) / "latin1.obj"
    vs.save(mesh, plain)
    latin.write_bytes(b"# caf\xe9\n" + plain.read_bytes())
    check(vs.load(latin).n_vertices == mesh.n_vertices, "a non-UTF-8 OBJ did not load")

# the demo server in-process: the page, its script, its stylesheet and every three.js module
with server.ServerThread(server.create_app("cube")) as s:
    for path, needle in (("", b"importmap"), ("main.js", b"WebSocket"), ("style.css", b"{"),
                         ("node_modules/three/build/three.module.js", b"three.core.js"),
                         ("node_modules/three/build/three.core.js", b"REVISION"),
                         ("node_modules/three/examples/jsm/controls/OrbitControls.js", b"OrbitControls")):
        status, body = get(s.url + path)
        check(status == 200 and needle in body, f"GET /{path} gave {status}, {len(body)} bytes")
    from websockets.sync.client import connect
    with connect(s.url.replace("http", "ws") + "ws", open_timeout=10, max_size=2**24) as ws:
        topo = json.loads(ws.recv(timeout=10))
        check(topo["type"] == "topology", f"the first message was {topo['type']!r}, not the topology")
        frame = None
        while frame is None:
            m = ws.recv(timeout=10)
            if isinstance(m, bytes):
                frame = server.parse_frame(m)
        check(frame["n"] == topo["n"] and np.isfinite(frame["positions"]).all(), "a bad frame")

# the command
exe = Path(sys.executable).parent / "volspring"
out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
check(out.returncode == 0 and "demo" in out.stdout, f"volspring --help: {out.stderr.strip()}")
port = server.free_port()
demo = subprocess.Popen([str(exe), "demo", "--model", "cube", "--no-browser", "--port", str(port)],
                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
try:
    deadline, page = time.monotonic() + 90, None
    while time.monotonic() < deadline and demo.poll() is None:
        try:
            page = get(f"http://127.0.0.1:{port}/")
            break
        except OSError:
            time.sleep(0.3)
    check(page is not None and page[0] == 200 and b"importmap" in page[1],
          "volspring demo did not serve the page: " + (demo.stdout.read() if demo.poll() is not None else "timeout"))
    status, body = get(f"http://127.0.0.1:{port}/node_modules/three/build/three.module.js")
    check(status == 200 and len(body) > 100_000, "volspring demo did not serve three.js")
finally:
    demo.terminate()
    demo.wait(20)
print(f"wheel smoke test passed: volspring {vs.__version__} from {pkg}, viewer bundled, demo served")
