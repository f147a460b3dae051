"""The ground/onboard link: the message vocabulary over ZeroMQ, and a link emulator.

Wire format: a two-part ZeroMQ message ``[topic, payload]``.  The payload of
every message is JSON (orjson: numpy arrays become nested lists; the type
name travels with it so the receiver rebuilds the same frozen dataclass);
an ``Image`` is three parts, ``[topic, header JSON, raw pixels]``, so frames
are not inflated by JSON.  Every message carries its capture stamp ``t``.

PUB/SUB: each process binds one PUB socket and subscribes to the topics it
needs on the others.  Endpoints come from config, so ground and onboard can
be two machines; a non-loopback endpoint requires CURVE keys (files named in
config, never in the repo).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import zmq

from vitlctl import messages

_JSON = orjson.OPT_SERIALIZE_NUMPY


class TransportError(RuntimeError):
    """A malformed message or a bad endpoint: one line, naming it."""


# --------------------------------------------------------------------------- codec


def encode(topic: str, msg: Any) -> list[bytes]:
    """Frames for one message."""
    name = type(msg).__name__
    if name == "Image":
        header = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg) if f.name != "pixels"}
        header["shape"] = list(msg.pixels.shape)
        header["_type"] = name
        return [topic.encode(), orjson.dumps(header, option=_JSON), np.ascontiguousarray(msg.pixels).tobytes()]
    body = orjson.dumps(msg, option=_JSON)
    return [topic.encode(), name.encode() + b"\0" + body]


def decode(frames: list[bytes]) -> tuple[str, Any]:
    """Rebuild ``(topic, message)``; raises ``TransportError`` on anything malformed."""
    try:
        topic = bytes(frames[0]).decode()
        if len(frames) == 3:
            header = orjson.loads(frames[1])
            if header.pop("_type", None) != "Image":
                raise ValueError("three-part message that is not an Image")
            shape = tuple(header.pop("shape"))
            pixels = np.frombuffer(frames[2], dtype=np.uint8)
            if pixels.size != int(np.prod(shape)):
                raise ValueError(f"image payload has {pixels.size} bytes for shape {shape}")
            header["pixels"] = pixels.reshape(shape).copy()  # writable, owned (the frame buffer is zmq's)
            return topic, messages.from_dict(messages.Image, header)
        name, _, body = bytes(frames[1]).partition(b"\0")
        cls = messages.MESSAGE_TYPES.get(name.decode())
        if cls is None:
            raise ValueError(f"unknown message type {name!r}")
        d = orjson.loads(body)
        for f in dataclasses.fields(cls):
            if d.get(f.name, 0) is None:  # JSON null is our NaN
                d[f.name] = math.nan
        return topic, messages.from_dict(cls, d)
    except (ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError, orjson.JSONDecodeError) as exc:
        raise TransportError(f"malformed message: {exc}") from None


# --------------------------------------------------------------------------- endpoints and security


def is_loopback(endpoint: str) -> bool:
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    host = endpoint.split("://", 1)[-1].rsplit(":", 1)[0]
    return host in ("127.0.0.1", "localhost", "::1", "[::1]")


@dataclass(frozen=True)
class CurveKeys:
    """CURVE key files (ZeroMQ's ``zmq.auth`` format): this side's secret file, the server's public file."""

    secret_file: str
    server_public_file: str

    def load(self) -> tuple[bytes, bytes, bytes]:
        import zmq.auth

        for path in (self.secret_file, self.server_public_file):
            if not Path(path).is_file():
                raise TransportError(f"{path}: CURVE key file not found")
        public, secret = zmq.auth.load_certificate(self.secret_file)
        server_public, _ = zmq.auth.load_certificate(self.server_public_file)
        if secret is None:
            raise TransportError(f"{self.secret_file}: not a secret key file")
        return public, secret, server_public


def secure(sock: zmq.Socket, endpoint: str, keys: CurveKeys | None, server: bool) -> None:
    """Require CURVE on a non-loopback endpoint (a PUB is the server, a SUB the client)."""
    if is_loopback(endpoint):
        return
    if keys is None:
        raise TransportError(f"{endpoint}: not loopback, so CURVE keys are required (runtime.curve.*)")
    public, secret, server_public = keys.load()
    sock.curve_secretkey = secret
    sock.curve_publickey = public
    if server:
        sock.curve_server = True
    else:
        sock.curve_serverkey = server_public


class Publisher:
    """One bound PUB socket."""

    def __init__(self, ctx: zmq.Context, endpoint: str, keys: CurveKeys | None = None, hwm: int = 10000):
        self.sock = ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.SNDHWM, hwm)
        self.sock.setsockopt(zmq.LINGER, 1000)
        secure(self.sock, endpoint, keys, server=True)
        try:
            self.sock.bind(endpoint)
        except zmq.ZMQError as exc:
            raise TransportError(f"{endpoint}: cannot bind ({exc})") from None
        self.endpoint = endpoint
        self.sent = 0

    def send(self, topic: str, msg: Any) -> None:
        self.sock.send_multipart(encode(topic, msg), copy=False)
        self.sent += 1

    def close(self) -> None:
        self.sock.close()


class Subscriber:
    """SUB socket connected to several publishers, for a set of topics (prefix match)."""

    def __init__(self, ctx: zmq.Context, endpoints: list[str], topics: list[str], keys: CurveKeys | None = None,
                 conflate: bool = False, hwm: int = 10000):
        self.sock = ctx.socket(zmq.SUB)
        if conflate:
            self.sock.setsockopt(zmq.CONFLATE, 1)  # latest only: for frames a late consumer must not queue
        else:
            self.sock.setsockopt(zmq.RCVHWM, hwm)
        self.sock.setsockopt(zmq.LINGER, 0)
        for t in topics:
            self.sock.setsockopt(zmq.SUBSCRIBE, t.encode())
        for ep in endpoints:
            secure(self.sock, ep, keys, server=False)
            self.sock.connect(ep)
        self.malformed = 0

    def recv(self, timeout_ms: int | None = None) -> tuple[str, Any] | None:
        """Next message, or None on timeout; malformed messages are counted and skipped."""
        while True:
            if timeout_ms is not None and not self.sock.poll(timeout_ms):
                return None
            frames = self.sock.recv_multipart()
            try:
                return decode(frames)
            except TransportError:
                self.malformed += 1
                timeout_ms = 0 if timeout_ms is not None else None

    def drain(self) -> list[tuple[str, Any]]:
        """Everything already queued, without waiting."""
        out = []
        while True:
            m = self.recv(timeout_ms=0)
            if m is None:
                return out
            out.append(m)

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------- link emulation


@dataclass
class LinkModel:
    """Latency, jitter and loss of an emulated link (the paper's WiFi: ~0.075 s, 0.08-0.1 s observed)."""

    latency_s: float = 0.075
    jitter_s: float = 0.01
    loss: float = 0.0

    def sample(self, rng: np.random.Generator) -> float | None:
        """Delay of one message [s], or None if the link loses it.  Pure."""
        if self.loss > 0.0 and rng.random() < self.loss:
            return None
        return max(0.0, self.latency_s + self.jitter_s * rng.standard_normal())


class LinkEmulator:
    """Holds outgoing messages for their sampled delay; ``due(now)`` releases them in time order."""

    def __init__(self, model: LinkModel, rng: np.random.Generator):
        self.model = model
        self.rng = rng
        self._heap: list = []
        self._seq = 0
        self.sent = 0
        self.lost = 0

    def push(self, now: float, topic: str, msg: Any, hold_until: float | None = None) -> None:
        """Send ``msg``: delivered after the sampled delay, or lost; ``hold_until``: not before then (a blackout
        the link rides out, as TCP delivers late what it could not send)."""
        d = self.model.sample(self.rng)
        if d is None:
            self.lost += 1
            return
        self._seq += 1
        due = now + d if hold_until is None else max(now + d, hold_until)
        heapq.heappush(self._heap, (due, self._seq, topic, msg))

    def due(self, now: float) -> list[tuple[str, Any]]:
        out = []
        while self._heap and self._heap[0][0] <= now:
            _, _, topic, msg = heapq.heappop(self._heap)
            out.append((topic, msg))
            self.sent += 1
        return out

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    @property
    def depth(self) -> int:
        return len(self._heap)
