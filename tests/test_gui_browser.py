"""The GUI in a real browser: Debian's headless Chromium driven by playwright (no browser download).

It starts the GUI on a free port, loads it, checks that the 3D canvas draws the
ship (pixels that change when the ship layer is switched off), starts a mission
from the Mission tab and sees its state change, and replays a recorded run
(the time label shows the run's duration, and moves when played).  Without the
operator token the page is refused (no Start to press), and a page of another
origin cannot open the GUI's WebSocket even with the token; with it, Start,
Abort and (real time) Land act.  The screenshots stay in ``runs/gui_test/<time>/``
as artefacts.
"""

import http.server
import json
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

    run = artefacts / "recorded-hover"
    result = run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "mission.idle_s=1"]), run)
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


def test_live_gui_needs_the_token_draws_the_ship_and_starts_a_mission(browser, artefacts):
    from vitlctl.config import load
    from vitlctl.gui.app import GuiApp

    base = ["mission.idle_s=0.5", "mission.hover_s=2"]
    _, typed = load(["perception=oracle", "+mission=hover", *base])
    app = GuiApp(typed, base_overrides=base, port=0, mission="hover", runs_dir=artefacts / "flights").start()
    try:
        assert app.server.get_host() == "127.0.0.1"
        _refused_without_the_token(browser, app)
        page = _open(browser, app.url)  # the printed URL, with the token: Start and Abort below act

        # the canvas draws: not blank, and the ship is in it (pixels that go when the ship layer is hidden;
        # the View tab is opened first so that only the 3D view and one checkbox differ between the two)
        page.get_by_role("tab", name="View").click()
        page.get_by_label("ship mesh").wait_for()

        def drawn():
            im = _scene_pixels(page, artefacts / "scene.png")
            return im if np.std(im) > 20 else None

        shown = _wait(drawn, 30, "a drawn canvas")
        page.get_by_label("ship mesh").uncheck()

        def without_ship():
            im = _scene_pixels(page, artefacts / "scene-without-ship.png")
            return im if np.mean(_changed(im, shown)) > 0.03 else None

        hidden = _wait(without_ship, 30, "the ship to disappear")
        ship = _changed(hidden, shown)
        assert ship.mean() > 0.03, f"only {ship.mean():.1%} of the page is ship"
        # the ship's pixels are its hull, deck and house greys, not the sea's blue
        rgb = shown[ship].astype(int)
        assert np.mean(np.abs(rgb[:, 0] - rgb[:, 2]) < 40) > 0.8
        page.get_by_label("ship mesh").check()
        page.get_by_role("tab", name="Mission").click()
        state = page.get_by_text("mission state:")
        assert "ready" in state.inner_text()
        page.get_by_role("button", name="Start").click()
        _wait(lambda: "running" in state.inner_text(), 20, "the mission state to say running")
        assert app.runner.state == "running" and app.runner.run_dir.is_dir()
        _wait(lambda: "takeoff" in state.inner_text(), 20, "the take-off phase")
        time.sleep(1.0)
        _scene_pixels(page, artefacts / "flying.png")
        page.get_by_role("button", name="Abort").click()
        _wait(lambda: "finished" in state.inner_text(), 20, "the aborted flight to finish")
        assert "aborted" in state.inner_text() and (app.runner.run_dir / "flight.mcap").is_file()
        page.close()
    finally:
        app.stop()


def test_replay_loads_a_recorded_run(browser, artefacts, recorded_run):
    from vitlctl.config import load
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.replay import load_replay

    run, metrics = recorded_run
    _, typed = load([])
    replay = load_replay(run)
    # the timeline ends at the telemetry's last stamp, the filter's IMU time: up to two 5 ms ticks before the plant's
    assert metrics["duration_s"] - 0.0101 <= replay.timeline.end_s <= metrics["duration_s"]
    app = GuiApp(typed, replay=replay, port=0).start()
    try:
        page = _open(browser, app.url)
        label = page.get_by_text("t = ")
        _wait(lambda: f"of {replay.timeline.end_s:.2f} s" in label.inner_text(), 20, "the run's duration in the label")
        assert label.inner_text().startswith("t = 0.00 s")
        page.get_by_role("button", name="Play").click()
        _wait(lambda: not label.inner_text().startswith("t = 0.00 s"), 20, "the replay to move")
        _wait(lambda: float(label.inner_text().split()[2]) > 6.0, 30, "the replay to reach the take-off")
        time.sleep(0.6)
        _scene_pixels(page, artefacts / "replay.png")
        assert app.replay_controls.clock.t > 6.0
        page.close()
    finally:
        app.stop()


def test_live_gui_watches_a_realtime_flight_and_lands_it(browser, artefacts):
    """``vitlctl fly runtime=realtime gui=true``: the GUI is fed over the processes' ZeroMQ stream, and its
    Land button brings the real-time flight down (through the supervisor to the flight computer)."""
    import re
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
