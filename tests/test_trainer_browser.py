"""The palpation trainer in real headless Chromium, end to end: load a case
file, press, mark, reveal, score, save; and the viewer's states (rebuilding,
paused, disconnected and back, help, a 390 px phone).

Screenshots of each state go to out/test-artifacts/viewer/, or to
$VOLSPRING_SCREENSHOT_DIR/viewer/ (``make screenshots`` sets docs/).
Skipped, with the reason, when /usr/bin/chromium or Playwright is missing."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from test_browser import ARGS, CHROMIUM, hook, wait_force_settled, wait_frames  # noqa: E402  (skips as it does)

sync_api = pytest.importorskip("playwright.sync_api")

from volspring.apps import trainer as T  # noqa: E402
from volspring.apps.server import ServerThread, create_app, free_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHOTS = Path(os.environ.get("VOLSPRING_SCREENSHOT_DIR") or ROOT / "out" / "test-artifacts") / "viewer"
VIEW = {"width": 1280, "height": 800}
SEED = 21


def shot(page, name):
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"))


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def open_page(browser, url, viewport=VIEW):
    pg = browser.new_page(viewport=viewport, accept_downloads=True)
    pg.console_errors = []
    pg.on("console", lambda m: m.type == "error" and pg.console_errors.append(m.text))
    pg.on("pageerror", lambda e: pg.console_errors.append(f"page error: {e}"))
    pg.received = []  # every text message the page's WebSocket got, in order
    pg.on("websocket", lambda ws: ws.on("framereceived",
                                        lambda f: isinstance(f, str) and pg.received.append(f)))
    pg.goto(url)
    pg.wait_for_function("window.volspring && volspring.framesApplied > 3", timeout=60000)
    return pg


@pytest.fixture(scope="module")
def srv():
    with ServerThread(create_app("anatomical")) as s:
        yield s


def test_trainer_flow_end_to_end(browser, srv, tmp_path):
    case = T.random_case(SEED, 2, "anatomical")
    truth = T.lump_depths(case)
    path = tmp_path / "case.json"
    T.save_case(case, path)
    page = open_page(browser, srv.url)
    try:
        # 1. an instructor's case file, loaded through the page
        page.set_input_files("#t-file", str(path))
        page.wait_for_function("volspring.caseState && volspring.caseState.active", timeout=120000)
        page.wait_for_function("!volspring.building", timeout=60000)
        assert "lumps" not in hook(page, "volspring.caseState")
        assert page.is_enabled("#t-reveal") and not page.is_enabled("#t-save")
        wait_frames(page, 3)
        shot(page, "trainer-1-case-loaded")

        # 2. a press: the force, its plots, the colour map, the tool at the surface
        page.select_option("#c-colour", "press")
        pt = page.evaluate("volspring.findSurfacePoint()")
        page.mouse.move(pt["x"], pt["y"])
        page.mouse.down()
        for k in range(1, 16):
            page.mouse.move(pt["x"], pt["y"] + 40 * k / 15)
            page.wait_for_timeout(20)
        try:
            wait_force_settled(page)
            wait_frames(page, 3)
            out = hook(page, "{F: volspring.forceMagnitude, contact: volspring.contact, depth: volspring.depth, "
                             "trace: volspring.pressTrace.length, scale: volspring.colourScaleMm, "
                             "clear: volspring.toolClearance(), tip: volspring.state.tip_radius, "
                             "tool: volspring.toolCentre, lag: volspring.toolLag}")
            assert out["contact"] and out["F"] > 1e-3, out
            assert out["depth"] > 1e-3 and out["trace"] > 3, out
            assert out["scale"] >= 1, out  # the legend's full scale, mm
            # the drawn fingertip has its true radius and no node of the drawn
            # frame inside it (float32 positions: 1 micrometre)
            assert out["clear"] >= out["tip"] - 1e-6, out
            assert page.evaluate("volspring.toolCentre") is not None
            print(f"tool back-off from the device after the force settled: {1000 * out['lag']:.2f} mm")
            assert page.is_visible("#legend-bar") and "mm" in page.inner_text("#lg-2")
            shot(page, "trainer-2-press")
        finally:
            page.mouse.up()
        page.wait_for_function("!volspring.contact", timeout=30000)

        # 3. marks where the lumps are (the test knows the case; the page does not)
        page.select_option("#c-colour", "skin")
        page.evaluate("volspring.topView()")
        page.check("#t-markmode")
        wait_frames(page, 3)
        targets = [np.add(d["surface_point"], [0.003, 0.0, 0.0]).tolist() for d in truth]
        far = [-0.05, 0.045, 0.0]  # the rim's region, far from both lumps
        for k, p in enumerate(targets + [far]):
            s = page.evaluate("(p) => volspring.screenOfRest(p)", p)
            if k < len(targets):
                assert s["visible"], (k, p, s)
            page.mouse.click(s["x"], s["y"])
            page.wait_for_function(f"volspring.caseState.marks.length === {k + 1}", timeout=20000)
        assert len(hook(page, "volspring.caseState.marks")) == 3
        wait_frames(page, 3)
        shot(page, "trainer-3-marked")

        # nothing the page received before reveal holds a lump
        keys = set()

        def collect(x):
            if isinstance(x, dict):
                keys.update(x)
                for v in x.values():
                    collect(v)
            elif isinstance(x, list):
                for v in x:
                    collect(v)

        for text in page.received:
            collect(json.loads(text))
        assert not keys & {"lumps", "center", "surface_point", "depth_m"}, keys
        before = "\n".join(page.received)
        for lump in case["lumps"]:
            assert json.dumps(lump["center"]) not in before

        # 4. reveal and score
        page.click("#t-reveal")
        page.wait_for_function("volspring.caseState.revealed", timeout=60000)
        sc = hook(page, "volspring.caseState.score")
        marks = np.array(hook(page, "volspring.caseState.marks"))
        expect = T.score_marks(case, marks, [d["surface_point"] for d in truth])
        assert (sc["hits"], sc["misses"], sc["false_marks"]) == (expect["hits"], expect["misses"],
                                                                  expect["false_marks"])
        assert sc["hits"] == 2 and sc["false_marks"] == 1, sc
        assert sc["mean_error_m"] < T.HIT_TOLERANCE and sc["peak_force_N"] >= out["F"] * 0.5, sc
        text = page.inner_text("#t-score")
        assert "2 of 2" in text and "false marks" in text and "N" in text
        # the force needed to feel the deepest lump follows (static presses on the server)
        page.wait_for_function("volspring.caseState.feel", timeout=240000)
        assert "N" in page.inner_text("#t-feel") and "fingertip" in page.inner_text("#t-feel") \
            or "is felt" in page.inner_text("#t-feel")
        wait_frames(page, 3)
        shot(page, "trainer-4-revealed")

        # 5. the case file, now that the answers are out
        with page.expect_download() as dl:
            page.click("#t-save")
        saved = json.loads(Path(dl.value.path()).read_text())
        assert saved == case
        page.click("#t-end")
        page.wait_for_function("!volspring.caseState", timeout=30000)
        assert page.console_errors == []
    finally:
        page.close()


def test_rebuilding_state_and_reset_to_defaults(browser, srv):
    page = open_page(browser, srv.url)
    try:
        picture = SHOTS / "viewer-rebuilding.png"
        picture.unlink(missing_ok=True)
        # a rebuild can end before a screenshot is taken: the picture is kept only
        # if the page was rebuilding before and after it; try again, at most 5 times
        for E in (6000, 9000, 4500, 7000, 5000):
            page.evaluate("""(E) => { volspring.buildingSeen = null; const el = document.getElementById('c-E');
                el.value = Math.log10(E); el.dispatchEvent(new Event('input'));
                el.dispatchEvent(new Event('change')); }""", E)
            page.wait_for_function("volspring.buildingSeen", timeout=20000)
            if page.evaluate("volspring.building"):
                shot(page, "viewer-rebuilding")
                if not page.evaluate("volspring.building"):
                    picture.unlink()
            seen = hook(page, "volspring.buildingSeen")
            assert "Rebuilding" in seen["banner"] and seen["eDisabled"], seen
            # while it rebuilds the slider keeps what was asked (on its 0.01-decade
            # steps: 6000 -> 6026 Pa) and its label agrees, however many states arrive
            asked = int(seen["oE"])
            assert abs(asked - E) / E < 0.012, seen
            page.wait_for_function(f"!volspring.building && volspring.state.E === {asked}", timeout=120000)
            assert page.inner_text("#o-E") == str(asked) and page.is_enabled("#c-E")
            if picture.is_file():
                break
        page.keyboard.press("Shift+R")  # reset every parameter to its default
        page.wait_for_function("!volspring.building && volspring.state.E === 3000", timeout=120000)
        assert page.inner_text("#o-E") == "3000"
        assert page.console_errors == []
    finally:
        page.close()


def test_pause_step_help_and_the_keyboard(browser, srv):
    page = open_page(browser, srv.url)
    try:
        page.focus("canvas")
        page.keyboard.press("Space")
        # Pause holds the body on the server: its step count stops.
        page.wait_for_function("volspring.state && volspring.state.stats && volspring.state.stats.paused === true",
                               timeout=20000)
        page.wait_for_timeout(1200)  # a state sent before the pause took effect may still arrive
        held = page.evaluate("volspring.state.stats.steps")
        page.wait_for_timeout(2500)  # two or three more states, about one a second
        assert page.evaluate("volspring.state.stats.steps") == held
        assert "Paused" in page.inner_text("#banner")
        page.keyboard.press(".")
        page.wait_for_function(f"volspring.state.stats.steps === {held + 1}", timeout=20000)
        page.keyboard.press("Space")
        page.wait_for_function(f"volspring.state.stats.steps > {held + 3}", timeout=20000)
        assert page.evaluate("volspring.paused") is False
        # the camera stays above the chest wall, however far it is orbited down
        page.focus("canvas")
        for _ in range(40):
            page.keyboard.press("ArrowDown")
        assert page.evaluate("volspring.cameraZ") > page.evaluate("volspring.wallZ")
        # a keyboard press at the centre
        page.keyboard.press("v")
        page.focus("canvas")
        page.keyboard.press("Enter")
        for _ in range(6):
            page.keyboard.press("ArrowUp")
        wait_force_settled(page)
        assert page.evaluate("volspring.contact")
        page.keyboard.press("Escape")
        page.wait_for_function("!volspring.contact", timeout=30000)
        page.keyboard.press("?")
        assert page.is_visible("#help") and "Shift+R" in page.inner_text("#help")
        shot(page, "viewer-help")
        page.keyboard.press("Escape")
        assert not page.is_visible("#help")
        # every control has an accessible name
        unnamed = page.evaluate("""() => [...document.querySelectorAll('input, select, button, canvas')]
            .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute('aria-label')
                     && !(el.textContent || '').trim()).map((el) => el.id || el.tagName)""")
        assert unnamed == []
        assert page.evaluate("document.querySelector('canvas').tabIndex") == 0
        assert page.console_errors == []
    finally:
        page.close()


def test_phone_layout_leaves_the_model_visible(browser, srv):
    page = open_page(browser, srv.url, viewport={"width": 390, "height": 844})
    try:
        view = page.evaluate("document.getElementById('view').getBoundingClientRect().toJSON()")
        for panel in ("hud", "plots", "trainer", "controls"):
            assert not page.evaluate(f"document.getElementById('{panel}').open"), panel
            box = page.evaluate(f"document.getElementById('{panel}').getBoundingClientRect().toJSON()")
            assert box["top"] >= view["bottom"] - 1, (panel, box, view)  # below the model, not on it
        page.click("#trainer summary")
        assert page.evaluate("document.getElementById('trainer').open")
        shot(page, "viewer-phone")
        assert page.console_errors == []
    finally:
        page.close()


def test_disconnect_is_shown_and_the_controls_come_back(browser):
    port = free_port()
    s = ServerThread(create_app("cube"), port=port).start()
    page = open_page(browser, s.url)
    try:
        s.stop()
        page.wait_for_function("!volspring.connected", timeout=30000)
        assert page.is_visible("#banner") and "Disconnected" in page.inner_text("#banner")
        assert page.is_disabled("#c-E") and page.is_disabled("#t-new")
        shot(page, "viewer-disconnected")
        s = ServerThread(create_app("cube", E=5000.0), port=port).start()
        page.wait_for_function("volspring.connected && volspring.state && volspring.state.E === 5000",
                               timeout=60000)
        page.wait_for_function("!document.getElementById('banner').checkVisibility()", timeout=20000)
        assert page.is_enabled("#c-E")
        # the slider and its label agree with the server after reconnecting
        e_slider = page.evaluate("Math.round(10 ** parseFloat(document.getElementById('c-E').value))")
        assert abs(e_slider - 5000) <= 5000 * 0.012 and page.inner_text("#o-E") == "5000"
        assert page.console_errors == [] or all("WebSocket" in e or "ERR_CONNECTION" in e
                                                for e in page.console_errors), page.console_errors
    finally:
        page.close()
        s.stop()
