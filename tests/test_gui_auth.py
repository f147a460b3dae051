"""Who may drive the GUI: the operator token, the Origin and Host checks, and what a refused client can do
(nothing: it never becomes a viser client, so Start, Land, Abort and Save are out of its reach)."""

import asyncio
import http.client
import re
import time

import msgspec
import pytest

from vitlctl.config import ConfigError, compose, load, validate
from vitlctl.gui.auth import NO_TOKEN, WRONG_TOKEN, Access, cookie_name
from vitlctl.pipeline import FlightControl

TOKEN = "t0k3n-for-the-tests_0123456789abc"


def _verdict(access, path="/", port=8080, **headers):
    h = {k.replace("_", "-"): v for k, v in headers.items()}
    return access.judge(path, h, port).reason


def test_the_decision_asks_for_the_token_the_own_origin_and_on_loopback_a_loopback_host():
    local = Access(TOKEN, loopback=True)
    ok = {"Host": "127.0.0.1:8080"}
    assert _verdict(local, f"/?token={TOKEN}", **ok) == ""
    assert local.judge(f"/?token={TOKEN}", ok, 8080).set_cookie  # a page load with the token gets its cookie
    assert _verdict(local, "/", Cookie=f"other=1; {cookie_name(8080)}={TOKEN}", **ok) == ""
    assert _verdict(local, "/", **ok) == NO_TOKEN
    assert _verdict(local, "/?token=guess", **ok) == WRONG_TOKEN
    assert _verdict(local, "/", Cookie=f"{cookie_name(8081)}={TOKEN}", **ok) == NO_TOKEN  # another GUI's cookie
    assert _verdict(local, f"/?token={TOKEN}x", **ok) == WRONG_TOKEN
    # Origin: the browser's own statement of the page that opened the socket; it must be the GUI's
    assert _verdict(local, f"/?token={TOKEN}", Origin="http://127.0.0.1:8080", **ok) == ""
    assert _verdict(local, f"/?token={TOKEN}", Origin="http://evil.example", **ok) == (
        "Origin http://evil.example is not the GUI's own (http://127.0.0.1:8080)"
    )
    assert _verdict(local, f"/?token={TOKEN}", Origin="http://127.0.0.1:3000", **ok).startswith("Origin http://127.0.0")
    assert _verdict(local, f"/?token={TOKEN}", Origin="null", **ok).startswith("Origin null is not")
    # Host on loopback: any loopback name and port (an SSH tunnel), never another name (DNS rebinding)
    for host in ("localhost:9000", "[::1]:8080", "127.0.0.1", "127.0.1.1:8080"):
        assert _verdict(local, f"/?token={TOKEN}", Host=host, Origin=f"http://{host}") == "", host
    assert _verdict(local, f"/?token={TOKEN}", Host="evil.example:8080", Origin="http://evil.example:8080") == (
        "Host 'evil.example:8080' is not this machine's loopback address (the GUI listens on loopback only)"
    )
    # bound beyond loopback: any Host, with its own Origin and the token
    lan = Access(TOKEN, loopback=False)
    assert _verdict(lan, f"/?token={TOKEN}", Host="lab-pc.local:8080", Origin="http://lab-pc.local:8080") == ""
    assert _verdict(lan, "/", Host="lab-pc.local:8080") == NO_TOKEN
    # no token asked (viewer.require_token=false): the Origin and Host checks stay
    open_local = Access(None, loopback=True)
    assert _verdict(open_local, "/", **ok) == ""
    assert _verdict(open_local, "/", Origin="http://evil.example", **ok).startswith("Origin http://evil.example")


def test_config_rules_for_the_token():
    def error(*overrides):
        with pytest.raises(ConfigError) as e:
            validate(compose(["perception=oracle", *overrides]))
        return str(e.value)

    assert error("viewer.host=0.0.0.0", "viewer.require_token=false") == (
        "viewer.require_token: cannot be false when the GUI binds 0.0.0.0, beyond loopback (127.0.0.1, localhost, ::1)"
    )
    assert error("viewer.token=short") == "viewer.token: needs at least 16 characters, got 5"
    assert error("viewer.token='sixteen chars with spaces'") == (
        "viewer.token: only letters, digits and . _ ~ - (it is part of a URL)"
    )
    typed = validate(compose(["perception=oracle", "viewer.require_token=false"]))  # loopback: allowed
    assert typed.viewer.require_token is False and typed.viewer.token == ""


@pytest.fixture
def gui_app(tmp_path):
    from vitlctl.gui.app import GuiApp

    apps = []

    def make(*overrides, **kwargs):
        _, typed = load(["perception=oracle", "+mission=hover", *overrides])
        app = GuiApp(typed, port=0, runs_dir=tmp_path, **kwargs).start()
        apps.append(app)
        return app

    yield make
    for app in apps:
        app.stop()


def _get(port, path, host=None, **headers):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers={**({"Host": host} if host else {}), **headers})
        r = conn.getresponse()
        return r.status, r.getheader("Set-Cookie"), r.read()
    finally:
        conn.close()


def test_the_token_is_new_each_run_and_in_the_printed_url(gui_app):
    from vitlctl.gui.cli import announcement

    a, b = gui_app(), gui_app()
    assert a.token != b.token and re.fullmatch(r"[A-Za-z0-9_-]{32}", a.token)
    port = a.server.get_port()
    assert announcement(a, "serving") == [f"vitlctl gui: serving at http://127.0.0.1:{port}/?token={a.token}"]
    status, cookie, body = _get(port, "/")
    assert status == 403 and cookie is None
    assert body.decode() == f"vitlctl gui: refused: {NO_TOKEN}\n"
    status, cookie, body = _get(port, f"/?token={b.token}")  # the other GUI's token
    assert status == 403 and body.decode() == f"vitlctl gui: refused: {WRONG_TOKEN}\n"
    status, cookie, body = _get(port, f"/?token={a.token}")
    assert status == 200 and b"<html" in body.lower()
    assert cookie == f"vitlctl-token-{port}={a.token}; Path=/; HttpOnly; SameSite=Strict"
    status, _, body = _get(port, "/", Cookie=f"vitlctl-token-{port}={a.token}")  # a reload: the cookie is enough
    assert status == 200 and b"<html" in body.lower()
    status, _, body = _get(port, f"/?token={a.token}", host=f"evil.example:{port}")  # DNS rebinding
    assert status == 403 and b"is not this machine's loopback address" in body
    assert a.gate.refused == 3
    assert a.buffer_note().endswith(f"; 3 requests refused (last: {a.gate.last_refusal})")
    fixed = gui_app(f"viewer.token={TOKEN}")
    assert fixed.token == TOKEN and fixed.url.endswith(f"/?token={TOKEN}")


async def _session(port, path="/", origin=None, clicks=()):
    """A WebSocket client speaking viser's protocol: connect, click the buttons ``clicks``; returns the outcome."""
    import viser
    import websockets
    from viser._messages import GuiUpdateMessage, ViewerCameraMessage

    def send(msg):
        return ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))

    headers = {"Origin": origin} if origin else {}
    try:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}{path}", additional_headers=headers, subprotocols=[f"viser-v{viser.__version__}"]
        ) as ws:
            await asyncio.wait_for(ws.recv(), 10)  # the scene and panel arrive
            # viser counts a client from its first camera pose, as the browser's client sends it
            await send(ViewerCameraMessage((1, 0, 0, 0), (0, 0, 5), 1.0, 0.01, 100.0, 480, 640, (0, 0, 0), (0, 0, 1)))
            for button in clicks:
                await send(GuiUpdateMessage(uuid=button._impl.uuid, updates={"value": True}))
            await asyncio.sleep(0.5)  # the click callbacks run on viser's thread pool
            return "connected"
    except websockets.exceptions.InvalidStatus as exc:
        return f"refused {exc.response.status_code}"


def test_a_client_without_the_token_or_from_another_origin_cannot_land_or_abort(gui_app, tmp_path):
    app = gui_app()
    control = FlightControl()
    app.attach_flight(control, tmp_path / "flight")  # a running flight: Land and Abort would act on `control`
    panel, port, token = app.mission_panel, app.server.get_port(), app.token
    clicks = (panel.land, panel.abort, panel.start, panel.save)
    attempts = {
        "no token": ("/", None),
        "wrong token": ("/?token=not-the-token-0123456789", None),
        "another page, with the token": (f"/?token={token}", "http://evil.example"),
        "another port on this machine": (f"/?token={token}", "http://127.0.0.1:1"),
    }
    for what, (path, origin) in attempts.items():
        assert asyncio.run(_session(port, path, origin, clicks)) == "refused 403", what
    assert (control.land_requested, control.abort_requested) == (False, False)
    assert app.runner.state == "running" and app.gate.refused == 4
    assert panel.save_text.content == "" and "a flight is running" not in panel.state.content  # Save, Start: never ran
    # with the token, from the GUI's own page (or a script, which sends no Origin), the same clicks act
    own = f"http://127.0.0.1:{port}"
    assert asyncio.run(_session(port, f"/?token={token}", own, (panel.land,))) == "connected"
    assert control.land_requested and not control.abort_requested
    assert asyncio.run(_session(port, f"/?token={token}", None, (panel.abort,))) == "connected"
    assert control.abort_requested and app.gate.refused == 4


def test_beyond_loopback_the_token_cannot_be_turned_off(gui_app):
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.cli import announcement

    _, typed = load(["perception=oracle", "+mission=hover", "viewer.require_token=false"])  # valid: loopback
    with pytest.raises(ConfigError, match=r"^viewer.require_token: cannot be false when the GUI binds 0.0.0.0"):
        GuiApp(typed, host="0.0.0.0", port=0)  # `vitlctl gui --host 0.0.0.0`
    app = gui_app(host="0.0.0.0")  # all interfaces: any Host, the token always
    port = app.server.get_port()
    assert announcement(app, "serving")[1] == (
        "note: bound to 0.0.0.0, open to the network: every browser and script needs the token in this URL "
        "(viewer.require_token cannot turn it off here)"
    )
    assert _get(port, "/", host=f"lab-pc.local:{port}")[0] == 403
    assert _get(port, f"/?token={app.token}", host=f"lab-pc.local:{port}")[0] == 200
    # on loopback without a token: no token asked, and other origins still refused
    open_app = gui_app("viewer.require_token=false")
    assert open_app.token is None and open_app.url == f"http://127.0.0.1:{open_app.server.get_port()}/"
    assert announcement(open_app, "serving")[1] == (
        "note: viewer.require_token=false: any local user can open this GUI and fly "
        "(pages of other origins are still refused)"
    )
    open_port = open_app.server.get_port()
    assert asyncio.run(_session(open_port)) == "connected"
    assert asyncio.run(_session(open_port, origin="http://evil.example")) == "refused 403"


def test_a_viser_that_starts_its_server_past_the_check_is_stopped_not_served(monkeypatch):
    """Should viser stop calling websockets' ``serve`` as ``auth.serve`` expects, there is no open GUI."""
    import socket
    import types

    import websockets
    from viser.infra import _infra

    from vitlctl.gui import auth

    bound = []

    class Unchecked(websockets.asyncio.server.serve):  # websockets' own serve, which auth.serve does not see
        async def __aenter__(self):
            server = await super().__aenter__()
            bound.append(server.server.sockets[0].getsockname()[1])
            return server

    past_the_check = types.SimpleNamespace(
        asyncio=types.SimpleNamespace(server=types.SimpleNamespace(serve=Unchecked)),
        exceptions=websockets.exceptions,
        datastructures=websockets.datastructures,
    )
    monkeypatch.setattr(_infra, "websockets", past_the_check)
    with pytest.raises(auth.UnguardedServer, match=r"^viser [\d.]+: cannot put the token check in front of its server"):
        auth.serve(auth.Gate(auth.Access(TOKEN, loopback=True)), host="127.0.0.1", port=0, verbose=False)
    assert len(bound) == 1  # it did listen, unguarded, and was stopped before anyone had the URL

    def listening():
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", bound[0])) == 0

    deadline = time.monotonic() + 5.0  # viser's stop() waits 1 s for its thread; a loaded machine may take longer
    while listening() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not listening()
