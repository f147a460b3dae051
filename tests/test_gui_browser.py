"""The GUI in a real browser: Debian's headless Chromium driven by playwright (no browser download).

It starts the GUI on a free port, loads it, checks that the 3D canvas draws the
ship (pixels that change when the ship layer is switched off), starts a mission
from the Mission tab and sees its state change, and replays a recorded run
(the time label shows the run's duration, and moves when played).  Without the
operator token the page is refused (no Start to press), and a page of another
origin cannot open the GUI's WebSocket even with the token; with it, Start,
Abort and (real time) Land act.

What a new operator sees is measured on the screenshots: the default view
frames the vehicle (its pixels, found by hiding the 'vehicle' layer) and
follows it; the trails show over the planned path at that view, live and in
replay (pixels that go with the 'trails' layer); the camera frame is large and
enlarges on click; before a flight the plots say so instead of drawing an axis;
the 'name' box is found by its label, and the saved message stays inside the panel.

The screenshots stay in ``runs/gui_test/<time>/`` as artefacts; with
``VITLCTL_GUI_SCREENSHOTS=DIR`` the three screens are also written to
``DIR/gui_default.png``, ``gui_live.png`` and ``gui_replay.png`` (the docs'
pictures: ``VITLCTL_GUI_SCREENSHOTS=docs/img pytest tests/test_gui_browser.py -k "not realtime"``).
"""

import http.server
import json
import os
import re
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1280, "height": 800}
# The reference mission, shortened: a 1.5 m leg aft and back at 1 m/s after a quick climb, no hovers.
SHORT_OUTBACK = ["mission.idle_s=0.5", "mission.hover_s=0", "mission.leg_length_m=1.5", "mission.speed_mps=1",
                 "mission.climb_speed_mps=0.8", "mission.accel_limit_mps2=2"]
REPO = Path(__file__).resolve().parents[1]

if not CHROMIUM.exists():
    pytest.skip(
        f"no Chromium at {CHROMIUM} (apt-get install chromium): the browser test of the GUI is skipped",
        allow_module_level=True,
    )
playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')")


def _png(data: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]  # RGB


def _wait(predicate, timeout_s: float, what: str, step_s: float = 0.25):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        value = predicate()
        if value is not None and value is not False:
            return value
        time.sleep(step_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _open(browser, url: str):
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(url)
    page.wait_for_selector("canvas", timeout=30_000)  # the client's script ran and made its WebGL canvas
    # connected: the panel's widgets only exist once the server's messages arrived over the websocket
    page.get_by_role("tab", name="Live").wait_for(timeout=30_000)
    close = page.locator(".mantine-Notification-root button")  # the "software WebGL" notice: out of the pictures
    if close.count():
        close.first.click()
    return page


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pixels that differ clearly between two screenshots."""
    return np.abs(a.astype(int) - b.astype(int)).sum(axis=2) > 60


def _scene_pixels(page, path: Path) -> np.ndarray:
    """A screenshot of the page (kept at ``path``)."""
    data = page.screenshot()
    path.write_bytes(data)
    return _png(data)


SHOTS_ENV = "VITLCTL_GUI_SCREENSHOTS"


def _screen(page, artefacts: Path, name: str) -> np.ndarray:
    """A screenshot of one of the GUI's screens (default, live, replay): an artefact, and a picture for the docs
    when ``VITLCTL_GUI_SCREENSHOTS`` names a folder."""
    data = page.screenshot()
    (artefacts / f"gui_{name}.png").write_bytes(data)
    if os.environ.get(SHOTS_ENV):
        folder = Path(os.environ[SHOTS_ENV])
        folder = folder if folder.is_absolute() else REPO / folder
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"gui_{name}.png").write_bytes(data)
    return _png(data)


def _view_columns(page) -> tuple[int, int]:
    """The 3D view's columns on the page: between the plot window (docked left) and the controls (docked right)."""
    left = page.get_by_label("quantity").bounding_box()
    return int(left["x"] + left["width"]) + 16, int(page.get_by_role("tab", name="Live").bounding_box()["x"]) - 16


def _layer_pixels(page, layer: str, path: Path, min_pixels: int = 200):
    """(shown, hidden, changed mask over the 3D view) of switching ``layer`` off in the View tab (left off)."""
    x0, x1 = _view_columns(page)
    box = page.get_by_label(layer, exact=True)
    box.wait_for()
    shown = _scene_pixels(page, path.with_name(path.stem + "-shown.png"))
    box.uncheck()

    def gone():
        im = _scene_pixels(page, path)
        mask = _changed(im, shown)
        mask[:, :x0] = mask[:, x1:] = False
        return (im, mask) if mask.sum() >= min_pixels else None

    hidden, mask = _wait(gone, 30, f"the {layer} layer to disappear")
    return shown, hidden, mask


def _near(rgb: np.ndarray, colour, tol: int = 60) -> np.ndarray:
    return np.abs(rgb.astype(int) - np.array(colour)).sum(axis=-1) < tol


@pytest.fixture(scope="module")
def artefacts():
    out = REPO / "runs" / "gui_test" / datetime.now().strftime("%Y-%m-%d-%H-%M-%S")
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        # launch() gives Chromium a fresh, temporary user-data-dir of its own (removed on close)
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def recorded_run(artefacts):
    from vitlctl.config import compose
    from vitlctl.pipeline import run_flight

    run = artefacts / "recorded-outback"
    result = run_flight(compose(["perception=oracle", "+mission=outback", *SHORT_OUTBACK]), run)
    return run, result.metrics


class _Blank(http.server.BaseHTTPRequestHandler):
    """Another local web app: one blank page."""

    def do_GET(self):
        body = b"<html><body>another app</body></html>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def _refused_without_the_token(browser, app) -> None:
    """No token: one line instead of the GUI.  Another local page that knows the token: its socket refused."""
    from vitlctl.gui.auth import NO_TOKEN

    page = browser.new_page(viewport=VIEWPORT)
    other_app = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Blank)
    threading.Thread(target=other_app.serve_forever, daemon=True).start()
    try:
        response = page.goto(app.base_url)
        assert response.status == 403
        assert page.inner_text("body").strip() == f"vitlctl gui: refused: {NO_TOKEN}"
        assert page.locator("canvas").count() == 0 and page.get_by_role("button", name="Start").count() == 0
        # the browser says which page opens the socket (Origin), and the GUI refuses it even with the token;
        # Chromium reports only "closed" (1006), the server counts the refusal.  A local page, as another web app
        # on this machine would serve it: a public site's page is kept from loopback by Chromium itself.
        other = f"http://127.0.0.1:{other_app.server_port}"
        page.goto(other)
        refused = app.gate.refused
        port = app.server.get_port()
        outcome = page.evaluate(
            """([url, protocol]) => new Promise(done => {
                const ws = new WebSocket(url, [protocol]);
                ws.onopen = () => done("open");
                ws.onclose = e => done("closed " + e.code);
            })""",
            [f"ws://127.0.0.1:{port}/?token={app.token}", f"viser-v{__import__('viser').__version__}"],
        )
        assert outcome == "closed 1006" and app.gate.refused == refused + 1
        assert app.gate.last_refusal == f"Origin {other} is not the GUI's own (http://127.0.0.1:{port})"
        assert app.runner.state == "idle"
    finally:
        other_app.shutdown()
        page.close()


def _camera_frame_is_large_and_enlarges(page, min_width_px: float = 270) -> None:
    """The camera window's frame is at least ``min_width_px`` wide, and a click on its expand button shows it at
    no less than its own size (640 px) in a dialog."""
    frame = page.locator("img[src^='blob:']").first  # the camera window's frame (the icons are inline SVG)
    _wait(lambda: frame.count() and frame.bounding_box()["width"] >= min_width_px, 30, "the camera frame")
    box = frame.bounding_box()
    assert 0.70 < box["height"] / box["width"] < 0.80  # 640 x 480: the whole frame, not a crop
    frame.hover()
    frame.locator("xpath=..").locator("button").click()  # viser's expand button, shown on hover
    big = page.locator(".mantine-Modal-content img")
    _wait(lambda: big.count() and big.bounding_box()["width"] >= 640, 10, "the enlarged camera frame")
    page.keyboard.press("Escape")
    _wait(lambda: big.count() == 0, 10, "the enlarged frame to close")


def test_live_gui_needs_the_token_draws_the_ship_and_starts_a_mission(browser, artefacts, tmp_path, monkeypatch):
    from vitlctl.config import compose, load
    from vitlctl.config.viewer import MISSIONS_DIR_ENV
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.scene import COLOURS, FOLLOW_OFFSET_M

    monkeypatch.setenv(MISSIONS_DIR_ENV, str(tmp_path / "missions"))  # where Save writes (never conf/)
    base = SHORT_OUTBACK
    _, typed = load(["perception=oracle", "+mission=outback", *base])
    app = GuiApp(typed, base_overrides=base, port=0, mission="outback", runs_dir=artefacts / "flights").start()
    try:
        assert app.server.get_host() == "127.0.0.1"
        _refused_without_the_token(browser, app)
        page = _open(browser, app.url)  # the printed URL, with the token: Start and Abort below act

        # before a flight: the vehicle stands on the deck, framed; the camera window shows its view; the plots say
        # there is no flight yet (no chart, so no made-up axis)
        page.get_by_text("from the vehicle on the deck").wait_for(timeout=30_000)
        assert page.get_by_text("no flight yet: the plots start").count() == 1 and page.locator(".uplot").count() == 0
        _wait(lambda: np.std(_scene_pixels(page, artefacts / "scene.png")) > 20, 30, "a drawn canvas")
        _screen(page, artefacts, "default")
        _camera_frame_is_large_and_enlarges(page)

        # the vehicle, found by hiding it: tall enough to see, in the middle of the 3D view
        page.get_by_role("tab", name="View").click()
        x0, x1 = _view_columns(page)
        _, _, vehicle = _layer_pixels(page, "vehicle", artefacts / "scene-without-vehicle.png")
        rows, cols = np.nonzero(vehicle)
        height, width = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
        assert height >= 45 and width >= 80, f"the vehicle is {width} x {height} px"  # 121 x 64 here (was ~15 tall)
        assert abs(np.median(cols) - (x0 + x1) / 2) < 0.2 * (x1 - x0) and abs(np.median(rows) - 400) < 120
        page.get_by_label("vehicle", exact=True).check()

        # the canvas draws the ship (pixels that go when the ship layer is hidden; only the 3D view is compared)
        shown, hidden, ship = _layer_pixels(page, "ship mesh", artefacts / "scene-without-ship.png")
        assert ship.mean() > 0.03, f"only {ship.mean():.1%} of the page is ship"
        # the ship's pixels are its hull, deck and house greys, not the sea's blue
        rgb = shown[ship].astype(int)
        assert np.mean(np.abs(rgb[:, 0] - rgb[:, 2]) < 40) > 0.8
        page.get_by_label("ship mesh", exact=True).check()

        # save the plan: the box is found by its label, the file goes to the user's missions folder (Hydra finds
        # it there), and the message, path and all, stays inside the panel
        page.get_by_role("tab", name="Mission").click()
        page.get_by_text("Save plan").click()
        page.get_by_label("name", exact=True).fill("browser_saved")
        save = page.get_by_role("button", name="Save as mission config")
        save.click()
        message = page.get_by_text("saved as")  # the paragraph with the path (the next one says how to fly it)
        message.wait_for(timeout=20_000)
        assert (tmp_path / "missions" / "mission" / "browser_saved.yaml").is_file()
        assert not (REPO / "conf" / "mission" / "browser_saved.yaml").exists()
        assert compose(["+mission=browser_saved"]).mission.leg_length_m == 1.5
        m, b = message.bounding_box(), save.bounding_box()
        assert m["x"] + m["width"] <= b["x"] + b["width"] + 1 and m["height"] > 30  # wrapped, not wider than the panel

        state = page.get_by_text("mission state:")
        assert "ready" in state.inner_text()
        page.get_by_role("button", name="Start").click()
        _wait(lambda: "running" in state.inner_text(), 20, "the mission state to say running")
        assert app.runner.state == "running" and app.runner.run_dir.is_dir()
        _wait(lambda: "leg1" in state.inner_text(), 30, "the first leg")
        _wait(lambda: app.scene.vehicle_at[0] < -0.5, 20, "the vehicle on its way aft")
        time.sleep(0.6)  # the trails' next redraw (viewer.plot_rate_hz)
        _screen(page, artefacts, "live")
        assert page.locator(".uplot").count() == 3  # the position charts, now that there is data
        page.get_by_role("button", name="Abort").click()
        _wait(lambda: "finished" in state.inner_text(), 20, "the aborted flight to finish")
        assert "aborted" in state.inner_text() and (app.runner.run_dir / "flight.mcap").is_file()
        # the view followed the vehicle out on its leg: the browser's camera looks at where it stopped, from the
        # offset it started with (nobody orbited; the browser's reports lag a moving vehicle, so it is read at rest)
        (cid, client), = app.server.get_clients().items()
        stopped = app.scene.vehicle_at.copy()
        assert stopped[0] < -0.5
        _wait(lambda: np.linalg.norm(np.asarray(client.camera.look_at) - stopped) < 0.01, 10, "the view on the vehicle")
        view = np.asarray(client.camera.position) - np.asarray(client.camera.look_at)
        np.testing.assert_allclose(view, FOLLOW_OFFSET_M, atol=1e-3)
        np.testing.assert_allclose(app.scene.following_views[cid], FOLLOW_OFFSET_M, atol=1e-9)
        # the trails show over the planned path at this view: the true (blue) path among the pixels that go with them
        page.get_by_role("tab", name="View").click()
        shown, _, trails = _layer_pixels(page, "trails", artefacts / "live-without-trails.png", min_pixels=500)
        truth = _near(shown[trails], COLOURS["truth"])
        assert truth.sum() > 250, (trails.sum(), truth.sum())  # ~1000 and ~500 here
        page.close()
    finally:
        app.stop()


def test_replay_loads_a_recorded_run(browser, artefacts, recorded_run):
    from vitlctl.config import load
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.replay import load_replay
    from vitlctl.gui.scene import COLOURS

    run, metrics = recorded_run
    _, typed = load([])
    replay = load_replay(run)
    # the timeline ends at the telemetry's last stamp, the filter's IMU time: up to two 5 ms ticks before the plant's
    assert metrics["duration_s"] - 0.0101 <= replay.timeline.end_s <= metrics["duration_s"]
    app = GuiApp(typed, replay=replay, port=0).start()
    try:
        page = _open(browser, app.url)
        label = page.get_by_text(re.compile(r"^t = [0-9.]+ s of "))  # the replay's time (not the camera's caption)
        _wait(lambda: f"of {replay.timeline.end_s:.2f} s" in label.inner_text(), 20, "the run's duration in the label")
        assert label.inner_text().startswith("t = 0.00 s")
        page.get_by_label("speed").click()
        page.get_by_role("option", name="8x").click()
        page.get_by_role("button", name="Play").click()
        _wait(lambda: not label.inner_text().startswith("t = 0.00 s"), 20, "the replay to move")
        end = f"t = {replay.timeline.end_s:.2f} s of"
        _wait(lambda: label.inner_text().startswith(end), 30, "the replay to play to its end")
        assert not app.replay_controls.clock.playing  # it stops there
        page.get_by_text("(rendered by the GUI)").wait_for(timeout=10_000)  # the camera frame of the replayed pose
        time.sleep(1.0)  # the trails' and plots' redraw at the last time
        _screen(page, artefacts, "replay")
        page.get_by_role("tab", name="View").click()
        shown, _, trails = _layer_pixels(page, "trails", artefacts / "replay-without-trails.png", min_pixels=1000)
        assert _near(shown[trails], COLOURS["truth"]).sum() > 500, trails.sum()  # ~2200 and ~1000 here
        page.close()
    finally:
        app.stop()


def test_live_gui_watches_a_realtime_flight_and_lands_it(browser, artefacts):
    """``vitlctl fly runtime=realtime gui=true``: the GUI is fed over the processes' ZeroMQ stream, and its
    Land button brings the real-time flight down (through the supervisor to the flight computer)."""
    import secrets
    import socket
    import subprocess
    import sys

    from conftest import free_base_port

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        gui_port = s.getsockname()[1]
    run = artefacts / "realtime-flight"
    token = secrets.token_hex(16)  # fixed here (viewer.token): the test does not read the URL the command prints
    proc = subprocess.Popen(
        [sys.executable, "-m", "vitlctl.cli", "fly", "perception=oracle", "+mission=hover", "mission.hover_s=120",
         "mission.idle_s=2", "mission.climb_speed_mps=0.6",  # quicker on and off the deck
         # Chromium, the GUI and six processes on two cores: fixes reach the filter 0.6-1.2 s after capture, past
         # the default history (stale), and the failsafe would land the vehicle before the operator does.  This test
         # is about the operator's Land, so: slack in each inference slot, a longer history, no vision timeout.
         "perception.inference_s=0.2", "estimator.tau_max_s=1.5", "failsafe.vision_timeout_s=0",
         "viewer.update_rate_hz=5", "viewer.plot_rate_hz=1",  # lighter on the two cores the browser shares
         "runtime=realtime", "runtime.show_status=false", f"runtime.base_port={free_base_port()}", "gui=true",
         "viewer.keep_open=false", f"viewer.port={gui_port}", f"viewer.token={token}", f"hydra.run.dir={run}"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        url = f"http://127.0.0.1:{gui_port}/?token={token}"

        def serving():
            import urllib.request

            try:
                with urllib.request.urlopen(url, timeout=2) as r:
                    return r.status == 200
            except OSError:
                assert proc.poll() is None, "the flight exited before its GUI served"
                return False

        _wait(serving, 60, "the GUI to serve")
        page = _open(browser, url)
        page.get_by_role("tab", name="Live").click()
        fixes = page.get_by_text(re.compile(r"Hz, delay"))

        def fixes_seen():
            m = re.search(r"(\d+) fixes", fixes.inner_text()) if fixes.count() else None
            return m is not None and int(m.group(1)) >= 10

        _wait(fixes_seen, 90, "ten vision fixes from the real-time instances in the live panel")
        _wait(lambda: "hover" in page.get_by_text("mission phase").locator("xpath=..").inner_text(), 30, "the hover")
        _scene_pixels(page, artefacts / "realtime-live.png")
        page.get_by_role("tab", name="Mission").click()
        state = page.get_by_text("mission state:")
        _wait(lambda: "running" in state.inner_text(), 20, "the mission state to say running")
        page.get_by_role("button", name="Land").click()
        page.get_by_role("tab", name="Live").click()
        phase = page.get_by_text("mission phase").locator("xpath=..")
        # the flight's own loop lands it; the page shows the phase at the viewer's rate (slow on a loaded machine)
        _wait(lambda: proc.poll() is not None or "land" in phase.inner_text(), 120, "the landing")
        out, _ = proc.communicate(timeout=150)
        page.close()
    except AssertionError as exc:  # say what the flight printed: a timeout alone does not tell why
        if proc.poll() is None:
            proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{exc}; the flight printed:\n{out[-3000:]}") from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out[-2000:]
    m = json.loads((run / "metrics.json").read_text())
    assert m["stop_reason"] == "mission_complete" and m["duration_s"] < 100.0  # landed when asked, not after 120 s
    # fixes flowed the whole time (5 Hz commanded; Chromium's software WebGL shares the two cores with the flight)
    assert m["timing"]["vision_rate_hz"] > 2.0
