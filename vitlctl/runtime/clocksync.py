"""Clock offset over the link: a clock server (ground) and a client (onboard) that estimates server minus client.

Wire format: a request is one frame ``REQUEST`` (a u64 sequence number, the
client's send stamp ``t1`` as float64); the reply is one frame ``REPLY`` (the
same two, the server's random 8-byte id, its receive stamp ``t2`` and send
stamp ``t3``).  The client stamps ``t4`` on receipt and feeds the four to a
``ClockOffsetFilter`` (``vitlctl.core.clocksync``).  Every stamp comes from the
``clock`` the caller gives (``time.monotonic`` by default), so a test can shift
one side; the client's pacing and timeouts use ``time.monotonic`` itself.

Sockets: the server binds a ROUTER, the client connects a DEALER.  A REQ socket
that loses a reply is stuck (it may not send again before it receives); a
DEALER is not, and the sequence number plus the echoed ``t1`` tell the reply to
the outstanding request from a late one.  The client still recreates its socket
after a timeout, so a request queued for a dead server is not delivered, much
later, to its successor.  The ROUTER answers REQ clients too (it keeps the
envelope).  Time the GIL or the scheduler holds a thread between a message's
arrival and its stamp counts as delay: the filter's low-delay choice drops it.

Security as in ``vitlctl.transport`` (``secure``): without keys only loopback
endpoints; with ``CurveKeys`` the server authenticates its clients by the keys
folder's allow-list (a ZAP handler in ``ctx``, which should then be an
``AuthContext``) and the client the server by the public key of the process
``keys.servers`` names for the endpoint.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import threading
import time
from collections.abc import Callable

import zmq

from vitlctl.core.clocksync import ClockOffsetFilter
from vitlctl.transport import CurveKeys, attach

REQUEST = struct.Struct("<Qd")  # sequence number, t1 (client clock)
REPLY = struct.Struct("<Qd8sdd")  # sequence number, t1 echoed, server id, t2, t3 (server clock)
_REPLY_HEAD = struct.Struct("<Qd8sd")  # REPLY without t3: packed before t3 is stamped
_F64 = struct.Struct("<d")
_POLL_S = 0.05  # longest a thread waits on its socket before it looks at its stop flag

log = logging.getLogger(__name__)


class ClockServer:
    """Answers clock requests on a ROUTER bound to ``endpoint``, in its own thread.

    ``malformed`` counts requests that are not one ``REQUEST`` frame (dropped,
    the thread goes on); ``answered`` the replies sent.  An ``endpoint`` with a
    wildcard port (``tcp://127.0.0.1:*``) becomes the bound one on ``start``.
    """

    def __init__(self, ctx: zmq.Context, endpoint: str, clock: Callable[[], float] = time.monotonic,
                 keys: CurveKeys | None = None):
        self.ctx = ctx
        self.endpoint = endpoint
        self.clock = clock
        self.keys = keys
        self.id = os.urandom(8)  # a new server is a new clock to its clients: they start their estimate again
        self.answered = 0
        self.malformed = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> ClockServer:
        """Bind (a one-line ``TransportError`` if it cannot) and start answering."""
        if self._thread is not None:
            raise RuntimeError(f"clock server on {self.endpoint} is already running")
        sock = self.ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        attach(sock, self.endpoint, self.keys, server=True)
        self.endpoint = sock.last_endpoint.decode()
        self._stop.clear()
        # the socket moves to the thread here (thread start is a full barrier); only that thread uses it from now
        self._thread = threading.Thread(target=self._run, args=(sock,), name="vitl-clock-server", daemon=True)
        self._thread.start()
        return self

    def _run(self, sock: zmq.Socket) -> None:
        try:
            while not self._stop.is_set():
                if not sock.poll(int(_POLL_S * 1000)):
                    continue
                frames = sock.recv_multipart()
                t2 = self.clock()
                if len(frames) < 2 or len(frames[-1]) != REQUEST.size:
                    self.malformed += 1
                    continue
                seq, t1 = REQUEST.unpack(frames[-1])
                head = _REPLY_HEAD.pack(seq, t1, self.id, t2)
                t3 = self.clock()
                sock.send_multipart([*frames[:-1], head + _F64.pack(t3)])  # the envelope back: identity (, b"")
                self.answered += 1
        except zmq.ContextTerminated:
            pass
        finally:
            sock.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> ClockServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class ClockClient:
    """Asks the clock server at ``endpoint`` every ``period_s`` and estimates its clock minus ``clock``.

    A request unanswered in ``timeout_s`` is counted in ``timeouts`` and the
    socket is recreated; replies to an earlier request are counted in ``stale``,
    unreadable ones in ``malformed``.  A reply from a new server (another id)
    resets the filter and counts in ``server_changes``.  ``estimate()`` is the
    filter's summary plus these counts and ``age_s``, the time since the last
    accepted exchange: an arming check wants ``converged`` and a small ``age_s``.
    """

    def __init__(self, ctx: zmq.Context, endpoint: str, clock: Callable[[], float] = time.monotonic,
                 period_s: float = 0.1, timeout_s: float = 0.5, filter: ClockOffsetFilter | None = None,  # noqa: A002
                 keys: CurveKeys | None = None):
        if not period_s > 0 or not timeout_s > 0:
            raise ValueError(f"ClockClient needs period_s > 0 and timeout_s > 0 (got {period_s}, {timeout_s})")
        self.ctx = ctx
        self.endpoint = endpoint
        self.clock = clock
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.keys = keys
        self.filter = filter if filter is not None else ClockOffsetFilter()
        self.timeouts = 0
        self.stale = 0
        self.malformed = 0
        self.server_changes = 0
        self._server_id: bytes | None = None
        self._last_ok: float | None = None  # time.monotonic() of the last accepted exchange
        self._converged = False
        self._cond = threading.Condition()  # guards the filter; notified on every exchange
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _socket(self) -> zmq.Socket:
        sock = self.ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)  # closing drops what is queued: an old request must not reach a new server
        attach(sock, self.endpoint, self.keys, server=False)
        return sock

    def start(self) -> ClockClient:
        """Connect (a bad endpoint or a missing key raises here, in the caller's thread) and start asking."""
        if self._thread is not None:
            raise RuntimeError(f"clock client of {self.endpoint} is already running")
        sock = self._socket()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(sock,), name="vitl-clock-client", daemon=True)
        self._thread.start()
        return self

    def _reply(self, frames: list[bytes], seq: int, t1: float) -> tuple[bytes, float, float] | None:
        """``(server id, t2, t3)`` of the reply to request ``(seq, t1)``; None (counted) for anything else."""
        if len(frames) != 1 or len(frames[0]) != REPLY.size:
            self.malformed += 1
            return None
        r_seq, r_t1, server_id, t2, t3 = REPLY.unpack(frames[0])
        if r_seq != seq or r_t1 != t1:
            self.stale += 1
            return None
        return server_id, t2, t3

    def _take(self, server_id: bytes, t1: float, t2: float, t3: float, t4: float) -> None:
        with self._cond:
            if self._server_id is not None and server_id != self._server_id:
                self.filter.reset()
                self.server_changes += 1
                log.warning("clock server %s is a new server: offset estimate restarted", self.endpoint)
            self._server_id = server_id
            if self.filter.add(t1, t2, t3, t4):
                self._last_ok = time.monotonic()
            converged = self.filter.converged
            s = self.filter.summary() if converged != self._converged else None
            self._converged = converged
            self._cond.notify_all()
        if s is not None:
            if converged:
                log.info("clock offset to %s converged: %+.6f s +- %.6f s (least round trip %.6f s)", self.endpoint,
                         s["offset_s"], s["uncertainty_s"], s["delay_min_s"])
            else:
                log.warning("clock offset to %s no longer converged: +- %.6f s", self.endpoint, s["uncertainty_s"])

    def _run(self, sock: zmq.Socket) -> None:
        seq = 0
        failing = False
        t_next = time.monotonic()
        try:
            while not self._stop.is_set():
                seq += 1
                t1 = self.clock()
                answered = False
                try:
                    sock.send(REQUEST.pack(seq, t1), zmq.NOBLOCK)
                    deadline = time.monotonic() + self.timeout_s
                    while not answered and not self._stop.is_set():
                        wait_s = min(deadline - time.monotonic(), _POLL_S)
                        if wait_s <= 0:
                            break
                        if not sock.poll(max(1, int(wait_s * 1000))):
                            continue
                        frames = sock.recv_multipart()
                        t4 = self.clock()
                        reply = self._reply(frames, seq, t1)
                        if reply is not None:
                            self._take(reply[0], t1, reply[1], reply[2], t4)
                            answered = True
                except zmq.Again:  # the queue to the server is full: no link
                    pass
                if answered and failing:
                    log.info("clock server %s answers again (%d timeouts in all)", self.endpoint, self.timeouts)
                    failing = False
                elif not answered and not self._stop.is_set():
                    self.timeouts += 1
                    if not failing:  # once per outage, not once per request
                        log.warning("clock server %s: no reply in %.2f s", self.endpoint, self.timeout_s)
                        failing = True
                    sock.close()
                    sock = self._socket()
                now = time.monotonic()
                t_next = max(t_next + self.period_s, now)  # a late request does not make the next ones early
                self._stop.wait(t_next - now)
        except zmq.ContextTerminated:
            pass
        finally:
            sock.close()

    def estimate(self) -> dict:
        """The filter's summary (a copy) with ``timeouts``, ``stale``, ``malformed``, ``server_changes``, ``age_s``."""
        with self._cond:
            out = self.filter.summary()
            last = self._last_ok
        out.update(timeouts=self.timeouts, stale=self.stale, malformed=self.malformed,
                   server_changes=self.server_changes, age_s=math.nan if last is None else time.monotonic() - last)
        return out

    def wait_converged(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the filter to converge; whether it has."""
        with self._cond:
            return self._cond.wait_for(lambda: self.filter.converged, timeout=timeout_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 5.0)
            self._thread = None

    def __enter__(self) -> ClockClient:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
