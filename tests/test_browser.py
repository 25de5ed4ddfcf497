"""The viewer in real headless Chromium (Debian's package), driven by
Playwright for Python against a real server on a free loopback port.

Skipped, with the reason, when /usr/bin/chromium or Playwright is missing."""
import io
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is not installed (scripts/setup.sh installs Debian's chromium as root)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed")
Image = pytest.importorskip("PIL.Image")
httpx = pytest.importorskip("httpx")

from volspring.apps.server import WEB_DIR, ServerThread, create_app  # noqa: E402

if not (WEB_DIR / "node_modules" / "three" / "build" / "three.module.js").is_file():
    pytest.skip("three.js is not installed: run `npm install` in web/", allow_module_level=True)

BACKEND = None  # the real engine

ROOT = Path(__file__).resolve().parents[1]
DOCS_PICTURE = ROOT / "docs" / "screenshot.png"
# Tests write under the build folder; `make screenshots` points this at docs/
# to refresh the committed picture on purpose.
SCREENSHOT = Path(os.environ.get("VOLSPRING_SCREENSHOT_DIR") or ROOT / "out" / "test-artifacts") / "screenshot.png"
_DOCS_BEFORE = DOCS_PICTURE.read_bytes() if DOCS_PICTURE.is_file() else None
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run",
        "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEW = {"width": 1280, "height": 800}


@pytest.fixture(scope="module")
def srv():
    with ServerThread(create_app("breast", backend=BACKEND)) as s:
        yield s


@pytest.fixture(scope="module")
def page(srv):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        pg = browser.new_page(viewport=VIEW)
        pg.console_errors = []
        pg.browser_ref = browser
        pg.on("console", lambda m: m.type == "error" and pg.console_errors.append(m.text))
        pg.on("pageerror", lambda e: pg.console_errors.append(f"page error: {e}"))
        pg.goto(srv.url)
        pg.wait_for_function("window.volspring && window.volspring.framesReceived > 5", timeout=30000)
        yield pg
        browser.close()


def hook(page, expr="volspring"):
    return page.evaluate(f"JSON.parse(JSON.stringify({expr}))")


def wait_frames(page, k=5, timeout=20.0):
    n0 = page.evaluate("volspring.framesReceived")
    page.wait_for_function(f"volspring.framesReceived >= {n0 + k}", timeout=timeout * 1000)


def settle(page, seconds=1.0):
    time.sleep(seconds)
    wait_frames(page, 3)


def wait_still(page, timeout=30.0, rel=0.01):
    """Waits until the tissue stops moving (a rebuilt model sags for a few
    seconds; the solid steps at tens of hertz, slower on a loaded machine)."""
    t_end = time.monotonic() + timeout
    last = None
    while time.monotonic() < t_end:
        wait_frames(page, 2)
        d = hook(page, "volspring.maxDisplacement")
        if last is not None and abs(d - last) <= rel * max(d, 1e-4):
            return
        last = d
        time.sleep(0.5)


def wait_force_settled(page, timeout=30.0, rel=0.03):
    """Waits until the loop is in contact and its force changed by less than
    `rel` over half a second (the solid default steps at tens of hertz, and
    slower on a loaded machine: fixed sleeps would read a press half done)."""
    t_end = time.monotonic() + timeout
    last = None
    while time.monotonic() < t_end:
        wait_frames(page, 2)
        f = hook(page, "volspring.contact ? volspring.forceMagnitude : -1")
        if f > 0 and last is not None and abs(f - last) <= rel * f:
            return
        last = f if f > 0 else None
        time.sleep(0.5)


def drag(page, pixels=60, steps=15, hold=1.5, release=True):
    """Press on the tissue at a visible surface point and drag down the screen."""
    pt = page.evaluate("volspring.findSurfacePoint()")
    assert pt, "no tissue under the screen centre"
    page.mouse.move(pt["x"], pt["y"])
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(pt["x"], pt["y"] + pixels * k / steps)
        time.sleep(0.02)
    time.sleep(hold)
    wait_force_settled(page)
    wait_frames(page, 3)
    out = hook(page, "{d: volspring.displacementSinceSnapshot(), F: volspring.forceMagnitude, "
                     "contact: volspring.contact, sum: volspring.lastPositionsChecksum, "
                     "text: document.getElementById('h-force').textContent, loop: volspring.state && volspring.state.stats, dev: volspring.device}")
    if release:
        page.mouse.up()
    return out


def test_page_loads_without_console_errors(page):
    wait_frames(page, 10)
    h = hook(page)
    assert h["connected"] and h["n"] > 1000
    assert h["stats"]["rate_hz"] > 0
    assert page.console_errors == []
    # the HUD shows the numbers
    for el in ("h-rate", "h-med", "h-p99", "h-nodes", "h-vol"):
        assert page.inner_text(f"#{el}") not in ("", "–"), el
    page.wait_for_function("volspring.fps > 0", timeout=10000)


def test_canvas_is_not_blank(page):
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOT))  # the viewer at rest; the press test replaces it
    png = page.locator("#view canvas").screenshot()
    img = Image.open(io.BytesIO(png)).convert("RGB")
    px = list(img.get_flattened_data()) if hasattr(img, 'get_flattened_data') else list(img.getdata())
    bg = px[0]
    distinct = len(set(px))
    changed = sum(1 for p in px if sum(abs(a - b) for a, b in zip(p, bg)) > 30) / len(px)
    assert distinct > 500, distinct
    assert changed > 0.2, changed
    # the tissue colour (skin) is there
    skin = sum(1 for r, g, b in px if r > 150 and r > g > b) / len(px)
    assert skin > 0.05, skin


def test_drag_presses_the_tissue_and_shows_a_force(page):
    settle(page)
    page.evaluate("volspring.snapshot()")
    sum0 = page.evaluate("volspring.lastPositionsChecksum")
    out = drag(page, pixels=40, release=False)
    try:
        assert out["contact"], out
        assert out["d"] > 1e-3, out
        # the rendered mesh follows (the checksum is taken when a frame is drawn)
        page.wait_for_function(f"volspring.lastPositionsChecksum !== {sum0!r}", timeout=10000)
        assert out["F"] > 1e-3 and float(out["text"]) > 0, out
        assert page.is_visible("#h-fvec") and "N" in page.inner_text("#h-fvec")
        if page.evaluate("volspring.maxDisplacement") < 0.05:  # a sane press: show it
            page.screenshot(path=str(SCREENSHOT))
    finally:
        page.mouse.up()
    settle(page)
    # Released: the contact ends within a few of the loop's steps.
    page.wait_for_function("!volspring.contact", timeout=30000)
    assert page.console_errors == []


def test_a_press_keeps_the_surface_intact(page):
    """A 40-pixel drag (a press of a centimetre or two) must not throw any
    node further than 5 cm from its rest position."""
    settle(page)
    out = drag(page, pixels=40, release=False)
    try:
        worst = page.evaluate("volspring.maxDisplacement")
    finally:
        page.mouse.up()
    settle(page)
    assert out["contact"]
    assert worst < 0.05, f"a node moved {worst * 100:.1f} cm from rest under a gentle press"


def set_E(page, E):
    gen = page.evaluate("volspring.generation")
    page.evaluate("""(E) => { const el = document.getElementById('c-E');
        el.value = Math.log10(E); el.dispatchEvent(new Event('change')); }""", E)
    page.wait_for_function(f"volspring.generation > {gen} && volspring.state.generation > {gen}",
                           timeout=60000)
    settle(page, 1.5)
    wait_still(page)
    assert abs(page.evaluate("volspring.state.E") - E) / E < 0.01


def test_stiffer_material_pushes_back_harder_under_the_same_drag(page):
    # The fingertip is rigid (docs/model.md §14): the same drag presses the
    # tissue about as deep at any E, and the force follows E (8x here; the
    # two presses start from different sags, so ask for more than 4x).
    # A 40-pixel drag, as in the press tests above: a 60-pixel one pushes
    # the fingertip deeper than its radius, where the node-on-sphere contact
    # lets it slip between the breast's nodes and the force falls to zero
    # (a known defect, docs/model.md §14; tests/test_realtime.py holds it
    # as an expected failure).
    res = {}
    for E in (1500.0, 12000.0):
        set_E(page, E)
        page.evaluate("volspring.snapshot()")
        res[E] = drag(page, pixels=40)
        settle(page)
    set_E(page, 3000.0)
    # The hand feels the haptic loop's force (docs/model.md §16): before the
    # body's step has solved the contact it is the first touch's Hertz force
    # on the surface the last step left (§16.2), which follows E too. So a
    # drag counts when a force was felt; the body's own contact flag can lag
    # it by a step (measured: a drag at 16 Hz felt 6 mN with the flag off).
    missed = [E for E, r in res.items() if not (r["contact"] or r["F"] > 1e-3)]
    slow = [E for E in missed if (res[E]["loop"] or {}).get("rate_hz", 0.0) < 5.0]
    if missed and slow == missed:
        # On a loaded 2-core machine a rebuilt solid breast's body can run at
        # 1-2 Hz (its first touch's column solves take about 1 s and the
        # page's software rendering takes a core): then the drag may end
        # before a step sees the contact. That measures the machine; the
        # physics is asserted in test_realtime.py and test_server.py.
        pytest.skip("the body stepped below 5 Hz and missed the drag: " +
                    ", ".join(f"E={E:g}: {res[E]['loop'].get('rate_hz', 0.0):.1f} Hz" for E in slow))
    assert not missed, {E: (r["loop"], r["dev"], r["F"]) for E, r in res.items()}
    assert res[12000.0]["F"] > 4.0 * res[1500.0]["F"], res
    assert page.console_errors == []


def test_a_haptic_device_is_drawn_where_it_holds_the_tool(page, srv):
    # `volspring haptics --viewer` (docs/haptics.md): the device drives the
    # tool through the same host, and the page draws the fingertip there
    # (12 mm above the apex for an 8 mm tip: clear of the tissue, so it is
    # drawn exactly at the device), and hides it when the device lets go.
    sim = srv.server.config.app.state.demo.sim
    settle(page)
    x = np.asarray(sim.rt.positions(), float)
    apex = x[int(np.argmax(x[:, 2]))]
    p = apex + [0.0, 0.0, page.evaluate("volspring.state.tip_radius") + 0.004]
    sim.device_probe(p)
    try:
        page.wait_for_function("volspring.remoteDevice !== null", timeout=10000)
        wait_frames(page, 3)
        h = hook(page, "{dev: volspring.remoteDevice, tool: volspring.toolCentre}")
        # the position crosses the wire as float32: within its rounding
        f32 = dict(rtol=2.0 ** -24, atol=0.0)
        assert np.allclose(h["dev"], p, **f32), h
        assert h["tool"] is not None and np.allclose(h["tool"], p, **f32), h
    finally:
        sim.device_release()
    page.wait_for_function("volspring.remoteDevice === null && volspring.toolCentre === null", timeout=10000)
    assert page.console_errors == []


def test_malformed_messages_do_not_stop_the_server(page, srv):
    n_err = len(page.evaluate("volspring.errors"))
    for raw in ["{oops", "42", json.dumps({"type": "nope"}),
                json.dumps({"type": "probe", "position": [0, "a", 0]}),
                '{"type":"material","E":NaN}', json.dumps({"type": "radius", "r": -1}),
                "x" * 70000]:
        page.evaluate("(t) => volspring.sendRaw(t)", raw)
    page.wait_for_function(f"volspring.errors.length >= {n_err + 7}", timeout=10000)
    wait_frames(page, 10)
    assert hook(page, "volspring.connected")
    assert httpx.get(srv.url + "health", timeout=10).json()["ok"]
    # a second tab sees the same simulation
    other = page.browser_ref.new_page(viewport={"width": 640, "height": 400})
    try:
        other.goto(srv.url)
        other.wait_for_function("window.volspring && volspring.framesReceived > 3", timeout=30000)
        assert other.evaluate("volspring.n") == page.evaluate("volspring.n")
    finally:
        other.close()
    wait_frames(page, 5)
    # the errors are shown to the user, not thrown
    assert page.inner_text("#msg") != ""
    assert page.console_errors == []


def test_the_docs_picture_changes_only_on_request():
    """Runs last: the tests leave the committed docs/screenshot.png alone
    unless asked to refresh it (`make screenshots`)."""
    assert SCREENSHOT.is_file(), SCREENSHOT
    if not os.environ.get("VOLSPRING_SCREENSHOT_DIR"):
        assert SCREENSHOT.resolve() != DOCS_PICTURE.resolve()
        now = DOCS_PICTURE.read_bytes() if DOCS_PICTURE.is_file() else None
        assert now == _DOCS_BEFORE, "a test rewrote docs/screenshot.png"
