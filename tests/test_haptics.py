"""The haptic device bridge (docs/haptics.md): the datagram format, the
bridge end to end on a small solid cube, its watchdog and force bounds,
passivity of a press cycle through it, the C client, and the demo sharing
its loop with a device."""
from __future__ import annotations

import math
import shutil
import socket
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import volspring as vs
from volspring.apps.haptics import Bridge, HostTarget
from volspring.haptics import protocol as P

ROOT = Path(__file__).resolve().parents[1]
TIP = 0.008  # the default fingertip radius, m
TOP = 0.05  # the cube's top face, m
#: The watchdog of the tests that are not about it, s: on two loaded cores a
#: Python device can stall for tens of milliseconds (34 ms seen), which past
#: the default 50 ms would rightly release the tool in the middle of a test.
CALM = 0.5


# ------------------------------------------------------------------ the format
def test_device_and_force_messages_round_trip():
    rng = np.random.default_rng(11)
    cases = [(0, 0, (0.0, 0.0, 0.0), 0, 0), (2**64 - 1, 2**64 - 1, (-0.0, 1e300, -1e-300), 2**32 - 1, 2**16 - 1)]
    cases += [(int(rng.integers(0, 2**63)), int(rng.integers(0, 2**63)), tuple(rng.normal(0, 0.1, 3)),
               int(rng.integers(0, 2**32)), int(rng.integers(0, 4))) for _ in range(200)]
    for seq, t, pos, buttons, flags in cases:
        data = P.pack_device(seq, t, pos, buttons, flags)
        assert len(data) == P.DEVICE_BYTES == 56
        m = P.unpack_device(data)
        assert (m.sequence, m.device_time_ns, m.buttons, m.flags) == (seq, t, buttons, flags)
        assert all(struct.pack("<d", a) == struct.pack("<d", b) for a, b in zip(m.position, pos))  # bit for bit
        f = tuple(rng.normal(0, 2, 3))
        reply = P.pack_force(seq, t, seq // 3, f, status=0x3F, loop_rate_hz=997.5, loop_steps=seq)
        assert len(reply) == P.FORCE_BYTES == 64
        r = P.unpack_reply(reply)
        assert (r.sequence, r.device_time_ns, r.bridge_time_ns, r.force, r.status) == (seq, t, seq // 3, f, 0x3F)
        assert r.loop_rate_hz == 997.5 and r.loop_steps == seq % 2**32
    e = P.unpack_reply(P.pack_error(7, P.ERROR_LENGTH, "é" * 200))
    assert e.sequence == 7 and e.code == P.ERROR_LENGTH and len(e.message.encode()) <= P.MAX_ERROR_TEXT


def test_malformed_datagrams_are_refused_with_the_reason():
    good = P.pack_device(5, 1, (0.0, 0.0, 0.05))
    with pytest.raises(P.ProtocolError, match="56 bytes, this one is 55") as e:
        P.unpack_device(good[:-1])
    assert e.value.code == P.ERROR_LENGTH and e.value.sequence == 5
    with pytest.raises(P.ProtocolError, match="56 bytes, this one is 57"):
        P.unpack_device(good + b"\0")
    with pytest.raises(P.ProtocolError, match="bad magic") as e:
        P.unpack_device(b"GET / HTTP/1.1\r\n" + bytes(40))
    assert e.value.code == 0  # not this protocol: the bridge does not answer
    with pytest.raises(P.ProtocolError, match="version 2 is not supported") as e:
        P.unpack_device(good[:4] + b"\x02" + good[5:])
    assert e.value.code == P.ERROR_VERSION
    with pytest.raises(P.ProtocolError, match="type 2") as e:
        P.unpack_device(good[:5] + b"\x02" + good[6:])
    assert e.value.code == P.ERROR_TYPE
    for bad in (math.nan, math.inf, -math.inf):
        data = good[:32] + struct.pack("<d", bad) + good[40:]
        with pytest.raises(P.ProtocolError, match="not finite") as e:
            P.unpack_device(data)
        assert e.value.code == P.ERROR_NOT_FINITE
        with pytest.raises(P.ProtocolError, match="finite"):
            P.pack_device(1, 0, (0.0, bad, 0.0))
    with pytest.raises(P.ProtocolError, match="sequence"):
        P.pack_device(-1, 0, (0.0, 0.0, 0.0))
    with pytest.raises(P.ProtocolError, match="three"):
        P.pack_device(1, 0, (0.0, 0.0))
    with pytest.raises(P.ProtocolError, match="too short"):
        P.unpack_device(b"VSH")


# ------------------------------------------------------------------ the bridge
def _cube(n=4):
    """A 10 cm solid cube of 6n^2+2 surface nodes on a fixed base (no gravity: the top stays at 5 cm)."""
    mesh = vs.shapes.cube(n=n, size=0.1)
    z = mesh.vertices[:, 2]
    return mesh, vs.Model(mesh, vs.Material(E=3000.0, nu=0.45, mass=0.1), fixed=z < z.min() + 1e-9)


@pytest.fixture(scope="module")
def cube():
    return _cube()[1]


def _hold(client, position, seconds, period=0.002):
    """Send ``position`` every ``period`` s for ``seconds``; the replies."""
    out, t0 = [], time.monotonic()
    while time.monotonic() - t0 < seconds:
        out.append(client.exchange_full(position))
        time.sleep(period)
    return out


def test_pressing_the_surface_pushes_the_device_out(cube):
    with vs.Realtime(cube) as rt, Bridge(rt, port=0, watchdog_s=CALM) as bridge, \
            vs.haptics.Client(port=bridge.port) as dev:
        # far away: no contact, no force
        r = _hold(dev, (0.0, 0.0, TOP + TIP + 0.01), 0.1)[-1]
        assert r.force == (0.0, 0.0, 0.0) and not r.status & P.STATUS_CONTACT
        # 3 mm into the top face at its centre node, then into the +x face at its centre node
        for centre, normal in (((0.0, 0.0, TOP), (0, 0, 1)), ((TOP, 0.0, 0.0), (1, 0, 0))):
            n = np.array(normal, float)
            replies = _hold(dev, tuple(np.array(centre) + n * (TIP - 0.003)), 0.6)
            f = np.array(replies[-1].force)
            assert replies[-1].status & P.STATUS_CONTACT
            # out of the surface: along its outward normal, more than sideways
            assert f @ n > 0.05, f
            assert f @ n > np.linalg.norm(f - (f @ n) * n), f
            dev.release()
            time.sleep(0.1)
        s = bridge.stats()
        assert s["replies"] == s["datagrams"] and s.get("refused", 0) == 0


def test_bridge_answers_malformed_datagrams_and_keeps_serving(cube):
    with vs.Realtime(cube) as rt, Bridge(rt, port=0) as bridge:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.settimeout(0.5)
        raw.connect(("127.0.0.1", bridge.port))
        good = P.pack_device(9, 0, (0.0, 0.0, 0.1))
        bad = {P.ERROR_LENGTH: good[:40], P.ERROR_VERSION: good[:4] + b"\x07" + good[5:],
               P.ERROR_TYPE: good[:5] + b"\x03" + good[6:],
               P.ERROR_NOT_FINITE: good[:24] + struct.pack("<d", math.nan) + good[32:]}
        for code, data in bad.items():
            raw.send(data)
            e = P.unpack_reply(raw.recv(256))
            assert isinstance(e, P.ErrorReply) and e.code == code, e
        raw.send(good + bytes(5000))  # oversized: refused with its true length
        e = P.unpack_reply(raw.recv(256))
        assert e.code == P.ERROR_LENGTH and "this one is 5056" in e.message and e.sequence == 9
        raw.send(b"\xff" * 56)  # not this protocol: no answer
        raw.send(bytes(5000))  # no magic either: no answer
        raw.send(good)
        r = P.unpack_reply(raw.recv(256))  # the next answer is the good datagram's
        assert isinstance(r, P.ForceReply) and r.sequence == 9
        raw.close()
        s = bridge.stats()
        assert s["refused"] == 5 and s["ignored"] == 2 and s["replies"] == 1
        assert rt.stats()["status"] == "running"


def test_watchdog_releases_the_tool_and_zeroes_the_force(cube):
    watchdog = 0.2  # the mechanism at any setting; 4x the default so a stalled test device is no trip
    with vs.Realtime(cube) as rt, Bridge(rt, port=0, watchdog_s=watchdog) as bridge, \
            vs.haptics.Client(port=bridge.port) as dev, vs.haptics.Client(port=bridge.port) as other:
        pressed = (0.0, 0.0, TOP + TIP - 0.003)
        replies = _hold(dev, pressed, 0.5, period=0.01)  # 10 ms apart: under the watchdog
        assert replies[-1].status & P.STATUS_CONTACT and np.linalg.norm(replies[-1].force) > 0.05
        assert bridge.stats().get("watchdog_trips", 0) == 0
        # a second device waits: zero force, marked busy, its position ignored
        b = other.exchange_full((0.0, 0.0, TOP + TIP - 0.006))
        assert b.status & P.STATUS_BUSY and b.force == (0.0, 0.0, 0.0)
        time.sleep(4 * watchdog)  # the device falls silent
        s = bridge.stats()
        assert s["watchdog_trips"] == 1 and s["owner"] is None
        assert s["last_trip_silence_ms"] >= 1e3 * watchdog  # never early
        assert rt.contact_point() is None and rt.feedback_force() == (0.0, 0.0, 0.0)
        # back again: told the watchdog fired, once
        assert dev.exchange_full(pressed).status & P.STATUS_WATCHDOG
        assert not dev.exchange_full(pressed).status & P.STATUS_WATCHDOG  # said once


def _check_bounds(replies, limit, rate):
    f = np.array([r.force for r in replies])
    t = np.array([r.bridge_time_ns for r in replies]) * 1e-9
    assert np.linalg.norm(f, axis=1).max() <= limit
    steps = np.linalg.norm(np.diff(f, axis=0), axis=1)
    # the same clock stamps the reply and the bound: no tolerance beyond rounding
    assert (steps <= rate * np.diff(t) + 1e-12).all(), (steps - rate * np.diff(t)).max()
    return f


@pytest.mark.parametrize("bridge_limit", [0.2, None], ids=["bridge-tighter", "loop-limits"])
def test_force_and_force_rate_limits_hold_between_replies(cube, bridge_limit):
    loop_limit, loop_rate = 0.3, 40.0
    with vs.Realtime(cube, force_limit=loop_limit, force_rate_limit=loop_rate) as rt, \
            Bridge(rt, port=0, force_limit=bridge_limit, watchdog_s=CALM) as bridge, \
            vs.haptics.Client(port=bridge.port) as dev:
        limit = bridge_limit or loop_limit
        assert bridge.force_limit == limit and bridge.force_rate_limit == loop_rate
        replies = _hold(dev, (0.0, 0.0, TOP + TIP + 0.01), 0.05)
        # teleports deep into the cube and out, then a drive 6 mm deep
        for depth in (0.006, -0.01, 0.006, -0.01):
            replies += _hold(dev, (0.0, 0.0, TOP + TIP - depth), 0.15, period=0.001)
        replies += _hold(dev, (0.0, 0.0, TOP + TIP - 0.006), 0.3, period=0.001)
        f = _check_bounds(replies, limit, loop_rate)
        # the bounds were met, not just never approached
        assert np.linalg.norm(f, axis=1).max() > 0.95 * limit
        assert any(r.status & P.STATUS_FORCE_LIMITED for r in replies)


def test_held_device_gains_no_energy(cube):
    """Held still after a press, the device does no work (dx = 0) and the
    loop must not make any: the stored energy, which grows with |F|, may
    not grow, and the force settles."""
    path = np.column_stack([np.arange(2000) / 1000.0, np.zeros(2000), np.zeros(2000),
                            TOP + TIP + 0.002 - np.minimum(np.arange(2000) / 500.0, 1.0) * 0.005])
    with vs.Realtime(cube) as rt, Bridge(rt, port=0, watchdog_s=CALM) as bridge, \
            vs.haptics.Client(port=bridge.port) as dev:
        rec = vs.haptics.RecordedDevice(path).run(dev)
    held = np.linalg.norm(rec.force[500:], axis=1)  # from arrival at 3 mm on
    held = held[np.isfinite(held)]
    first, last = held[:500], held[-500:]
    assert last.mean() > 0.05
    assert last.max() <= first.max()
    # settled: a held press settles to the static press within 1% (docs/model.md §14)
    assert last.max() - last.min() <= 0.01 * last.mean()


def test_press_cycle_through_the_bridge_is_passive(cube):
    """A closed press-release path (4 mm, 2 s, twice): the work of the
    rendered force on the device, each force held to the next sample as a
    servo loop does, is not positive beyond what the sampling leaves
    unknown (Σ ½|ΔF·Δx|, Recording.hold_ambiguity_J). The tissue is damped:
    over a closed cycle it takes energy from the hand."""
    path = vs.haptics.press_cycle((0.0, 0.0, TOP), depth=0.004, tip_radius=TIP, period=2.0, cycles=2)
    with vs.Realtime(cube) as rt, Bridge(rt, port=0, watchdog_s=CALM) as bridge, \
            vs.haptics.Client(port=bridge.port) as dev:
        time.sleep(0.2)
        rec = vs.haptics.RecordedDevice(path).run(dev)
    assert rec.lost == 0
    assert np.allclose(rec.position[0], rec.position[-1]) and not np.any(rec.force[[0, -1]])  # closed, free ends
    f_max = np.linalg.norm(rec.force, axis=1).max()
    assert f_max > 0.1  # it did press
    w, ambiguity = rec.work_J(), rec.hold_ambiguity_J()
    assert w <= ambiguity, (w, ambiguity)


# ------------------------------------------------------------------ the C client
def _cc():
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


class _Fixed:
    """A target with a known force, recording the positions it is sent."""

    force_limit, force_rate_limit = 8.0, 1000.0

    def __init__(self):
        self.positions = []

    def set_device(self, p):
        self.positions.append(tuple(p))

    def release(self):
        pass

    def reset(self):
        pass

    def feedback_force(self):
        return (0.125, -0.25, 1.0 / 3.0)

    def contact_point(self):
        return (0.0, 0.0, 0.05)

    def stats(self):
        return dict(rate_hz=1000.0, steps=12345, status="running", force_limited=0)


MINGW = shutil.which("x86_64-w64-mingw32-gcc")


@pytest.mark.skipif(MINGW is None, reason="no MinGW-w64 cross compiler (scripts/setup.sh installs "
                    "Debian's gcc-mingw-w64-x86-64 as root)")
def test_the_c_header_and_examples_build_for_windows(tmp_path):
    # The Winsock branch of the header (OpenHaptics and most device SDKs
    # run on Windows): both examples compile and link against ws2_32 with
    # every warning an error. Running them needs Windows; the protocol is
    # the POSIX build's test below.
    for name in ("exchange", "servo_example"):
        out = subprocess.run([MINGW, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror",
                              f"-I{ROOT / 'include'}", str(ROOT / "examples" / "haptics" / f"{name}.c"),
                              "-o", str(tmp_path / f"{name}.exe"), "-lws2_32"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert (tmp_path / f"{name}.exe").read_bytes()[:2] == b"MZ"  # a Windows executable


@pytest.mark.skipif(_cc() is None, reason="no C compiler (cc, gcc or clang) on this machine")
def test_c_header_round_trips_with_the_bridge(tmp_path, cube):
    cc = _cc()
    exe = {}
    for name in ("exchange", "servo_example"):
        exe[name] = tmp_path / name
        subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{ROOT / 'include'}",
                        str(ROOT / "examples" / "haptics" / f"{name}.c"), "-o", str(exe[name]), "-lm"],
                       check=True, capture_output=True, text=True)
    cxx = shutil.which("c++") or shutil.which("g++")
    if cxx:  # device SDKs such as CHAI3D are C++: the header must compile there too
        subprocess.run([cxx, "-std=c++11", "-Wall", "-Wextra", "-pedantic", "-Werror", "-x", "c++", "-fsyntax-only",
                        f"-I{ROOT / 'include'}", str(ROOT / "examples" / "haptics" / "exchange.c")],
                       check=True, capture_output=True, text=True)
    # packing and unpacking, bit for bit both ways
    target = _Fixed()
    with Bridge(target, port=0) as bridge:
        pos = ("0.0123456789012345", "-0.0314159265358979", "0.0550000000000001")
        out = subprocess.run([str(exe["exchange"]), "--port", str(bridge.port), "--count", "3", *pos],
                             capture_output=True, text=True, timeout=20)
        assert out.returncode == 0, out.stderr
        lines = [ln.split() for ln in out.stdout.splitlines()]
        assert [int(ln[0]) for ln in lines] == [1, 2, 3]
        for ln in lines:
            assert tuple(float(x) for x in ln[3:6]) == target.feedback_force()
            assert int(ln[6]) == P.STATUS_CONTACT and float(ln[7]) == 1000.0 and int(ln[8]) == 12345
        assert target.positions == [tuple(float(x) for x in pos)] * 3
        # a refused datagram is reported by the C side too
        out = subprocess.run([str(exe["exchange"]), "--port", str(bridge.port), "nan", "0", "0"],
                             capture_output=True, text=True, timeout=20)
        assert out.returncode == 1 and "finite" in out.stderr
    # the servo example's stub hand presses the cube 4 mm and lets go, without blocking a tick
    with vs.Realtime(cube) as rt, Bridge(rt, port=0, force_limit=0.5, watchdog_s=CALM) as bridge:
        out = subprocess.run([str(exe["servo_example"]), "--port", str(bridge.port), "--seconds", "2.2",
                              "--origin", f"0,0,{TOP + TIP + 0.002}"], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        got = dict(zip(out.stdout.split()[::2], map(float, out.stdout.split()[1::2])))
        assert got["ticks"] == 2200 and got["replies"] > 0.5 * got["ticks"]
        assert got["contact_ticks"] > 0 and 0.05 < got["max_force_N"] <= 0.5
        t0 = time.monotonic()  # it lifted the tool when it ended (sent without waiting for the reply)
        while bridge.stats().get("releases", 0) == 0 and time.monotonic() - t0 < 2.0:
            time.sleep(0.01)
        assert bridge.stats().get("releases", 0) == 1 and bridge.owner is None


# ------------------------------------------------------------------ the demo's loop
def test_demo_host_and_device_share_one_tool():
    from volspring.apps.server.host import SimulationHost

    mesh, _ = _cube()
    z = mesh.vertices[:, 2]
    sim = SimulationHost(vs, mesh, z < z.min() + 1e-9, "cube", gravity=False)
    try:
        with Bridge(HostTarget(sim), port=0, watchdog_s=0.2) as bridge, \
                vs.haptics.Client(port=bridge.port) as dev:
            pressed = (0.0, 0.0, TOP + TIP - 0.003)
            r = _hold(dev, pressed, 0.4)[-1]
            assert r.status & P.STATUS_CONTACT and r.force[2] > 0.05
            # the page's probe and release wait while the device drives the tool:
            # 20 ms without a datagram (under the watchdog), the tool stays pressed
            sim.probe((0.03, 0.03, 0.2))
            sim.release()
            time.sleep(0.02)
            assert sim.device_live and sim.rt.contact_point() is not None
            r = _hold(dev, pressed, 0.1)[-1]
            assert r.status & P.STATUS_CONTACT
            time.sleep(0.8)  # silent past the watchdog: released, and the page may probe again
            assert not sim.device_live and sim.rt.contact_point() is None
            sim.probe(pressed)
            time.sleep(0.3)
            assert sim.rt.contact_point() is not None
    finally:
        sim.stop()


def test_demo_app_serves_a_device_on_its_loop():
    from volspring.apps.haptics import attach_bridge
    from volspring.apps.server import ServerThread, create_app
    import urllib.request

    mesh, _ = _cube()
    z = mesh.vertices[:, 2]
    app = attach_bridge(create_app(mesh, fixed=z < z.min() + 1e-9, gravity=False, web_dir=ROOT / "web"), port=0,
                        watchdog_s=CALM)
    with ServerThread(app) as srv:
        bridge = app.state.haptics
        with vs.haptics.Client(port=bridge.port) as dev:
            r = _hold(dev, (0.0, 0.0, TOP + TIP - 0.003), 0.4)[-1]
            assert r.status & P.STATUS_CONTACT and r.force[2] > 0.05
            assert app.state.demo.sim.device_live
        with urllib.request.urlopen(srv.url + "health", timeout=10) as resp:
            assert resp.status == 200
    assert bridge.sock.fileno() == -1  # the bridge ended with the app


def test_command_line_bridge_serves_until_interrupted():
    import os
    import signal
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Started as a background job of a non-interactive shell is (SIGINT
    # ignored, which Python keeps): the command must still stop on it.
    # Regression: it slept on in its serve loop (a clean-clone run in the
    # background hung here). -X faulthandler: a SIGABRT prints every
    # thread's stack (see `ended`).
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "volspring.apps.cli", "haptics", "--model",
                             "cube", "--port", str(port), "--force-limit", "3.3", "--watchdog-ms", "80"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))

    def ended(proc):
        # If it does not end, the failure says where each thread was.
        try:
            return proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            out, err = proc.communicate(timeout=30)
            pytest.fail(f"the bridge did not stop within 30 s of Ctrl+C; its threads then:\n{err[-6000:]}")
    try:
        line = proc.stdout.readline()
        while line and "udp://" not in line:
            line = proc.stdout.readline()
        assert f"udp://127.0.0.1:{port}" in line and "3.3 N" in line and "80 ms" in line, line
        with vs.haptics.Client(port=port, timeout=1.0) as dev:
            r = dev.exchange_full((0.0, 0.0, 0.5))
            assert r.force == (0.0, 0.0, 0.0) and not r.status & P.STATUS_NO_LOOP
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = ended(proc)
    assert proc.returncode == 0, err
    # with the viewer: the same loop serves the page and the device
    from volspring.apps.server import free_port
    import urllib.request
    web = free_port()
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "volspring.apps.cli", "haptics", "--model",
                             "cube", "--port", str(port), "--viewer", "--viewer-port", str(web), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        line = proc.stdout.readline()
        assert f"udp://127.0.0.1:{port}" in line and f"http://127.0.0.1:{web}/" in line, line
        with vs.haptics.Client(port=port, timeout=1.0) as dev:
            t0 = time.monotonic()
            while True:  # the app builds its model after it starts listening
                try:
                    r = dev.exchange_full((0.0, 0.0, 0.5))
                    break
                except vs.haptics.HapticsTimeout:
                    assert time.monotonic() - t0 < 120, "the bridge did not answer"
            assert r.force == (0.0, 0.0, 0.0) and not r.status & (P.STATUS_NO_LOOP | P.STATUS_FAULT)
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/health", timeout=10) as resp:
            assert resp.status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = ended(proc)
    assert proc.returncode == 0, err
    bad = subprocess.run([sys.executable, "-m", "volspring.apps.cli", "haptics", "--watchdog-ms", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--watchdog-ms" in bad.stderr
