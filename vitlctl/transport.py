"""The ground/onboard link: the message vocabulary over ZeroMQ, and a link emulator.

Wire format: a two-part ZeroMQ message ``[topic, payload]``.  The payload of
every message is JSON (orjson: numpy arrays become nested lists; the type
name travels with it so the receiver rebuilds the same frozen dataclass);
an ``Image`` is three parts, ``[topic, header JSON, raw pixels]``, so frames
are not inflated by JSON.  Every message carries its capture stamp ``t``.
A ``Publisher`` puts a sequence frame after the topic (``#``, its random
8-byte id, a u64 count per topic), so a ``Subscriber`` counts what the queue
limits dropped on the way (the gaps: ``dropped``); frames without it still
decode.

Queue limits (ZeroMQ's high-water marks, in messages, per connection on each
side) bound memory: ``DEFAULT_HWM`` for the 200 Hz topics (at most ~5 KB each:
a few tens of MB a connection), ``IMAGE_HWM`` for rendered frames (~0.9 MB
each) on the renderer's publisher and every subscriber of its frames.

PUB/SUB: each process binds one PUB socket and subscribes to the topics it
needs on the others.  Endpoints come from config, so ground and onboard can
be two machines.  Security (``docs/security.md``): without keys only loopback
endpoints are allowed; with a keys folder (``runtime.curve.keys_dir``, never in
the repo) every socket uses CURVE, each process with its own key pair, and each
publisher admits only the clients whose public keys are in the folder (ZAP).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import os
import struct
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import zmq

from vitlctl import messages

_JSON = orjson.OPT_SERIALIZE_NUMPY
DEFAULT_HWM = 4000  # messages a connection may queue on each side: ~5 s of a 200 Hz process (~800/s), ~2 MB
IMAGE_HWM = 16  # rendered frames (~0.9 MB) a connection may queue on each side: ~2 s at 8.5 Hz, ~15 MB
_SEQ = struct.Struct("<c8sQ")  # b"#", the publisher's id, the topic's message count
_SEQ_MARK = b"#"  # never the first byte of the other frames: a type name starts with a letter, a header with {


class TransportError(RuntimeError):
    """A malformed message or a bad endpoint: one line, naming it."""


# --------------------------------------------------------------------------- codec


def encode(topic: str, msg: Any, seq: bytes | None = None) -> list[bytes]:
    """Frames for one message; ``seq``: the sequence frame (``seq_frame``) that goes after the topic."""
    name = type(msg).__name__
    head = [topic.encode()] if seq is None else [topic.encode(), seq]
    if name == "Image":
        header = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg) if f.name != "pixels"}
        header["shape"] = list(msg.pixels.shape)
        header["_type"] = name
        return [*head, orjson.dumps(header, option=_JSON), np.ascontiguousarray(msg.pixels).tobytes()]
    body = orjson.dumps(msg, option=_JSON)
    return [*head, name.encode() + b"\0" + body]


def seq_frame(publisher_id: bytes, n: int) -> bytes:
    """The sequence frame of a publisher's ``n``-th message on a topic."""
    return _SEQ.pack(_SEQ_MARK, publisher_id, n)


def split_seq(frames: list) -> tuple[tuple[bytes, int] | None, list]:
    """``((publisher id, count), frames without it)``, or ``(None, frames)`` for a message without one."""
    if len(frames) >= 3 and len(frames[1]) == _SEQ.size and bytes(frames[1][:1]) == _SEQ_MARK:
        _mark, pid, n = _SEQ.unpack(bytes(frames[1]))
        return (pid, n), [frames[0], *frames[2:]]
    return None, frames


def decode(frames: list[bytes]) -> tuple[str, Any]:
    """Rebuild ``(topic, message)`` (with or without a sequence frame); raises ``TransportError`` on anything
    malformed."""
    frames = split_seq(frames)[1]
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


KEY_SUFFIX, SECRET_SUFFIX = ".key", ".key_secret"  # zmq.auth's names: <name>.key public, <name>.key_secret secret
ZAP_DOMAIN = b"vitlctl"  # the publishers' ZAP domain: with it set and enforced, no ZAP handler means no client


def key_files(keys_dir: str | Path, name: str) -> tuple[Path, Path]:
    """Process ``name``'s public and secret certificate files in a keys folder (``~`` expanded)."""
    folder = Path(keys_dir).expanduser()
    return folder / f"{name}{KEY_SUFFIX}", folder / f"{name}{SECRET_SUFFIX}"


def _certificate(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
    import zmq.auth

    if not path.is_file():
        raise TransportError(f"{path}: CURVE key file not found")
    if secret:
        mode = path.stat().st_mode & 0o777
        if mode & 0o077:  # the ssh rule: a secret others can read is no secret
            raise TransportError(f"{path}: secret key file has mode {mode:04o}; it must be readable by its owner "
                                 f"only (chmod 600 {path})")
    try:
        public, secret_key = zmq.auth.load_certificate(path)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise TransportError(f"{path}: not a CURVE certificate ({exc})") from None
    if secret and secret_key is None:
        raise TransportError(f"{path}: not a secret key file (no secret-key in it)")
    for key in (public, secret_key):
        if key is not None and len(key) != 40:
            raise TransportError(f"{path}: not a CURVE certificate (a key of {len(key)} characters, not 40)")
    return public, secret_key


def check_keys_dir(keys_dir: str | Path, names: list[str]) -> None:
    """Raise a one-line ``TransportError`` unless ``keys_dir`` holds a usable key pair for each of ``names``:
    the public file, the secret file readable by its owner only; the folder itself (whose ``*.key`` files are the
    publishers' allow-list) writable by its owner only."""
    folder = Path(keys_dir).expanduser()
    if not folder.is_dir():
        raise TransportError(f"{folder}: CURVE keys folder not found (make it with `vitlctl keys generate {folder}`)")
    mode = folder.stat().st_mode & 0o777
    if mode & 0o022:  # whoever can write here can add a public key to the allow-list
        raise TransportError(f"{folder}: keys folder has mode {mode:04o}; others could add a key to the allow-list "
                             f"(chmod 700 {folder})")
    if not zmq.has("curve"):
        raise TransportError("this libzmq was built without CURVE: no encrypted endpoints possible")
    for name in names:
        public, secret = key_files(folder, name)
        _certificate(public, secret=False)
        _certificate(secret, secret=True)


def generate_keys(keys_dir: str | Path, names: list[str]) -> list[tuple[str, bool]]:
    """A key pair per name in ``keys_dir`` (created 0700 if new) with ``zmq.auth.create_certificates``; secret files
    0600, public 0644.  A name whose public file exists is kept (its secret may be on the other machine), so
    adding an instance adds a pair without touching the deployed ones.  Returns ``(name, made)`` per name."""
    import os

    import zmq.auth

    folder = Path(keys_dir).expanduser()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    out = []
    old = os.umask(0o077)  # the secret is never readable by others, not even between write and chmod
    try:
        for name in names:
            public, secret = key_files(folder, name)
            if public.exists():
                out.append((name, False))
                continue
            zmq.auth.create_certificates(folder, name)
            secret.chmod(0o600)
            public.chmod(0o644)
            out.append((name, True))
    finally:
        os.umask(old)
    return out


@dataclass(frozen=True)
class CurveKeys:
    """One process's CURVE identity and whom it trusts, from a keys folder (``vitlctl keys generate``).

    Its key pair is ``<name>.key`` / ``<name>.key_secret``.  As a client (SUB) it
    checks each publisher's identity: the public key of the process that binds the
    endpoint (``servers``: endpoint -> process name).  As a server (PUB) it lets in
    only clients whose public key is a ``*.key`` in the folder (the allow-list, held
    by a ZAP handler in its context).  With keys, every socket uses CURVE, loopback too.
    """

    keys_dir: str
    name: str
    servers: dict[str, str] = dataclasses.field(default_factory=dict)

    def own(self) -> tuple[bytes, bytes]:
        """This process's public and secret key (z85)."""
        public, secret = _certificate(key_files(self.keys_dir, self.name)[1], secret=True)
        return public, secret

    def server_public(self, endpoint: str) -> bytes:
        """The public key of the process that binds ``endpoint``."""
        name = self.servers.get(endpoint)
        if name is None:
            raise TransportError(f"{endpoint}: no process of this run binds it, so its CURVE key is unknown")
        return _certificate(key_files(self.keys_dir, name)[0], secret=False)[0]


_ZAP: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # context -> its ThreadAuthenticator


def _authenticate(ctx: zmq.Context, keys: CurveKeys) -> None:
    """The ZAP handler of ``ctx`` (one per context, pyzmq's ``ThreadAuthenticator``), its allow-list the keys
    folder's public keys; started before the first CURVE server socket of the context binds."""
    auth = _ZAP.get(ctx)
    if auth is None:
        from zmq.auth.thread import ThreadAuthenticator

        auth = ThreadAuthenticator(ctx)
        auth.start()
        _ZAP[ctx] = auth
    auth.configure_curve(domain=ZAP_DOMAIN.decode(), location=str(Path(keys.keys_dir).expanduser()))


def stop_authenticator(ctx: zmq.Context) -> None:
    """Stop ``ctx``'s ZAP handler, if it has one (before the context is destroyed: its thread owns sockets)."""
    auth = _ZAP.pop(ctx, None)
    if auth is not None:
        auth.stop()


class AuthContext(zmq.Context):
    """A ``zmq.Context`` that stops its ZAP handler before it closes its sockets."""

    def destroy(self, linger: int | None = None) -> None:
        stop_authenticator(self)
        super().destroy(linger=linger)

    def term(self) -> None:
        stop_authenticator(self)
        super().term()


def secure(sock: zmq.Socket, endpoint: str, keys: CurveKeys | None, server: bool) -> None:
    """CURVE on every socket when there are keys; without, only loopback endpoints are allowed.  A PUB is the
    server: it authenticates its clients (ZAP, enforced: without a handler nobody gets in); a SUB the client: it
    authenticates the publisher by the public key of the process behind the endpoint."""
    if keys is None:
        if is_loopback(endpoint):
            return
        raise TransportError(f"{endpoint}: not loopback, so CURVE keys are required (runtime.curve.keys_dir)")
    public, secret = keys.own()
    sock.curve_secretkey = secret
    sock.curve_publickey = public
    if server:
        _authenticate(sock.context, keys)
        sock.zap_domain = ZAP_DOMAIN
        sock.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
        sock.curve_server = True
    else:
        sock.curve_serverkey = keys.server_public(endpoint)


def attach(sock: zmq.Socket, endpoint: str, keys: CurveKeys | None, server: bool) -> None:
    """Secure ``sock`` (``secure``) and bind it (``server``) or connect it to ``endpoint``; on failure the socket is
    closed and the reason is one ``TransportError`` line naming the endpoint."""
    try:
        secure(sock, endpoint, keys, server=server)
        sock.bind(endpoint) if server else sock.connect(endpoint)
    except zmq.ZMQError as exc:
        sock.close()
        raise TransportError(f"{endpoint}: cannot {'bind' if server else 'connect'} ({exc})") from None
    except TransportError:
        sock.close()
        raise


class Publisher:
    """One bound PUB socket; each message carries this publisher's id and its count on its topic (``seq_frame``).

    At its queue limit (``hwm`` messages per subscriber; ZeroMQ takes it when
    the socket binds, so it is given here) ZeroMQ drops what this sends to that
    subscriber; the subscriber counts the gap."""

    def __init__(self, ctx: zmq.Context, endpoint: str, keys: CurveKeys | None = None, hwm: int = DEFAULT_HWM):
        self.id = os.urandom(8)  # a restarted process is a new publisher: its counts start again
        self._seq: dict[str, int] = {}
        self.sock = ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.SNDHWM, hwm)
        self.sock.setsockopt(zmq.LINGER, 1000)
        attach(self.sock, endpoint, keys, server=True)
        self.endpoint = endpoint
        self.sent = 0

    def send(self, topic: str, msg: Any) -> None:
        n = self._seq.get(topic, 0)
        self._seq[topic] = n + 1
        self.sock.send_multipart(encode(topic, msg, seq_frame(self.id, n)), copy=False)
        self.sent += 1

    def close(self) -> None:
        self.sock.close()


class Subscriber:
    """SUB socket connected to several publishers, for a set of topics (prefix match).

    ``dropped`` counts the messages the queue limits dropped between a
    publisher and this socket (the gaps in each publisher's count on each
    topic, from the first message it got of that topic: what was sent before
    this subscriber joined is not a drop); ``dropped_by_topic`` says where.  A
    ``conflate`` socket keeps only the latest message by design: nothing counted.
    """

    def __init__(self, ctx: zmq.Context, endpoints: list[str], topics: list[str], keys: CurveKeys | None = None,
                 conflate: bool = False, hwm: int = DEFAULT_HWM):
        self.sock = ctx.socket(zmq.SUB)
        self.conflate = conflate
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
        self.dropped = 0
        self.dropped_by_topic: dict[str, int] = {}
        self._last: dict[tuple[bytes, bytes], int] = {}  # (publisher id, topic) -> its last count seen

    def _count(self, topic: bytes, seq: tuple[bytes, int]) -> None:
        pid, n = seq
        key = (pid, topic)
        last = self._last.get(key)
        self._last[key] = n
        if last is not None and n > last + 1 and not self.conflate:
            gap = n - last - 1
            self.dropped += gap
            name = topic.decode(errors="replace")
            self.dropped_by_topic[name] = self.dropped_by_topic.get(name, 0) + gap

    def recv(self, timeout_ms: int | None = None) -> tuple[str, Any] | None:
        """Next message, or None on timeout; malformed messages are counted and skipped."""
        while True:
            if timeout_ms is not None and not self.sock.poll(timeout_ms):
                return None
            seq, frames = split_seq(self.sock.recv_multipart())
            if seq is not None:
                self._count(bytes(frames[0]), seq)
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


class Subscribers:
    """Several ``Subscriber`` sockets read as one, so each has its own queue limit (the renderer's frames a short
    one, everything else a long one); ``malformed``, ``dropped`` and ``dropped_by_topic`` are their sums."""

    def __init__(self, subs: list[Subscriber]):
        self.subs = list(subs)
        self._poller = zmq.Poller()
        for sub in self.subs:
            self._poller.register(sub.sock, zmq.POLLIN)
        self._next = 0  # round robin: a busy socket does not starve the others

    def recv(self, timeout_ms: int | None = None) -> tuple[str, Any] | None:
        """Next message from any of them, or None on timeout."""
        while True:
            n = len(self.subs)
            for i in range(n):
                sub = self.subs[(self._next + i) % n]
                m = sub.recv(timeout_ms=0)
                if m is not None:
                    self._next = (self._next + i + 1) % n
                    return m
            if timeout_ms == 0 or not self._poller.poll(timeout_ms):
                return None
            timeout_ms = 0 if timeout_ms is not None else None  # something is ready: take it, do not wait again

    def drain(self) -> list[tuple[str, Any]]:
        return [m for sub in self.subs for m in sub.drain()]

    @property
    def malformed(self) -> int:
        return sum(sub.malformed for sub in self.subs)

    @property
    def dropped(self) -> int:
        return sum(sub.dropped for sub in self.subs)

    @property
    def dropped_by_topic(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for sub in self.subs:
            for topic, n in sub.dropped_by_topic.items():
                out[topic] = out.get(topic, 0) + n
        return out

    def close(self) -> None:
        for sub in self.subs:
            sub.close()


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
