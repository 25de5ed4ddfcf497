"""End-to-end UDP latency of the haptic bridge (docs/haptics.md, measured):
a recorded device at 1 kHz presses a model through `volspring haptics`'s
bridge in this process and times each DEVICE datagram's send to its FORCE
reply's arrival.

    .venv/bin/python scripts/haptics_latency.py [--seconds 5] [--models cube,breast] [--scheme B] [--viewer] [--client c]

--viewer also runs the browser demo's app on the same loop (no page
connected), as `volspring haptics --viewer` does. --client c sends from
examples/haptics/exchange.c instead (compiled here with cc; it holds the
tool 3 mm deep rather than pressing and lifting). Prints one JSON line per model.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import volspring as vs
from volspring.apps.haptics import Bridge, HostTarget, attach_bridge


def _model(name):
    if name == "cube":  # 98 surface nodes: the loop holds 1 kHz
        mesh = vs.shapes.cube(n=4, size=0.1)
        fixed = mesh.vertices[:, 2] < mesh.vertices[:, 2].min() + 1e-9
    else:  # as the demo runs it
        mesh = vs.shapes.breast()
        fixed = vs.shapes.base_nodes(mesh)
    return mesh, np.asarray(fixed, bool)


def _path(positions, seconds, rate_hz=1000.0, tip=0.008, depth=0.003):
    """Approach the highest node where it is now (the breast sags under
    gravity), press `depth` m down, hold, lift: `seconds` long."""
    v = np.asarray(positions, float)
    high = np.flatnonzero(v[:, 2] > v[:, 2].max() - 1e-4)  # the top face's nodes: the one nearest its middle
    top = v[high[np.argmin(np.linalg.norm(v[high, :2] - v[high, :2].mean(axis=0), axis=1))]]
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    ramp = np.clip(np.minimum(t, seconds - t) / 0.5, 0.0, 1.0)  # 0.5 s in, hold, 0.5 s out
    z = top[2] + tip + 0.002 - ramp * (0.002 + depth)
    return np.column_stack([t, np.full(n, top[0]), np.full(n, top[1]), z])


ROOT = Path(__file__).resolve().parents[1]


def _c_latency(port, position, seconds):
    """Round trips (s) of examples/haptics/exchange.c holding ``position`` at 1 kHz."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise SystemExit("--client c needs a C compiler (cc or gcc)")
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "exchange"
        subprocess.run([cc, "-std=c99", "-O2", f"-I{ROOT / 'include'}", str(ROOT / "examples/haptics/exchange.c"),
                        "-o", str(exe), "-lm"], check=True)
        out = subprocess.run([str(exe), "--port", str(port), "--count", str(int(seconds * 1000)), "--rate", "1000",
                              *(repr(float(c)) for c in position)], capture_output=True, text=True, check=True)
    rows = [line.split() for line in out.stdout.splitlines()]
    return np.array([int(r[9]) for r in rows]) * 1e-9, np.array([[float(x) for x in r[3:6]] for r in rows])


def measure(name, seconds, viewer=False, scheme="solid", client="python"):
    mesh, fixed = _model(name)
    material = vs.Material(E=3000.0, nu=0.45, mass=0.5 if name == "breast" else 0.1)
    gravity = (0.0, 0.0, -9.81) if name == "breast" else (0.0, 0.0, 0.0)
    t0 = time.perf_counter()
    if viewer:
        from volspring.apps.server import ServerThread, create_app
        app = attach_bridge(create_app(mesh, fixed=fixed, mass=material.mass, gravity=name == "breast",
                                       scheme=scheme), port=0)
        ctx = ServerThread(app)
        ctx.start(timeout=600)
        bridge, rt = app.state.haptics, app.state.demo.sim.rt
    else:
        model = vs.Model(mesh, material, fixed=fixed, gravity=gravity, scheme=scheme)
        rt = vs.Realtime(model)
        bridge = Bridge(rt, port=0).start()
    build_s = time.perf_counter() - t0
    try:
        time.sleep(2.0)
        path = _path(rt.positions(), seconds)
        if client == "c":
            lat_s, forces = _c_latency(bridge.port, path[len(path) // 2, 1:], seconds)
            lat, f = lat_s * 1e6, np.linalg.norm(forces, axis=1)
            sent, lost, late = int(seconds * 1000), int(seconds * 1000) - len(lat_s), None
        else:
            with vs.haptics.Client(port=bridge.port, timeout=0.5) as dev:
                rec = vs.haptics.RecordedDevice(path).run(dev)
            lat, f = rec.latency_s * 1e6, np.linalg.norm(rec.force, axis=1)
            sent, lost, late = len(rec.sent), int(rec.lost), int(rec.late)
        st = rt.stats()
        bs = bridge.stats()
        return dict(model=name, scheme=scheme, viewer=viewer, client=client, surface_nodes=int(len(mesh.vertices)),
                    seconds=seconds, datagrams=sent, lost=lost, late_sends=late,
                    latency_median_us=round(float(np.median(lat)), 1),
                    latency_p99_us=round(float(np.percentile(lat, 99)), 1),
                    latency_max_us=round(float(lat.max()), 1),
                    bridge_work_median_us=round(bs["work_median_us"], 1), bridge_work_p99_us=round(bs["work_p99_us"], 1),
                    loop_rate_hz=round(float(st["rate_hz"]), 1), max_force_N=round(float(np.nanmax(f)), 4),
                    build_s=round(build_s, 1), cpus=os.cpu_count(), load_average=os.getloadavg()[0])
    finally:
        if viewer:
            ctx.stop()
        else:
            bridge.stop()
            rt.stop()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--models", default="cube,breast")
    p.add_argument("--viewer", action="store_true")
    p.add_argument("--scheme", default="solid", choices=["solid", "A", "B"])
    p.add_argument("--client", default="python", choices=["python", "c"])
    a = p.parse_args()
    for name in a.models.split(","):
        print(json.dumps(measure(name, a.seconds, a.viewer, a.scheme, a.client)), flush=True)


if __name__ == "__main__":
    main()
