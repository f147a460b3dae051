"""Who may open the GUI: the operator's token, and the Host / Origin checks of every request.

viser shares one set of widgets between all its clients and acts on whatever a
connected client sends (a click on Start, Land or Abort, a new mission
parameter, a save).  So the check is made before a client exists: in the
opening handshake of every HTTP request and WebSocket, where a refused request
gets ``403`` with one line and never becomes a viser client.

* **Token.**  A random one per run (``secrets.token_urlsafe``), or
  ``viewer.token``; the printed URL carries it (``http://127.0.0.1:8080/?token=...``).
  A page load with the right ``?token=`` gets it back as an ``HttpOnly``,
  ``SameSite=Strict`` cookie, which the page's WebSocket then presents (viser's
  client drops the query from its WebSocket URL).  Scripts may send ``?token=``
  on the WebSocket URL instead.  ``viewer.require_token=false`` skips it, on
  loopback only.
* **Origin.**  Browsers always send ``Origin`` on a WebSocket handshake, and a
  page cannot forge it: it must be the GUI's own origin, the scheme and the
  ``Host`` the browser addressed (so a page from any other site or port is
  refused).  A request without ``Origin`` is not from a web page (a script,
  ``curl``), and passes on the token alone.
* **Host.**  Bound to loopback, ``Host`` must name loopback (any port, for SSH
  tunnels): a DNS-rebinding page, whose ``Host`` is its own name, is refused.

``judge`` is the pure decision; ``serve`` starts a ``viser.ViserServer`` with
it in front of viser's own request handler.
"""

from __future__ import annotations

import contextlib
import io
import secrets
import threading
from dataclasses import dataclass
from http import HTTPStatus
from urllib.parse import parse_qs, urlsplit

from vitlctl.config.viewer import is_loopback
from vitlctl.gui import page

TOKEN_PARAM = "token"
NO_TOKEN = "no operator token: open the URL with ?token=... that the command printed when it started the GUI"
WRONG_TOKEN = "wrong operator token: open the URL with ?token=... that the command printed when it started the GUI"


def new_token() -> str:
    """A fresh operator token (32 URL-safe characters, 192 random bits)."""
    return secrets.token_urlsafe(24)


def cookie_name(port: int) -> str:
    """The cookie that carries the token (per port: a browser sends a host's cookies to all its ports)."""
    return f"vitlctl-token-{int(port)}"


def host_name(host_header: str) -> str:
    """The name in a ``Host`` header, without its port (``[::1]:8080`` -> ``::1``)."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h[1:]
    return h.rpartition(":")[0] if h.count(":") == 1 else h


def _same(a: str, b: str) -> bool:
    return secrets.compare_digest(a.encode(), b.encode())


def _all(headers, name: str) -> list[str]:
    return list(headers.get_all(name)) if hasattr(headers, "get_all") else [v for v in [headers.get(name)] if v]


@dataclass(frozen=True)
class Verdict:
    """What to do with one request: ``reason`` is why it is refused (empty: let it through)."""

    reason: str = ""
    set_cookie: bool = False  # the request carried the right ?token=: hand the page its cookie

    @property
    def allowed(self) -> bool:
        return not self.reason


@dataclass(frozen=True)
class Access:
    """The policy: the token asked for (``None``: none) and whether the server binds loopback only."""

    token: str | None
    loopback: bool

    def judge(self, path: str, headers, port: int) -> Verdict:
        """Decide on one request (HTTP or WebSocket handshake) to the server listening on ``port``.

        ``headers``: websockets' ``Headers``, or a plain mapping of one value per name.
        """
        hosts, origins = _all(headers, "Host"), _all(headers, "Origin")
        if len(hosts) > 1 or len(origins) > 1:
            return Verdict("more than one Host or Origin header")
        host = hosts[0] if hosts else ""
        if self.loopback and not is_loopback(host_name(host)):
            return Verdict(f"Host {host!r} is not this machine's loopback address (the GUI listens on loopback only)")
        if origins and origins[0].lower() not in (f"http://{host}".lower(), f"https://{host}".lower()):
            return Verdict(f"Origin {origins[0]} is not the GUI's own (http://{host})")
        if self.token is None:
            return Verdict()
        asked = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
        if asked:
            return Verdict(set_cookie=True) if _same(asked[-1], self.token) else Verdict(WRONG_TOKEN)
        name = cookie_name(port)
        for line in _all(headers, "Cookie"):
            for part in line.split(";"):
                key, _, value = part.strip().partition("=")
                if key == name and _same(value.strip('"'), self.token):
                    return Verdict()
        return Verdict(NO_TOKEN)

    def cookie(self, port: int) -> str:
        """The ``Set-Cookie`` value that hands the token to the page (not readable by scripts, same site only)."""
        return f"{cookie_name(port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"


class Gate:
    """``Access`` in front of viser's request handler; counts what it refused."""

    def __init__(self, access: Access):
        self.access = access
        self.refused = 0
        self.last_refusal = ""

    def wrap(self, inner):
        """viser's ``process_request`` with the check in front of it."""

        def process_request(connection, request):
            port = connection.local_address[1]
            verdict = self.access.judge(request.path, request.headers, port)
            if not verdict.allowed:
                self.refused += 1
                self.last_refusal = verdict.reason
                return connection.respond(HTTPStatus.FORBIDDEN, f"vitlctl gui: refused: {verdict.reason}\n")
            response = inner(connection, request) if inner is not None else None
            if response is not None and verdict.set_cookie:  # a page (WebSocket upgrades return None)
                response.headers["Set-Cookie"] = self.access.cookie(port)
            return response

        return process_request


class UnguardedServer(RuntimeError):
    """viser started its server without the gate in front of it (and it was stopped)."""


_SERVE_LOCK = threading.Lock()  # one gated viser server is started at a time (the patch below is process-wide)


def serve(gate: Gate, **viser_kwargs):
    """A ``viser.ViserServer`` whose every request passes ``gate`` first.

    viser has no hook for its handshake, so while the server starts (the
    constructor returns once it is bound) the ``serve`` that viser's
    ``infra`` calls is swapped for one that puts the gate in front of viser's
    own ``process_request``.  If that did not happen (a viser that starts its
    server otherwise) the server is stopped and this fails: never an open GUI.
    viser's own table of its URLs is not printed: without the token, they
    lead only to a refusal.
    """
    import viser
    import websockets.asyncio.server as ws_server

    installed = []
    with _SERVE_LOCK:
        original = ws_server.serve

        def gated_serve(handler, *args, process_request=None, **kwargs):
            if getattr(process_request, "__module__", "").startswith("viser."):
                process_request = gate.wrap(page.wrap(process_request))  # the page: with its labels tied (page.py)
                installed.append(True)
            return original(handler, *args, process_request=process_request, **kwargs)

        ws_server.serve = gated_serve
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(**viser_kwargs)
        finally:
            ws_server.serve = original
    if not installed:
        server.stop()
        raise UnguardedServer(f"viser {viser.__version__}: cannot put the token check in front of its server")
    return server
